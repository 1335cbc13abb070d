"""Paired statistics of a headline metric: every variant against a reference in the same runs.

Everything here works on a tidy :class:`pandas.DataFrame` of headline metrics, one row per
(configuration, seed, variant), with the columns ``environment``, ``landmarks``, ``miss_rate``,
``seed``, ``variant`` and the metric (float > 0, e.g. ``last_lap_error``).  A *configuration* is
(environment, landmarks, miss_rate); a *run* is a configuration and a seed (:data:`PAIR_KEYS`); a
*layout* is (environment, landmarks), the cluster of its nested miss rates.

Every test is a thin wrapper around :mod:`scipy.stats` (``ttest_rel``, ``ttest_1samp``, ``wilcoxon``,
``bootstrap``).  Implemented here: Holm's step-down correction (:func:`holm`; scipy's
``false_discovery_control`` is Benjamini-Hochberg/Yekutieli, another error rate) and the two-stage
cluster bootstrap of :func:`cluster_table`.

* :func:`normalise` - a variant's metric over the reference's in the same run (thesis figure 4);
* :func:`paired_table` - the thesis's paired t-test, a log-ratio t-test, Wilcoxon, the geometric-mean
  ratio with a bootstrap interval, Cohen's d_z, the share of worse pairs, Holm, TOST and a verdict;
* :func:`cluster_table` - the layouts as the independent units: two-stage cluster bootstrap of the
  geometric-mean and median ratios, and layout-level paired t-tests.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from scipy import stats as _st

from fastslam_lite.analysis import verdicts

#: Columns that identify a configuration.
CONFIG_KEYS = ("environment", "landmarks", "miss_rate")


#: Columns that identify the runs of one seed of a configuration, within which variants are paired.
PAIR_KEYS = CONFIG_KEYS + ("seed",)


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
    "holm_t_p",
    "log_mean",
    "log_sd",
    *verdicts.COLUMNS,
]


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


def _check_columns(df, value):
    missing = [c for c in (*PAIR_KEYS, "variant", value) if c not in df.columns]
    if missing:
        raise ValueError(f"DataFrame lacks column(s) {missing}")


def _check_unique(df):
    dup = df.duplicated(list(PAIR_KEYS) + ["variant"], keep=False)
    if dup.any():
        example = df.loc[dup, list(PAIR_KEYS) + ["variant"]].iloc[0].to_dict()
        raise ValueError(f"duplicate rows for one run and variant, e.g. {example}")


def _paired_wide(df, method, reference, value, unit):
    """Paired values of ``method`` and ``reference`` as a DataFrame indexed by the pairing unit.

    Pairs are first formed per run (PAIR_KEYS). Every run of the method must have a reference
    run and vice versa, so that the seeds averaged per configuration are the same for both
    variants (common random numbers). For ``unit='configuration'`` the two columns are then
    averaged (arithmetic mean) over the seeds of each configuration.
    """
    if unit not in ("configuration", "seed"):
        raise ValueError(f"unit must be 'configuration' or 'seed', got {unit!r}")
    keys = list(PAIR_KEYS)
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
    keys = list(PAIR_KEYS)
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
        "cohen_dz",
    )
    if n < 2:
        row.update({k: np.nan for k in nan_keys})
    else:
        # Identical pairs (a method that never changed a particle) have no test: scipy warns and
        # gives NaN, which is what the row should say; the warning would land on a reader's page.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            t = _st.ttest_rel(met, ref)
            lt = _st.ttest_1samp(log_ratio, 0.0)
            try:
                w = _st.wilcoxon(diff)
                w_stat, w_p = float(w.statistic), float(w.pvalue)
            except ValueError:
                w_stat, w_p = np.nan, np.nan
        sd = float(np.std(diff, ddof=1))
        row.update(
            t_stat=float(t.statistic),
            t_p=float(t.pvalue),
            log_t_stat=float(lt.statistic),
            log_t_p=float(lt.pvalue),
            wilcoxon_stat=w_stat,
            wilcoxon_p=w_p,
            cohen_dz=float(np.mean(diff)) / sd if sd > 0 else np.nan,
        )
    # The verdict rule's inputs (analysis.verdicts): the units' log ratios, summarised.
    summary = verdicts.log_ratio_summary(log_ratio)
    row.update(log_mean=summary["log_mean"], log_sd=summary["log_sd"])
    if n >= 2:  # the same test; NaN where every log ratio is the same (no t-test, the interval decides)
        row["log_t_p"] = summary["log_t_p"]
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
    ``holm_t_p``
        Holm-corrected ``t_p`` (the thesis's test), see :func:`holm`; the family is all rows of
        the returned table (every method and group).
    ``log_mean``, ``log_sd``
        mean and sample standard deviation of l.
    ``ratio``, ``ratio_low``, ``ratio_high``, ``ci_level``, ``holm_p``, ``tost_p``,
    ``equivalence_p``, ``p_verdict``, ``verdict``
        the verdict rule of :func:`fastslam_lite.analysis.verdicts.decide` on the pairs' log
        ratios, the family all rows of the table: ``ratio`` = ``gm_ratio`` with the t-interval
        that matches its Holm-corrected log-ratio t-test (``holm_p``), the equivalence test
        against ``margin`` (``tost_p``, at the same level ``equivalence_p``) and the verdict
        *helps* / *hurts* / *equivalent* / *inconclusive* with the p that decides it.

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
        Level of the verdicts.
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
    table["holm_t_p"] = holm(table["t_p"].to_numpy(dtype=float))
    table = verdicts.decide(table, alpha=alpha, margin=margin)
    order = ["method"] + group_cols + [c for c in _TABLE_COLUMNS if c != "method"]
    return table[order].reset_index(drop=True)


def _cluster_cube(runs, cluster):
    """Run-level pairs as two (G, M, S) arrays: clusters x configurations x seeds, NaN-padded.

    ``runs`` is indexed by PAIR_KEYS with columns ``reference`` and ``method``. M and S are the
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
        # The table ``pivot_table(index=inner, columns="seed", aggfunc="first", dropna=False)``
        # would make, filled directly: rows every combination of the inner keys' sorted values in
        # the cluster, columns its sorted seeds, one run per cell (the runs are unique).
        levels = [np.unique(part[k].to_numpy()) for k in inner]
        dims = [len(level) for level in levels]
        codes = [np.searchsorted(level, part[k].to_numpy()) for level, k in zip(levels, inner)]
        row = np.ravel_multi_index(codes, dims) if inner else np.zeros(len(part), int)
        seeds = np.unique(part["seed"].to_numpy())
        col = np.searchsorted(seeds, part["seed"].to_numpy())
        shape = (int(np.prod(dims)), len(seeds))
        wide = []
        for name in ("reference", "method"):
            table = np.full(shape, np.nan)
            table[row, col] = part[name].to_numpy(dtype=float)
            wide.append(table)
        wides.append(tuple(wide))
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
    out of every mean and of the median.  A cube without NaN (a balanced design) takes numpy's
    plain ``mean`` and ``median``, which give the same doubles as the NaN-aware ones on it (the same
    sums; the middle values' mean) in a fraction of their time.
    """
    if not (np.isnan(ref).any() or np.isnan(met).any()):
        ratio = np.mean(met, axis=-1) / np.mean(ref, axis=-1)
        flat = ratio.reshape(ratio.shape[:-2] + (-1,))
        return np.exp(np.mean(np.log(flat), axis=-1)), np.median(flat, axis=-1)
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
    ``holm_t_p``
        Holm-corrected ``t_p`` over the rows of the table.
    ``log_mean``, ``log_sd``, ``ratio``, ``ratio_low``, ``ratio_high``, ``ci_level``, ``holm_p``,
    ``tost_p``, ``equivalence_p``, ``p_verdict``, ``verdict``
        the verdict rule (:func:`fastslam_lite.analysis.verdicts.decide`) on the G layouts' log
        ratios log(x_g / r_g), the family all rows of the table: ``ratio`` = exp(mean_g
        log(x_g / r_g)) with the t-interval that matches the Holm-corrected test, the equivalence
        test against ``margin`` and the verdict with the p that decides it.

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
        Level of the verdicts; ``confidence_level`` is the level of the bootstrap intervals.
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
                   "t_stat": np.nan, "t_p": np.nan, "log_t_stat": np.nan, "log_t_p": np.nan,
                   "gm_ratio": float(gm), "gm_ci_low": float(gm_ci[0]), "gm_ci_high": float(gm_ci[1]),
                   "gm_ci_method": "cluster bootstrap" if resample_seeds else "layout bootstrap",
                   "median_ratio": float(med), "median_ci_low": float(med_ci[0]),
                   "median_ci_high": float(med_ci[1]), "share_diverged": float(np.mean(ratios > divergence)),
                   "share_worse": float(np.mean(x_g > r_g))}
            log_ratio = np.log(x_g / r_g)
            if len(x_g) >= 2:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # identical pairs: no t-test
                    t, lt = _st.ttest_rel(x_g, r_g), _st.ttest_1samp(log_ratio, 0.0)
                row.update(t_stat=float(t.statistic), t_p=float(t.pvalue), log_t_stat=float(lt.statistic))
            summary = verdicts.log_ratio_summary(log_ratio)
            row.update(log_t_p=summary["log_t_p"], log_mean=summary["log_mean"], log_sd=summary["log_sd"])
            rows.append(row)
    table = pd.DataFrame(rows)
    table["holm_t_p"] = holm(table["t_p"].to_numpy(dtype=float))
    return verdicts.decide(table, alpha=alpha, margin=margin)


