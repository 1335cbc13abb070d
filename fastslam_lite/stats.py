"""Paired statistics for the headline metric: the thesis's table 1 and a sounder analysis of it.

Everything here works on a tidy :class:`pandas.DataFrame` of headline metrics, one row per
(configuration, seed, variant), with the columns

``environment`` (str), ``landmarks`` (int), ``miss_rate`` (float), ``seed`` (int),
``variant`` (str: ``'original-nomiss'``, ``'original'``, ``'counter'``, ``'ellipse'``, ...),
``last_lap_error`` (float > 0: the mean position error over the last lap of one run).

A *configuration* is (environment, landmarks, miss_rate); a *run* is a configuration and a seed.
The module imports nothing from the rest of :mod:`fastslam_lite`; every statistical test is a
thin wrapper around :mod:`scipy.stats` (``ttest_rel``, ``ttest_1samp``, ``wilcoxon``,
``bootstrap``). Only Holm's step-down correction is implemented here, because scipy has none
(``scipy.stats.false_discovery_control`` is Benjamini-Hochberg/Yekutieli, a different
error rate) and statsmodels is not a dependency.

Functions
---------
normalise
    A variant's metric divided by the reference variant's for the same run (thesis figure 4).
paired_table
    One row per method (and group): the thesis's paired t-test plus a log-ratio t-test,
    Wilcoxon signed-rank test, geometric-mean ratio with a bootstrap CI, Cohen's d_z, the share
    of worse pairs, Holm-corrected p-values, an equivalence test (TOST) and a verdict.
one_seed_protocol
    The thesis's single-seed analysis repeated for every seed, to show how often a one-seed
    conclusion flips.
table1
    The thesis's table 1 in both pairings, beside its p-values.
thesis_claims
    Each claim of the thesis next to what the data say.
holm
    Holm-Bonferroni adjusted p-values.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from scipy import stats as _st

__all__ = [
    "CONFIG_KEYS",
    "RUN_KEYS",
    "holm",
    "normalise",
    "one_seed_protocol",
    "paired_table",
    "table1",
    "thesis_claims",
]

#: Columns that identify a configuration.
CONFIG_KEYS = ("environment", "landmarks", "miss_rate")
#: Columns that identify a run (a configuration and a seed).
RUN_KEYS = CONFIG_KEYS + ("seed",)

_TABLE_COLUMNS = [
    "method",
    "n",
    "mean_reference",
    "mean_method",
    "t_stat",
    "t_p",
    "log_t_stat",
    "log_t_p",
    "wilcoxon_stat",
    "wilcoxon_p",
    "gm_ratio",
    "gm_ci_low",
    "gm_ci_high",
    "gm_ci_method",
    "cohen_dz",
    "share_worse",
    "tost_p_lower",
    "tost_p_upper",
    "tost_p",
    "equivalent",
    "holm_p",
    "holm_log_t_p",
    "conclusion",
]


# --------------------------------------------------------------------------------------------
# Holm
# --------------------------------------------------------------------------------------------


def holm(pvalues):
    """Holm-Bonferroni step-down adjusted p-values.

    With the m finite p-values sorted ascending, p_(1) <= ... <= p_(m), the adjusted values are

        p~_(i) = min(1, max_{j <= i} (m - j + 1) * p_(j)),

    i.e. the Bonferroni factor shrinks by one at each step down, a running maximum keeps the
    adjusted values in the same order as the raw ones, and they are capped at 1. Rejecting every
    hypothesis with p~ <= alpha is exactly Holm's (1979) procedure at family-wise level alpha:
    reject H_(1), H_(2), ... while p_(k) <= alpha / (m - k + 1), stop at the first failure.

    Parameters
    ----------
    pvalues : array_like
        Raw p-values in [0, 1], any shape. NaNs (tests that could not be computed) are kept as
        NaN and do not count towards m.

    Returns
    -------
    ndarray
        Adjusted p-values, float, same shape as ``pvalues``. Ties in the raw values receive the
        same adjusted value.

    Raises
    ------
    ValueError
        If a finite p-value lies outside [0, 1].
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, np.nan)
    flat = p.ravel()
    valid = ~np.isnan(flat)
    pv = flat[valid]
    if np.any((pv < 0) | (pv > 1)):
        raise ValueError("p-values must lie in [0, 1]")
    m = pv.size
    if m == 0:
        return out
    order = np.argsort(pv, kind="stable")
    factors = m - np.arange(m)  # m, m-1, ..., 1
    adjusted_sorted = np.minimum(1.0, np.maximum.accumulate(factors * pv[order]))
    adjusted = np.empty(m)
    adjusted[order] = adjusted_sorted
    out_flat = out.ravel()
    out_flat[valid] = adjusted
    return out_flat.reshape(p.shape)


