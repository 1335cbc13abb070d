"""Paired statistics for the headline metric: the thesis's table 1 and a sounder analysis of it.

Everything here works on a tidy :class:`pandas.DataFrame` of headline metrics, one row per
(configuration, seed, variant), with the columns

``environment`` (str), ``landmarks`` (int), ``miss_rate`` (float), ``seed`` (int),
``variant`` (str: ``'original-nomiss'``, ``'original'``, ``'counter'``, ``'ellipse'``, ...),
``last_lap_error`` (float > 0: the mean position error over the last lap of one run).

A *configuration* is (environment, landmarks, miss_rate); a *run* is a configuration and a seed;
a *layout* is (environment, landmarks), the cluster of the three nested miss rates.
The module imports only :mod:`fastslam_lite.files` (atomic writes) from the rest of the package;
every statistical test is a thin wrapper around :mod:`scipy.stats` (``ttest_rel``,
``ttest_1samp``, ``wilcoxon``, ``bootstrap``). Implemented here: Holm's step-down correction,
because scipy has none (``scipy.stats.false_discovery_control`` is Benjamini-Hochberg/Yekutieli,
a different error rate), and the two-stage cluster bootstrap; statsmodels (``MixedLM``) is not a
dependency.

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
cluster_table
    The layouts as the independent units: a two-stage cluster bootstrap (layouts, then seeds
    within them) of the geometric-mean and median ratios, and layout-level paired t-tests.
first_difference, first_difference_summary
    From the per-step records: the first step at which each method differs from ``original``.
table1
    The thesis's table 1 in three pairings (run, configuration, layout), beside its p-values.
thesis_claims
    Each claim of the thesis next to what the data say.
holm
    Holm-Bonferroni adjusted p-values.
format_table, markdown, save_table, show
    Report tables: short headers, p-values in scientific notation, intervals beside estimates.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats as _st

from .files import atomic_write_bytes

__all__ = [
    "CONFIG_KEYS",
    "DIVERGENCE",
    "LAYOUT_KEYS",
    "RUN_KEYS",
    "cluster_table",
    "first_difference",
    "first_difference_summary",
    "format_p",
    "format_table",
    "helps_table",
    "holm",
    "markdown",
    "normalise",
    "paired_frame",
    "one_seed_protocol",
    "paired_table",
    "save_table",
    "show",
    "split_variant",
    "table1",
    "thesis_claims",
]

#: Columns that identify a configuration.
CONFIG_KEYS = ("environment", "landmarks", "miss_rate")
#: Columns that identify a run (a configuration and a seed).
RUN_KEYS = CONFIG_KEYS + ("seed",)
#: Columns that identify a layout, the cluster of the nested miss rates (and their shared seeds).
LAYOUT_KEYS = ("environment", "landmarks")
#: A run *diverges* when its last-lap error exceeds this multiple of the reference run's.
DIVERGENCE = 3.0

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
    "median_ratio",
    "share_diverged",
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
    row.update(gm_ci_low=low, gm_ci_high=high, gm_ci_method=used,
               median_ratio=float(np.median(met / ref)) if n else np.nan)
    return row


def _share_diverged(runs, divergence):
    """Share of runs (rows of a run-level paired frame) whose ratio method / reference exceeds ``divergence``."""
    ratio = runs["method"].to_numpy(dtype=float) / runs["reference"].to_numpy(dtype=float)
    return float(np.mean(ratio > divergence)) if ratio.size else np.nan


def _rows_of_group(frame, group_cols, key):
    """The rows of ``frame`` (indexed by key columns) whose ``group_cols`` levels equal ``key``."""
    if not group_cols:
        return frame
    mask = np.ones(len(frame), dtype=bool)
    for col, value in zip(group_cols, key):
        mask &= frame.index.get_level_values(col) == value
    return frame[mask]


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
    divergence=DIVERGENCE,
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
    ``median_ratio``
        median_i x_i / r_i, the ratio of the typical pair, insensitive to rare blow-ups.
    ``share_diverged``
        share of the *runs* (configuration and seed, whatever the pairing unit) whose ratio
        method / reference exceeds ``divergence``: a run that diverges (default: last-lap error
        more than 3 times the reference's).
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
    divergence : float
        Ratio above which a run counts as diverged (``share_diverged``); > 1.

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
    if not divergence > 1:
        raise ValueError(f"divergence must be > 1, got {divergence!r}")
    group_cols = _as_list(by)
    allowed = list(CONFIG_KEYS) + (["seed"] if unit == "seed" else [])
    bad = [c for c in group_cols if c not in allowed]
    if bad:
        raise ValueError(f"cannot group unit={unit!r} pairs by {bad}; allowed: {allowed}")
    gen = np.random.default_rng(rng)

    rows = []
    for method in methods:
        runs = _paired_wide(df, method, reference, value, "seed")
        wide = runs if unit == "seed" else _paired_wide(df, method, reference, value, unit)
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
            row["share_diverged"] = _share_diverged(_rows_of_group(runs, group_cols, key), divergence)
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
# cluster_table: layouts as the independent units
# --------------------------------------------------------------------------------------------


def _cluster_cube(runs, cluster):
    """Run-level pairs as two (G, M, S) arrays: clusters x configurations x seeds, NaN-padded.

    ``runs`` is indexed by RUN_KEYS with columns ``reference`` and ``method``. M and S are the
    largest numbers of configurations and seeds of a cluster; a cluster's seeds occupy its first
    S_g seed slots (in seed order) and a seed slot holds that seed's runs of all the cluster's
    configurations (the nested miss rates of a layout share their seeds' random streams). Slots
    a cluster does not have, and runs missing from a configuration, are NaN.

    Returns
    -------
    ref, met : ndarray, shape (G, M, S)
    n_seeds : ndarray of int, shape (G,)
        S_g, the seeds of each cluster.
    """
    inner = [k for k in CONFIG_KEYS if k not in cluster]
    frame = runs.reset_index()
    wides = []
    for _, part in frame.groupby(list(cluster), sort=True):
        wides.append(tuple(part.pivot_table(index=inner, columns="seed", values=col, aggfunc="first", dropna=False)
                           .to_numpy(dtype=float) for col in ("reference", "method")))
    m = max(w[0].shape[0] for w in wides)
    s = max(w[0].shape[1] for w in wides)
    ref, met = np.full((len(wides), m, s), np.nan), np.full((len(wides), m, s), np.nan)
    for g, (r, x) in enumerate(wides):
        ref[g, : r.shape[0], : r.shape[1]], met[g, : x.shape[0], : x.shape[1]] = r, x
    return ref, met, np.array([w[0].shape[1] for w in wides])


def _cube_statistics(ref, met):
    """Primary-pairing statistics of (resampled) cubes, shapes (..., G, M, S) -> (...) each.

    gm: exp(mean_{g,m} log(mean_s x / mean_s r)), the geometric-mean ratio of the seed-averaged
    configurations; median: median_{g,m} of mean_s x / mean_s r. NaN entries (padding) are left
    out of every mean and of the median.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN padding slices
        ratio = np.nanmean(met, axis=-1) / np.nanmean(ref, axis=-1)
        flat = ratio.reshape(ratio.shape[:-2] + (-1,))
        return np.exp(np.nanmean(np.log(flat), axis=-1)), np.nanmedian(flat, axis=-1)


def _cluster_bootstrap(ref, met, n_seeds, n_resamples, rng, confidence_level, resample_seeds, chunk=1000):
    """Percentile intervals of the gm and median ratio from a two-stage bootstrap of (G, M, S) cubes.

    Stage 1 draws G clusters with replacement; stage 2 draws, for each drawn cluster g, S_g of its
    seed slots with replacement (slots beyond S_g stay padding).
    """
    g, m, s = ref.shape
    gm, med = np.empty(n_resamples), np.empty(n_resamples)
    inner = np.arange(m)[None, None, :, None]
    slots = np.arange(s)
    for start in range(0, n_resamples, chunk):
        b = min(chunk, n_resamples - start)
        layouts = rng.integers(0, g, size=(b, g))
        available = n_seeds[layouts][:, :, None]  # (b, g, 1)
        if resample_seeds:
            seeds = np.floor(rng.random((b, g, s)) * available).astype(np.int64)
        else:
            seeds = np.broadcast_to(slots, (b, g, s))
        # Slots beyond a cluster's own seeds read its slot s - 1, padding or not, then are masked.
        seeds = np.where(slots < available, seeds, s - 1)
        index = (layouts[:, :, None, None], inner, seeds[:, :, None, :])
        keep = (slots < available)[:, :, None, :]
        r, x = np.where(keep, ref[index], np.nan), np.where(keep, met[index], np.nan)
        gm[start:start + b], med[start:start + b] = _cube_statistics(r, x)
    tail = 100 * (1 - confidence_level) / 2
    return np.percentile(gm, [tail, 100 - tail]), np.percentile(med, [tail, 100 - tail])


def cluster_table(
    df,
    methods=("counter", "ellipse"),
    reference="original",
    value="last_lap_error",
    by=None,
    cluster=LAYOUT_KEYS,
    n_resamples=9999,
    rng=0,
    alpha=0.05,
    confidence_level=0.95,
    resample_seeds=True,
    divergence=DIVERGENCE,
    margin=0.05,
):
    """Cluster-aware comparison with the reference: the layouts, not the configurations, are independent.

    The configurations of one layout (environment, landmarks) differ only in the miss rate, whose
    misses are nested (a landmark missed at p = 0.10 is missed at 0.25 and 0.50) and drawn from the
    same seeds' streams, so they are correlated; treating the 54 configurations as independent
    pairs makes p-values and intervals optimistic. Here the G layouts are the independent units.

    With x_{g,m,s} and r_{g,m,s} the method's and the reference's value in layout g, configuration
    m of that layout (a miss rate) and seed s:

    ``n``, ``configurations``, ``seeds``
        G layouts, their configurations, the most seeds of a layout.
    ``mean_reference``, ``mean_method``
        mean_g r_g and mean_g x_g, with one pair per layout, x_g = mean_{m,s} x_{g,m,s} over the
        layout's runs, r_g likewise.
    ``t_stat``, ``t_p``, ``log_t_stat``, ``log_t_p``
        paired tests on the G layout pairs: ``scipy.stats.ttest_rel(x_g, r_g)`` (the thesis's
        test) and the one-sample t-test of log(x_g / r_g) against 0 (G - 1 degrees of freedom,
        two-sided).
    ``gm_ratio``, ``median_ratio``
        the primary pairing's point estimates, exp(mean_{g,m} l_{g,m}) and median_{g,m} of
        exp(l_{g,m}), with l_{g,m} = log(mean_s x_{g,m,s} / mean_s r_{g,m,s}) (equal to
        :func:`paired_table`'s ``gm_ratio`` and ``median_ratio`` with ``unit='configuration'``).
    ``gm_ci_low``, ``gm_ci_high``, ``median_ci_low``, ``median_ci_high``, ``gm_ci_method``
        percentile intervals from a two-stage cluster bootstrap (Davison & Hinkley 1997, sec.
        3.8): draw G layouts with replacement, then within each drawn layout S seeds with
        replacement, a seed carrying its runs of all the layout's configurations; recompute the
        statistic; ``n_resamples`` times. Resampling at both stages counts the seed-to-seed
        variation twice, so the interval errs on the wide side (``resample_seeds=False``: layouts
        only, ``gm_ci_method = 'layout bootstrap'``).
    ``share_diverged``, ``share_worse``
        share of runs with x / r > ``divergence``; share of layouts with x_g > r_g.
    ``tost_p``, ``equivalent``
        the equivalence test of :func:`paired_table` on the layout log ratios, margin ``margin``.
    ``holm_p``, ``holm_log_t_p``, ``conclusion``
        Holm-corrected ``t_p`` and ``log_t_p`` over the rows of the table; ``'worse'`` /
        ``'better'`` if ``holm_log_t_p`` < ``alpha`` (direction from ``gm_ratio``), else
        ``'equivalent (±5 %)'`` if ``equivalent``, else ``'inconclusive'``.

    Parameters
    ----------
    df : pandas.DataFrame
        Tidy headline metrics (module docstring). The design may be unbalanced (layouts with
        different numbers of configurations or seeds, as in a partial sweep); a layout's
        configurations should share its seeds.
    methods, reference, value
        As in :func:`paired_table`.
    by : None or str
        A configuration column that is not a cluster column (``'miss_rate'``): one row per method
        and value, each with its G layouts (then M = 1).
    cluster : sequence of str
        The columns of a cluster; default the layout.
    n_resamples : int
        Bootstrap resamples (>= 1).
    rng : numpy.random.Generator, int or None
        Source of the bootstrap draws (``numpy.random.default_rng(rng)``); consumed row by row.
    alpha, confidence_level : float
        Level of the conclusion and of the intervals.
    resample_seeds : bool
        Resample seeds within the drawn layouts (the second stage).
    divergence : float
        Ratio above which a run counts as diverged.
    margin : float
        Equivalence margin on the ratio (0.05 = 5 %).

    Returns
    -------
    pandas.DataFrame
        One row per method (and ``by`` value): ``method``, the ``by`` column, then the columns above.
    """
    _check_columns(df, value)
    _check_unique(df)
    if isinstance(methods, str):
        methods = (methods,)
    cluster = list(cluster)
    bad = [c for c in cluster if c not in CONFIG_KEYS]
    if bad:
        raise ValueError(f"cluster: {bad} are not configuration columns {list(CONFIG_KEYS)}")
    group_cols = _as_list(by)
    bad = [c for c in group_cols if c not in CONFIG_KEYS or c in cluster]
    if bad:
        raise ValueError(f"by: {bad} must be configuration columns outside the cluster {cluster}")
    if int(n_resamples) < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples!r}")
    gen = np.random.default_rng(rng)
    rows = []
    for method in methods:
        runs = _paired_wide(df, method, reference, value, "seed")
        groups = runs.groupby(level=group_cols, sort=True) if group_cols else [((), runs)]
        for key, part in groups:
            key = key if isinstance(key, tuple) else (key,)
            ref, met, n_seeds = _cluster_cube(part, cluster)
            gm, med = _cube_statistics(ref, met)
            gm_ci, med_ci = _cluster_bootstrap(ref, met, n_seeds, int(n_resamples), gen, confidence_level,
                                               resample_seeds)
            x_g, r_g = np.nanmean(met, axis=(1, 2)), np.nanmean(ref, axis=(1, 2))
            ratios = (met / ref)[np.isfinite(ref)]
            row = {"method": method, **dict(zip(group_cols, key)), "n": ref.shape[0],
                   "configurations": int(np.isfinite(ref).any(axis=2).sum()), "seeds": int(n_seeds.max()),
                   "mean_reference": float(r_g.mean()), "mean_method": float(x_g.mean()),
                   "t_stat": np.nan, "t_p": np.nan, "log_t_stat": np.nan, "log_t_p": np.nan, "tost_p": np.nan,
                   "gm_ratio": float(gm), "gm_ci_low": float(gm_ci[0]), "gm_ci_high": float(gm_ci[1]),
                   "gm_ci_method": "cluster bootstrap" if resample_seeds else "layout bootstrap",
                   "median_ratio": float(med), "median_ci_low": float(med_ci[0]),
                   "median_ci_high": float(med_ci[1]), "share_diverged": float(np.mean(ratios > divergence)),
                   "share_worse": float(np.mean(x_g > r_g))}
            if len(x_g) >= 2:
                log_ratio = np.log(x_g / r_g)
                t, lt = _st.ttest_rel(x_g, r_g), _st.ttest_1samp(log_ratio, 0.0)
                delta = float(np.log1p(margin))
                tost = max(_st.ttest_1samp(log_ratio, -delta, alternative="greater").pvalue,
                           _st.ttest_1samp(log_ratio, delta, alternative="less").pvalue)
                row.update(t_stat=float(t.statistic), t_p=float(t.pvalue), log_t_stat=float(lt.statistic),
                           log_t_p=float(lt.pvalue), tost_p=float(tost))
            rows.append(row)
    table = pd.DataFrame(rows)
    table["holm_p"] = holm(table["t_p"].to_numpy(dtype=float))
    table["holm_log_t_p"] = holm(table["log_t_p"].to_numpy(dtype=float))
    table["equivalent"] = (table["tost_p"] < alpha).astype(bool)
    equiv_label = f"equivalent (±{margin * 100:g} %)"
    table["conclusion"] = [("worse" if gm > 1 else "better") if p < alpha else (equiv_label if eq else "inconclusive")
                           for gm, p, eq in zip(table["gm_ratio"], table["holm_log_t_p"], table["equivalent"])]
    return table


