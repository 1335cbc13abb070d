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
headline rows.  Each hypothesis is a few *checks*: one metric of one method against one reference
with the same association, in one scenario, with a predicted direction.  A check pairs the two per
layout (the mean over seeds; the layouts are the independent units, as in
:func:`fastslam_lite.analysis.inference.cluster_table`), tests the layouts' log ratios (ratio
metrics) or differences with a one-sample t-test, Holm-corrects the p-values over every check of
the table, and reads:

``as predicted``   corrected p < alpha, the estimate in the predicted direction and beyond the
                   practical margin (a ratio outside 1 ± margin; a difference whose interval
                   excludes 0 is enough for counts and accuracies);
``opposite``       corrected p < alpha the other way;
``not shown``      otherwise.

A hypothesis *held* when every check came out as predicted, *partly* when some did, *did not
hold* when none did (and *contradicted* when one came out opposite and none as predicted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from fastslam_lite.analysis.inference import LAYOUT_KEYS, holm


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


def check_row(pairs: pd.DataFrame, check: Check, confidence_level: float = 0.95) -> dict:
    """Estimate, interval and uncorrected p of one check on its layout pairs (:func:`layout_pairs`).

    For a ratio: ``estimate`` = exp(mean log(method / reference)) with the t-interval of the mean log
    ratio exponentiated; for a difference: the mean difference and its t-interval.  Fewer than two
    layouts, or layouts that all agree exactly, give p = 1 (nothing to test)."""
    x, r = pairs["method"].to_numpy(dtype=float), pairs["reference"].to_numpy(dtype=float)
    if check.kind == "ratio":
        ok = (x > 0) & (r > 0)
        d = np.log(x[ok] / r[ok])
    else:
        d = x - r
    n = len(d)
    mean = float(np.mean(d)) if n else math.nan
    if n < 2 or np.ptp(d) == 0.0:
        low = high = mean
        p = 1.0
    else:
        res = stats.ttest_1samp(d, 0.0)
        ci = res.confidence_interval(confidence_level)
        low, high, p = float(ci.low), float(ci.high), float(res.pvalue)
    if check.kind == "ratio":
        mean, low, high = math.exp(mean), math.exp(low), math.exp(high)
    return {"n": n, "estimate": mean, "ci_low": low, "ci_high": high, "p": p}


def outcome(row: dict, check: Check, alpha: float, margin: float) -> str:
    """``as predicted``, ``opposite`` or ``not shown`` (module docstring) from a row with ``holm_p``."""
    if not row["holm_p"] < alpha:
        return "not shown"
    neutral = 1.0 if check.kind == "ratio" else 0.0
    sign = 1 if row["estimate"] > neutral else -1
    if sign != check.direction:
        return "opposite"
    if check.kind == "ratio" and abs(row["estimate"] - 1.0) <= margin:
        return "not shown"
    return "as predicted"


def checks_table(head: pd.DataFrame, checks=CHECKS, alpha: float = 0.05, margin: float = 0.05,
                 confidence_level: float = 0.95) -> pd.DataFrame:
    """Every check of ``checks`` on the headline rows ``head`` (columns ``scenario``,
    ``association``, ``variant``, the layout keys and the metrics): one row per check with its
    hypothesis, what it compares, ``n`` layouts, ``estimate`` and its interval, ``p``, ``holm_p``
    (over the checks that have data) and ``outcome``.  Checks whose scenario or method the frame
    lacks are left out."""
    rows = []
    for check in checks:
        pairs = layout_pairs(head, check)
        if pairs.empty:
            continue
        rows.append({"hypothesis": check.hypothesis, "scenario": check.scenario,
                     "association": check.association, "method": check.method,
                     "reference": check.reference, "metric": check.metric, "kind": check.kind,
                     "predicted": "falls" if check.direction < 0 else "rises",
                     **check_row(pairs, check, confidence_level)})
    table = pd.DataFrame(rows)
    if table.empty:
        return table
    table["holm_p"] = holm(table["p"].to_numpy(dtype=float))
    by_key = {(c.hypothesis, c.scenario, c.association, c.method, c.reference, c.metric): c for c in checks}
    table["outcome"] = [
        outcome(row, by_key[(row["hypothesis"], row["scenario"], row["association"], row["method"],
                             row["reference"], row["metric"])], alpha, margin)
        for row in table.to_dict("records")]
    return table


def hypotheses_table(checks: pd.DataFrame) -> pd.DataFrame:
    """One row per hypothesis of a :func:`checks_table`: its statement, how many checks came out as
    predicted / opposite / not shown, and whether it ``held`` (module docstring)."""
    rows = []
    for name, group in checks.groupby("hypothesis", sort=True):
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
    return pd.DataFrame(rows)


def little_effect(normalised: pd.Series, margin: float = 0.05, confidence_level: float = 0.95) -> dict:
    """H1's rule on paired ratios (a method's value over its reference's, one per layout): the
    geometric mean and its t-interval; *held* when the whole interval lies within 1 ± margin (an
    equivalence reading: the effect is small, not merely unproven)."""
    d = np.log(np.asarray(normalised, dtype=float))
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return {"n": len(d), "estimate": math.nan, "ci_low": math.nan, "ci_high": math.nan, "held": "not shown"}
    if np.ptp(d) == 0.0:
        low = high = float(d[0])
    else:
        ci = stats.ttest_1samp(d, 0.0).confidence_interval(confidence_level)
        low, high = float(ci.low), float(ci.high)
    est = math.exp(float(np.mean(d)))
    low, high = math.exp(low), math.exp(high)
    held = "held" if (1 - margin <= low and high <= 1 + margin) else "did not hold"
    return {"n": len(d), "estimate": est, "ci_low": low, "ci_high": high, "held": held}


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
                verdicts = {}
                for m in present:
                    verdicts.setdefault(sub[m], []).append(m)
                row[use] = "; ".join(f"{v} ({', '.join(ms)})" if len(present) > 1 else v
                                     for v, ms in verdicts.items()) if present else ""
            rows.append(row)
    return pd.DataFrame(rows)
