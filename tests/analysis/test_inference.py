"""Tests of fastslam_lite.analysis.inference against direct, independent numpy/scipy computations."""

import itertools
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst
from scipy import stats as st

from fastslam_lite.analysis.inference import holm, normalise, paired_table
from fastslam_lite.study.thesis_claims import one_seed_protocol

ENVS = ("loop-a", "loop-b")
LANDMARKS = (25, 50)
MISS = (0.10, 0.25, 0.50)
N_CONFIG = len(ENVS) * len(LANDMARKS) * len(MISS)  # 12


def make_df(rng, seeds=3, effects=None, noise=0.1, base_sd=0.3):
    """Synthetic tidy metrics: per run a reference value, each method = reference * effect * noise.

    ``effects`` maps variant -> multiplicative effect on the ratio (lognormal noise of sd ``noise``
    on the log scale; ``noise`` may be a dict per variant).
    """
    if effects is None:
        effects = {"counter": 1.2, "ellipse": 1.0}
    rows = []
    for env, lm, p in itertools.product(ENVS, LANDMARKS, MISS):
        for seed in range(seeds):
            ref = float(np.exp(rng.normal(0.0, base_sd)) * (1.0 + p))
            rows.append((env, lm, p, seed, "original", ref))
            rows.append((env, lm, p, seed, "original-nomiss", ref * 0.9))
            for variant, eff in effects.items():
                sd = noise[variant] if isinstance(noise, dict) else noise
                val = ref * eff * float(np.exp(rng.normal(0.0, sd)))
                rows.append((env, lm, p, seed, variant, val))
    return pd.DataFrame(
        rows,
        columns=["environment", "landmarks", "miss_rate", "seed", "variant", "last_lap_error"],
    )


def manual_config_pairs(df, method, reference="original", miss_rate=None):
    """Seed-averaged (reference, method) arrays per configuration, computed with plain Python."""
    acc = {}
    for row in df.itertuples(index=False):
        if row.variant not in (method, reference):
            continue
        if miss_rate is not None and row.miss_rate != miss_rate:
            continue
        key = (row.environment, row.landmarks, row.miss_rate)
        acc.setdefault(key, {}).setdefault(row.variant, []).append(row.last_lap_error)
    keys = sorted(acc)
    ref = np.array([sum(acc[k][reference]) / len(acc[k][reference]) for k in keys])
    met = np.array([sum(acc[k][method]) / len(acc[k][method]) for k in keys])
    return ref, met


def manual_seed_pairs(df, method, reference="original"):
    ref_df = df[df.variant == reference].set_index(["environment", "landmarks", "miss_rate", "seed"])
    met_df = df[df.variant == method].set_index(["environment", "landmarks", "miss_rate", "seed"])
    met = met_df.loc[ref_df.index, "last_lap_error"].to_numpy()
    return ref_df["last_lap_error"].to_numpy(), met


def row_of(table, method, **groups):
    mask = table["method"] == method
    for k, v in groups.items():
        mask &= table[k] == v
    assert mask.sum() == 1
    return table[mask].iloc[0]


# ------------------------------------------------------------------------------------------
# holm
# ------------------------------------------------------------------------------------------


def test_holm_hand_example():
    # p = [0.01, 0.04, 0.03, 0.005], m = 4. Sorted: 0.005, 0.01, 0.03, 0.04.
    #   0.005 * 4 = 0.02
    #   0.01  * 3 = 0.03  -> running max 0.03
    #   0.03  * 2 = 0.06  -> running max 0.06
    #   0.04  * 1 = 0.04  -> running max keeps 0.06
    # Back in the original order: [0.03, 0.06, 0.06, 0.02].
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])


def test_holm_caps_at_one_and_keeps_nan():
    # [0.5, 0.6]: 0.5 * 2 = 1.0, 0.6 * 1 = 0.6 -> running max 1.0 -> [1, 1].
    np.testing.assert_allclose(holm([0.5, 0.6]), [1.0, 1.0])
    # NaN does not count towards m: [0.02, nan, 0.04] -> m = 2: 0.02*2 = 0.04, 0.04*1 -> 0.04.
    out = holm([0.02, np.nan, 0.04])
    assert np.isnan(out[1])
    np.testing.assert_allclose(out[[0, 2]], [0.04, 0.04])
    assert holm([]).shape == (0,)
    with pytest.raises(ValueError):
        holm([0.1, 1.5])


def _holm_rejections(p, alpha):
    """Holm's procedure as originally stated: step down until p_(k) > alpha / (m - k + 1)."""
    m = len(p)
    order = sorted(range(m), key=lambda i: p[i])
    rejected = [False] * m
    for k, i in enumerate(order):  # k = 0..m-1, threshold alpha / (m - k)
        if p[i] <= alpha / (m - k):
            rejected[i] = True
        else:
            break
    return rejected


@settings(max_examples=200, deadline=None)
@given(
    hst.lists(hst.floats(min_value=0.0, max_value=1.0), min_size=1, max_size=12),
    hst.sampled_from([0.01, 0.05, 0.1, 0.2]),
)
def test_holm_matches_step_down_procedure(p, alpha):
    adj = holm(p)
    expected = _holm_rejections(p, alpha)
    # Adjusted p <= alpha exactly when Holm's procedure rejects (up to float round-off at the
    # boundary, which hypothesis may hit: skip those).
    m = len(p)
    for i in range(m):
        near = any(math.isclose(p[i] * (m - k), alpha, rel_tol=1e-9) for k in range(m))
        if not near:
            assert (adj[i] <= alpha) == expected[i]
    assert np.all(adj >= np.asarray(p) - 1e-15)
    assert np.all(adj <= 1.0)
    # Order preserved: larger raw p never gets a smaller adjusted p.
    order = np.argsort(p, kind="stable")
    assert np.all(np.diff(adj[order]) >= -1e-15)