# --------------------------------------------------------------------------------------------
# Input checks and pairing
# --------------------------------------------------------------------------------------------


def _check_columns(df, value):
    missing = [c for c in (*RUN_KEYS, "variant", value) if c not in df.columns]
    if missing:
        raise ValueError(f"DataFrame lacks column(s) {missing}")


def _check_unique(df):
    dup = df.duplicated(list(RUN_KEYS) + ["variant"], keep=False)
    if dup.any():
        example = df.loc[dup, list(RUN_KEYS) + ["variant"]].iloc[0].to_dict()
        raise ValueError(f"duplicate rows for one run and variant, e.g. {example}")


def _paired_wide(df, method, reference, value, unit):
    """Paired values of ``method`` and ``reference`` as a DataFrame indexed by the pairing unit.

    Pairs are first formed per run (RUN_KEYS). Every run of the method must have a reference
    run and vice versa, so that the seeds averaged per configuration are the same for both
    variants (common random numbers). For ``unit='configuration'`` the two columns are then
    averaged (arithmetic mean) over the seeds of each configuration.
    """
    if unit not in ("configuration", "seed"):
        raise ValueError(f"unit must be 'configuration' or 'seed', got {unit!r}")
    keys = list(RUN_KEYS)
    parts = {}
    for name in (reference, method):
        sub = df.loc[df["variant"] == name, keys + [value]]
        if sub.empty:
            raise ValueError(f"no rows for variant {name!r}")
        parts[name] = sub.set_index(keys)[value]
    ref, met = parts[reference], parts[method]
    only_ref = ref.index.difference(met.index)
    only_met = met.index.difference(ref.index)
    if len(only_met):
        raise ValueError(
            f"{len(only_met)} run(s) of {method!r} have no {reference!r} run, e.g. {only_met[0]}"
        )
    if len(only_ref):
        raise ValueError(
            f"{len(only_ref)} run(s) of {reference!r} have no {method!r} run, e.g. {only_ref[0]}"
        )
    wide = pd.DataFrame({"reference": ref, "method": met.reindex(ref.index)})
    vals = wide.to_numpy(dtype=float)
    if not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise ValueError(f"{value!r} must be finite and > 0 for every paired run")
    if unit == "configuration":
        wide = wide.groupby(level=list(CONFIG_KEYS), sort=True).mean()
    else:
        wide = wide.sort_index()
    return wide


def _as_list(by):
    if by is None:
        return []
    if isinstance(by, str):
        return [by]
    return list(by)


# --------------------------------------------------------------------------------------------
# normalise
# --------------------------------------------------------------------------------------------


