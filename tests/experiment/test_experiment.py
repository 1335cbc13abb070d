"""Whole runs: exactness without noise, accuracy against dead reckoning, common random numbers,
the negative-information invariants, misses, determinism and batching."""

import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from fastslam_lite.analysis.metrics import headline
from fastslam_lite.experiment import records
from fastslam_lite.experiment.config import ExperimentConfig, load_world
from fastslam_lite.experiment.draws import draw_misses, seed_streams
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.slam.filter import RESAMPLE_BLOCK, run_batch
from fastslam_lite.model.environments import make_world
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.model.vehicle import VehicleParams, motion_model, simulate_truth
from fastslam_lite.model.world import World

POSE_COLS = ["x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean"]


@pytest.fixture(scope="module")
def default_runs():
    """Environment 5, 50 landmarks, p = 0.25, 3 seeds, all four variants."""
    return run_configuration(ExperimentConfig(seeds=3))


def test_zero_motion_noise_gives_the_exact_truth():
    # Odometry and prediction noise off (sensor noise on): every particle drives the true path.
    still = VehicleParams(sigma_speed=0.0, sigma_steer=0.0)
    df = run_configuration(ExperimentConfig(seeds=1, first_seed=4, particles=20), vehicle=still)
    assert df["position_error"].max() < 1e-9
    assert df["heading_error"].abs().max() < 1e-9


def _dead_reckoning_error(seed, world, laps=3):
    """Dead reckoning on the run's odometry, integrated step by step here (independent of the filter)."""
    veh, sen = VehicleParams(), SensorParams()
    truth = simulate_truth(world, laps, veh)
    # The protocol's stream layout: SeedSequence(seed) -> world -> odometry.
    odo_ss = np.random.SeedSequence(seed).spawn(2)[0].spawn(3)[0]
    noise = np.random.default_rng(odo_ss).standard_normal((truth.n_steps, 2))
    odo = truth.controls + noise * [veh.sigma_speed, veh.sigma_steer]
    pose = truth.poses[0].copy()
    errors = []
    for k in range(1, truth.n_steps + 1):
        pose = motion_model(pose, odo[k - 1, 0], odo[k - 1, 1], veh.dt, veh.wheelbase)
        if k % sen.every == 0:
            errors.append(math.hypot(*(pose[:2] - truth.poses[k, :2])))
    return float(np.mean(errors))


def test_fastslam_beats_dead_reckoning_clearly():
    # Bailey's odometry noise is drawn per 25 ms control step, so dead reckoning drifts slowly: over
    # 3 laps its mean error is only ~1 m. Over 8 laps (env 5, 50 landmarks, no misses, 10 seeds) we
    # measured FastSLAM / dead-reckoning run-mean error ratios of 0.14-0.86, mean 0.38 (0.17-0.68
    # with an earlier layout of the prediction draws); with the weight factor removed (a broken
    # weighting step) they were 1.04-2.14, mean 1.64. The bounds below sit between the two.
    laps = 8
    cfg = ExperimentConfig(seeds=10, variants=("original-nomiss",), miss_rate=0.0, laps=laps)
    df = run_configuration(cfg)
    slam = df.groupby("seed")["position_error"].mean()
    world = make_world("5", 50)
    dr = pd.Series({s: _dead_reckoning_error(s, world, laps) for s in range(10)})
    ratio = slam / dr
    print("FastSLAM / dead-reckoning run-mean error per seed:", ratio.round(3).to_dict())
    assert (ratio < 1.0).all(), ratio
    assert ratio.mean() < 0.55, ratio.mean()


def test_no_nan_in_a_ten_lap_run():
    df = run_configuration(ExperimentConfig(seeds=1, first_seed=3, particles=50, laps=10, miss_rate=0.5))
    numeric = df.select_dtypes("number")
    assert not numeric.drop(columns=["map_rmse", "nees"]).isna().any().any()
    # map_rmse is undefined (NaN) exactly while the best particle's map is empty.
    assert not df.loc[df["step"] > 400, "map_rmse"].isna().any()
    # NEES is undefined only where the weights sit on too few particles (a singular cloud
    # covariance needs fewer than 4 particles of non-zero weight, so Neff < 4).
    assert (df.loc[df["nees"].isna(), "neff"] < 4).all()
    assert np.isfinite(numeric.drop(columns=["map_rmse", "nees"]).to_numpy()).all()
    assert df["heading_est"].between(-math.pi, math.pi).all()