# ------------------------------------------------------------------------------------------
# normalise
# ------------------------------------------------------------------------------------------


def test_normalise_known_values():
    df = pd.DataFrame(
        {
            "environment": ["e1"] * 3 + ["e2"] * 2,
            "landmarks": [25] * 5,
            "miss_rate": [0.1] * 5,
            "seed": [0] * 5,
            "variant": ["counter", "original", "ellipse", "original", "counter"],
            "last_lap_error": [3.0, 2.0, 1.0, 4.0, 5.0],
        },
        index=[10, 11, 12, 13, 14],
    )
    out = normalise(df)
    assert list(out.index) == [10, 11, 12, 13, 14]
    np.testing.assert_allclose(out["normalised"], [1.5, 1.0, 0.5, 1.0, 1.25])
    assert "normalised" not in df.columns  # input untouched
    out2 = normalise(df, reference="counter")
    # e1: divide by 3.0; e2: divide by 5.0
    np.testing.assert_allclose(out2["normalised"], [1.0, 2 / 3, 1 / 3, 0.8, 1.0])


def test_normalise_missing_reference_raises():
    df = pd.DataFrame(
        {
            "environment": ["e1", "e1", "e1"],
            "landmarks": [25, 25, 25],
            "miss_rate": [0.1, 0.1, 0.1],
            "seed": [0, 0, 1],
            "variant": ["original", "counter", "counter"],  # seed 1 has no 'original'
            "last_lap_error": [1.0, 2.0, 3.0],
        }
    )
    with pytest.raises(ValueError, match="original"):
        normalise(df)


def test_normalise_matches_paired_ratio():
    rng = np.random.default_rng(11)
    df = make_df(rng, seeds=2)
    out = normalise(df)
    ref, met = manual_seed_pairs(df, "counter")
    keys = ["environment", "landmarks", "miss_rate", "seed"]
    order = df[df.variant == "original"].set_index(keys).index
    got = out[out.variant == "counter"].set_index(keys).loc[order, "normalised"].to_numpy()
    np.testing.assert_allclose(got, met / ref)
    np.testing.assert_allclose(out.loc[out.variant == "original", "normalised"], 1.0)


# ------------------------------------------------------------------------------------------
# paired_table
# ------------------------------------------------------------------------------------------


def test_paired_table_matches_scipy_on_config_averages():
    rng = np.random.default_rng(2024)
    df = make_df(rng, seeds=3)
    table = paired_table(df, n_resamples=199, rng=1)
    assert list(table["method"]) == ["counter", "ellipse"]
    for method in ("counter", "ellipse"):
        r = row_of(table, method)
        ref, met = manual_config_pairs(df, method)
        assert r["n"] == N_CONFIG
        assert r["mean_reference"] == pytest.approx(ref.mean())
        assert r["mean_method"] == pytest.approx(met.mean())
        t = st.ttest_rel(met, ref)
        assert r["t_stat"] == pytest.approx(t.statistic)
        assert r["t_p"] == pytest.approx(t.pvalue)
        lr = np.log(met / ref)
        # log-ratio t-test computed from the t distribution by hand
        se = lr.std(ddof=1) / np.sqrt(lr.size)
        t_log = lr.mean() / se
        assert r["log_t_stat"] == pytest.approx(t_log)
        assert r["log_t_p"] == pytest.approx(2 * st.t.sf(abs(t_log), lr.size - 1))
        assert r["wilcoxon_p"] == pytest.approx(st.wilcoxon(met - ref).pvalue)
        assert r["gm_ratio"] == pytest.approx(np.prod(met / ref) ** (1 / lr.size))
        assert r["share_worse"] == pytest.approx(np.sum(met > ref) / lr.size)
        d = met - ref
        assert r["cohen_dz"] == pytest.approx(d.mean() / d.std(ddof=1))
        assert r["gm_ci_low"] <= r["gm_ratio"] <= r["gm_ci_high"]
    # Holm across the two rows
    np.testing.assert_allclose(table["holm_t_p"], holm(table["t_p"].to_numpy()))
    np.testing.assert_allclose(table["holm_p"], holm(table["log_t_p"].to_numpy()))
    # counter has a 20 % effect with little noise: clearly worse; ellipse is not.
    assert row_of(table, "counter")["verdict"] == "hurts"
    assert row_of(table, "ellipse")["verdict"] != "hurts"


def test_unit_seed_vs_configuration_n():
    rng = np.random.default_rng(7)
    seeds = 4
    df = make_df(rng, seeds=seeds)
    by_cfg = paired_table(df, methods=("counter",), n_resamples=99, rng=0)
    by_seed = paired_table(df, methods=("counter",), unit="seed", n_resamples=99, rng=0)
    assert by_cfg["n"].iloc[0] == N_CONFIG
    assert by_seed["n"].iloc[0] == N_CONFIG * seeds
    ref, met = manual_seed_pairs(df, "counter")
    assert by_seed["t_p"].iloc[0] == pytest.approx(st.ttest_rel(met, ref).pvalue)
    assert by_seed["share_worse"].iloc[0] == pytest.approx(np.mean(met > ref))