def normalise(df, reference="original", value="last_lap_error"):
    """Divide each run's metric by the reference variant's metric for the same run.

    For every row r with run key k = (environment, landmarks, miss_rate, seed),

        normalised_r = value_r / value_{k, reference},

    so the reference rows become 1 and a value of 1.2 means 20 % more error than the reference
    in the same run (the thesis's figure 4, where the reference is ``original``).

    Parameters
    ----------
    df : pandas.DataFrame
        Tidy headline metrics (see the module docstring).
    reference : str
        Variant to divide by.
    value : str
        Column to normalise.

    Returns
    -------
    pandas.DataFrame
        A copy of ``df`` (same index and row order) with an added column ``normalised``.

    Raises
    ------
    ValueError
        If a column is missing, a run has no (or more than one) reference row, or a reference
        value is not finite and positive.
    """
    _check_columns(df, value)
    keys = list(RUN_KEYS)
    ref = df.loc[df["variant"] == reference, keys + [value]]
    if ref.duplicated(keys).any():
        raise ValueError(f"more than one {reference!r} row for a run")
    ref_vals = ref[value].to_numpy(dtype=float)
    if not np.all(np.isfinite(ref_vals)) or np.any(ref_vals <= 0):
        raise ValueError(f"reference {value!r} must be finite and > 0")
    ref_series = ref.set_index(keys)[value]
    run_index = pd.MultiIndex.from_frame(df[keys])
    denominators = ref_series.reindex(run_index).to_numpy(dtype=float)
    if np.any(np.isnan(denominators)):
        first = run_index[np.flatnonzero(np.isnan(denominators))[0]]
        n_missing = int(np.isnan(denominators).sum())
        raise ValueError(f"{n_missing} row(s) have no {reference!r} row for their run, e.g. {first}")
    out = df.copy()
    out["normalised"] = df[value].to_numpy(dtype=float) / denominators
    return out


# --------------------------------------------------------------------------------------------
# paired_table
# --------------------------------------------------------------------------------------------


def _bootstrap_gm(log_ratio, n_resamples, rng, confidence_level, method):
    """exp of a bootstrap CI of mean(log_ratio); returns (low, high, method_used)."""
    n = log_ratio.size
    if n == 0:
        return np.nan, np.nan, "none"
    mean = float(np.mean(log_ratio))
    spread = float(np.ptp(log_ratio))
    if spread <= 1e-12 * max(1.0, abs(mean)):
        # Every pair has the same ratio: the bootstrap distribution is a point mass.
        return float(np.exp(mean)), float(np.exp(mean)), "degenerate"
    if n < 2:
        return np.nan, np.nan, "none"

    def run(m):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            warnings.simplefilter("ignore", _st.DegenerateDataWarning)
            res = _st.bootstrap(
                (log_ratio,),
                lambda x, axis: np.mean(x, axis=axis),
                vectorized=True,
                n_resamples=n_resamples,
                confidence_level=confidence_level,
                method=m,
                rng=rng,
            )
        return res.confidence_interval.low, res.confidence_interval.high

    low, high = run(method)
    used = method
    if not (np.isfinite(low) and np.isfinite(high)) and method.lower() == "bca":
        # BCa can fail on tiny, heavily tied samples; fall back to the percentile interval.
        low, high = run("percentile")
        used = "percentile"
    return float(np.exp(low)), float(np.exp(high)), used


