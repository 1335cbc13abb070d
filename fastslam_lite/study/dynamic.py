"""TODO docstring (from stats, studies)."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pandas as pd

from fastslam_lite.analysis.inference import PAIR_KEYS, cluster_table, holm
from fastslam_lite.experiment.config import REFERENCES, config_from_parameters
from fastslam_lite.experiment.run import check_configurations
from fastslam_lite.model.environments import ENVIRONMENTS
from fastslam_lite.model.scenarios import SCENARIOS
from fastslam_lite.study.spec import CANONICAL_SEEDS, NOTEBOOKS, Axis, ReportContext, ReportStep, Study


def split_variant(variant: str) -> tuple:
    """``'counter/unknown'`` -> ``('counter', 'unknown')``; a label without a mode -> ``(label, 'known')``
    for a method of the thesis's filter, ``(label, '-')`` for a reference."""
    if "/" in variant:
        method, mode = variant.split("/", 1)
        return method, mode
    return variant, "-" if variant in ("unchanged", "true-map", "dead-reckoning") else "known"


def _with_modes(df):
    """``df`` with the columns ``method`` and ``association`` of each row's variant (:func:`split_variant`)."""
    parts = df["variant"].map(split_variant)
    return df.assign(method=[m for m, _ in parts], association=[a for _, a in parts])


def paired_frame(df, value, reference="original", by="scenario", kind="ratio"):
    """Each run's ``value`` against ``reference`` with the same association, in the same run (same
    ``by`` value, configuration and seed): ``kind='ratio'`` (method / reference) or
    ``'difference'`` (method - reference).  One row per (run, method) with columns ``by``,
    ``association``, ``method``, the run keys and ``value`` (the ratio or difference); the
    reference itself and the references of :func:`split_variant` are left out."""
    keys = [by, *PAIR_KEYS]
    frame = _with_modes(df)
    frame = frame[frame["association"] != "-"]
    ref = frame[frame["method"] == reference].set_index(keys + ["association"])[value]
    met = frame[frame["method"] != reference].set_index(keys + ["association"])
    base = ref.reindex(met.index).to_numpy(dtype=float)
    x = met[value].to_numpy(dtype=float)
    out = met[["method"]].copy()
    out[value] = x / base if kind == "ratio" else x - base
    return out.reset_index()


def helps_table(df, methods=("counter", "ellipse", "existence"), reference="original",
                values=("last_lap_error", "last_lap_gospa"), by="scenario", n_resamples=9999, rng=0,
                alpha=0.05, confidence_level=0.95):
    """When does negative information help?  Each method against ``reference`` with the same
    association, per ``by`` value (scenario) and association mode, for each metric.

    Rows come from :func:`cluster_table` on the ``by`` value's runs (variants ``method/mode``
    against ``reference/mode``): the geometric-mean ratio of the configurations' seed means, its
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
    # One association mode at a time, its rows labelled by their method alone.
    frame = _with_modes(df)
    frame["variant"] = frame["method"]
    modes = sorted(set(frame["association"]) - {"-"})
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


DYNAMIC_DENSITIES = (25, 75)


DYNAMIC_METHODS = ("original", "counter", "ellipse", "existence")


DYNAMIC_AXES = (
    Axis("environment", "environments", ENVIRONMENTS, str, "e", "environments"),
    Axis("landmarks", "landmarks", DYNAMIC_DENSITIES, int, "l", "landmark densities"),
    Axis("scenario", "scenarios", SCENARIOS, str, "s", "scenarios"),
)


def _dynamic_parameters(ctx: ReportContext) -> dict:
    return {"run_set": ctx.name, "data_dir": ctx.relative(ctx.data_dir.parent),
            "reports_dir": ctx.relative(ctx.reports_dir.parent)}


#: When does negative information help?  The four methods with known and unknown association in five
#: worlds (:mod:`fastslam_lite.model.scenarios`), with the references; the thesis's misses are off (p = 0)
#: so that the scenario is the only cause of negative information.
DYNAMIC = Study(
    name="dynamic",
    notebook=NOTEBOOKS / "10_configuration.ipynb",
    axes=DYNAMIC_AXES,
    configure=config_from_parameters,
    defaults=MappingProxyType({"seeds": CANONICAL_SEEDS, "miss_rate": 0.0, "association": "both",
                               "variants": list(DYNAMIC_METHODS),
                               "references": list(REFERENCES)}),
    reports=(
        ReportStep("dynamic", NOTEBOOKS / "40_dynamic.ipynb", "summary", _dynamic_parameters,
                   needs_every_configuration=True),
    ),
    front_page="dynamic",
    check=check_configurations,
)

