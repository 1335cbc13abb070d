"""The sensor's detection probability Pd and clutter (issue 13, known association).

Statistics of the draws (Poisson counts, uniform-in-area positions, Pd within a binomial band), their
nesting across Pd and lambda and their common random numbers, what known association makes of a
false detection, the neutral setting's identity, and the refusal of bad values.
"""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from fastslam_lite.cli import main
from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment import records
from fastslam_lite.experiment.config import (
    ALL_VARIANTS,
    ExperimentConfig,
    check_memory,
    estimate_memory,
    load_world,
)
from fastslam_lite.experiment.draws import (
    CLUTTER_POOL,
    count_false_detections,
    _clutter_counts,
    draw_clutter,
    draw_detections,
    seed_streams,
)
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.sensor import SensorParams

#: A sensor without noise, to test the geometry of the clutter positions alone.
EXACT = SensorParams(sigma_range=1e-12, sigma_bearing=1e-12)
SCANS = 20_000
#: The columns that describe the world rather than the filter.
WORLD = ["seed", "step", "lap", "x_true", "y_true", "heading_true", "dropped", "clutter"]


# --------------------------------------------------------------------------- streams


def test_the_new_world_streams_leave_the_first_three_unchanged():
    for seed in (0, 7, 123):
        world = np.random.SeedSequence(seed).spawn(2)[0]
        three = world.spawn(3)
        five = np.random.SeedSequence(seed).spawn(2)[0].spawn(5)
        for a, b in zip(three, five[:3]):
            assert a.spawn_key == b.spawn_key
            np.testing.assert_array_equal(a.generate_state(8), b.generate_state(8))
        st = seed_streams(seed)
        for name, old in zip(("odometry", "sensor", "misses"), three):
            np.testing.assert_array_equal(st[name].generate_state(8), old.generate_state(8))
        motion, resample = np.random.SeedSequence(seed).spawn(2)[1].spawn(2)
        for name, old in (("motion", motion), ("resample", resample)):
            np.testing.assert_array_equal(st[name].generate_state(8), old.generate_state(8))
        # The new streams (detection, clutter, change; the references') are new: distinct from each
        # other and from the old ones.
        states = {tuple(st[k].generate_state(4)) for k in st}
        assert len(states) == len(st) == 9


# --------------------------------------------------------------------------- clutter statistics


@pytest.mark.parametrize("rate", [0.5, 3.0])
def test_clutter_counts_have_poisson_mean_and_variance(rate):
    c = draw_clutter(np.random.default_rng(41), rate, SCANS, EXACT)
    counts = c.counts
    mean, var = counts.mean(), counts.var(ddof=1)
    # z-tests at 4 sigma: Var(mean) = lambda / n; Var(s^2) ~ (mu4 - sigma^4) / n = (lambda + 2 lambda^2) / n.
    z_mean = (mean - rate) / math.sqrt(rate / SCANS)
    z_var = (var - rate) / math.sqrt((rate + 2 * rate ** 2) / SCANS)
    print(f"lambda = {rate}: realised mean {mean:.4f} (z = {z_mean:+.2f}), variance {var:.4f} (z = {z_var:+.2f}) "
          f"over {SCANS} scans")
    assert abs(z_mean) < 4 and abs(z_var) < 4
    # The whole distribution, not only two moments: chi^2 on the counts 0..k_max-1 and a tail bin.
    k_max = int(stats.poisson.ppf(0.999, rate))
    observed = np.bincount(np.minimum(counts, k_max), minlength=k_max + 1)
    expected = SCANS * np.r_[stats.poisson.pmf(np.arange(k_max), rate), stats.poisson.sf(k_max - 1, rate)]
    p = stats.chisquare(observed, expected).pvalue
    print(f"lambda = {rate}: chi^2 of the count distribution p = {p:.3f}")
    assert p > 1e-4
    assert len(c.scan) == counts.sum() and np.all(np.diff(c.scan) >= 0)
    np.testing.assert_array_equal(np.bincount(c.scan, minlength=SCANS), counts)