def _pair_stats(ref, met, *, margin, n_resamples, rng, confidence_level, ci_method):
    """All per-row statistics for one set of pairs (arrays of equal length)."""
    n = ref.size
    diff = met - ref
    log_ratio = np.log(met) - np.log(ref)
    row = {
        "n": int(n),
        "mean_reference": float(np.mean(ref)) if n else np.nan,
        "mean_method": float(np.mean(met)) if n else np.nan,
        "share_worse": float(np.mean(met > ref)) if n else np.nan,
        "gm_ratio": float(np.exp(np.mean(log_ratio))) if n else np.nan,
    }
    nan_keys = (
        "t_stat", "t_p", "log_t_stat", "log_t_p", "wilcoxon_stat", "wilcoxon_p",
        "cohen_dz", "tost_p_lower", "tost_p_upper", "tost_p",
    )
    if n < 2:
        row.update({k: np.nan for k in nan_keys})
    else:
        t = _st.ttest_rel(met, ref)
        lt = _st.ttest_1samp(log_ratio, 0.0)
        try:
            w = _st.wilcoxon(diff)
            w_stat, w_p = float(w.statistic), float(w.pvalue)
        except ValueError:
            w_stat, w_p = np.nan, np.nan
        sd = float(np.std(diff, ddof=1))
        delta = float(np.log1p(margin))
        p_lower = float(_st.ttest_1samp(log_ratio, -delta, alternative="greater").pvalue)
        p_upper = float(_st.ttest_1samp(log_ratio, delta, alternative="less").pvalue)
        row.update(
            t_stat=float(t.statistic),
            t_p=float(t.pvalue),
            log_t_stat=float(lt.statistic),
            log_t_p=float(lt.pvalue),
            wilcoxon_stat=w_stat,
            wilcoxon_p=w_p,
            cohen_dz=float(np.mean(diff)) / sd if sd > 0 else np.nan,
            tost_p_lower=p_lower,
            tost_p_upper=p_upper,
            tost_p=max(p_lower, p_upper),
        )
    low, high, used = _bootstrap_gm(log_ratio, n_resamples, rng, confidence_level, ci_method)
    row.update(gm_ci_low=low, gm_ci_high=high, gm_ci_method=used)
    return row


