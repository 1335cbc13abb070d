"""The one verdict rule of both studies: a method against its reference, from the units' log ratios.

Every verdict of the reports (the thesis study's table 1 and its per-miss-rate tables, the dynamic
study's "when it helps" table) comes from :func:`decide`, applied to one *family* of rows (the rows
of one table, or of one metric):

1. **Units and test.**  Each row has n independent units (layouts in the cluster-aware tables) with
   log ratios l_i = log(x_i / r_i) of the method's and the reference's values.  The test is the
   one-sample t-test of the l_i against 0 (two-sided, n - 1 degrees of freedom), p its p-value.
2. **Multiplicity.**  The family's p-values are Holm-corrected (:func:`holm_multipliers`), p_Holm =
   c p with c >= 1 the row's Holm factor (c = m for the smallest of m p-values, 1 for the largest
   unless the running maximum or the cap at 1 lifts it).
3. **Interval.**  The t-interval of mean(l) at the level 1 - alpha / c, shown as a ratio,

       [exp(mean(l) - t_{1 - alpha / (2c), n - 1} s / sqrt(n)), exp(mean(l) + t_{...} s / sqrt(n))],

   is the interval that inverts the row's corrected test: it excludes 1 exactly when p_Holm <
   alpha (Holm's procedure has no exact simultaneous intervals; this one has at least 1 - alpha
   coverage per row, Bonferroni's 1 - alpha / m for the row ranked first).
4. **Verdict**, with a practical margin Delta (5 %): *equivalent* when the interval lies within
   (1 / (1 + Delta), 1 + Delta), i.e. any difference is smaller than the margin; otherwise
   *helps* (*hurts*) when it lies below (above) 1; otherwise *inconclusive*.  For a metric where
   smaller is better, *helps* means the method's value is smaller.
5. **The p shown** is the one that decides the verdict: p_Holm for helps, hurts and inconclusive;
   for equivalent the equivalence test at the same level, p_eq = min(1, 2 c p_TOST), where p_TOST
   is the two one-sided tests' p against the margin (the interval lies within the margin exactly
   when p_eq < alpha).

A row whose log ratios are all equal (the method is the reference bit for bit in every unit, say)
has no t-test: its interval is that one ratio, its p is NaN and the verdict follows the interval.
:data:`RULE` states the rule in one paragraph for the pages and the README.
"""

from __future__ import annotations

import numpy as np
from scipy import stats as _st

from fastslam_lite.analysis.tables import format_p

#: Level of every verdict.
ALPHA = 0.05

#: Practical margin on the ratio: differences smaller than 5 % are *equivalent*.
MARGIN = 0.05

#: The verdicts, in the order tables and figures list them.
VERDICTS = ("helps", "hurts", "equivalent", "inconclusive")

#: Columns :func:`decide` adds.
COLUMNS = ("ratio", "ratio_low", "ratio_high", "ci_level", "holm_p", "tost_p", "equivalence_p", "p_verdict",
           "verdict")


def rule_text(alpha=ALPHA, margin=MARGIN, units="layouts") -> str:
    """The verdict rule in one paragraph of Markdown (the same words on every page and in the README)."""
    pct = f"{100 * margin:g} %"
    return (f"**Verdict rule.** Per row, the {units} are the independent units: the t-test of their log ratios "
            f"method / original, Holm-corrected over the rows of the table (p Holm). The interval shown is the "
            f"t-interval of that mean at the level that matches the corrected test (1 − α·p/p Holm, at least "
            f"{100 * (1 - alpha):g} %), so it excludes 1 exactly when p Holm < {alpha:g}. A row is *equivalent* "
            f"when its interval lies within ±{pct} (ratio {1 / (1 + margin):.3f} to {1 + margin:.3f}), else *helps* "
            f"(below 1: less error) or *hurts* (above 1) when the interval excludes 1, else *inconclusive*. "
            f"The p shown is the one that decides: p Holm, or for *equivalent* the equivalence test at the same "
            f"level.")


#: The rule as the pages state it (the thesis and dynamic tables' units are the layouts).
RULE = rule_text()


