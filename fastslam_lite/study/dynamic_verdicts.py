"""The dynamic study's verdicts: each method against ``original`` with the same association, per
scenario, for the pose and the map (:func:`paired_frame`, :func:`helps_table`); for its aggregate notebook."""

from __future__ import annotations

import numpy as np
import pandas as pd

from fastslam_lite.analysis.inference import PAIR_KEYS, cluster_table, holm
from fastslam_lite.experiment.config import REFERENCES


def paired_frame(df, value, reference="original", by="scenario", kind="ratio"):
    """Each run's ``value`` against ``reference`` with the same association, in the same run (same
    ``by`` value, configuration and seed): ``kind='ratio'`` (method / reference) or
    ``'difference'`` (method - reference).  One row per (run, method) with columns ``by``,
    ``association``, ``method`` (the variant), the run keys and ``value`` (the ratio or difference);
    the reference itself and the runs for context (:data:`~fastslam_lite.experiment.config.REFERENCES`)
    are left out."""
    keys = [by, *PAIR_KEYS, "association"]
    frame = df[~df["variant"].isin(REFERENCES)]
    ref = frame[frame["variant"] == reference].set_index(keys)[value]
    met = frame[frame["variant"] != reference].set_index(keys)
    base = ref.reindex(met.index).to_numpy(dtype=float)
    x = met[value].to_numpy(dtype=float)
    out = met[["variant"]].rename(columns={"variant": "method"})
    out[value] = x / base if kind == "ratio" else x - base
    return out.reset_index()


def helps_table(df, methods=None, reference="original",
                values=("last_lap_error", "last_lap_gospa"), by="scenario", n_resamples=9999, rng=0,
                alpha=0.05, confidence_level=0.95):
    """When does negative information help?  Each method against ``reference`` with the same
    association, per ``by`` value (scenario) and association mode, for each metric; ``methods``
    None: every variant of ``df`` but the reference and the references for context, in their order.

    Rows come from :func:`cluster_table` on the ``by`` value's runs of one association mode (each
    method against ``reference`` with that mode): the geometric-mean ratio of the configurations' seed means, its
    two-stage cluster-bootstrap interval (layouts, then seeds within them) and the t-test of the
    layouts' log ratios.  Each metric is one family: its p-values are Holm-corrected over every
    (scenario, association, method) row, and the verdict is ``helps`` (ratio below 1) or ``hurts``
    (above 1) when the corrected p is below ``alpha``, else ``no difference``.  Every row's
    bootstrap is seeded afresh from ``rng`` and its position, so a row does not depend on which
    others the table holds.

    Returns
    -------
    pandas.DataFrame
        ``metric``, ``by``, ``association``, ``method``, ``n`` (layouts), ``gm_ratio``,
        ``gm_ci_low``, ``gm_ci_high``, ``median_ratio``, ``share_worse``, ``log_t_p``, ``holm_p``,
        ``verdict``.
    """
    # One association mode at a time.
    frame = df[~df["variant"].isin(REFERENCES)]
    if methods is None:
        methods = [m for m in pd.unique(frame["variant"]) if m != reference]
    modes = sorted(set(frame["association"]))
    rows = []
    seeds = np.random.SeedSequence(rng)
    for value in values:
        for key in sorted(df[by].unique()):
            for mode in modes:
                sub = frame[(frame[by] == key) & (frame["association"] == mode)]
                for method in methods:
                    if method not in set(sub["variant"]):
                        continue
                    [child] = seeds.spawn(1)
                    t = cluster_table(sub, methods=(method,), reference=reference, value=value,
                                      n_resamples=n_resamples, rng=np.random.default_rng(child),
                                      confidence_level=confidence_level)
                    r = t.iloc[0]
                    rows.append({"metric": value, by: key, "association": mode, "method": method, "n": int(r["n"]),
                                 "gm_ratio": r["gm_ratio"], "gm_ci_low": r["gm_ci_low"], "gm_ci_high": r["gm_ci_high"],
                                 "median_ratio": r["median_ratio"], "share_worse": r["share_worse"],
                                 "log_t_p": r["log_t_p"]})
    table = pd.DataFrame(rows)
    table["holm_p"] = np.nan
    for value in values:
        at = table["metric"] == value
        table.loc[at, "holm_p"] = holm(table.loc[at, "log_t_p"].to_numpy(dtype=float))
    table["verdict"] = [("hurts" if gm > 1 else "helps") if p < alpha else "no difference"
                        for gm, p in zip(table["gm_ratio"], table["holm_p"])]
    return table