def paired_table(
    df,
    methods=("counter", "ellipse"),
    reference="original",
    value="last_lap_error",
    unit="configuration",
    by=None,
    margin=0.05,
    n_resamples=9999,
    rng=0,
    alpha=0.05,
    confidence_level=0.95,
    ci_method="BCa",
):
    """Paired comparison of each method with the reference variant.

    **Pairing.** Pairs are formed per run (environment, landmarks, miss_rate, seed); every run of
    a method must have a reference run and vice versa (else ``ValueError``).

    * ``unit='configuration'`` (primary): the values of each variant are averaged over the seeds
      of a configuration, x_c = mean_s x_{c,s} (arithmetic mean of ``value``), and the pairs are
      the configurations. Seeds of one configuration are replicates of one condition, not
      independent conditions, so this avoids pseudo-replication; with one seed it is exactly the
      thesis's pairing "over all configurations".
    * ``unit='seed'``: every run is a pair, n = configurations x seeds.

    With r_i the reference value and x_i the method value of pair i, d_i = x_i - r_i and
    l_i = log(x_i / r_i), the columns are

    ``n``
        number of pairs.
    ``mean_reference``, ``mean_method``
        mean_i r_i and mean_i x_i.
    ``t_stat``, ``t_p``
        the thesis's test: paired t-test on the raw values, ``scipy.stats.ttest_rel(x, r)``,
        t = mean(d) / (sd(d) / sqrt(n)), two-sided, n - 1 degrees of freedom. t > 0 means the
        method has the larger error.
    ``log_t_stat``, ``log_t_p``
        one-sample t-test of l against 0, ``scipy.stats.ttest_1samp(l, 0)``, two-sided: a test
        of the geometric-mean ratio against 1, insensitive to the scale of an environment.
    ``wilcoxon_stat``, ``wilcoxon_p``
        Wilcoxon signed-rank test of d, ``scipy.stats.wilcoxon(d)`` with scipy's defaults
        (zero differences dropped, exact distribution for small samples without ties), two-sided.
    ``gm_ratio``, ``gm_ci_low``, ``gm_ci_high``, ``gm_ci_method``
        geometric-mean ratio exp(mean(l)) and the exp of a ``confidence_level`` bootstrap
        interval of mean(l) from ``scipy.stats.bootstrap`` (``n_resamples`` resamples of the
        pairs, bias-corrected and accelerated (BCa) by default). If BCa is undefined (tiny,
        tied samples) the percentile interval is used; if all l_i are equal the interval
        collapses to gm_ratio (``'degenerate'``). ``gm_ci_method`` records which was used.
    ``cohen_dz``
        standardised mean difference of the pairs, mean(d) / sd(d, ddof=1).
    ``share_worse``
        fraction of pairs with x_i > r_i (ties count as not worse).
    ``tost_p_lower``, ``tost_p_upper``, ``tost_p``, ``equivalent``
        two one-sided t-tests (TOST) on l with the equivalence region symmetric on the log
        scale, |mean(l)| < delta with delta = log(1 + margin), i.e. a geometric-mean ratio in
        (1 / (1 + margin), 1 + margin) = (0.952, 1.05) for margin 0.05: "at most 5 % worse and
        at most 5 % better" in the multiplicative sense. p_lower = ``ttest_1samp(l, -delta,
        alternative='greater')``, p_upper = ``ttest_1samp(l, delta, alternative='less')``,
        tost_p = max(p_lower, p_upper); ``equivalent`` = tost_p < alpha. Reported for every
        row; it is meaningful mainly where the difference is not significant.
    ``holm_p``, ``holm_log_t_p``
        Holm-corrected ``t_p`` and ``log_t_p``, see :func:`holm`; the family is all rows of the
        returned table (every method and group).
    ``conclusion``
        from the log-ratio test: ``'worse'`` / ``'better'`` if holm_log_t_p < alpha (direction
        from gm_ratio), otherwise ``'equivalent (±5 %)'`` (with the actual margin) if
        ``equivalent``, otherwise ``'inconclusive'``.

    Parameters
    ----------
    df : pandas.DataFrame
        Tidy headline metrics (see the module docstring).
    methods : sequence of str
        Variants to compare with ``reference``.
    reference : str
        Reference variant.
    value : str
        Column holding the metric; must be > 0 (logarithms are taken).
    unit : {'configuration', 'seed'}
        Pairing unit, see above.
    by : None, str or sequence of str
        Optional grouping columns (e.g. ``'miss_rate'``); one row per method and group. Must be
        key columns of the pairing unit (CONFIG_KEYS, plus ``'seed'`` for ``unit='seed'``).
    margin : float
        Equivalence margin on the ratio (0.05 = 5 %).
    n_resamples : int
        Bootstrap resamples.
    rng : numpy.random.Generator, int or None
        Source of the bootstrap draws. An int (default 0) makes the table reproducible; a
        Generator is consumed row by row in table order; None draws fresh entropy.
    alpha : float
        Level for ``equivalent`` and ``conclusion``.
    confidence_level : float
        Level of the bootstrap interval.
    ci_method : {'BCa', 'percentile', 'basic'}
        Bootstrap interval method passed to ``scipy.stats.bootstrap``.

    Returns
    -------
    pandas.DataFrame
        One row per (method, group), with columns ``method``, the ``by`` columns, then the
        columns listed above, in method order and sorted groups; a fresh RangeIndex.
    """
    _check_columns(df, value)
    _check_unique(df)
    if isinstance(methods, str):
        methods = (methods,)
    if not 0 < margin:
        raise ValueError("margin must be positive")
    group_cols = _as_list(by)
    allowed = list(CONFIG_KEYS) + (["seed"] if unit == "seed" else [])
    bad = [c for c in group_cols if c not in allowed]
    if bad:
        raise ValueError(f"cannot group unit={unit!r} pairs by {bad}; allowed: {allowed}")
    gen = np.random.default_rng(rng)

    rows = []
    for method in methods:
        wide = _paired_wide(df, method, reference, value, unit)
        if group_cols:
            groups = wide.groupby(level=group_cols, sort=True)
        else:
            groups = [((), wide)]
        for key, part in groups:
            if not isinstance(key, tuple):
                key = (key,)
            row = {"method": method}
            row.update(dict(zip(group_cols, key)))
            row.update(
                _pair_stats(
                    part["reference"].to_numpy(dtype=float),
                    part["method"].to_numpy(dtype=float),
                    margin=margin,
                    n_resamples=n_resamples,
                    rng=gen,
                    confidence_level=confidence_level,
                    ci_method=ci_method,
                )
            )
            rows.append(row)

    table = pd.DataFrame(rows)
    table["equivalent"] = (table["tost_p"] < alpha).astype(bool)
    table["holm_p"] = holm(table["t_p"].to_numpy(dtype=float))
    table["holm_log_t_p"] = holm(table["log_t_p"].to_numpy(dtype=float))
    equiv_label = f"equivalent (±{margin * 100:g} %)"

    def verdict(r):
        if r["holm_log_t_p"] < alpha:
            return "worse" if r["gm_ratio"] > 1 else "better"
        if r["equivalent"]:
            return equiv_label
        return "inconclusive"

    table["conclusion"] = table.apply(verdict, axis=1)
    order = ["method"] + group_cols + [c for c in _TABLE_COLUMNS if c != "method"]
    return table[order].reset_index(drop=True)