def test_by_miss_rate_groups_and_holm_family():
    rng = np.random.default_rng(99)
    df = make_df(rng, seeds=2)
    table = paired_table(df, by="miss_rate", n_resamples=99, rng=3)
    assert len(table) == 2 * len(MISS)
    assert list(table.columns[:2]) == ["method", "miss_rate"]
    for method in ("counter", "ellipse"):
        for p in MISS:
            r = row_of(table, method, miss_rate=p)
            ref, met = manual_config_pairs(df, method, miss_rate=p)
            assert r["n"] == len(ENVS) * len(LANDMARKS)
            assert r["t_p"] == pytest.approx(st.ttest_rel(met, ref).pvalue)
    # Holm family = all six rows
    np.testing.assert_allclose(table["holm_t_p"], holm(table["t_p"].to_numpy()))
    assert np.all(table["holm_t_p"] >= table["t_p"] - 1e-15)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_constant_ratio_collapses_ci():
    rng = np.random.default_rng(5)
    df = make_df(rng, seeds=2, effects={"counter": 1.1}, noise=0.0)
    table = paired_table(df, methods=("counter",), n_resamples=99, rng=0)
    r = table.iloc[0]
    assert r["gm_ratio"] == pytest.approx(1.1, rel=1e-12)
    assert r["gm_ci_low"] == pytest.approx(1.1, rel=1e-12)
    assert r["gm_ci_high"] == pytest.approx(1.1, rel=1e-12)
    assert r["share_worse"] == 1.0
    assert r["verdict"] == "hurts" and (r["ratio_low"], r["ratio_high"]) == pytest.approx((1.1, 1.1), rel=1e-12)
    assert np.isnan(r["p_verdict"])  # no t-test of identical ratios: the interval decides


def test_cohen_dz_and_share_worse_by_hand():
    # Four configurations, one seed. reference [1, 2, 3, 4], method [1.5, 2.5, 3, 5]:
    # d = [0.5, 0.5, 0, 1]; mean 0.5; deviations [0, 0, -0.5, 0.5], SS = 0.5,
    # var = 0.5 / 3 = 1/6, so d_z = 0.5 / sqrt(1/6) = sqrt(1.5). share_worse = 3/4 (the tie
    # is not worse).
    ref = [1.0, 2.0, 3.0, 4.0]
    met = [1.5, 2.5, 3.0, 5.0]
    rows = []
    for i, (a, b) in enumerate(zip(ref, met)):
        rows.append(("e", 25, 0.1 * (i + 1), 0, "original", a))
        rows.append(("e", 25, 0.1 * (i + 1), 0, "counter", b))
    df = pd.DataFrame(
        rows, columns=["environment", "landmarks", "miss_rate", "seed", "variant", "last_lap_error"]
    )
    r = paired_table(df, methods="counter", n_resamples=99, rng=0).iloc[0]
    assert r["n"] == 4
    assert r["cohen_dz"] == pytest.approx(math.sqrt(1.5))
    assert r["share_worse"] == pytest.approx(0.75)
    # t = mean / (sd / sqrt(n)) = d_z * sqrt(n) = sqrt(1.5) * 2
    assert r["t_stat"] == pytest.approx(2 * math.sqrt(1.5))
    assert r["mean_reference"] == pytest.approx(2.5)
    assert r["mean_method"] == pytest.approx(3.0)


def test_tost_equivalence_and_identities():
    rng = np.random.default_rng(123)
    df_eq = make_df(rng, seeds=2, effects={"ellipse": 1.0}, noise=0.005)
    df_far = make_df(rng, seeds=2, effects={"ellipse": 1.3}, noise=0.005)
    eq = paired_table(df_eq, methods=("ellipse",), n_resamples=99, rng=0).iloc[0]
    far = paired_table(df_far, methods=("ellipse",), n_resamples=99, rng=0).iloc[0]
    assert eq["verdict"] == "equivalent" and eq["p_verdict"] < 0.05
    assert 1 / 1.05 < eq["ratio_low"] and eq["ratio_high"] < 1.05
    assert far["verdict"] == "hurts" and far["tost_p"] > 0.5
    assert far["ratio_low"] > 1.05

    # TOST p-values from the t distribution by hand, bounds +-log(1.05); data noisy enough
    # that both one-sided p-values are well away from 0 (pytest.approx has an absolute floor).
    df_mid = make_df(np.random.default_rng(321), seeds=1, effects={"ellipse": 1.02}, noise=0.04)
    eq = paired_table(df_mid, methods=("ellipse",), n_resamples=99, rng=0).iloc[0]
    ref, met = manual_config_pairs(df_mid, "ellipse")
    lr = np.log(met / ref)
    n = lr.size
    se = lr.std(ddof=1) / np.sqrt(n)
    delta = np.log(1.05)
    p_lower = st.t.sf((lr.mean() + delta) / se, n - 1)
    p_upper = st.t.cdf((lr.mean() - delta) / se, n - 1)
    assert min(p_lower, p_upper) > 1e-6
    assert eq["tost_p"] == pytest.approx(max(p_lower, p_upper), rel=1e-9, abs=0)
    # One row (Holm factor 1): the 95 % interval lies within the margin iff both one-sided p < 0.025.
    assert eq["tost_p"] == pytest.approx(max(p_lower, p_upper), rel=1e-9, abs=0)
    # One-sided vs two-sided: the two-sided log-ratio p is twice the smaller one-sided p at 0.
    p_gt = st.ttest_1samp(lr, 0, alternative="greater").pvalue
    assert eq["log_t_p"] == pytest.approx(2 * min(p_gt, 1 - p_gt), rel=1e-9, abs=0)
    assert (eq["verdict"] == "equivalent") == (2 * max(p_lower, p_upper) < 0.05)


