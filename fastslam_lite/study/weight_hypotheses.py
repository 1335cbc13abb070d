"""The miss term's hypotheses (issue 24), stated before the data and decided by it.

The weight term ``log(1 - r Pd)`` for every landmark a particle expects but does not see
(:mod:`fastslam_lite.model.detection`) was expected to matter where particles *disagree* about what
they should see, and little where they all expect the same:

H1  the thesis's protocol (whole passes missed for every particle alike): little effect;
H2  unknown association, loop closures (the static world): a particle closed onto the wrong
    landmark expects landmarks where none are seen, so association accuracy rises, duplicates
    (spurious entries) fall and the pose improves;
H3  clutter with unknown association: particles holding clutter-born entries are penalised, so
    the term with the existence filter gives a cleaner map *and* a better pose than the existence
    filter alone;
H4  vanished and moved landmarks, known association: the term moves the pose where pruning
    could not (``vanish``/known/``counter`` has a pose ratio of exactly 1).

H1 is decided in the thesis study's sensitivity notebook
(:func:`fastslam_lite.study.sensitivity.weight_term_comparison`), H2-H4 here on the dynamic study's
headline rows, each by the reports' one verdict rule (:mod:`fastslam_lite.analysis.verdicts`).
Each of H2-H4 is a few *checks*: one metric of one method against one reference with the same
association, in one scenario, with a predicted direction.  A check pairs the two per layout (the
mean over seeds; the layouts are the independent units, as in
:func:`fastslam_lite.analysis.inference.cluster_table`), tests the layouts' log ratios (pose error,
GOSPA) or differences (accuracy, spurious entries: counts can be 0) with a one-sample t-test, and
Holm-corrects the p-values over every check of the table.  The interval is the t-interval at the
level that matches the corrected test, as in the verdict tables; a ratio check's verdict is the
rule's (*helps*, *hurts*, *equivalent* within the +-5 % margin, *inconclusive*), a difference's
*lower*, *higher* or *inconclusive* (its interval excludes 0 or not).  A check came out

``as predicted``   when its verdict goes the predicted way (helps, or lower / higher as predicted);
``opposite``       when it goes the other way;
``not shown``      otherwise (equivalent or inconclusive).

A hypothesis *held* when every check came out as predicted, *partly* when some did, *did not
hold* when none did (and *contradicted* when one came out opposite and none as predicted).  H1
("little effect") *held* when every weighed variant is *equivalent* to its twin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from fastslam_lite.analysis import verdicts
from fastslam_lite.analysis.inference import LAYOUT_KEYS


@dataclass(frozen=True)
class Check:
    """One predicted comparison: ``method`` against ``reference`` in ``scenario`` with ``association``.

    ``kind`` is ``'ratio'`` (tested on log ratios, reported as the geometric-mean ratio) or
    ``'difference'`` (method - reference); ``direction`` is -1 (predicted to fall) or +1 (to rise).
    """

    hypothesis: str
    scenario: str
    association: str
    method: str
    reference: str
    metric: str
    kind: str
    direction: int


#: What each hypothesis predicts, in the dynamic study.
CHECKS = (
    Check("H2", "static", "unknown", "weigh", "original", "association_accuracy", "difference", +1),
    Check("H2", "static", "unknown", "weigh", "original", "spurious", "difference", -1),
    Check("H2", "static", "unknown", "weigh", "original", "last_lap_error", "ratio", -1),
    Check("H3", "clutter", "unknown", "existence+weigh", "existence", "last_lap_gospa", "ratio", -1),
    Check("H3", "clutter", "unknown", "existence+weigh", "existence", "last_lap_error", "ratio", -1),
    Check("H4", "vanish", "known", "weigh", "original", "last_lap_error", "ratio", -1),
    Check("H4", "relocate", "known", "weigh", "original", "last_lap_error", "ratio", -1),
)

#: The hypotheses' statements, for the report.
STATEMENTS = {
    "H1": "thesis protocol (whole passes missed for every particle alike): little effect",
    "H2": "unknown association in a static world: association accuracy rises, duplicates fall, the pose improves",
    "H3": "clutter, unknown association: with the existence filter, a cleaner map and a better pose than "
          "the existence filter alone",
    "H4": "vanished and moved landmarks, known association: the term moves the pose where pruning could not",
}


def layout_pairs(head: pd.DataFrame, check: Check) -> pd.DataFrame:
    """The check's method and reference per layout: columns ``method`` and ``reference``, the means
    over each layout's seeds of ``check.metric``, one row per layout with both present."""
    sub = head[(head["scenario"] == check.scenario) & (head["association"] == check.association)]
    keys = list(LAYOUT_KEYS)
    means = sub.groupby([*keys, "variant"])[check.metric].mean().unstack("variant")
    if check.method not in means or check.reference not in means:
        return pd.DataFrame(columns=["method", "reference"], dtype=float)
    pairs = means[[check.method, check.reference]].set_axis(["method", "reference"], axis=1)
    return pairs.dropna()