def holm_multipliers(pvalues):
    """Holm's adjusted p-values and each row's factor c = p_Holm / p.

    With the m finite p-values sorted, p_(1) <= ... <= p_(m), Holm's adjusted values are
    p~_(k) = min(1, max_{j <= k} (m - j + 1) p_(j)) (:func:`fastslam_lite.analysis.inference.holm`).
    The factor is c_(k) = p~_(k) / p_(k), or m - k + 1 where p_(k) = 0.  NaN p-values stay NaN and do
    not count towards m.

    Returns
    -------
    adjusted, factor : ndarray, same shape as ``pvalues``
    """
    p = np.asarray(pvalues, dtype=float)
    adjusted, factor = np.full(p.shape, np.nan), np.full(p.shape, np.nan)
    valid = np.flatnonzero(np.isfinite(p.ravel()))
    pv = p.ravel()[valid]
    if np.any((pv < 0) | (pv > 1)):
        raise ValueError("p-values must lie in [0, 1]")
    m = pv.size
    if m:
        order = np.argsort(pv, kind="stable")
        steps = m - np.arange(m)  # m, m-1, ..., 1
        adj = np.minimum(1.0, np.maximum.accumulate(steps * pv[order]))
        with np.errstate(divide="ignore", invalid="ignore"):
            fac = np.where(pv[order] > 0, adj / pv[order], steps)
        a, f = adjusted.ravel(), factor.ravel()
        a[valid[order]], f[valid[order]] = adj, np.maximum(fac, 1.0)
    return adjusted, factor


def classify(low, high, margin=MARGIN):
    """The verdict that an interval [low, high] of a ratio reads (step 4 of the module docstring)."""
    if not (np.isfinite(low) and np.isfinite(high)):
        return "inconclusive"
    if 1 / (1 + margin) < low and high < 1 + margin:
        return "equivalent"
    if high < 1:
        return "helps"
    if low > 1:
        return "hurts"
    return "inconclusive"