def test_conclusion_uses_holm_not_raw_p():
    # Two methods whose log ratios are l = c + s * e with a fixed pattern e (mean 0, sd 1), so
    # the one-sample t statistic is exactly c * sqrt(n) / s. Choose c so that the raw two-sided
    # p is 0.03 for both: significant alone, but Holm gives 2 * 0.03 = 0.06 for both rows.
    n, s = 6, 0.1
    e = np.array([-1.5, -0.5, -0.25, 0.25, 0.5, 1.5])
    e = (e - e.mean()) / e.std(ddof=1)
    c = st.t.isf(0.03 / 2, n - 1) * s / np.sqrt(n)
    rows = []
    for i in range(n):
        rows.append(("e", 25, 0.1 * (i + 1), 0, "original", 2.0))
        rows.append(("e", 25, 0.1 * (i + 1), 0, "counter", 2.0 * np.exp(c + s * e[i])))
        rows.append(("e", 25, 0.1 * (i + 1), 0, "ellipse", 2.0 * np.exp(c - s * e[i])))
    df = pd.DataFrame(
        rows, columns=["environment", "landmarks", "miss_rate", "seed", "variant", "last_lap_error"]
    )
    table = paired_table(df, n_resamples=99, rng=0)
    np.testing.assert_allclose(table["log_t_p"], [0.03, 0.03], rtol=1e-9)
    np.testing.assert_allclose(table["holm_p"], [0.06, 0.06], rtol=1e-9)
    # ratio ~ exp(0.129) = 1.14, far outside +-5 %: neither significant nor equivalent.
    assert list(table["verdict"]) == ["inconclusive", "inconclusive"]


def test_better_and_inconclusive():
    rng = np.random.default_rng(31)
    df = make_df(rng, seeds=1, effects={"counter": 0.7, "ellipse": 1.0},
                 noise={"counter": 0.1, "ellipse": 0.4})
    table = paired_table(df, n_resamples=99, rng=0)
    assert row_of(table, "counter")["verdict"] == "helps"
    # ellipse: 12 pairs with 40 % log-scale noise around ratio 1 -> neither different nor
    # provably within +-5 %.
    r = row_of(table, "ellipse")
    assert r["verdict"] == "inconclusive"
    assert r["ratio_low"] < 1 < r["ratio_high"]


def test_bootstrap_reproducible_and_matches_scipy():
    rng = np.random.default_rng(77)
    df = make_df(rng, seeds=2)
    a = paired_table(df, methods=("ellipse",), n_resamples=299, rng=42)
    b = paired_table(df, methods=("ellipse",), n_resamples=299, rng=np.random.default_rng(42))
    c = paired_table(df, methods=("ellipse",), n_resamples=299, rng=43)
    pd.testing.assert_frame_equal(a, b)
    assert a["gm_ci_low"].iloc[0] != c["gm_ci_low"].iloc[0]
    ref, met = manual_config_pairs(df, "ellipse")
    res = st.bootstrap(
        (np.log(met / ref),), np.mean, n_resamples=299, method="BCa", rng=np.random.default_rng(42)
    )
    assert a["gm_ci_method"].iloc[0] == "BCa"
    assert a["gm_ci_low"].iloc[0] == pytest.approx(np.exp(res.confidence_interval.low))
    assert a["gm_ci_high"].iloc[0] == pytest.approx(np.exp(res.confidence_interval.high))


def test_missing_pair_raises():
    rng = np.random.default_rng(3)
    df = make_df(rng, seeds=2)
    drop = df.index[(df.variant == "original") & (df.seed == 1)][0]
    with pytest.raises(ValueError):
        paired_table(df.drop(index=drop), n_resamples=99)
    drop = df.index[(df.variant == "counter") & (df.seed == 0)][0]
    with pytest.raises(ValueError):
        paired_table(df.drop(index=drop), methods=("counter",), n_resamples=99)
    with pytest.raises(ValueError):
        paired_table(df, methods=("nonexistent",), n_resamples=99)
    with pytest.raises(ValueError):
        paired_table(pd.concat([df, df.iloc[:1]]), n_resamples=99)  # duplicate run
    with pytest.raises(ValueError):
        paired_table(df, by="seed", n_resamples=99)  # seeds are averaged away


# ------------------------------------------------------------------------------------------
# one_seed_protocol
# ------------------------------------------------------------------------------------------


def test_one_seed_protocol_matches_per_seed_ttest():
    rng = np.random.default_rng(8)
    seeds = 3
    df = make_df(rng, seeds=seeds, effects={"counter": 1.05, "ellipse": 1.0}, noise=0.2)
    out = one_seed_protocol(df, methods=("counter", "ellipse"))
    assert len(out) == seeds * 2
    assert list(out["seed"]) == [0, 0, 1, 1, 2, 2]
    assert list(out["method"]) == ["counter", "ellipse"] * seeds
    for row in out.itertuples(index=False):
        sub = df[df.seed == row.seed]
        ref, met = manual_config_pairs(sub, row.method)  # one seed: averaging is identity
        assert row.n == N_CONFIG
        t = st.ttest_rel(met, ref)
        assert row.t_p == pytest.approx(t.pvalue)
        assert row.t_stat == pytest.approx(t.statistic)
        assert row.mean_ratio == pytest.approx(np.mean(met / ref))
        assert row.significant == (t.pvalue < 0.05)
        assert row.direction == ("worse" if np.mean(met - ref) > 0 else "better")
        assert row.conclusion == (row.direction if row.significant else "not significant")