# --------------------------------------------------------------------------------------------
# one_seed_protocol
# --------------------------------------------------------------------------------------------


def one_seed_protocol(
    df,
    methods=("counter", "ellipse"),
    reference="original",
    value="last_lap_error",
    alpha=0.05,
):
    """The thesis's single-seed analysis, repeated for every seed.

    For each seed s and method, the pairs are the configurations c run with that seed alone,
    (r_c, x_c) = (reference, method) values; the test is the thesis's paired t-test
    ``scipy.stats.ttest_rel(x, r)`` (two-sided). Comparing the rows across seeds shows how often
    a conclusion drawn from one seed, as in the thesis, would have come out differently.

    Parameters
    ----------
    df : pandas.DataFrame
        Tidy headline metrics (see the module docstring).
    methods : sequence of str
        Variants to compare with ``reference``.
    reference : str
        Reference variant.
    value : str
        Column holding the metric (> 0).
    alpha : float
        Significance level.

    Returns
    -------
    pandas.DataFrame
        One row per (seed, method), sorted by seed then method order, columns

        ``seed``, ``method``, ``n`` (configurations),
        ``t_stat``, ``t_p`` (paired t-test),
        ``mean_ratio`` (arithmetic mean of x_c / r_c, the mean of the thesis's normalised
        error), ``significant`` (t_p < alpha),
        ``direction`` ('worse' if mean(x - r) > 0, 'better' if < 0, 'equal' if 0),
        ``conclusion`` (``direction`` if significant, else 'not significant').
    """
    _check_columns(df, value)
    _check_unique(df)
    if isinstance(methods, str):
        methods = (methods,)
    rows = []
    for method in methods:
        wide = _paired_wide(df, method, reference, value, unit="seed")
        for seed, part in wide.groupby(level="seed", sort=True):
            r = part["reference"].to_numpy(dtype=float)
            x = part["method"].to_numpy(dtype=float)
            n = r.size
            if n >= 2:
                t = _st.ttest_rel(x, r)
                t_stat, t_p = float(t.statistic), float(t.pvalue)
            else:
                t_stat, t_p = np.nan, np.nan
            mean_diff = float(np.mean(x - r))
            direction = "worse" if mean_diff > 0 else ("better" if mean_diff < 0 else "equal")
            significant = bool(t_p < alpha)
            rows.append(
                {
                    "seed": seed,
                    "method": method,
                    "n": int(n),
                    "t_stat": t_stat,
                    "t_p": t_p,
                    "mean_ratio": float(np.mean(x / r)),
                    "significant": significant,
                    "direction": direction,
                    "conclusion": direction if significant else "not significant",
                }
            )
    out = pd.DataFrame(rows)
    method_rank = {m: i for i, m in enumerate(methods)}
    out["_rank"] = out["method"].map(method_rank)
    out = out.sort_values(["seed", "_rank"], kind="stable").drop(columns="_rank")
    return out.reset_index(drop=True)