def check_row(pairs: pd.DataFrame, check: Check) -> dict:
    """The units of one check on its layout pairs (:func:`layout_pairs`): ``n``, the mean and sample
    standard deviation of the layouts' log ratios (``kind='ratio'``) or differences, and the t-test's
    two-sided p (NaN when fewer than two layouts, or all of them agree exactly: nothing to test)."""
    x, r = pairs["method"].to_numpy(dtype=float), pairs["reference"].to_numpy(dtype=float)
    if check.kind == "ratio":
        ok = (x > 0) & (r > 0)
        d = np.log(x[ok] / r[ok])
    else:
        d = x - r
    summary = verdicts.log_ratio_summary(d)  # the same statistics of differences as of log ratios
    return {"n": summary["n"], "mean": summary["log_mean"], "sd": summary["log_sd"], "p": summary["log_t_p"]}


def outcome(verdict: str, direction: int) -> str:
    """``as predicted``, ``opposite`` or ``not shown`` (module docstring) of a check's verdict."""
    went = {"helps": -1, "lower": -1, "hurts": +1, "higher": +1}.get(verdict)
    if went is None:
        return "not shown"
    return "as predicted" if went == direction else "opposite"


def checks_table(head: pd.DataFrame, checks=CHECKS, alpha: float = verdicts.ALPHA,
                 margin: float = verdicts.MARGIN) -> pd.DataFrame:
    """Every check of ``checks`` on the headline rows ``head`` (columns ``scenario``,
    ``association``, ``variant``, the layout keys and the metrics): one row per check with its
    hypothesis, what it compares, ``n`` layouts, ``estimate`` (the geometric-mean ratio, or the mean
    difference) and its interval ``ci_low``, ``ci_high`` at level ``ci_level`` (matching the
    corrected test), ``p``, ``holm_p`` (over the checks that have data), ``verdict`` and
    ``outcome``.  Checks whose scenario or method the frame lacks are left out."""
    rows = []
    for check in checks:
        pairs = layout_pairs(head, check)
        if pairs.empty:
            continue
        rows.append({"hypothesis": check.hypothesis, "scenario": check.scenario,
                     "association": check.association, "method": check.method,
                     "reference": check.reference, "metric": check.metric, "kind": check.kind,
                     "predicted": "falls" if check.direction < 0 else "rises", "direction": check.direction,
                     **check_row(pairs, check)})
    table = pd.DataFrame(rows, columns=["hypothesis", "scenario", "association", "method", "reference", "metric",
                                        "kind", "predicted", "direction", "n", "mean", "sd", "p"])
    holm_p, factor = verdicts.holm_multipliers(table["p"].to_numpy(dtype=float))
    mean = table["mean"].to_numpy(dtype=float)
    half, c = verdicts.matching_half_width(table["n"], table["sd"], factor, alpha)
    low, high = mean - half, mean + half
    ratio = (table["kind"] == "ratio").to_numpy()
    table["estimate"] = np.where(ratio, np.exp(mean), mean)
    table["ci_low"] = np.where(ratio, np.exp(low), low)
    table["ci_high"] = np.where(ratio, np.exp(high), high)
    table["ci_level"] = 1 - alpha / c
    table["holm_p"] = holm_p
    table["verdict"] = [verdicts.classify(lo, hi, margin) if k == "ratio"
                        else ("lower" if hi < 0 else "higher" if lo > 0 else "inconclusive")
                        for k, lo, hi in zip(table["kind"], table["ci_low"], table["ci_high"])]
    table["outcome"] = [outcome(v, d) for v, d in zip(table["verdict"], table["direction"])]
    return table.drop(columns=["direction", "mean", "sd"])