def test_one_seed_protocol_shows_flip():
    # Seed 0: counter 30 % worse everywhere; seed 1: 30 % better. The one-seed verdicts differ.
    rng = np.random.default_rng(1)
    d0 = make_df(rng, seeds=1, effects={"counter": 1.3}, noise=0.02)
    d1 = make_df(rng, seeds=1, effects={"counter": 0.7}, noise=0.02)
    d1["seed"] = 1
    out = one_seed_protocol(pd.concat([d0, d1], ignore_index=True), methods=("counter",))
    assert list(out["conclusion"]) == ["worse", "better"]
    assert out["significant"].all()


def _claims_frame(counter_ratio, ellipse_ratio, seeds=2):
    """Headline rows of 12 configurations in which the methods' errors are exact multiples of original's."""
    rows = []
    rng = np.random.default_rng(42)
    for e in range(4):
        for p in (0.1, 0.25, 0.5):
            for s in range(seeds):
                base = rng.uniform(0.5, 1.5)
                for v, ratio in (("original", 1.0), ("counter", counter_ratio), ("ellipse", ellipse_ratio)):
                    prunes = 0 if v == "original" else 10
                    rows.append({"environment": str(e), "landmarks": 50, "miss_rate": p, "seed": s, "variant": v,
                                 "last_lap_error": base * ratio * rng.uniform(0.999, 1.001),
                                 "identical_before_prune": {"counter": True, "ellipse": False}.get(v, np.nan),
                                 "pruned": prunes, "pruned_lap2": 0 if v == "ellipse" else prunes // 2,
                                 "pruned_lap3": prunes if v == "ellipse" else prunes // 2,
                                 "misses_at_prune": {"counter": 7.0, "ellipse": 11.0}.get(v, np.nan),
                                 "steps_in_view_per_pass": 7.0,
                                 "updates": 1000 * (0.9 if v != "original" else 1.0), "checks": 500})
    return pd.DataFrame(rows)


def test_thesis_claims_follow_the_data():
    from fastslam_lite.study.thesis_claims import thesis_claims

    worse = thesis_claims(_claims_frame(1.10, 1.0), n_resamples=199)
    verdict = dict(zip(worse["claim"].str[:8], worse["reproduction"]))
    assert verdict["Method 1"] == "confirmed"                  # counter 10 % worse in every pair
    assert worse.loc[1, "reproduction"] == "confirmed"         # ellipse equivalent to original
    assert worse.loc[2, "reproduction"] == "confirmed"         # identical before prune, ellipse not
    assert worse.loc[3, "reproduction"] == "confirmed"         # 11 / 7 = 1.57 passes, all in lap 3
    assert "1.57" in worse.loc[3, "evidence"]
    assert worse.loc[4, "reproduction"] == "confirmed"         # 90 % of the updates
    same = thesis_claims(_claims_frame(1.0, 1.10), n_resamples=199)
    assert same.loc[0, "reproduction"] == "not confirmed" and same.loc[1, "reproduction"] == "not confirmed"


# ------------------------------------------------------------------------------------------
# median ratio, divergence, cluster-aware analysis
# ------------------------------------------------------------------------------------------


def test_median_ratio_and_share_diverged_by_hand():
    rng = np.random.default_rng(3)
    df = make_df(rng, seeds=2, effects={"counter": 1.1}, noise=0.05)
    # Make exactly three runs of the counter diverge: 5x the original's error.
    idx = df.index[df.variant == "counter"][[0, 7, 20]]
    ref_idx = [df.index[(df.variant == "original") & (df.environment == df.at[i, "environment"])
                        & (df.landmarks == df.at[i, "landmarks"]) & (df.miss_rate == df.at[i, "miss_rate"])
                        & (df.seed == df.at[i, "seed"])][0] for i in idx]
    df.loc[idx, "last_lap_error"] = 5.0 * df.loc[ref_idx, "last_lap_error"].to_numpy()
    runs_r, runs_m = manual_seed_pairs(df, "counter")
    assert np.sum(runs_m / runs_r > 3) == 3
    for unit, (r, m) in (("seed", (runs_r, runs_m)), ("configuration", manual_config_pairs(df, "counter"))):
        row = paired_table(df, methods=("counter",), unit=unit, n_resamples=99).iloc[0]
        assert row["median_ratio"] == pytest.approx(float(np.median(m / r)), rel=1e-12)
        assert row["share_diverged"] == pytest.approx(3 / len(runs_r))  # always per run


def _layout_frame(rng, layout_ratios, seeds=4, seed_sd=0.0, config_sd=0.0):
    """Headline rows: per layout g a ratio layout_ratios[g], times optional per-seed / per-configuration noise."""
    rows = []
    for g, ratio in enumerate(layout_ratios):
        for p in MISS:
            c_eff = float(np.exp(rng.normal(0, config_sd)))
            for s in range(seeds):
                ref = float(rng.uniform(0.5, 1.5))
                val = ref * ratio * c_eff * float(np.exp(rng.normal(0, seed_sd)))
                rows += [(f"e{g // 2}", 25 + 25 * (g % 2), p, s, "original", ref),
                         (f"e{g // 2}", 25 + 25 * (g % 2), p, s, "counter", val)]
    return pd.DataFrame(rows, columns=["environment", "landmarks", "miss_rate", "seed", "variant", "last_lap_error"])