def test_counter_is_bit_identical_to_original_until_its_first_prune(default_runs):
    df = default_runs
    cols = [c for c in df.columns if c not in ("variant", "pruned", "pruned_streak", "map_size", "missed", "map_rmse")]
    checked = 0
    for seed, g in df.groupby("seed"):
        orig = g[g.variant == "original"].drop(columns="variant").reset_index(drop=True)
        cnt = g[g.variant == "counter"].drop(columns="variant").reset_index(drop=True)
        first = int(np.argmax(cnt["pruned"].to_numpy() > 0))
        assert cnt["pruned"].iloc[first] > 0, "the counter should prune at p = 0.25"
        assert first > 0
        pd.testing.assert_frame_equal(orig.loc[: first - 1], cnt.loc[: first - 1], check_exact=True)
        # At the first prune the estimate is unchanged (pruning moves no weight).
        pd.testing.assert_frame_equal(orig.loc[[first], cols], cnt.loc[[first], cols], check_exact=True)
        assert not orig.loc[first:].equals(cnt.loc[first:])
        checked += 1
    assert checked == 3


def test_counter_that_never_prunes_is_identical_over_the_whole_run():
    cfg = ExperimentConfig(seeds=1, first_seed=1, variants=("original", "counter"), counter_threshold=1e-9)
    df = run_configuration(cfg)
    a = df[df.variant == "original"].drop(columns="variant").reset_index(drop=True)
    b = df[df.variant == "counter"].drop(columns="variant").reset_index(drop=True)
    assert b["pruned"].sum() == 0
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_variants_share_the_world(default_runs):
    df = default_runs
    world_cols = ["x_true", "y_true", "heading_true", "lap", "step"]
    for _, g in df.groupby("seed"):
        ref = g[g.variant == "original"][world_cols].reset_index(drop=True)
        for v in ("counter", "ellipse", "original-nomiss"):
            pd.testing.assert_frame_equal(ref, g[g.variant == v][world_cols].reset_index(drop=True))
        # original and the methods see the same misses; original-nomiss none.
        d = g.groupby("variant")["dropped"].sum()
        assert d["original"] == d["counter"] == d["ellipse"] > 0 and d["original-nomiss"] == 0


def test_lap_one_never_misses_and_later_laps_do(default_runs):
    df = default_runs
    assert df.loc[df.lap == 1, "dropped"].sum() == 0
    assert df.loc[(df.lap > 1) & (df.variant == "original"), "dropped"].sum() > 0


@pytest.mark.parametrize("model", ["per-pass", "per-observation"])
def test_realised_miss_share_is_close_to_p_and_nested(model):
    obs_lap = np.repeat([1, 2, 3], 200)
    M = 400
    masks = {p: draw_misses(np.random.default_rng(12), model, p, obs_lap, M) for p in (0.1, 0.25, 0.5)}
    for p, mask in masks.items():
        assert not mask[obs_lap == 1].any()
        later = mask[obs_lap > 1]
        if model == "per-pass":
            # Constant within a lap: a landmark is dropped for the whole pass or not at all.
            for lap in (2, 3):
                block = mask[obs_lap == lap]
                assert np.all(block == block[:1])
            units = M * 2
            share = later[[0, 200]].mean()
        else:
            units = later.size
            share = later.mean()
        # 4-sigma binomial band.
        assert abs(share - p) < 4 * math.sqrt(p * (1 - p) / units), (p, share)
    assert np.all(masks[0.1] <= masks[0.25]) and np.all(masks[0.25] <= masks[0.5])


def test_misses_of_a_landmark_do_not_depend_on_other_landmarks():
    obs_lap = np.repeat([1, 2, 3], 50)
    a = draw_misses(np.random.default_rng(3), "per-pass", 0.3, obs_lap, 10)
    b = draw_misses(np.random.default_rng(3), "per-pass", 0.3, obs_lap, 25)
    np.testing.assert_array_equal(a, b[:, :10])


