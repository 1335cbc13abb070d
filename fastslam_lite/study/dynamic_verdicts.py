"""The dynamic study's verdicts: each method against ``original`` with the same association, per
scenario, for the pose and the map (:func:`paired_frame`, :func:`helps_table`); for its aggregate notebook."""

from __future__ import annotations

import numpy as np
import pandas as pd

from fastslam_lite.analysis import verdicts
from fastslam_lite.analysis.inference import PAIR_KEYS, cluster_table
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


def methods_of(df, reference="original"):
    """The methods of a run table in order of appearance: every variant but ``reference`` and the
    references for context, so that a new variant flows into every table and figure."""
    return [v for v in dict.fromkeys(df["variant"]) if v != reference and v not in REFERENCES]


def helps_table(df, methods=None, reference="original", values=("last_lap_error", "last_lap_gospa"), by="scenario",
                n_resamples=9999, rng=0, alpha=verdicts.ALPHA, margin=verdicts.MARGIN, confidence_level=0.95):
    """When does negative information help?  Each method against ``reference`` with the same
    association, per ``by`` value (scenario) and association mode, for each metric; ``methods``
    None: every variant of ``df`` but the reference and the references for context, in their order.

    Rows come from :func:`cluster_table` on the ``by`` value's runs of one association mode (each
    method against ``reference`` with that mode): the 12 layouts' log ratios of the seed means, the
    median ratio, the share of worse layouts and a two-stage cluster-bootstrap interval of the
    geometric-mean ratio (``gm_ci_low``, ``gm_ci_high``; kept in the CSV for comparison).  Each
    metric is one family: the verdict rule (:func:`fastslam_lite.analysis.verdicts.decide`) is
    applied to its (scenario, association, method) rows, Holm-corrected over them, with the
    practical margin ``margin``.  Every row's bootstrap is seeded afresh from ``rng`` and its
    position, so a row does not depend on which others the table holds.

    Parameters
    ----------
    methods : sequence of str, optional
        Default :func:`methods_of` the table (every variant but the reference and the references).

    Returns
    -------
    pandas.DataFrame
        ``metric``, ``by``, ``association``, ``method``, ``n`` (layouts), ``gm_ratio``,
        ``gm_ci_low``, ``gm_ci_high``, ``median_ratio``, ``share_worse``, ``log_mean``, ``log_sd``,
        ``log_t_p``, then the verdict rule's columns (``ratio`` ... ``verdict``).
    """
    frame = df[~df["variant"].isin(REFERENCES)]
    methods = methods_of(frame, reference) if methods is None else list(methods)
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
                                      confidence_level=confidence_level, alpha=alpha, margin=margin)
                    r = t.iloc[0]
                    rows.append({"metric": value, by: key, "association": mode, "method": method, "n": int(r["n"]),
                                 **{c: r[c] for c in ("gm_ratio", "gm_ci_low", "gm_ci_high", "median_ratio",
                                                      "share_worse", "log_mean", "log_sd", "log_t_p")}})
    return verdicts.decide(pd.DataFrame(rows), alpha=alpha, margin=margin, family="metric")


def split_proposals(head):
    """A headline table's runs per proposal, ``{proposal: runs}``, each without the ``proposal``
    column: a set of FastSLAM 1.0 alone (no such column) is ``{'fastslam1': head}``, so that its
    tables are those of a set made before FastSLAM 2.0 existed."""
    if "proposal" not in head.columns:
        return {"fastslam1": head}
    return {p: g.drop(columns="proposal").reset_index(drop=True) for p, g in head.groupby("proposal", sort=True)}


def verdict_changes(first, second, names=("fastslam1", "fastslam2")):
    """Two "when it helps" tables (:func:`helps_table`) side by side: one row per (metric, scenario,
    association, method) with each table's ratio and verdict (suffixed by ``names``) and
    ``changed``, whether the verdicts differ."""
    keys = ["metric", "scenario", "association", "method"]
    a, b = (t[keys + ["ratio", "verdict"]] for t in (first, second))
    out = a.merge(b, on=keys, how="outer", suffixes=tuple(f"_{n}" for n in names), sort=False)
    out["changed"] = out[f"verdict_{names[0]}"] != out[f"verdict_{names[1]}"]
    return out


def run_labels(head):
    """Each headline row's run as the tables name it: a reference by its name, a method by
    ``method/association`` (``original/known``)."""
    return head["variant"].where(head["variant"].isin(REFERENCES), head["variant"] + "/" + head["association"])


def references_table(head, scenarios):
    """The original filter with each association beside the references (which have one mode
    each): mean last-lap error per scenario, and what the change costs the original filter,
    ``original/known`` over ``unchanged``."""
    label = run_labels(head)
    order = ["true-map", "unchanged", "original/known", "original/unknown", "dead-reckoning"]
    refs = head.assign(run=label)[label.isin(order)].pivot_table(
        index="scenario", columns="run", values="last_lap_error", aggfunc="mean")[order].loc[scenarios]
    refs.columns.name = None
    refs["change costs (original/known ÷ unchanged)"] = refs["original/known"] / refs["unchanged"]
    return refs.reset_index()


def filters_table(by_proposal, scenarios):
    """The original filter of each proposal (``{proposal: headline}``, :func:`split_proposals`)
    with each association beside dead reckoning, mean last-lap error per (scenario, proposal), and
    its mean association accuracy with unknown association."""
    frames = [h.assign(run=run_labels(h), proposal=p) for p, h in by_proposal.items()]
    runs = pd.concat(frames)
    out = runs[runs["run"].isin(["original/known", "original/unknown", "dead-reckoning"])].pivot_table(
        index=["scenario", "proposal"], columns="run", values="last_lap_error", aggfunc="mean").reindex(
        scenarios, level=0)
    unknown = runs[runs["run"] == "original/unknown"]
    out["accuracy original/unknown"] = unknown.groupby(["scenario", "proposal"])["association_accuracy"].mean()
    out.columns.name = None
    return out.reset_index()