def test_cluster_table_estimates_and_layout_tests_match_direct_computation():
    from fastslam_lite.analysis.inference import cluster_table

    rng = np.random.default_rng(11)
    df = _layout_frame(rng, np.exp(rng.normal(0.03, 0.05, size=8)), seeds=3, seed_sd=0.05, config_sd=0.02)
    row = cluster_table(df, methods=("counter",), n_resamples=199).iloc[0]
    prim = paired_table(df, methods=("counter",), unit="configuration", n_resamples=99).iloc[0]
    assert row["gm_ratio"] == pytest.approx(prim["gm_ratio"], rel=1e-12)
    assert row["median_ratio"] == pytest.approx(prim["median_ratio"], rel=1e-12)
    # Layout pairs: every run of a layout averaged, by plain pandas.
    w = df.pivot_table(index=["environment", "landmarks"], columns="variant", values="last_lap_error", aggfunc="mean")
    t = st.ttest_rel(w["counter"], w["original"])
    lt = st.ttest_1samp(np.log(w["counter"] / w["original"]), 0.0)
    assert (row["n"], row["configurations"], row["seeds"]) == (8, 24, 3)
    np.testing.assert_allclose([row["t_stat"], row["t_p"], row["log_t_p"]], [t.statistic, t.pvalue, lt.pvalue],
                               rtol=1e-10)
    assert row["share_worse"] == pytest.approx(np.mean(w["counter"] > w["original"]))
    assert row["gm_ci_low"] < row["gm_ratio"] < row["gm_ci_high"]


def test_layout_bootstrap_equals_ordinary_bootstrap_of_layout_ratios():
    """Without seed or configuration noise the statistic is exp(mean of the G layout log ratios), so
    resampling layouts is the ordinary percentile bootstrap of that mean (scipy), up to Monte Carlo error."""
    from fastslam_lite.analysis.inference import cluster_table

    rng = np.random.default_rng(5)
    ratios = np.exp(rng.normal(0.02, 0.08, size=12))
    df = _layout_frame(rng, ratios, seeds=2)
    row = cluster_table(df, methods=("counter",), n_resamples=20000, resample_seeds=False, rng=1).iloc[0]
    ref = st.bootstrap((np.log(ratios),), np.mean, n_resamples=20000, method="percentile",
                       rng=np.random.default_rng(2)).confidence_interval
    assert row["gm_ratio"] == pytest.approx(float(np.exp(np.mean(np.log(ratios)))), rel=1e-12)
    np.testing.assert_allclose(np.log([row["gm_ci_low"], row["gm_ci_high"]]), [ref.low, ref.high], atol=0.004)
    assert row["gm_ci_method"] == "layout bootstrap"


@pytest.mark.filterwarnings("ignore:Precision loss occurred:RuntimeWarning")  # t-tests of constant ratios
def test_cluster_interval_is_wider_than_the_pairs_when_layouts_carry_the_effect():
    """Layout effects shared by all miss rates and seeds: the configuration pairing sees 3x as many
    (correlated) pairs, the cluster bootstrap only the layouts; its interval must be wider, and it
    collapses to a point when every layout has the same ratio."""
    from fastslam_lite.analysis.inference import cluster_table

    rng = np.random.default_rng(8)
    df = _layout_frame(rng, np.exp(rng.normal(0.0, 0.1, size=8)), seeds=3, seed_sd=0.01)
    c = cluster_table(df, methods=("counter",), n_resamples=2000).iloc[0]
    p = paired_table(df, methods=("counter",), unit="configuration", n_resamples=2000).iloc[0]
    assert np.log(c.gm_ci_high / c.gm_ci_low) > 1.3 * np.log(p.gm_ci_high / p.gm_ci_low)
    assert c.t_p > p.t_p
    flat = _layout_frame(rng, [1.07] * 6, seeds=3)
    f = cluster_table(flat, methods=("counter",), n_resamples=500).iloc[0]
    np.testing.assert_allclose([f.gm_ci_low, f.gm_ratio, f.gm_ci_high, f.median_ci_low, f.median_ci_high], 1.07,
                               rtol=1e-12)


def test_cluster_table_by_miss_rate_and_refusals():
    from fastslam_lite.analysis.inference import cluster_table

    rng = np.random.default_rng(9)
    df = _layout_frame(rng, np.exp(rng.normal(0.05, 0.02, size=6)), seeds=2, seed_sd=0.02)
    t = cluster_table(df, methods=("counter",), by="miss_rate", n_resamples=99)
    assert list(t["miss_rate"]) == list(MISS) and (t["n"] == 6).all() and (t["configurations"] == 6).all()
    np.testing.assert_allclose(t["holm_p"], holm(t["log_t_p"]))
    for p, row in zip(MISS, t.itertuples()):
        part = df[df.miss_rate == p]
        prim = paired_table(part, methods=("counter",), unit="configuration", n_resamples=9).iloc[0]
        assert row.gm_ratio == pytest.approx(prim.gm_ratio, rel=1e-12)
    with pytest.raises(ValueError, match="by"):
        cluster_table(df, by="environment")