def test_no_clutter_is_scipys_inverse_cdf_at_rate_zero_and_consumes_the_same_stream():
    # Rate 0 takes a short cut (no import of scipy.stats): the counts must be scipy's inverse CDF
    # all the same, uniforms at 0 and a hair below 1 included, and the pool is still drawn.
    u = np.r_[0.0, np.nextafter(1.0, 0.0), np.random.default_rng(2).random(1000)]
    np.testing.assert_array_equal(_clutter_counts(u, 0.0), np.maximum(stats.poisson.ppf(u, 0.0), 0))
    none, some = draw_clutter(np.random.default_rng(9), 0.0, 50, EXACT), draw_clutter(np.random.default_rng(9),
                                                                                     0.5, 50, EXACT)
    assert not none.counts.any() and len(none.scan) == len(none.z) == 0 and some.counts.any()
    after = [np.random.default_rng(9) for _ in range(2)]
    draw_clutter(after[0], 0.0, 50, EXACT), draw_clutter(after[1], 0.5, 50, EXACT)
    assert after[0].random() == after[1].random()


@pytest.mark.parametrize("sensor", [EXACT, SensorParams(max_range=8.0, fov_half_angle=math.radians(60),
                                                        sigma_range=1e-12, sigma_bearing=1e-12)],
                         ids=["half-disc", "8m-60deg"])
def test_clutter_is_uniform_in_area_over_the_field_of_view(sensor):
    c = draw_clutter(np.random.default_rng(5), 5.0, SCANS, sensor)
    r, b = c.z[:, 0], c.z[:, 1]
    r_max, alpha = sensor.max_range, sensor.fov_half_angle
    assert np.all(r <= r_max + 1e-9) and np.all(np.abs(b) <= alpha + 1e-9)
    # Uniform in area: r^2 is uniform on [0, r_max^2]; equal-width r^2 bins hold equal counts.
    bins = 20
    n_r2 = np.histogram(r ** 2, bins=bins, range=(0.0, r_max ** 2))[0]
    n_b = np.histogram(b, bins=bins, range=(-alpha, alpha))[0]
    p_r2, p_b = stats.chisquare(n_r2).pvalue, stats.chisquare(n_b).pvalue
    print(f"{len(r)} false detections: chi^2 on r^2 p = {p_r2:.3f}, on bearing p = {p_b:.3f}")
    assert p_r2 > 1e-4 and p_b > 1e-4
    # Uniform in range instead (a plausible bug) would put half the points inside r_max / 2, not a quarter.
    assert abs((r < r_max / 2).mean() - 0.25) < 0.01


def test_clutter_has_the_sensors_noise_with_the_bearing_wrapped():
    # Same stream, with and without noise: the difference is sigma times the pool's standard normals.
    full_disc = dict(fov_half_angle=math.pi)
    clean = draw_clutter(np.random.default_rng(9), 4.0, 5000, SensorParams(sigma_range=1e-12, sigma_bearing=1e-12,
                                                                            **full_disc))
    noisy_sensor = SensorParams(sigma_range=0.1, sigma_bearing=math.radians(1.0), **full_disc)
    noisy = draw_clutter(np.random.default_rng(9), 4.0, 5000, noisy_sensor)
    np.testing.assert_array_equal(clean.counts, noisy.counts)
    d_r = (noisy.z[:, 0] - clean.z[:, 0]) / noisy_sensor.sigma_range
    d_b = np.angle(np.exp(1j * (noisy.z[:, 1] - clean.z[:, 1]))) / noisy_sensor.sigma_bearing
    n = len(d_r)
    for d in (d_r, d_b):
        assert abs(d.mean()) < 4 / math.sqrt(n) and abs(d.std() - 1) < 4 / math.sqrt(2 * n)
    assert np.all(noisy.z[:, 1] >= -math.pi) and np.all(noisy.z[:, 1] < math.pi)
    # The full disc reaches the +-pi seam, so some bearings were wrapped.
    assert np.any(np.abs(clean.z[:, 1]) > math.pi - 0.02)


def test_zero_clutter_rate_draws_no_detection_and_a_huge_rate_is_refused():
    c = draw_clutter(np.random.default_rng(0), 0.0, 1000, SensorParams())
    assert c.counts.sum() == 0 and c.z.shape == (0, 2)
    with pytest.raises(ConfigError, match=f"clutter_rate: .*more than the {CLUTTER_POOL} drawn per scan"):
        draw_clutter(np.random.default_rng(0), 200.0, 10, SensorParams())


# --------------------------------------------------------------------------- detection probability


def test_detection_probability_is_realised_within_a_binomial_band():
    J, M, pd_ = 3000, 60, 0.8
    det = draw_detections(np.random.default_rng(3), pd_, J, M)
    assert det.shape == (J, M)
    n, k = det.size, int(det.sum())
    share = k / n
    band = 4 * math.sqrt(pd_ * (1 - pd_) / n)
    p = stats.binomtest(k, n, pd_).pvalue
    print(f"Pd = {pd_}: realised {share:.4f} over {n} draws (4-sigma band +-{band:.4f}; binomial test p = {p:.3f})")
    assert abs(share - pd_) < band
    assert draw_detections(np.random.default_rng(3), 1.0, J, M).all()