def test_no_random_draw_depends_on_the_map():
    # The kernel draws from the seed's Generators itself; what it consumed shows in their states
    # after the run.  Two policies with very different maps must consume the same prediction noise
    # (2 N normals per control step) and, from each row's resampling stream, N uniforms per
    # resampling, drawn ahead in blocks of RESAMPLE_BLOCK resamplings (a block at the start, the next
    # before the first step after a block is used up): a fresh stream advanced by exactly that many
    # draws is in the same state.
    load_world(ExperimentConfig())  # the layout's own draws (cached) are not the run's

    def draws(variant, threshold):
        seen = {}

        def engine(inp, motion, resample, *args, **kwargs):
            seen["motion"], seen["resample"] = motion, resample
            return run_batch(inp, motion, resample, *args, **kwargs)

        df = run_configuration(ExperimentConfig(seeds=1, first_seed=2, variants=(variant,), counter_threshold=threshold,
                                                particles=30), engine=engine)
        return df, seen

    orig, used_orig = draws("original", 1.0)
    # A counter that prunes at every miss: very different maps.
    cnt, used_cnt = draws("counter", 1e6)
    assert cnt["map_size"].iloc[-1] < orig["map_size"].iloc[-1]
    streams = seed_streams(2)
    motion = np.random.default_rng(streams["motion"])
    motion.standard_normal(2 * 30 * int(orig["step"].max()))
    for used, df in ((used_orig, orig), (used_cnt, cnt)):
        assert used["motion"][0].bit_generator.state == motion.bit_generator.state
        resample = np.random.default_rng(streams["resample"])
        blocks, taken = 0, RESAMPLE_BLOCK
        for resampled in df["resampled"]:
            if taken == RESAMPLE_BLOCK:
                blocks, taken = blocks + 1, 0
            taken += bool(resampled)
        assert blocks >= 2  # the run must use up a block
        resample.random(30 * RESAMPLE_BLOCK * blocks)
        assert used["resample"][0].bit_generator.state == resample.bit_generator.state


def test_extra_landmarks_far_away_change_nothing(tmp_path):
    base = make_world("2", 25)
    far = np.c_[np.full(10, 700.0), np.linspace(0, 90, 10)]
    w1 = tmp_path / "a.csv"
    w2 = tmp_path / "b.csv"
    World(base.waypoints, base.landmarks).to_csv(w1)
    World(base.waypoints, np.vstack([base.landmarks, far])).to_csv(w2)
    r1 = run_configuration(ExperimentConfig(map_path=str(w1), seeds=1, first_seed=5, particles=30))
    r2 = run_configuration(ExperimentConfig(map_path=str(w2), seeds=1, first_seed=5, particles=30))
    cols = POSE_COLS + ["position_error", "map_size", "pruned", "neff"]
    pd.testing.assert_frame_equal(r1[cols], r2[cols], check_exact=True)


def test_batched_run_equals_one_run_at_a_time():
    cfg = ExperimentConfig(seeds=2, particles=40)
    batched = run_configuration(cfg)
    for seed in cfg.seed_list:
        for v in cfg.variants:
            single = run_configuration(ExperimentConfig(seeds=1, first_seed=seed, variants=(v,), particles=40))
            part = batched[(batched.seed == seed) & (batched.variant == v)].reset_index(drop=True)
            pd.testing.assert_frame_equal(part, single, check_exact=True)


@pytest.mark.slow
def test_same_seed_is_bit_identical_in_two_processes(tmp_path):
    outs = []
    for i in range(2):
        out = tmp_path / f"r{i}.parquet"
        cmd = [sys.executable, "-m", "fastslam_lite.cli", "run", "--environment", "3", "--landmarks", "25",
               "--miss-rate", "0.5", "--seed", "11", "--particles", "30", "--out", str(out)]
        subprocess.run(cmd, check=True, capture_output=True)
        outs.append(pd.read_parquet(out))
    pd.testing.assert_frame_equal(outs[0], outs[1], check_exact=True)
    other = run_configuration(ExperimentConfig(environment="3", landmarks=25, miss_rate=0.5, seeds=1, first_seed=12,
                                               particles=30))
    assert not np.array_equal(outs[0]["x_est"].to_numpy(), other["x_est"].to_numpy())


def test_parquet_carries_schema_and_provenance(tmp_path, default_runs):
    path = records.write_parquet(default_runs, tmp_path / "run.parquet")
    df, meta = records.read_run(path)
    assert set(records.SCHEMA) <= set(df.columns)
    assert len(df) == len(default_runs) and df["variant"].nunique() == 4
    assert meta["config"]["seeds"] == 3 and meta["config"]["first_seed"] == 0 and meta["config"]["miss_rate"] == 0.25
    assert meta["package_version"] and len(meta["code_hash"]) == 16 and meta["lock_sha256"]
    assert "git_commit" in meta and "git_dirty" in meta
    assert not list(tmp_path.glob(".*tmp*"))


def test_headline_metric_is_the_last_lap_mean(default_runs):
    h = headline(default_runs)
    g = default_runs[(default_runs.seed == 1) & (default_runs.variant == "ellipse")]
    direct = g.loc[g.lap == 3, "position_error"].mean()
    row = h[(h.seed == 1) & (h.variant == "ellipse")]
    assert row["last_lap_error"].item() == pytest.approx(direct, rel=1e-12)
    assert row["pruned"].item() == g["pruned"].sum()
    assert len(h) == 12