def test_cluster_table_unbalanced_design_keeps_the_primary_estimates():
    """A partial run set: one layout lacks a miss rate, another has one seed fewer. The point estimates
    still equal the configuration pairing's, the layout pairs average the runs each layout has."""
    from fastslam_lite.analysis.inference import cluster_table

    rng = np.random.default_rng(10)
    df = _layout_frame(rng, np.exp(rng.normal(0.05, 0.05, size=6)), seeds=3, seed_sd=0.05)
    df = df.drop(df.index[(df.environment == "e0") & (df.landmarks == 25) & (df.miss_rate == 0.5)])
    df = df.drop(df.index[(df.environment == "e1") & (df.landmarks == 50) & (df.seed == 2)]).reset_index(drop=True)
    row = cluster_table(df, methods=("counter",), n_resamples=500).iloc[0]
    prim = paired_table(df, methods=("counter",), unit="configuration", n_resamples=9).iloc[0]
    assert (row.n, row.configurations, row.seeds) == (6, 17, 3)
    assert row.gm_ratio == pytest.approx(prim.gm_ratio, rel=1e-12)
    assert row.median_ratio == pytest.approx(prim.median_ratio, rel=1e-12)
    w = df.pivot_table(index=["environment", "landmarks"], columns="variant", values="last_lap_error", aggfunc="mean")
    assert row.t_p == pytest.approx(st.ttest_rel(w["counter"], w["original"]).pvalue, rel=1e-10)
    assert np.isfinite([row.gm_ci_low, row.gm_ci_high]).all() and row.gm_ci_low < row.gm_ratio < row.gm_ci_high


# ------------------------------------------------------------------------------------------
# first_difference
# ------------------------------------------------------------------------------------------