def test_sensor_dropouts_in_a_run_match_pd():
    # original-nomiss has no injected misses: every true landmark in view it does not observe is a
    # sensor dropout, so dropped / (observed + dropped) estimates 1 - Pd.
    pd_ = 0.8
    df = run_configuration(ExperimentConfig(seeds=3, particles=5, variants=("original-nomiss",),
                                            detection_probability=pd_))
    dropped, in_view = int(df["dropped"].sum()), int((df["dropped"] + df["observed"]).sum())
    share = dropped / in_view
    band = 4 * math.sqrt(pd_ * (1 - pd_) / in_view)
    print(f"run with Pd = {pd_}: {in_view} landmark-steps in view, dropout share {share:.4f} "
          f"(expected {1 - pd_}, 4-sigma band +-{band:.4f})")
    assert abs(share - (1 - pd_)) < band
    # Every lap, lap 1 included.
    assert (df.groupby("lap")["dropped"].sum() > 0).all()


# --------------------------------------------------------------------------- nesting and CRN


def test_detections_are_nested_across_pd_and_landmark_major():
    lo = draw_detections(np.random.default_rng(8), 0.7, 500, 30)
    hi = draw_detections(np.random.default_rng(8), 0.9, 500, 30)
    assert np.all(lo <= hi) and (hi & ~lo).any()
    more = draw_detections(np.random.default_rng(8), 0.7, 500, 45)
    np.testing.assert_array_equal(lo, more[:, :30])


def test_clutter_is_nested_across_the_rate():
    sensor = SensorParams()
    low = draw_clutter(np.random.default_rng(12), 0.3, 4000, sensor)
    high = draw_clutter(np.random.default_rng(12), 1.2, 4000, sensor)
    assert np.all(low.counts <= high.counts) and (low.counts < high.counts).any()
    # A scan's detections at the lower rate are the first ones of the same scan at the higher rate.
    start_low = np.r_[0, np.cumsum(low.counts)]
    start_high = np.r_[0, np.cumsum(high.counts)]
    for j in np.flatnonzero(low.counts):
        np.testing.assert_array_equal(low.z[start_low[j]:start_low[j + 1]],
                                      high.z[start_high[j]:start_high[j] + low.counts[j]])


def test_nesting_holds_in_runs():
    def run(**kw):
        df = run_configuration(ExperimentConfig(seeds=1, first_seed=4, particles=5, variants=("original-nomiss",), **kw))
        return df.set_index("step")
    a, b = run(detection_probability=0.9), run(detection_probability=0.8)
    assert np.all(a["dropped"] <= b["dropped"]) and a["dropped"].sum() < b["dropped"].sum()
    c, d = run(clutter_rate=0.2), run(clutter_rate=0.6)
    assert np.all(c["clutter"] <= d["clutter"]) and c["clutter"].sum() < d["clutter"].sum()


@pytest.fixture(scope="module")
def cluttered():
    """Environment 5, 50 landmarks, Pd = 0.85, lambda = 0.5, two seeds, the four variants."""
    config = ExperimentConfig(seeds=2, particles=20, detection_probability=0.85, clutter_rate=0.5)
    df, result = run_configuration(config, return_result=True)
    return config, df, result


def test_every_variant_of_a_seed_sees_the_same_clutter_and_dropouts(cluttered):
    config, df, _ = cluttered
    for seed, g in df.groupby("seed"):
        ref = g[g.variant == "original"][WORLD].reset_index(drop=True)
        assert ref["clutter"].sum() > 0
        for v in ("counter", "ellipse"):
            pd.testing.assert_frame_equal(ref, g[g.variant == v][WORLD].reset_index(drop=True), check_exact=True)
        # original-nomiss: the same clutter and the sensor's own dropouts, without the injected misses.
        nomiss = g[g.variant == "original-nomiss"].reset_index(drop=True)
        np.testing.assert_array_equal(nomiss["clutter"], ref["clutter"])
        assert np.all(nomiss["dropped"] <= ref["dropped"]) and nomiss["dropped"].sum() > 0
    # Without injected misses every variant drops exactly the sensor's dropouts.
    no_p = run_configuration(ExperimentConfig(seeds=1, particles=5, miss_rate=0.0, detection_probability=0.85,
                                              clutter_rate=0.5))
    cols = ["step", "dropped", "clutter"]
    ref = no_p[no_p.variant == "original"][cols].reset_index(drop=True)
    for v in config.variants:
        pd.testing.assert_frame_equal(ref, no_p[no_p.variant == v][cols].reset_index(drop=True), check_exact=True)
    # The seeds differ, and a seed's draws do not depend on the batch it runs in.
    a, b = (df[(df.seed == s) & (df.variant == "original")]["clutter"].to_numpy() for s in (0, 1))
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(no_p[no_p.variant == "original"]["clutter"], a)


