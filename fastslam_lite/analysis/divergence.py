"""When a method first differs from ``original`` in a run, from the per-step records
(:func:`first_difference`, :func:`first_difference_summary`): the thesis's claim that method 1 has
exactly the original's errors until it prunes."""

from __future__ import annotations

import numpy as np
import pandas as pd

from fastslam_lite.analysis.inference import PAIR_KEYS

#: Per-step outputs of the filter compared by :func:`first_difference`: the estimate (best
#: particle), the weighted-mean pose, the effective sample size (which moves with any change of
#: the weights) and the best particle's map error (which moves with any change of its means).
DIFFERENCE_COLUMNS = ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean", "neff", "map_rmse")


#: Columns :func:`first_difference` reads from a per-step table.
STEP_COLUMNS = PAIR_KEYS + ("variant", "step", "time", "lap", "pruned") + DIFFERENCE_COLUMNS


def first_difference(steps, reference="original", columns=DIFFERENCE_COLUMNS):
    """The first observation step at which each run differs from the reference run, and its first prune.

    Runs of one configuration and seed share the truth, odometry, sensor noise, misses and filter
    noise (common random numbers), so a method is the reference filter bit for bit until its
    policy first changes a particle. For run k and observation step i (in step order), the run
    *differs* at i when any of ``columns`` differs from the reference run's value at i
    (exact comparison; NaN equals NaN). first_diff = min{i : differs}, first_prune =
    min{i : pruned_i > 0}.

    Parameters
    ----------
    steps : pandas.DataFrame
        Per-step records (the run-record schema) of one or more configurations, with at least
        :data:`STEP_COLUMNS`; each run of a method must have a ``reference`` run with the same steps.
    reference : str
        The variant to compare with.
    columns : sequence of str
        The outputs compared.

    Returns
    -------
    pandas.DataFrame
        One row per run of every other variant: PAIR_KEYS, ``variant``, ``first_diff_step`` (the
        control step of the first differing observation; NaN if identical throughout),
        ``first_diff_time`` (s), ``first_diff_lap``, ``first_prune_step``, ``first_prune_lap`` (NaN
        if it never prunes), ``steps_before_prune`` (observation steps from the first difference
        to the first prune; NaN unless both happen) and ``before_prune`` (the run differs before
        it first prunes, or differs and never prunes).
    """
    columns = list(columns)
    missing = [c for c in (*PAIR_KEYS, "variant", "step", "time", "lap", "pruned", *columns) if c not in steps.columns]
    if missing:
        raise ValueError(f"steps lacks column(s) {missing}")
    # A run file's frame carries its configuration in ``attrs``, which pandas deep-copies into each
    # of the thousands of groups and selections below (half the aggregate notebook's time).
    steps = steps.copy(deep=False)
    steps.attrs = {}
    keys = list(PAIR_KEYS)
    rows = []
    for run, part in steps.groupby(keys, sort=True):
        part = part.sort_values(["variant", "step"], kind="stable")
        ref = part[part["variant"] == reference]
        if ref.empty:
            raise ValueError(f"run {run}: no {reference!r} run to compare with")
        ref_steps, ref_values = ref["step"].to_numpy(), ref[columns].to_numpy(dtype=float)
        for variant, g in part[part["variant"] != reference].groupby("variant", sort=False):
            if not np.array_equal(g["step"].to_numpy(), ref_steps):
                raise ValueError(f"run {run}, {variant!r}: its observation steps are not the {reference!r} run's")
            values = g[columns].to_numpy(dtype=float)
            same = (values == ref_values) | (np.isnan(values) & np.isnan(ref_values))
            differs = ~same.all(axis=1)
            pruned = g["pruned"].to_numpy() > 0
            i = int(np.argmax(differs)) if differs.any() else None
            j = int(np.argmax(pruned)) if pruned.any() else None
            step, time, lap = (g[c].to_numpy() for c in ("step", "time", "lap"))
            rows.append({**dict(zip(keys, run)), "variant": variant,
                         "first_diff_step": step[i] if i is not None else np.nan,
                         "first_diff_time": time[i] if i is not None else np.nan,
                         "first_diff_lap": lap[i] if i is not None else np.nan,
                         "first_prune_step": step[j] if j is not None else np.nan,
                         "first_prune_lap": lap[j] if j is not None else np.nan,
                         "steps_before_prune": j - i if i is not None and j is not None else np.nan,
                         "before_prune": i is not None and (j is None or i < j)})
    return pd.DataFrame(rows)


def first_difference_summary(first):
    """Per variant: where the runs first differ from the reference, from :func:`first_difference`.

    Returns
    -------
    pandas.DataFrame
        One row per variant: ``runs``, ``identical`` (share of runs never differing),
        ``same_lap1`` (share identical through lap 1), ``median_lap`` and ``median_time`` (s) of the
        first difference (over runs that differ), ``first_lap`` (the earliest lap in which any run
        differs), ``before_prune`` (share of runs that differ before their first prune) and
        ``median_steps_before_prune`` (observation steps from the first difference to the first
        prune, over runs with both).
    """
    rows = []
    for variant, g in first.groupby("variant", sort=False):
        lap = g["first_diff_lap"]
        rows.append({"variant": variant, "runs": len(g), "identical": float(lap.isna().mean()),
                     "same_lap1": float(((lap > 1) | lap.isna()).mean()),
                     "median_lap": float(lap.median()), "median_time": float(g["first_diff_time"].median()),
                     "first_lap": float(lap.min()), "before_prune": float(g["before_prune"].mean()),
                     "median_steps_before_prune": float(g["steps_before_prune"].median())})
    return pd.DataFrame(rows)

