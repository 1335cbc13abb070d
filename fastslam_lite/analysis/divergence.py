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
    keys = list(PAIR_KEYS)
    # Vectorised over the runs: the rows sorted by run, variant and step, so that each (run,
    # variant) is one block, compared row by row with its run's reference block.
    run = steps.groupby(keys, sort=True).ngroup().to_numpy()
    names, variant = np.unique(steps["variant"].to_numpy(dtype=object), return_inverse=True)
    order = np.lexsort((steps["step"].to_numpy(), variant, run))
    run, variant = run[order], variant[order]
    starts = np.flatnonzero(np.r_[True, (run[1:] != run[:-1]) | (variant[1:] != variant[:-1])])
    lengths = np.diff(np.r_[starts, len(run)])
    block_run, block_variant = run[starts], variant[starts]
    ref_code = int(np.searchsorted(names, reference)) if reference in set(names) else -1
    is_ref = block_variant == ref_code
    ref_block = np.full(run.max() + 1 if len(run) else 0, -1)
    ref_block[block_run[is_ref]] = np.flatnonzero(is_ref)
    key_rows = steps[keys].iloc[order[starts]].reset_index(drop=True)

    def where(b):
        """Block b's run, as its key values."""
        return tuple(x.item() if isinstance(x, np.generic) else x for x in key_rows.iloc[b])

    def unmatched(b):
        return ValueError(f"run {where(b)}, {names[block_variant[b]]!r}: its observation steps are not the "
                          f"{reference!r} run's")

    others = np.flatnonzero(~is_ref)
    alone = np.flatnonzero(ref_block[block_run] < 0)
    if len(alone):
        raise ValueError(f"run {where(alone[0])}: no {reference!r} run to compare with")
    if not len(others):
        return pd.DataFrame([])
    refs = ref_block[block_run[others]]
    unequal = np.flatnonzero(lengths[others] != lengths[refs])
    if len(unequal):
        raise unmatched(others[unequal[0]])
    # Row p of each block against row p of its run's reference block, as rows of ``steps``.
    size = lengths[others]
    offsets = np.r_[0, np.cumsum(size)[:-1]]
    position = np.arange(size.sum()) - np.repeat(offsets, size)
    rows = order[np.repeat(starts[others], size) + position]
    ref_rows = order[np.repeat(starts[refs], size) + position]
    step = steps["step"].to_numpy()
    moved = np.flatnonzero(step[rows] != step[ref_rows])
    if len(moved):
        raise unmatched(others[np.searchsorted(offsets, moved[0], side="right") - 1])
    values = steps[columns].to_numpy(dtype=float)
    a, ref = values[rows], values[ref_rows]
    differs = ~((a == ref) | (np.isnan(a) & np.isnan(ref))).all(axis=1)
    pruned = steps["pruned"].to_numpy()[rows] > 0
    # The first differing and the first pruning position of each block (none: ``big``).
    big = np.iinfo(np.int64).max
    first_i = np.minimum.reduceat(np.where(differs, position, big), offsets)
    first_j = np.minimum.reduceat(np.where(pruned, position, big), offsets)
    has_i, has_j = first_i < big, first_j < big
    at_i = rows[offsets + np.where(has_i, first_i, 0)]
    at_j = rows[offsets + np.where(has_j, first_j, 0)]

    def pick(column, at, has):
        """The column at rows ``at``, NaN where there is none (kept integer when none is missing,
        as a frame made from the rows' values would be)."""
        v = steps[column].to_numpy()[at]
        return v if has.all() else np.where(has, v, np.nan)

    gap = first_j - first_i
    out = key_rows.iloc[others].reset_index(drop=True)
    out["variant"] = names[block_variant[others]]
    out["first_diff_step"] = pick("step", at_i, has_i)
    out["first_diff_time"] = np.where(has_i, steps["time"].to_numpy(dtype=float)[at_i], np.nan)
    out["first_diff_lap"] = pick("lap", at_i, has_i)
    out["first_prune_step"] = pick("step", at_j, has_j)
    out["first_prune_lap"] = pick("lap", at_j, has_j)
    both = has_i & has_j
    out["steps_before_prune"] = gap if both.all() else np.where(both, gap, np.nan)
    out["before_prune"] = has_i & (~has_j | (first_i < first_j))
    return out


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