def hypotheses_table(checks: pd.DataFrame) -> pd.DataFrame:
    """One row per hypothesis of a :func:`checks_table`: its statement, how many checks came out as
    predicted / opposite / not shown, and whether it ``held`` (module docstring)."""
    rows = []
    for name, group in checks.groupby("hypothesis", sort=True) if len(checks) else ():
        counts = group["outcome"].value_counts()
        yes, no = int(counts.get("as predicted", 0)), int(counts.get("opposite", 0))
        if yes == len(group):
            held = "held"
        elif yes:
            held = "partly"
        elif no:
            held = "contradicted"
        else:
            held = "did not hold"
        rows.append({"hypothesis": name, "statement": STATEMENTS[name], "checks": len(group),
                     "as predicted": yes, "opposite": no, "not shown": len(group) - yes - no, "held": held})
    return pd.DataFrame(rows, columns=["hypothesis", "statement", "checks", "as predicted", "opposite", "not shown",
                                       "held"])


def h1_verdicts(log_ratios: dict, alpha: float = verdicts.ALPHA, margin: float = verdicts.MARGIN) -> pd.DataFrame:
    """H1 by the one verdict rule: ``log_ratios`` maps each weighed variant to its units' log ratios
    to its twin (one per environment); one row per variant with :func:`verdicts.decide`'s columns
    (Holm over the variants) and ``held``: *held* when *equivalent*, *did not hold* when it helps
    or hurts, *not shown* when inconclusive."""
    rows = []
    for method, d in log_ratios.items():
        d = np.asarray(d, dtype=float)
        rows.append({"method": method, **verdicts.log_ratio_summary(d[np.isfinite(d)])})
    out = verdicts.decide(pd.DataFrame(rows), alpha=alpha, margin=margin)
    out["held"] = out["verdict"].map({"equivalent": "held", "helps": "did not hold",
                                      "hurts": "did not hold"}).fillna("not shown")
    return out


#: The three uses of negative information and the dynamic study's methods that make them.
USES = (("edit the map", ("counter", "ellipse", "existence")), ("weigh the particles", ("weigh",)),
        ("both", ("existence+weigh",)))

#: The "when it helps" metrics, by what they measure.
QUANTITIES = (("pose", "last_lap_error"), ("map", "last_lap_gospa"))


def uses_table(helps: pd.DataFrame, by: str = "scenario") -> pd.DataFrame:
    """Which use of negative information helps the pose and which the map, per scenario and
    association: one row per (``by``, association, quantity) and a column per use of :data:`USES`,
    each cell the verdicts of that use's methods in a "when it helps" table ``helps`` (columns
    ``metric``, ``by``, ``association``, ``method``, ``verdict``), grouped: e.g.
    ``helps (existence); no difference (counter, ellipse)``; methods the table lacks are left out."""
    rows = []
    for (key, mode), group in helps.groupby([by, "association"], sort=False):
        for quantity, metric in QUANTITIES:
            sub = group[group["metric"] == metric].set_index("method")["verdict"]
            if sub.empty:
                continue
            row = {by: key, "association": mode, "quantity": quantity}
            for use, methods in USES:
                present = [m for m in methods if m in sub.index]
                by_verdict = {}
                for m in present:
                    by_verdict.setdefault(sub[m], []).append(m)
                row[use] = "; ".join(f"{v} ({', '.join(ms)})" if len(present) > 1 else v
                                     for v, ms in by_verdict.items()) if present else ""
            rows.append(row)
    return pd.DataFrame(rows, columns=[by, "association", "quantity", *(use for use, _ in USES)])