def test_batched_run_with_clutter_equals_one_seed_at_a_time(cluttered):
    # The batch has as many clutter ids as its busiest seed; a seed's unused ids change nothing.
    config, df, result = cluttered
    for seed in config.seed_list:
        single = run_configuration(ExperimentConfig(seeds=1, first_seed=seed, particles=20, detection_probability=0.85,
                                                    clutter_rate=0.5))
        pd.testing.assert_frame_equal(df[df.seed == seed].reset_index(drop=True), single, check_exact=True)


# --------------------------------------------------------------------------- known association


def test_a_false_detection_becomes_a_landmark_of_its_own(cluttered):
    config, df, result = cluttered
    M = 50
    totals = df[df.variant == "original"].groupby("seed")["clutter"].sum()
    C = int(totals.max())
    assert result.final.exists.shape[2] == M + C
    assert count_false_detections(config, load_world(config)) == C
    assert set(df["landmarks"]) == {M}
    # original never prunes: its map grows by exactly the clutter seen so far, against the same run
    # without clutter (the true detections are the same draws).
    clean = run_configuration(ExperimentConfig(seeds=2, particles=20, detection_probability=0.85))
    for seed in config.seed_list:
        for v in ("original", "original-nomiss"):
            with_c = df[(df.seed == seed) & (df.variant == v)].reset_index(drop=True)
            without = clean[(clean.seed == seed) & (clean.variant == v)].reset_index(drop=True)
            np.testing.assert_array_equal(with_c["map_size"] - without["map_size"], with_c["clutter"].cumsum())
            # A created landmark has no weight factor and a false one is never observed again, so
            # the estimate and the true map's error are those of the run without clutter.
            same = ["x_est", "y_est", "heading_est", "x_mean", "y_mean", "neff", "resampled", "map_rmse", "updates"]
            pd.testing.assert_frame_equal(with_c[same], without[same], check_exact=True)
            np.testing.assert_array_equal(with_c["observed"] - without["observed"], with_c["clutter"])
    # The counter removes them: a false landmark is missed whenever it is in view again, so every one
    # of laps 1 and 2 is pruned at the latest on the next lap's pass. In lap 3 some that leave the
    # view within two scans (near its sides) are missed fewer than the two times that seen/missed < 1
    # needs (measured: 71 % of lap 3's false landmarks pruned, seed 0).
    b_counter = list(config.variants).index("counter")  # the first seed's row
    first = df[(df.seed == 0) & (df.variant == "counter")]
    lap_of_id = np.repeat(first["lap"].to_numpy(), first["clutter"].to_numpy())
    clutter_pruned = result.pruned_ids[b_counter, M:M + int(totals[0])] > 0
    assert clutter_pruned[lap_of_id < 3].all() and clutter_pruned[lap_of_id == 3].mean() > 0.5
    last = df[df.step == df.step.max()].set_index(["seed", "variant"])["map_size"]
    assert (last.xs("counter", level="variant") < last.xs("original", level="variant") - 0.5 * totals).all()


def test_counter_equals_original_until_its_first_prune_with_clutter(cluttered):
    _, df, _ = cluttered
    for seed, g in df.groupby("seed"):
        orig = g[g.variant == "original"].drop(columns="variant").reset_index(drop=True)
        cnt = g[g.variant == "counter"].drop(columns="variant").reset_index(drop=True)
        first = int(np.argmax(cnt["pruned"].to_numpy() > 0))
        assert cnt["pruned"].iloc[first] > 0 and first > 0
        pd.testing.assert_frame_equal(orig.loc[: first - 1], cnt.loc[: first - 1], check_exact=True)
        assert not orig.loc[first:].equals(cnt.loc[first:])


def test_memory_estimate_counts_the_false_detection_ids():
    config = ExperimentConfig(seeds=1, clutter_rate=0.5)
    assert estimate_memory(config, 50, n_false=300) == 350 / 50 * estimate_memory(config, 50)
    with pytest.raises(ConfigError, match=r"particles: .*50 landmarks \+ 10000000 false detections.*clutter_rate"):
        check_memory(config, 50, n_false=10_000_000)
    assert count_false_detections(ExperimentConfig(seeds=1), load_world(config)) == 0