def matching_half_width(n, sd, factor, alpha=ALPHA):
    """Step 3's interval: the half-width t_{1 - alpha / (2c), n - 1} sd / sqrt(n) of the t-interval of
    a mean at the level 1 - alpha / c that matches a Holm-corrected test with factor c
    (:func:`holm_multipliers`; NaN factor: c = 1), 0 where sd is 0; and c.  Arrays of one shape."""
    n, sd = np.asarray(n, dtype=float), np.asarray(sd, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = sd / np.sqrt(n)
        dof = np.where(n >= 2, n - 1, np.nan)
        c = np.where(np.isfinite(factor), factor, 1.0)
        crit = _st.t.ppf(1 - alpha / (2 * c), dof)
        half = np.where(sd == 0, 0.0, crit * se)
    return half, c


def decide(table, n="n", mean="log_mean", sd="log_sd", p="log_t_p", alpha=ALPHA, margin=MARGIN, family=None):
    """Apply the verdict rule to the rows of ``table``; returns a copy with :data:`COLUMNS` added.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per comparison, with the units' count ``n``, the mean ``mean`` and sample standard
        deviation ``sd`` (ddof 1) of their log ratios, and the t-test's two-sided p-value ``p``
        (:func:`scipy.stats.ttest_1samp` of the log ratios against 0).
    alpha, margin : float
        Level and practical margin (module docstring).
    family : str or list of str, optional
        Columns whose values make the families of the Holm correction; default: the whole table.

    Returns
    -------
    pandas.DataFrame
        ``ratio`` = exp(mean), ``ratio_low``, ``ratio_high`` (the interval), ``ci_level`` (its
        confidence level), ``holm_p``, ``tost_p``, ``equivalence_p`` (= min(1, 2 c tost_p)),
        ``p_verdict`` (the p that decides) and ``verdict``.
    """
    if not 0 < margin:
        raise ValueError(f"margin must be > 0, got {margin!r}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    out = table.copy().reset_index(drop=True)
    holm_p, factor = np.full(len(out), np.nan), np.full(len(out), np.nan)
    groups = [np.arange(len(out))] if family is None else list(out.groupby(family, sort=False).indices.values())
    for rows in groups:
        holm_p[rows], factor[rows] = holm_multipliers(out[p].to_numpy(dtype=float)[rows])
    k = out[n].to_numpy(dtype=float)
    mu, s = out[mean].to_numpy(dtype=float), out[sd].to_numpy(dtype=float)
    half, c = matching_half_width(k, s, factor, alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = s / np.sqrt(k)
        dof = np.where(k >= 2, k - 1, np.nan)
        delta = np.log1p(margin)
        tost = np.maximum(_st.t.sf((mu + delta) / se, dof), _st.t.sf((delta - mu) / se, dof))
        tost = np.where(s == 0, np.where(np.abs(mu) < delta, 0.0, 1.0), tost)
    out["ratio"] = np.exp(mu)
    out["ratio_low"], out["ratio_high"] = np.exp(mu - half), np.exp(mu + half)
    out["ci_level"] = np.where(np.isfinite(half) & (s > 0), 1 - alpha / c, np.nan)
    out["holm_p"] = holm_p
    out["tost_p"] = np.where(k >= 2, tost, np.nan)
    out["equivalence_p"] = np.where(np.isfinite(factor), np.minimum(1.0, 2 * c * out["tost_p"]), np.nan)
    out["verdict"] = [classify(lo, hi, margin) for lo, hi in zip(out["ratio_low"], out["ratio_high"])]
    out["p_verdict"] = np.where(out["verdict"] == "equivalent", out["equivalence_p"], out["holm_p"])
    return out


def contradictions(table, margin=MARGIN, alpha=ALPHA):
    """Rows of a verdict table whose printed interval or p contradicts its verdict (for tests).

    A row contradicts itself when :func:`classify` of its interval is not its verdict, or when its
    ``p_verdict`` (where there is one) is below ``alpha`` for an inconclusive row or not below it
    for any other.  Returns those rows.
    """
    read = np.array([classify(lo, hi, margin) for lo, hi in zip(table["ratio_low"], table["ratio_high"])], dtype=object)
    p = table["p_verdict"].to_numpy(dtype=float)
    decided = table["verdict"].isin(["helps", "hurts", "equivalent"]).to_numpy()
    bad_p = np.isfinite(p) & np.where(decided, p >= alpha, p < alpha)
    return table[(read != table["verdict"].to_numpy(dtype=object)) | bad_p]


def log_ratio_summary(log_ratios):
    """n, mean, sample sd (ddof 1) and the two-sided t-test p of one row's log ratios (a 1-d array).

    The p is NaN with fewer than two units or when every log ratio is the same (no t-test)."""
    l = np.asarray(log_ratios, dtype=float)
    n = l.size
    mean = float(np.mean(l)) if n else np.nan
    sd = float(np.std(l, ddof=1)) if n >= 2 else np.nan
    if n >= 2 and np.ptp(l) > 1e-12 * max(1.0, abs(mean)):
        p = float(_st.ttest_1samp(l, 0.0).pvalue)
    else:
        p, sd = np.nan, (0.0 if n >= 2 else sd)
    return {"n": int(n), "log_mean": mean, "log_sd": sd, "log_t_p": p}


def verdict_counts(table, by=()):
    """How many rows get each verdict, per ``by`` group, every verdict a column (in :data:`VERDICTS` order)."""
    by = list(by)
    counts = (table.groupby(by + ["verdict"]).size().unstack("verdict", fill_value=0) if by
              else table["verdict"].value_counts().to_frame().T)
    return counts.reindex(columns=list(VERDICTS), fill_value=0).reset_index() if by else \
        counts.reindex(columns=list(VERDICTS), fill_value=0).reset_index(drop=True)



def verdict_phrase(row) -> str:
    """A row of :func:`decide` as one phrase, the same words on every page, table and the README:
    ``hurts: ratio 1.028 [1.004, 1.053] (97.5 % interval), p Holm = 0.015``."""
    interval = f"ratio {row.ratio:.3f} [{row.ratio_low:.3f}, {row.ratio_high:.3f}]"
    if np.isfinite(row.ci_level):
        interval += f" ({format_level(row.ci_level)} interval)"
    test = "equivalence p" if row.verdict == "equivalent" else "p Holm"
    p = f", {test} = {format_p(row.p_verdict)}" if np.isfinite(row.p_verdict) else ", identical in every unit"
    return f"{row.verdict}: {interval}{p}"


def format_level(level) -> str:
    """A confidence level as a percentage with the digits that tell levels apart: ``95 %``, ``99.6 %``."""
    if not np.isfinite(level):
        return ""
    pct = 100 * float(level)
    for digits in (1, 2, 3, 4):
        text = f"{pct:.{digits}f}"
        if float(text) < 100:
            break
    return f"{text.rstrip('0').rstrip('.')} %"