#: The thesis's table 1 (paired t-test against `original`, over all configurations, one seed).
THESIS_P = {"counter": 0.002, "ellipse": 0.422}
#: Pairings of table 1: the thesis's (every run a pair) and the primary one (seeds averaged).
PAIRINGS = {
    "seed": "configuration x seed (the thesis's pairing; it had one seed)",
    "configuration": "configuration, seeds averaged (primary)",
}
#: The columns of table 1 worth reading first (its Markdown file has these; the CSV has all).
TABLE1_COLUMNS = ["pairing", "method", "n", "mean_reference", "mean_method", "t_stat", "t_p", "thesis_p",
                  "gm_ratio", "gm_ci_low", "gm_ci_high", "wilcoxon_p", "holm_p", "conclusion"]


def table1(df, value="last_lap_error", **kwargs):
    """Thesis table 1 reproduced: paired t-tests of ``counter`` and ``ellipse`` against ``original``.

    One row per (pairing, method), beside the thesis's p-value; the other columns come from
    :func:`paired_table` (``kwargs`` are passed on).
    """
    parts = []
    for unit, label in PAIRINGS.items():
        t = paired_table(df, methods=tuple(THESIS_P), reference="original", value=value, unit=unit, **kwargs)
        t.insert(0, "pairing", label)
        parts.append(t)
    table = pd.concat(parts, ignore_index=True)
    table.insert(table.columns.get_loc("t_p") + 1, "thesis_p", table["method"].map(THESIS_P))
    return table