# --------------------------------------------------------------------------- the neutral setting


def test_defaults_equal_the_neutral_values_set_explicitly():
    base = dict(environment="3", landmarks=75, miss_rate=0.5, seeds=2, first_seed=2, particles=25,
                variants=ALL_VARIANTS, miss_model="per-observation")
    implicit = run_configuration(ExperimentConfig(**base))
    explicit = run_configuration(ExperimentConfig(**base, detection_probability=1.0, clutter_rate=0.0))
    pd.testing.assert_frame_equal(implicit, explicit, check_exact=True)
    assert implicit.attrs["config"] == explicit.attrs["config"]
    assert implicit["clutter"].sum() == 0
    # Lap 1 drops nothing without a sensor Pd below 1, and original-nomiss never drops.
    assert implicit.loc[implicit.lap == 1, "dropped"].sum() == 0
    assert implicit.loc[implicit.variant == "original-nomiss", "dropped"].sum() == 0


def test_the_parameters_reach_the_metadata_and_the_sweeps_mapping(tmp_path):
    config = ExperimentConfig(seeds=1, particles=5, variants=("original",), laps=2, detection_probability=0.9,
                              clutter_rate=0.25)
    assert config.to_dict()["detection_probability"] == 0.9 and config.to_dict()["clutter_rate"] == 0.25
    path = records.write_parquet(run_configuration(config), tmp_path / "r.parquet")
    meta = records.read_metadata(path)["config"]
    assert meta["detection_probability"] == 0.9 and meta["clutter_rate"] == 0.25
    params = {"environment": "5", "landmarks": 50, "miss_rate": 0.25, "seeds": 1, "first_seed": 0, "particles": 5,
              "variants": ["original"], "counter_threshold": 1.0, "ellipse_factor": 2.0, "ellipse_threshold": 0.5,
              "miss_model": "per-pass", "laps": 2, "map_path": None}
    assert ExperimentConfig.from_parameters({**params, "detection_probability": 0.9, "clutter_rate": 0.25}) == config
    # A notebook copied before the parameters existed builds the defaults.
    old = ExperimentConfig.from_parameters(params)
    assert old.detection_probability == 1.0 and old.clutter_rate == 0.0


# --------------------------------------------------------------------------- bad input


BAD = [
    ({"detection_probability": 0.0}, "detection_probability: must be > 0.0"),
    ({"detection_probability": 1.5}, "detection_probability: must be <= 1.0"),
    ({"detection_probability": math.nan}, "detection_probability: must be finite"),
    ({"detection_probability": "0.9"}, "detection_probability: must be a number"),
    ({"clutter_rate": -1.0}, "clutter_rate: must be >= 0.0"),
    ({"clutter_rate": math.inf}, "clutter_rate: must be finite"),
    ({"clutter_rate": math.nan}, "clutter_rate: must be finite"),
]


@pytest.mark.parametrize("kw, message", BAD)
def test_bad_sensor_values_are_refused_by_name(kw, message):
    with pytest.raises(ConfigError, match=message):
        ExperimentConfig(**kw)


CLI_BASE = ["run", "--particles", "5", "--laps", "2"]


@pytest.mark.parametrize("extra, name", [
    (["--detection-probability", "0"], "detection_probability"),
    (["--detection-probability", "1.5"], "detection_probability"),
    (["--detection-probability", "nan"], "detection_probability"),
    (["--clutter-rate", "-1"], "clutter_rate"),
    (["--clutter-rate", "inf"], "clutter_rate"),
    (["--clutter-rate", "1000"], "clutter_rate"),
])
def test_the_cli_refuses_bad_sensor_values_with_exit_2_and_writes_nothing(tmp_path, capsys, extra, name):
    out = tmp_path / "r.parquet"
    assert main(CLI_BASE + extra + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert name in err and "error" in err
    assert not list(tmp_path.iterdir())


def test_the_cli_runs_with_pd_and_clutter(tmp_path, capsys):
    out = tmp_path / "r.parquet"
    assert main(CLI_BASE + ["--variants", "original,counter", "--detection-probability", "0.9",
                            "--clutter-rate", "0.5", "--out", str(out)]) == 0
    df, meta = records.read_run(out)
    assert df["clutter"].sum() > 0 and meta["config"]["clutter_rate"] == 0.5
    assert meta["config"]["detection_probability"] == 0.9
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--detection-probability" in text and "(default: 1.0)" in text and "(default: 0.0)" in text
