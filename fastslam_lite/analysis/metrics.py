"""Metrics of run tables: from the tidy per-step table to one row per (configuration, seed, variant).

Works on DataFrames only (the schema of :data:`fastslam_lite.experiment.SCHEMA`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

#: Columns that identify one run: a configuration, a seed, a variant and its data association.
RUN_KEYS = ["environment", "landmarks", "miss_rate", "seed", "variant", "association"]

#: Every column :func:`headline` reads (those a run file has): a reader of many files need load no others.
HEADLINE_COLUMNS = (*RUN_KEYS, "lap", "time", "position_error", "position_error_mean", "heading_error", "x_est",
                    "y_est", "heading_est", "map_size", "map_rmse", "pruned", "pruned_streak", "updates", "checks",
                    "observed", "clutter", "dropped", "associations", "associations_correct", "gospa", "spurious",
                    "missing", "nees")


def headline(df: pd.DataFrame) -> pd.DataFrame:
    """One row per run with the headline metric and its companions.

    ``last_lap_error`` is the thesis's metric: the mean position error of the highest-weight
    particle over the observation steps of the last lap.  Also: ``last_lap_rmse`` (absolute
    trajectory error, unaligned), ``run_error`` and ``run_rmse`` over the whole run, heading errors
    (``*_heading_mae``, ``*_heading_rmse`` in rad, last lap and run), the weighted-mean estimate's
    ``last_lap_error_mean``, the final ``map_size`` and ``map_rmse``, ``pruned`` in total and per
    lap (``pruned_lap1``, ...), ``misses_at_prune`` (mean consecutive misses of a landmark when it
    was pruned; NaN without prunes), ``steps_in_view_per_pass`` (observations per landmark in lap 1,
    the length of one pass in observation steps), ``first_prune_time`` and
    ``identical_before_prune`` (:func:`prune_onset`), and the computation counts ``updates`` and ``checks``
    (landmark EKF updates and exact expected-set tests, summed over particles and steps).  With
    the association records: ``association_accuracy`` over the run, ``last_lap_gospa`` (mean),
    the final ``spurious`` and ``missing`` entries of the best map, ``last_lap_nees`` (median).
    """
    # A run file's frame carries its configuration in ``attrs``, which pandas deep-copies into
    # every intermediate frame; the metrics need none of it.
    df = df.copy(deep=False)
    df.attrs = {}
    # The run keys are factorised once: every aggregate below groups by the run's integer id, which
    # costs a fraction of grouping by six columns (two of them strings) each time.  The groups, the
    # order of their rows and pandas' reductions are the same, so are the numbers.
    ids, index = _run_ids(df)
    last = (df["lap"] == df["lap"].groupby(ids).transform("max")).to_numpy()
    last_df = df.loc[last, [c for c in ("position_error", "position_error_mean", "heading_error", "gospa", "nees")
                            if c in df.columns]]
    g_all = df.groupby(ids, sort=True)
    g_last = last_df.groupby(ids[last], sort=True)
    runs_all = g_all.indices
    runs_last = g_last.indices
    out = pd.DataFrame({
        "last_lap_error": g_last["position_error"].mean(),
        "last_lap_rmse": np.sqrt(_per_run(last_df, runs_last, "position_error", lambda e: np.mean(e ** 2))),
        "last_lap_error_mean": g_last["position_error_mean"].mean(),
        "last_lap_heading_mae": _per_run(last_df, runs_last, "heading_error", lambda e: np.mean(np.abs(e))),
        "last_lap_heading_rmse": _per_run(last_df, runs_last, "heading_error", lambda e: np.sqrt(np.mean(e ** 2))),
        "run_error": g_all["position_error"].mean(),
        "run_rmse": _per_run(df, runs_all, "position_error", lambda e: np.sqrt(np.mean(e ** 2))),
        "run_heading_mae": _per_run(df, runs_all, "heading_error", lambda e: np.mean(np.abs(e))),
        "run_heading_rmse": _per_run(df, runs_all, "heading_error", lambda e: np.sqrt(np.mean(e ** 2))),
        "map_size": g_all["map_size"].last(),
        "map_rmse": g_all["map_rmse"].last(),
        "pruned": g_all["pruned"].sum(),
        "misses_at_prune": g_all["pruned_streak"].sum() / g_all["pruned"].sum().replace(0, np.nan),
        "steps_in_view_per_pass": _in_view_lap1(df, ids) / g_all["landmarks"].first(),
        "updates": g_all["updates"].sum(),
        "checks": g_all["checks"].sum(),
    })
    if "associations" in df.columns:  # run files from before the association records lack them
        out["association_accuracy"] = g_all["associations_correct"].sum() / g_all["associations"].sum().replace(0, np.nan)
        out["last_lap_gospa"] = g_last["gospa"].mean()
        out["spurious"] = g_all["spurious"].last()
        out["missing"] = g_all["missing"].last()
        out["last_lap_nees"] = g_last["nees"].median()
    per_lap = df["pruned"].groupby([ids, df["lap"].to_numpy()], sort=True).sum().unstack()
    per_lap.columns = [f"pruned_lap{int(c)}" for c in per_lap.columns]
    out = out.join(per_lap)
    out.index = index
    out = out.join(prune_onset(df, runs={key: runs_all[i] for i, key in enumerate(index)}))
    return out.reset_index()


def _run_ids(df: pd.DataFrame):
    """Each row's run, ``(ids, index)``: ``ids`` (rows,) numbers the runs 0, 1, ... in the order in
    which they first appear, and ``index`` is the MultiIndex of their ``RUN_KEYS``, in that order."""
    ids = df.groupby(RUN_KEYS, sort=False).ngroup().to_numpy()
    _, first = np.unique(ids, return_index=True)
    return ids, pd.MultiIndex.from_frame(df[RUN_KEYS].iloc[first])


def _in_view_lap1(df: pd.DataFrame, ids) -> pd.Series:
    """Landmark-steps in view in lap 1 per run id (``ids`` from :func:`_run_ids`): observed true
    landmarks plus the sensor's dropouts (lap 1 has no injected misses)."""
    lap1 = (df["lap"] == 1).to_numpy()
    if "clutter" not in df.columns:  # run files from before the sensor model
        return df["observed"][lap1].groupby(ids[lap1], sort=True).sum()
    in_view = df["observed"][lap1] - df["clutter"][lap1] + df["dropped"][lap1]
    return in_view.groupby(ids[lap1], sort=True).sum()


