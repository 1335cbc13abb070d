"""The dynamic study: when does negative information help?  Its grid (6 environments x 25 and 75
landmarks x five scenarios, :data:`DYNAMIC`) and its verdicts: each method against ``original`` with
the same association, per scenario, pose and map (:func:`paired_frame`, :func:`helps_table`)."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pandas as pd

from fastslam_lite.analysis.inference import PAIR_KEYS, cluster_table, holm
from fastslam_lite.experiment.config import REFERENCES, ExperimentConfig
from fastslam_lite.experiment.parameters import neutral_values
from fastslam_lite.experiment.run import check_configurations
from fastslam_lite.model.environments import ENVIRONMENTS
from fastslam_lite.model.scenarios import SCENARIOS
from fastslam_lite.study.spec import CANONICAL_SEEDS, NOTEBOOKS, Axis, ReportContext, ReportStep, Study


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


def helps_table(df, methods=("counter", "ellipse", "existence"), reference="original",
                values=("last_lap_error", "last_lap_gospa"), by="scenario", n_resamples=9999, rng=0,
                alpha=0.05, confidence_level=0.95):
    """When does negative information help?  Each method against ``reference`` with the same
    association, per ``by`` value (scenario) and association mode, for each metric.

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
    configure=ExperimentConfig.from_parameters,
    neutral=MappingProxyType(neutral_values(ExperimentConfig)),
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