def thesis_claims(df, timing=None, alpha=0.05, n_resamples=9999, rng=0):
    """Each claim of the thesis next to what the data say, with the numbers.

    Parameters
    ----------
    df : pandas.DataFrame
        Headline metrics (module docstring) with, in addition, ``identical_before_prune``,
        ``pruned``, ``pruned_lap1``... (per lap), ``misses_at_prune``, ``steps_in_view_per_pass``,
        ``updates`` and ``checks``
        (:func:`fastslam_lite.metrics.headline`).
    timing : pandas.DataFrame, optional
        Filter seconds per variant run alone (``variant``, ``seconds``;
        :func:`fastslam_lite.experiment.time_variants`).

    Returns
    -------
    pandas.DataFrame
        Columns ``claim``, ``thesis``, ``reproduction`` (``'confirmed'``, ``'not confirmed'`` or
        ``'partly'``) and ``evidence``.
    """
    kw = dict(methods=("counter", "ellipse"), n_resamples=n_resamples, rng=rng, alpha=alpha)
    per_seed = paired_table(df, unit="seed", **kw).set_index("method")
    primary = paired_table(df, unit="configuration", **kw).set_index("method")
    rows = []

    def tests(m):
        s, p = per_seed.loc[m], primary.loc[m]
        return (f"thesis pairing (n = {s.n}): t-test p = {s.t_p:.3g}; primary pairing (n = {p.n} configurations): "
                f"t-test p = {p.t_p:.3g}, Holm log-ratio p = {p.holm_log_t_p:.3g}, geometric-mean ratio "
                f"{p.gm_ratio:.4f} [{p.gm_ci_low:.4f}, {p.gm_ci_high:.4f}], worse in {p.share_worse:.0%} of "
                f"configurations, equivalence (±5 %) p = {p.tost_p:.3g}")

    c = primary.loc["counter"]
    worse = c.holm_log_t_p < alpha and c.gm_ratio > 1
    rows.append({"claim": "Method 1 (counter) performs significantly worse than the original",
                 "thesis": f"worse, t-test p = {THESIS_P['counter']}",
                 "reproduction": "confirmed" if worse else ("partly" if per_seed.loc["counter"].t_p < alpha else "not confirmed"),
                 "evidence": tests("counter")})
    e = primary.loc["ellipse"]
    same = not (e.holm_log_t_p < alpha)
    rows.append({"claim": "Method 2 (ellipse) is not significantly different from the original",
                 "thesis": f"not different, t-test p = {THESIS_P['ellipse']}",
                 "reproduction": ("confirmed" if same and e.equivalent else "partly" if same else "not confirmed"),
                 "evidence": tests("ellipse") + (" (a difference ruled out within ±5 %)" if e.equivalent else "")})

    ident = df.loc[df["variant"] == "counter", "identical_before_prune"].dropna().astype(bool)
    ident_e = df.loc[df["variant"] == "ellipse", "identical_before_prune"].dropna().astype(bool)
    rows.append({"claim": "Method 1 has exactly the original's errors until it prunes; method 2 differs from the start",
                 "thesis": "identical before pruning (figure 3)",
                 "reproduction": "confirmed" if len(ident) and ident.all() and not ident_e.all() else "not confirmed",
                 "evidence": f"counter identical to original before its first prune in {ident.mean():.0%} of "
                             f"{len(ident)} runs; ellipse in {ident_e.mean():.0%} of {len(ident_e)} runs"})

    lap_cols = {int(c[len("pruned_lap"):]): c for c in df.columns if c.startswith("pruned_lap")}

    def lap3_share(m):
        """Share of the prunes from lap 2 on that happen in lap 3 or later (after a second missed pass)."""
        g = df[df["variant"] == m]
        total = sum(g[c].sum() for lap, c in lap_cols.items() if lap >= 2)
        later = sum(g[c].sum() for lap, c in lap_cols.items() if lap >= 3)
        return (later / total if total else np.nan), int(total)

    def passes(m):
        g = df[df["variant"] == m]
        weights = g["pruned"].to_numpy()
        if weights.sum() == 0:
            return np.nan
        per_pass = np.average(g["steps_in_view_per_pass"], weights=weights)
        return np.average(g["misses_at_prune"].fillna(0), weights=weights) / per_pass

    share_e, n_e = lap3_share("ellipse")
    share_c, n_c = lap3_share("counter")
    passes_e, passes_c = passes("ellipse"), passes("counter")
    rows.append({"claim": "Method 2 prunes a landmark after about two missed passes",
                 "thesis": "most landmarks removed after two passes without seeing them",
                 # More than one pass of misses, all prunes in lap 3: pruned during the second missed pass.
                 "reproduction": "confirmed" if 1.0 < passes_e <= 2.5 and share_e >= 0.9 else "not confirmed",
                 "evidence": f"consecutive misses at a prune, in passes (a pass = the observation steps a landmark "
                             f"is in view per lap): ellipse {passes_e:.2f}, counter {passes_c:.2f}; "
                             f"{share_e:.0%} of the ellipse method's {n_e} prunes fall in lap 3 or later "
                             f"(counter: {share_c:.0%} of {n_c})"})

    w = df.pivot_table(index=list(RUN_KEYS), columns="variant", values=["updates", "checks"])
    ratios = {}
    for m in ("counter", "ellipse"):
        ratios[m] = (float((w["updates"][m] / w["updates"]["original"]).mean()),
                     float((w["checks"][m] / w["checks"]["original"]).mean()))
    evidence = "; ".join(f"{m}: {u:.1%} of the original's landmark updates, {k:.1%} of its expected-set tests"
                         for m, (u, k) in ratios.items())
    if timing is not None:
        sec = timing.groupby("variant")["seconds"].median()
        evidence += "; filter seconds run alone: " + ", ".join(f"{v} {sec[v]:.3f}" for v in sec.index)
    fewer = all(u < 1 for u, _ in ratios.values())
    rows.append({"claim": "Pruning reduces computation",
                 "thesis": "fewer landmarks, fewer calculations (discussion)",
                 "reproduction": "confirmed" if fewer and all(u < 0.95 for u, _ in ratios.values()) else
                                 ("partly" if fewer else "not confirmed"),
                 "evidence": evidence})
    return pd.DataFrame(rows)