def _run_rows(df: pd.DataFrame) -> dict:
    """Row positions of each run, ``{RUN_KEYS tuple: int array}``, in the frame's row order."""
    return df.groupby(RUN_KEYS, sort=False).indices


def _per_run(df: pd.DataFrame, runs: dict, column: str, func) -> pd.Series:
    """``func`` of each run's values of ``column`` (a numpy array in row order), as a Series by run
    (``runs``: ``{run: row positions}``).

    numpy on each run's slice gives the same doubles as the pandas ``Series`` reductions it
    replaces (both sum pairwise, then divide), without pandas' per-group overhead.
    """
    values = df[column].to_numpy()
    return pd.Series([func(values[rows]) for rows in runs.values()], index=list(runs), dtype=float)


def prune_onset(df: pd.DataFrame, reference: str = "original", runs: dict | None = None) -> pd.DataFrame:
    """When each run first prunes, and whether it matched ``reference`` exactly until then.

    Returns
    -------
    DataFrame indexed by ``RUN_KEYS`` with ``first_prune_time`` (s; NaN if the run never prunes) and
    ``identical_before_prune``: whether the run's estimated poses equal the reference run's
    (same configuration and seed) bit for bit at every observation step before its first prune, or
    over the whole run if it never prunes.  NaN for the reference itself or without a reference run.
    ``runs``: each run's row positions by its ``RUN_KEYS`` tuple, if the caller has them.
    """
    pose = df[["x_est", "y_est", "heading_est"]].to_numpy()
    pruned_col, time_col = df["pruned"].to_numpy() > 0, df["time"].to_numpy()
    runs = _run_rows(df) if runs is None else runs
    v = RUN_KEYS.index("variant")

    def paired(key):  # the run of the same configuration, seed and association
        return key[:v] + key[v + 1:]

    ref = {paired(key): pose[rows] for key, rows in runs.items() if key[v] == reference}
    rows_out = {}
    for key, rows in runs.items():
        pruned = pruned_col[rows]
        first = int(np.argmax(pruned)) if pruned.any() else len(rows)
        other = ref.get(paired(key))
        same = np.nan
        if key[v] != reference and other is not None and len(other) == len(rows):
            same = bool(np.array_equal(pose[rows][:first], other[:first]))
        rows_out[key] = {"first_prune_time": time_col[rows][first] if pruned.any() else np.nan,
                         "identical_before_prune": same}
    out = pd.DataFrame.from_dict(rows_out, orient="index")
    out.index = pd.MultiIndex.from_tuples(out.index, names=RUN_KEYS)
    return out