def _steps(diff_at=None, prune_at=None, n=12, lap_len=4):
    """Per-step rows of one run: original and ellipse identical except from index ``diff_at`` on (neff),
    the ellipse pruning at index ``prune_at``; map_rmse NaN at the start (an empty map)."""
    rng = np.random.default_rng(0)
    base = {c: rng.normal(size=n) for c in ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean")}
    base["neff"] = rng.uniform(50, 100, size=n)
    base["map_rmse"] = np.r_[np.nan, np.nan, rng.uniform(0, 1, size=n - 2)]
    frames = []
    for variant in ("original", "ellipse"):
        d = pd.DataFrame({k: v.copy() for k, v in base.items()})
        d["pruned"] = 0
        if variant == "ellipse" and diff_at is not None:
            d.loc[diff_at:, "neff"] += 1e-9
        if variant == "ellipse" and prune_at is not None:
            d.loc[prune_at, "pruned"] = 3
        d["step"] = 8 * np.arange(1, n + 1)
        d["time"] = 0.025 * d["step"]
        d["lap"] = 1 + np.arange(n) // lap_len
        d["variant"] = variant
        frames.append(d)
    out = pd.concat(frames, ignore_index=True)
    out["environment"], out["landmarks"], out["miss_rate"], out["seed"] = "5", 50, 0.25, 0
    return out.sample(frac=1.0, random_state=1)  # row order must not matter


def test_first_difference_finds_the_step_and_compares_to_the_prune():
    from fastslam_lite.analysis.divergence import first_difference, first_difference_summary

    r = first_difference(_steps(diff_at=5, prune_at=9)).iloc[0]
    assert (r.variant, r.first_diff_step, r.first_diff_lap, r.first_prune_step) == ("ellipse", 48, 2, 80)
    assert r.first_diff_time == pytest.approx(0.025 * 48)
    assert r.steps_before_prune == 4 and r.before_prune
    r = first_difference(_steps(diff_at=None, prune_at=None)).iloc[0]  # NaN map errors compare equal
    assert np.isnan(r.first_diff_step) and np.isnan(r.first_prune_step) and not r.before_prune
    r = first_difference(_steps(diff_at=9, prune_at=9)).iloc[0]
    assert r.steps_before_prune == 0 and not r.before_prune
    both = pd.concat([_steps(diff_at=5, prune_at=9), _steps(diff_at=1).assign(seed=1)], ignore_index=True)
    s = first_difference_summary(first_difference(both)).iloc[0]
    assert (s.runs, s.first_lap, s.median_lap, s.same_lap1, s.before_prune) == (2, 1, 1.5, 0.5, 1.0)


def test_first_difference_refuses_unmatched_runs():
    from fastslam_lite.analysis.divergence import first_difference

    steps = _steps(diff_at=3)
    with pytest.raises(ValueError, match="observation steps"):
        first_difference(steps.drop(steps.index[(steps.variant == "ellipse") & (steps.step == 16)]))
    with pytest.raises(ValueError, match="no 'original' run"):
        first_difference(steps[steps.variant == "ellipse"])


def test_thesis_claims_words_the_first_difference():
    from fastslam_lite.analysis.divergence import first_difference
    from fastslam_lite.study.thesis_claims import thesis_claims

    first = first_difference(pd.concat([_steps(diff_at=5, prune_at=9), _steps(diff_at=6).assign(seed=1)]))
    claims = thesis_claims(_claims_frame(1.10, 1.0), n_resamples=199, first=first)
    row = claims.loc[2]
    assert row.claim == "Method 1 has exactly the original's errors until it prunes"
    assert "from the start" not in " ".join(claims["claim"] + claims["evidence"])
    assert "ellipse first differs" in row.evidence and "in lap 2 at the earliest" in row.evidence
    assert "identical through lap 1 in 100% of 2 runs" in row.evidence
    assert "(n = 4 layouts)" in claims.loc[0, "evidence"]
    assert "median ratio" in claims.loc[0, "evidence"] and "diverge" in claims.loc[0, "evidence"]


# ------------------------------------------------------------------------------------------
# report tables
# ------------------------------------------------------------------------------------------


def test_format_p_two_significant_digits():
    from fastslam_lite.analysis.tables import format_p

    cases = {8.58e-06: "8.6e-06", 4.542e-06: "4.5e-06", 0.422: "0.42", 0.002: "0.002", 0.00126: "0.0013",
             1.0: "1", 3.4e-11: "3.4e-11", float("nan"): ""}
    for p, text in cases.items():
        assert format_p(p) == text
        if text:  # the text reads back as p to 2 significant digits
            assert float(text) == pytest.approx(p, rel=0.05)


def test_format_table_markdown_and_save(tmp_path):
    from fastslam_lite.analysis.tables import format_table, markdown, save_table

    rng = np.random.default_rng(4)
    table = paired_table(make_df(rng, seeds=2), n_resamples=99)
    table.insert(0, "pairing", "a label much longer than fifty characters, which pandas would cut off")
    cols = ["pairing", "method", "n", "t_p", "gm_ratio", "median_ratio", "share_worse", "ratio", "verdict"]
    shown = format_table(table, cols)
    assert list(shown.columns) == ["pairing", "method", "n", "t-test p", "gm ratio [95 % CI]", "median ratio", "worse in",
                                   "ratio [CI]", "verdict"]
    r = table.iloc[0]
    assert shown.iloc[0]["gm ratio [95 % CI]"] == f"{r.gm_ratio:.3f} [{r.gm_ci_low:.3f}, {r.gm_ci_high:.3f}]"
    assert shown.iloc[0]["worse in"] == f"{100 * r.share_worse:.0f} %"
    assert shown.iloc[0]["pairing"] == table.iloc[0]["pairing"]
    md = markdown(shown).splitlines()
    assert len(md) == 2 + len(table) and md[0].startswith("| pairing | method | n | t-test p |")
    assert shown.iloc[0]["ratio [CI]"] == f"{r.ratio:.3f} [{r.ratio_low:.3f}, {r.ratio_high:.3f}]"
    paths = save_table(table, tmp_path, "t", columns=cols)
    back = pd.read_csv(paths[0])
    np.testing.assert_array_equal(back["t_p"].to_numpy(), table["t_p"].to_numpy())  # CSV at full precision
    assert paths[1].read_text() == markdown(shown)
    with pytest.raises(ValueError, match="columns"):
        format_table(table, ["nope"])


def test_cluster_cube_is_the_pivot_table_of_each_cluster():
    """The cube is, cluster by cluster, ``pivot_table(index=inner keys, columns=seed, aggfunc='first',
    dropna=False)`` padded with NaN: checked against pandas on an unbalanced design with shuffled
    rows, with one inner key (the layout clusters) and with two (clusters by environment, whose
    landmarks x miss rates then include a combination no run has)."""
    from fastslam_lite.analysis.inference import _cluster_cube, _paired_wide

    rng = np.random.default_rng(11)
    df = _layout_frame(rng, np.exp(rng.normal(0.05, 0.05, size=6)), seeds=3, seed_sd=0.05)
    df = df.drop(df.index[(df.environment == "e0") & (df.landmarks == 25) & (df.miss_rate == 0.5)])
    df = df.drop(df.index[(df.environment == "e1") & (df.landmarks == 50) & (df.seed == 2)])
    df = df.sample(frac=1.0, random_state=3).reset_index(drop=True)
    runs = _paired_wide(df, "counter", "original", "last_lap_error", "seed").sample(frac=1.0, random_state=4)
    for cluster in (["environment", "landmarks"], ["environment"]):
        inner = [k for k in ("environment", "landmarks", "miss_rate") if k not in cluster]
        ref, met, n_seeds = _cluster_cube(runs, cluster)
        parts = list(runs.reset_index().groupby(cluster, sort=True))
        assert ref.shape[0] == len(parts) and list(n_seeds) == [part["seed"].nunique() for _, part in parts]
        for g, (_, part) in enumerate(parts):
            for cube, column in ((ref, "reference"), (met, "method")):
                wide = part.pivot_table(index=inner, columns="seed", values=column, aggfunc="first",
                                        dropna=False).to_numpy(dtype=float)
                assert np.array_equal(cube[g, :wide.shape[0], :wide.shape[1]], wide, equal_nan=True)
                assert np.isnan(cube[g, wide.shape[0]:]).all() and np.isnan(cube[g, :, wide.shape[1]:]).all()
    # Two inner keys: environment e0 lacks (25, 0.5), which stays a NaN row of its cube.
    ref, _, _ = _cluster_cube(runs, ["environment"])
    assert np.isnan(ref[0]).all(axis=1).sum() == 1


def test_cube_statistics_of_a_balanced_cube_equal_the_nan_aware_ones():
    """Without padding the statistics take numpy's plain mean and median: the same doubles as
    nanmean and nanmedian, for odd and even numbers of configurations, ties included."""
    import warnings

    from fastslam_lite.analysis.inference import _cube_statistics

    rng = np.random.default_rng(12)
    for shape in [(50, 6, 1, 10), (50, 12, 3, 10), (40, 6, 2, 3), (40, 7, 1, 5), (30, 3, 3, 1), (6, 4, 5)]:
        ref = rng.lognormal(size=shape)
        met = ref * np.round(rng.lognormal(0.0, 0.1, size=shape), 1)  # rounded: ties among the ratios
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ratio = np.nanmean(met, axis=-1) / np.nanmean(ref, axis=-1)
            flat = ratio.reshape(ratio.shape[:-2] + (-1,))
            gm, med = np.exp(np.nanmean(np.log(flat), axis=-1)), np.nanmedian(flat, axis=-1)
        got = _cube_statistics(ref, met)
        assert np.array_equal(got[0], gm) and np.array_equal(got[1], med), shape
        padded = ref.copy()
        padded[..., 0, -1] = np.nan  # one padded slot: the NaN-aware path, which leaves it out
        assert np.all(np.isfinite(_cube_statistics(padded, met)[1]))