# --------------------------------------------------------------------------------------------
# helps_table: the dynamic study's headline
# --------------------------------------------------------------------------------------------

VERDICTS = ("helps", "no difference", "hurts")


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
    keys = [by, *RUN_KEYS]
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


# --------------------------------------------------------------------------------------------
# first_difference: when a method stops being the original filter
# --------------------------------------------------------------------------------------------

#: Per-step outputs of the filter compared by :func:`first_difference`: the estimate (best
#: particle), the weighted-mean pose, the effective sample size (which moves with any change of
#: the weights) and the best particle's map error (which moves with any change of its means).
DIFFERENCE_COLUMNS = ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean", "neff", "map_rmse")
#: Columns :func:`first_difference` reads from a per-step table.
STEP_COLUMNS = RUN_KEYS + ("variant", "step", "time", "lap", "pruned") + DIFFERENCE_COLUMNS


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
        One row per run of every other variant: RUN_KEYS, ``variant``, ``first_diff_step`` (the
        control step of the first differing observation; NaN if identical throughout),
        ``first_diff_time`` (s), ``first_diff_lap``, ``first_prune_step``, ``first_prune_lap`` (NaN
        if it never prunes), ``steps_before_prune`` (observation steps from the first difference
        to the first prune; NaN unless both happen) and ``before_prune`` (the run differs before
        it first prunes, or differs and never prunes).
    """
    columns = list(columns)
    missing = [c for c in (*RUN_KEYS, "variant", "step", "time", "lap", "pruned", *columns) if c not in steps.columns]
    if missing:
        raise ValueError(f"steps lacks column(s) {missing}")
    keys = list(RUN_KEYS)
    rows = []
    for run, part in steps.groupby(keys, sort=True):
        part = part.sort_values(["variant", "step"], kind="stable")
        ref = part[part["variant"] == reference]
        if ref.empty:
            raise ValueError(f"run {run}: no {reference!r} run to compare with")
        ref_steps, ref_values = ref["step"].to_numpy(), ref[columns].to_numpy(dtype=float)
        for variant, g in part[part["variant"] != reference].groupby("variant", sort=False):
            if not np.array_equal(g["step"].to_numpy(), ref_steps):
                raise ValueError(f"run {run}, {variant!r}: its observation steps are not the {reference!r} run's")
            values = g[columns].to_numpy(dtype=float)
            same = (values == ref_values) | (np.isnan(values) & np.isnan(ref_values))
            differs = ~same.all(axis=1)
            pruned = g["pruned"].to_numpy() > 0
            i = int(np.argmax(differs)) if differs.any() else None
            j = int(np.argmax(pruned)) if pruned.any() else None
            step, time, lap = (g[c].to_numpy() for c in ("step", "time", "lap"))
            rows.append({**dict(zip(keys, run)), "variant": variant,
                         "first_diff_step": step[i] if i is not None else np.nan,
                         "first_diff_time": time[i] if i is not None else np.nan,
                         "first_diff_lap": lap[i] if i is not None else np.nan,
                         "first_prune_step": step[j] if j is not None else np.nan,
                         "first_prune_lap": lap[j] if j is not None else np.nan,
                         "steps_before_prune": j - i if i is not None and j is not None else np.nan,
                         "before_prune": i is not None and (j is None or i < j)})
    return pd.DataFrame(rows)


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
    "seed": "per run (thesis)",
    "configuration": "per configuration (primary)",
}
#: The columns of table 1 worth reading first (its Markdown file has these, the gm and median
#: ratios with their intervals; the CSV has all).
TABLE1_COLUMNS = ["pairing", "method", "n", "mean_reference", "mean_method", "t_stat", "t_p", "thesis_p",
                  "gm_ratio", "median_ratio", "share_diverged", "wilcoxon_p", "holm_p", "conclusion"]


#: Table 1's label of the cluster-aware rows (:func:`cluster_table`), on which the verdict rests.
CLUSTER_PAIRING = "per layout (cluster-aware)"


def table1(df, value="last_lap_error", n_resamples=9999, rng=0, alpha=0.05, **kwargs):
    """Thesis table 1 reproduced: paired t-tests of ``counter`` and ``ellipse`` against ``original``.

    One row per (pairing, method), beside the thesis's p-value: the two pairings of
    :func:`paired_table` (:data:`PAIRINGS`; ``kwargs`` are passed on to it) and the cluster-aware
    one of :func:`cluster_table` (:data:`CLUSTER_PAIRING`: one pair per layout, intervals from the
    two-stage cluster bootstrap), in the columns they share. ``rng`` seeds each pairing's bootstrap
    afresh, so that adding a pairing leaves the intervals of the others as they were.
    """
    common = dict(methods=tuple(THESIS_P), reference="original", value=value, n_resamples=n_resamples, rng=rng,
                  alpha=alpha)
    parts = []
    for unit, label in PAIRINGS.items():
        t = paired_table(df, unit=unit, **common, **kwargs)
        t.insert(0, "pairing", label)
        parts.append(t)
    t = cluster_table(df, **common)
    t.insert(0, "pairing", CLUSTER_PAIRING)
    parts.append(t)
    table = pd.concat(parts, ignore_index=True)
    table.insert(table.columns.get_loc("t_p") + 1, "thesis_p", table["method"].map(THESIS_P))
    return table


def thesis_claims(df, timing=None, alpha=0.05, n_resamples=9999, rng=0, first=None):
    """Each claim of the thesis next to what the data say, with the numbers.

    The verdicts on the two methods' errors rest on the cluster-aware analysis
    (:func:`cluster_table`: the layouts are the independent units, Holm-corrected log-ratio
    t-test, equivalence test on the layouts); the evidence gives the per-run and per-configuration
    pairings beside it, and the median ratio and the share of diverged runs beside the mean.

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
    first : pandas.DataFrame, optional
        :func:`first_difference` of the run set's per-step records: when each method first
        differs from the original, stated in the third claim's evidence.

    Returns
    -------
    pandas.DataFrame
        Columns ``claim``, ``thesis``, ``reproduction`` (``'confirmed'``, ``'not confirmed'`` or
        ``'partly'``) and ``evidence``.
    """
    # Each pairing's bootstrap seeded afresh (as table 1's), so the claims quote table 1's intervals.
    kw = dict(methods=("counter", "ellipse"), n_resamples=n_resamples, rng=rng, alpha=alpha)
    per_seed = paired_table(df, unit="seed", **kw).set_index("method")
    primary = paired_table(df, unit="configuration", **kw).set_index("method")
    layouts = cluster_table(df, **kw).set_index("method")
    rows = []

    def tests(m):
        s, p, c = per_seed.loc[m], primary.loc[m], layouts.loc[m]
        return (f"cluster-aware (n = {c.n} layouts): Holm log-ratio p = {format_p(c.holm_log_t_p)}, geometric-mean "
                f"ratio {c.gm_ratio:.3f} [{c.gm_ci_low:.3f}, {c.gm_ci_high:.3f}] (cluster bootstrap), median ratio "
                f"{c.median_ratio:.3f} [{c.median_ci_low:.3f}, {c.median_ci_high:.3f}], worse in "
                f"{c.share_worse:.0%} of layouts, equivalence (±5 %) p = {format_p(c.tost_p)}; "
                f"{s.share_diverged:.1%} of {s.n} runs diverge (error > {DIVERGENCE:g}x the original's); "
                f"thesis pairing (n = {s.n} runs): t-test p = {format_p(s.t_p)}; primary pairing "
                f"(n = {p.n} configurations): t-test p = {format_p(p.t_p)}, Holm log-ratio p = "
                f"{format_p(p.holm_log_t_p)}, worse in {p.share_worse:.0%} of configurations")

    c = layouts.loc["counter"]
    worse = c.holm_log_t_p < alpha and c.gm_ratio > 1
    rows.append({"claim": "Method 1 (counter) performs significantly worse than the original",
                 "thesis": f"worse, t-test p = {THESIS_P['counter']}",
                 "reproduction": "confirmed" if worse else ("partly" if per_seed.loc["counter"].t_p < alpha else "not confirmed"),
                 "evidence": tests("counter")})
    e = layouts.loc["ellipse"]
    same = not (e.holm_log_t_p < alpha)
    rows.append({"claim": "Method 2 (ellipse) is not significantly different from the original",
                 "thesis": f"not different, t-test p = {THESIS_P['ellipse']}",
                 "reproduction": ("confirmed" if same and e.equivalent else "partly" if same else "not confirmed"),
                 "evidence": tests("ellipse") + (" (a difference ruled out within ±5 %)" if e.equivalent else "")})

    ident = df.loc[df["variant"] == "counter", "identical_before_prune"].dropna().astype(bool)
    ident_e = df.loc[df["variant"] == "ellipse", "identical_before_prune"].dropna().astype(bool)
    evidence = (f"counter identical to original before its first prune in {ident.mean():.0%} of "
                f"{len(ident)} runs; ellipse in {ident_e.mean():.0%} of {len(ident_e)} runs")
    if first is not None:
        summary = first_difference_summary(first).set_index("variant")
        for m in ("counter", "ellipse"):
            if m in summary.index:
                r = summary.loc[m]
                evidence += (f"; {m} first differs from original (any of the estimate, mean pose, Neff, map error) "
                             f"in lap {r.first_lap:g} at the earliest, median lap {r.median_lap:g} "
                             f"({r.median_time:.1f} s), identical through lap 1 in {r.same_lap1:.0%} of {int(r.runs)} runs, "
                             f"before its first prune in {r.before_prune:.0%}")
    rows.append({"claim": "Method 1 has exactly the original's errors until it prunes",
                 "thesis": "identical before pruning (figure 3)",
                 "reproduction": "confirmed" if len(ident) and ident.all() else "not confirmed",
                 "evidence": evidence})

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


# --------------------------------------------------------------------------------------------
# Report tables: short headers, p-values in scientific notation, nothing truncated
# --------------------------------------------------------------------------------------------

#: Short headers of the report tables, by column name (other names: underscores become spaces).
SHORT_NAMES = {
    "mean_reference": "original (m)", "mean_method": "method (m)", "t_stat": "t", "t_p": "p", "thesis_p": "thesis p",
    "log_t_stat": "t (log)", "log_t_p": "p (log)", "wilcoxon_stat": "W", "wilcoxon_p": "p (Wilcoxon)",
    "gm_ratio": "gm ratio", "median_ratio": "median ratio", "gm_ci_method": "CI method",
    "share_diverged": "diverged", "cohen_dz": "d_z", "share_worse": "worse in", "tost_p_lower": "p (TOST low)",
    "tost_p_upper": "p (TOST high)", "tost_p": "p (TOST)", "holm_p": "p Holm", "holm_log_t_p": "p Holm (log)",
    "conclusion": "verdict", "miss_rate": "miss rate",
    "configurations": "configs",
}
#: Columns holding shares in [0, 1], shown as percentages.
SHARE_COLUMNS = ("share_diverged", "share_worse", "identical", "same_lap1", "before_prune")


def is_p_column(name):
    """Whether a column holds p-values: ``p``, ``thesis_p``, ``*_p``, ``*_p_lower`` / ``*_p_upper``."""
    name = str(name)
    return name == "p" or name.endswith(("_p", "_p_lower", "_p_upper"))


def format_p(p):
    """A p-value with 2 significant digits: ``0.42``, ``0.0013``, then ``8.6e-06`` below 0.001."""
    if p is None or not np.isfinite(p):
        return ""
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def _format_value(value, column, digits):
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            return ""
        if column == "thesis_p":  # quoted as the thesis reported it
            return f"{value:g}"
        if is_p_column(column):
            return format_p(float(value))
        if column in SHARE_COLUMNS:
            return f"{100 * value:.0f} %"
        if "ratio" in column or column.endswith(("_ci_low", "_ci_high")):
            return f"{value:.3f}"
        return f"{value:.{digits}g}"
    return str(value)


def format_table(df, columns=None, digits=4, confidence_level=0.95):
    """A report table of strings: short headers, p-values as :func:`format_p`, intervals beside estimates.

    A column ``X`` with companions ``X_ci_low`` and ``X_ci_high`` (``gm_ratio`` and ``gm_ci_*``,
    ``median_ratio`` and ``median_ci_*``) becomes one column ``"X [95 % CI]"`` reading
    ``"1.028 [1.018, 1.045]"``. Ratios and interval bounds get 3 decimals, shares are
    percentages, p-values (:func:`is_p_column`) 2 significant digits, other floats ``digits``
    significant digits, booleans yes / no, NaN an empty cell. Strings are kept whole.

    Parameters
    ----------
    df : pandas.DataFrame
        A table of this module (or any frame).
    columns : sequence of str, optional
        The columns to show, in order (companion interval columns need not be listed).
    digits : int
        Significant digits of other floats.
    confidence_level : float
        Level named in the interval headers.

    Returns
    -------
    pandas.DataFrame
        Strings only, a fresh RangeIndex.
    """
    columns = list(df.columns) if columns is None else list(columns)
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"columns: {missing} are not in the table")
    level = f"{100 * confidence_level:g} %"
    out = {}
    for col in columns:
        if col.endswith(("_ci_low", "_ci_high")):
            continue
        cells = [_format_value(v, col, digits) for v in df[col]]
        header = SHORT_NAMES.get(col, col.replace("_", " "))
        stem = col[: -len("_ratio")] if col.endswith("_ratio") else None
        if stem and {f"{stem}_ci_low", f"{stem}_ci_high"} <= set(df.columns):
            low = [_format_value(v, f"{stem}_ci_low", digits) for v in df[f"{stem}_ci_low"]]
            high = [_format_value(v, f"{stem}_ci_high", digits) for v in df[f"{stem}_ci_high"]]
            cells = [f"{c} [{lo}, {hi}]" if lo and hi else c for c, lo, hi in zip(cells, low, high)]
            header = f"{header} [{level} CI]"
        out[header] = cells
    return pd.DataFrame(out)


def markdown(shown):
    """A GitHub pipe table of a frame of strings (:func:`format_table`), ``|`` escaped, cells whole."""
    def row(cells):
        return "| " + " | ".join(str(c).replace("|", "\\|").replace("\n", " ") for c in cells) + " |"

    lines = [row(shown.columns), "|" + "|".join(" --- " for _ in shown.columns) + "|"]
    lines += [row(r) for r in shown.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def save_table(df, directory, name, columns=None, **format_kwargs):
    """Write ``directory/name.csv`` (every column, full precision) and ``name.md`` (:func:`format_table`
    of ``columns``), each atomically; returns the two paths."""
    directory = Path(directory)
    csv = atomic_write_bytes(directory / f"{name}.csv", df.to_csv(index=False).encode("utf-8"))
    md = atomic_write_bytes(directory / f"{name}.md",
                            markdown(format_table(df, columns, **format_kwargs)).encode("utf-8"))
    return [csv, md]


def show(df, columns=None, **format_kwargs):
    """:func:`format_table` as a left-aligned pandas Styler without the index, for notebooks (cells
    are never truncated, unlike the plain DataFrame display)."""
    return (format_table(df, columns, **format_kwargs).style.hide(axis="index")
            .set_properties(**{"text-align": "left", "white-space": "pre-wrap"}))
