"""The thesis study's claims against the data: its table 1 in three pairings beside the thesis's
p-values (:func:`table1`), each claim of the thesis next to what the data say (:func:`thesis_claims`)
and what a single seed would have concluded (:func:`one_seed_protocol`); for the aggregate notebook."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats as _st

from fastslam_lite.analysis.divergence import first_difference_summary
from fastslam_lite.analysis.inference import (
    DIVERGENCE,
    PAIR_KEYS,
    _check_columns,
    _check_unique,
    _paired_wide,
    cluster_table,
    paired_table,
)
from fastslam_lite.analysis.tables import format_p, format_share
from fastslam_lite.analysis.verdicts import verdict_phrase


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
    df, methods, reference, value, alpha
        As in :func:`fastslam_lite.analysis.inference.paired_table`.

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


#: The columns of table 1 worth reading first (its Markdown file has these: the thesis's t-test beside
#: the thesis's p, then the verdict rule's ratio with its interval, p and verdict; the CSV has all).
TABLE1_COLUMNS = ["pairing", "method", "n", "mean_reference", "mean_method", "t_p", "thesis_p", "ratio", "ci_level",
                  "median_ratio", "share_diverged", "p_verdict", "verdict"]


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
        (:func:`fastslam_lite.analysis.metrics.headline`).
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
        return (f"{verdict_phrase(c)} (n = {c.n} layouts); median ratio {c.median_ratio:.3f}, worse in "
                f"{format_share(c.share_worse)} of layouts; {format_share(s.share_diverged)} of {s.n} runs diverge "
                f"(error > {DIVERGENCE:g}x the original's); thesis pairing (n = {s.n} runs): t-test p = "
                f"{format_p(s.t_p)}; primary pairing (n = {p.n} configurations): {verdict_phrase(p)}")

    c = layouts.loc["counter"]
    rows.append({"claim": "Method 1 (counter) performs significantly worse than the original",
                 "thesis": f"worse, t-test p = {THESIS_P['counter']}",
                 "reproduction": ("confirmed" if c.verdict == "hurts" else
                                  "partly" if c.verdict == "inconclusive" and c.ratio > 1 else "not confirmed"),
                 "evidence": tests("counter")})
    e = layouts.loc["ellipse"]
    rows.append({"claim": "Method 2 (ellipse) is not significantly different from the original",
                 "thesis": f"not different, t-test p = {THESIS_P['ellipse']}",
                 "reproduction": ("confirmed" if e.verdict == "equivalent" else
                                  "partly" if e.verdict == "inconclusive" else "not confirmed"),
                 "evidence": tests("ellipse")})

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

    w = df.pivot_table(index=list(PAIR_KEYS), columns="variant", values=["updates", "checks"])
    ratios = {}
    for m in ("counter", "ellipse"):
        ratios[m] = (float((w["updates"][m] / w["updates"]["original"]).mean()),
                     float((w["checks"][m] / w["checks"]["original"]).mean()))
    evidence = "; ".join(f"{m}: {u:.1%} of the original's landmark updates, {k:.1%} of its expected-set tests"
                         for m, (u, k) in ratios.items())
    if timing is not None:
        sec = timing.groupby("variant")["seconds"].median()
        evidence += "; filter seconds run alone: " + ", ".join(f"{v} {sec[v]:.3f}" for v in sec.index)
    # (Timings are machine-dependent: the committed claims table is made without them.)
    fewer = all(u < 1 for u, _ in ratios.values())
    rows.append({"claim": "Pruning reduces computation",
                 "thesis": "fewer landmarks, fewer calculations (discussion)",
                 "reproduction": "confirmed" if fewer and all(u < 0.95 for u, _ in ratios.values()) else
                                 ("partly" if fewer else "not confirmed"),
                 "evidence": evidence})
    return pd.DataFrame(rows)