#: Columns of :func:`variant_summary`, in reading order.
SUMMARY_METRICS = ["last_lap_error", "last_lap_rmse", "last_lap_error_mean", "last_lap_heading_mae",
                   "last_lap_heading_rmse", "run_error", "run_rmse", "run_heading_mae", "map_rmse", "map_size",
                   "pruned_lap1", "pruned_lap2", "pruned_lap3", "misses_at_prune", "updates", "checks"]


def variant_summary(head: pd.DataFrame, by=("variant",)) -> pd.DataFrame:
    """Mean of every headline metric per variant (and ``by`` groups); headings in degrees.

    ``head`` is :func:`headline` output, possibly of many run files.
    """
    cols = [c for c in SUMMARY_METRICS if c in head.columns]
    out = head.groupby(list(by), sort=False)[cols].mean()
    for c in cols:
        if "heading" in c:
            out[c] = np.degrees(out[c])
    out = out.rename(columns={c: f"{c}_deg" for c in cols if "heading" in c})
    out.insert(0, "runs", head.groupby(list(by), sort=False).size())
    return out.reset_index()


def gospa(estimates, truths, cutoff: float = 1.0, order: int = 2):
    """GOSPA distance between an estimated and a true landmark set (alpha = 2).

    Rahmathullah, Garcia-Fernandez & Svensson (2017)::

        GOSPA = ( min_gamma  sum_{(i, j) in gamma} d_ij^p  +  c^p / 2 (|X| + |Y| - 2 |gamma|) )^(1/p)

    over partial assignments gamma of pairs closer than c.  Solved with scipy's
    ``linear_sum_assignment`` on the cost ``min(d, c)^p``: a pair at distance >= c costs c^p, the
    same as leaving both unassigned, so it is counted as one false and one missed landmark.

    Parameters
    ----------
    estimates : (K, 2) array
    truths : (M, 2) array

    Returns
    -------
    dict
        ``gospa``, its parts ``localisation`` (sum of ``d^p`` over the assigned pairs), ``false``
        and ``missed`` (counts of unassigned estimates and truths).
    """
    from scipy.optimize import linear_sum_assignment

    X = np.asarray(estimates, dtype=float).reshape(-1, 2)
    Y = np.asarray(truths, dtype=float).reshape(-1, 2)
    pairs = []
    if len(X) and len(Y):
        d = np.sqrt(((X[:, None, :] - Y[None, :, :]) ** 2).sum(axis=-1))
        rows, cols = linear_sum_assignment(np.minimum(d, cutoff) ** order)
        pairs = [d[i, j] for i, j in zip(rows, cols) if d[i, j] < cutoff]
    loc = float(sum(x ** order for x in pairs))
    false, missed = len(X) - len(pairs), len(Y) - len(pairs)
    total = (loc + cutoff ** order / 2.0 * (false + missed)) ** (1.0 / order)
    return {"gospa": total, "localisation": loc, "false": false, "missed": missed}
