"""The dynamic study's worlds: scenario mechanics, what a relocated landmark does to the filters, the
references, and that association 'both' and the references leave every run as it is alone."""

import dataclasses
import itertools
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as st
from scipy.spatial import cKDTree

from fastslam_lite.analysis.metrics import headline
from fastslam_lite.experiment import draws
from fastslam_lite.experiment.config import ExperimentConfig, estimate_memory, load_world
from fastslam_lite.experiment.draws import seed_data
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.environments import LANDMARK_OFFSETS, MIN_LANDMARK_SPACING, MIN_STEPS_PER_PASS
from fastslam_lite.model.scenarios import RELOCATION_DISTANCE, WorldChange, n_changed
from fastslam_lite.model.sensor import SensorParams, in_view
from fastslam_lite.model.vehicle import VehicleParams, motion_model, simulate_truth
from fastslam_lite.model.world import World
from fastslam_lite.slam.filter import ParticleSet

METHODS = ("original", "counter", "ellipse", "existence")


def _seed_world(scenario, seed=3, environment="3", landmarks=75, severity=None):
    config = ExperimentConfig(environment=environment, landmarks=landmarks, miss_rate=0.0, seeds=1, first_seed=seed,
                              scenario=scenario, severity=severity)
    world = load_world(config)
    sensor = SensorParams()
    truth, obs_step, visible, z_true = draws._visibility(world, config.laps, VehicleParams(), sensor)
    return config, world, truth, obs_step, seed_data(config, seed, world, truth, obs_step, visible, z_true,
                                                     VehicleParams(), sensor)


@pytest.mark.parametrize("scenario", ["vanish", "relocate"])
@pytest.mark.parametrize("seed", [0, 7])
def test_the_right_number_of_landmarks_change_after_lap_1_and_none_before(scenario, seed):
    config, world, truth, obs_step, d = _seed_world(scenario, seed)
    _, _, _, _, static = _seed_world("static", seed)
    lap = truth.lap[obs_step]
    M = world.n_landmarks
    k = n_changed(0.3, M)
    assert abs(k - 0.3 * M) <= 0.5
    assert len(d.change.changed) == len(set(d.change.changed)) == k
    changed = np.zeros(M, dtype=bool)
    changed[d.change.changed] = True
    # Lap 1 is the same world in every scenario of a seed: visibility and measurements.
    assert np.array_equal(d.visible[lap == 1], static.visible[lap == 1])
    assert np.array_equal(d.z[lap == 1], static.z[lap == 1])
    later = lap >= 2
    # The unchanged landmarks stay exactly as they were.
    assert np.array_equal(d.visible[later][:, ~changed], static.visible[later][:, ~changed])
    assert np.array_equal(d.z[later][:, ~changed], static.z[later][:, ~changed])
    if scenario == "vanish":
        assert not d.visible[later][:, changed].any()
        assert np.array_equal(d.change.present, ~changed)
    else:
        # Every moved landmark is seen again after the change, somewhere else.
        assert d.visible[later][:, changed].any(axis=0).all()
        moved = np.hypot(*(d.change.after - world.landmarks).T)
        assert np.all(moved[changed] >= RELOCATION_DISTANCE) and np.all(moved[~changed] == 0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_relocated_landmarks_obey_the_layout_rules(seed):
    config, world, truth, obs_step, d = _seed_world("relocate", seed)
    new = d.change.after[d.change.changed]
    # 1-4 m from the whole true path.
    dist = cKDTree(truth.poses[:, :2]).query(new)[0]
    assert np.all((dist >= LANDMARK_OFFSETS[0]) & (dist <= LANDMARK_OFFSETS[1]))
    # At least the minimum spacing from every other landmark of the world after the change.
    gaps = np.hypot(*(d.change.after[:, None, :] - d.change.after[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(gaps, np.inf)
    assert gaps[d.change.changed].min() >= MIN_LANDMARK_SPACING
    # One contiguous run of at least three observation steps in every lap after the change.
    lap = truth.lap[obs_step]
    view = in_view(truth.poses[obs_step][:, None, :], new[None, :, :], SensorParams())
    for k in range(2, config.laps + 1):
        v = view[lap == k]
        runs = v[0].astype(int) + np.sum(v[1:] & ~v[:-1], axis=0)
        assert np.all(runs == 1) and np.all(v.sum(axis=0) >= MIN_STEPS_PER_PASS)


def test_a_lower_severity_changes_a_subset_of_the_landmarks():
    low = _seed_world("vanish", severity=0.1)[-1].change.changed
    high = _seed_world("vanish", severity=0.5)[-1].change.changed
    assert len(low) == n_changed(0.1, 75) and len(high) == n_changed(0.5, 75)
    assert set(low) <= set(high)


def test_clutter_and_dropout_scenarios_are_the_sensor_parameters():
    """The clutter scenario at rate 0.5 is the static world with clutter_rate 0.5; dropout at 0.8 is
    detection_probability 0.8 (the same draws, so the same numbers)."""
    base = dict(environment="2", landmarks=25, miss_rate=0.0, seeds=1, first_seed=1, particles=20, variants=("original", "counter"))
    pairs = [(ExperimentConfig(**base, scenario="clutter"), ExperimentConfig(**base, clutter_rate=0.5)),
             (ExperimentConfig(**base, scenario="dropout"), ExperimentConfig(**base, detection_probability=0.8))]
    for scenario, sensor in pairs:
        a, b = run_configuration(scenario), run_configuration(sensor)
        assert b["clutter"].sum() + b["dropped"].sum() > 0
        pd.testing.assert_frame_equal(a.drop(columns="scenario"), b.drop(columns="scenario"), check_exact=True)


def test_both_association_modes_and_references_leave_every_run_as_it_is_alone():
    base = dict(environment="4", landmarks=25, miss_rate=0.0, seeds=2, particles=30, variants=METHODS,
                scenario="relocate")
    both = run_configuration(ExperimentConfig(**base, association="both",
                                              references=("unchanged", "true-map", "dead-reckoning")))
    static_known = run_configuration(dataclasses.replace(ExperimentConfig(**base), scenario="static",
                                                         variants=("original",)))
    for mode in ("known", "unknown"):
        alone = run_configuration(ExperimentConfig(**base, association=mode))
        part = both[(both["association"] == mode) & both["variant"].isin(METHODS)].reset_index(drop=True)
        # The references' NaN map columns make the counts float in the combined table.
        pd.testing.assert_frame_equal(part, alone, check_exact=True, check_dtype=False)
    unchanged = both[both["variant"] == "unchanged"].reset_index(drop=True)
    expected = static_known.assign(variant="unchanged", scenario="relocate")
    pd.testing.assert_frame_equal(unchanged, expected, check_exact=True, check_dtype=False)
    assert not both.drop(columns=["map_rmse", "map_size", "expected", "missed", "associations",
                                  "associations_correct", "map_overflow", "spurious", "missing", "gospa",
                                  "gospa_localisation", "gospa_false", "gospa_missed", "nees", "neff"]).isna().any().any()


def test_both_association_modes_with_batches_of_one_row_combine_their_particle_sets():
    # One seed and one variant: each association mode is a batch of one row, whose (1, N, M, ...)
    # arrays must not be taken for the (1, 1, 1, ...) placeholders of a batch that has no such rows.
    base = dict(environment="2", landmarks=25, miss_rate=0.0, seeds=1, first_seed=3, particles=20, variants=("original",))
    df, result = run_configuration(ExperimentConfig(**base, association="both"), return_result=True)
    known, unknown = (run_configuration(ExperimentConfig(**base, association=m), return_result=True)
                      for m in ("known", "unknown"))
    for row, (_, alone) in enumerate((known, unknown)):
        held = alone.final.exists[0]
        assert np.array_equal(result.final.exists[row, :, :held.shape[1]], held)
        assert not result.final.exists[row, :, held.shape[1]:].any()
        assert np.array_equal(result.final.means[row, :, :held.shape[1]][held], alone.final.means[0][held])
    assert np.array_equal(result.final.origin[1], unknown[1].final.origin[0])
    assert np.array_equal(result.final.sighting[1], unknown[1].final.sighting[0])
    assert not result.final.sighting[0].any()     # known association's row has none: zeros
    assert list(dict.fromkeys(zip(df.variant, df.association))) == [("original", "known"), ("original", "unknown")]


def test_dead_reckoning_is_the_odometry_integrated_step_by_step():
    config = ExperimentConfig(environment="6", landmarks=25, miss_rate=0.0, seeds=2, first_seed=2, variants=("original",),
                              references=("dead-reckoning",))
    df = run_configuration(config)
    veh, sen = VehicleParams(), SensorParams()
    truth = simulate_truth(load_world(config), config.laps, veh)
    for seed in config.seed_list:
        # The protocol's stream layout: SeedSequence(seed) -> world -> odometry (its first child).
        odo_ss = np.random.SeedSequence(seed).spawn(2)[0].spawn(1)[0]
        odo = truth.controls + np.random.default_rng(odo_ss).standard_normal((truth.n_steps, 2)) * [
            veh.sigma_speed, veh.sigma_steer]
        pose, poses = truth.poses[0].copy(), []
        for k in range(1, truth.n_steps + 1):
            pose = motion_model(pose, odo[k - 1, 0], odo[k - 1, 1], veh.dt, veh.wheelbase)
            if k % sen.every == 0:
                poses.append(pose)
        run = df[(df["variant"] == "dead-reckoning") & (df["seed"] == seed)]
        expected = np.array(poses)
        assert len(run) == len(expected)
        np.testing.assert_allclose(run[["x_est", "y_est"]].to_numpy(), expected[:, :2], atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.cos(run["heading_est"] - expected[:, 2]), 1.0, atol=1e-12)


def test_localisation_with_the_true_map_is_never_worse_than_slam_on_average():
    """Over 10 seeds of a relocate world (known association), the paired differences of last-lap
    error true-map - original have a one-sided 99 % upper confidence bound below 0."""
    config = ExperimentConfig(environment="1", landmarks=25, miss_rate=0.0, seeds=10,
                              variants=("original",), scenario="relocate", references=("true-map",))
    head = headline(run_configuration(config)).pivot_table(index="seed", columns="variant", values="last_lap_error")
    diff = head["true-map"] - head["original"]
    upper = diff.mean() + st.t.ppf(0.99, len(diff) - 1) * diff.std(ddof=1) / math.sqrt(len(diff))
    assert upper < 0, (diff.mean(), upper)


def test_a_relocated_landmark_makes_original_jump_and_a_pruning_method_does_not(monkeypatch, tmp_path):
    """A hand-built sparse world (every sixth landmark of environment 1's 75, so one or two are in
    view at a time) where one landmark passed early in the lap moves beside one half a lap ahead
    after lap 1 (known association, so it keeps its id).  In lap 2 the vehicle first passes its old
    place, where the entry is expected and missed: the counter (threshold 2: prune once missed more
    than half as often as seen) deletes it.  Then the vehicle sees the landmark at its new place:
    original, which kept the stale entry, weights its particles by an innovation of metres and its
    position error rises above its error in the unchanged world; the counter starts the landmark
    afresh and stays where it is in the unchanged world.  10 seeds, on common random numbers."""
    base = load_world(ExperimentConfig(environment="1", landmarks=75))
    world = World(base.waypoints, base.landmarks[::6], name="sparse")
    world.to_csv(tmp_path / "sparse.csv")
    config = ExperimentConfig(map_path=str(tmp_path / "sparse.csv"), miss_rate=0.0, seeds=10,
                              variants=("original", "counter"), counter_threshold=2.0, scenario="relocate")
    truth, obs_step, visible, _ = draws._visibility(world, config.laps, VehicleParams(), SensorParams())
    lap = truth.lap[obs_step]
    first_seen = np.argmax(visible & (lap == 1)[:, None], axis=0)
    old, beside = np.argsort(first_seen)[[1, 7]]
    direction = world.landmarks[beside] - truth.poses[obs_step][first_seen[beside], :2]
    after = world.landmarks.copy()
    after[old] = world.landmarks[beside] + 1.5 * direction / np.linalg.norm(direction)
    assert np.hypot(*(after[old] - world.landmarks[old])) > 10.0
    change = WorldChange(world.landmarks, after, np.ones(world.n_landmarks, dtype=bool), np.array([old]))
    draw = draws.draw_world_change
    monkeypatch.setattr(draws, "draw_world_change",
                        lambda rng, scenario, *a, **k: change if scenario == "relocate" else draw(rng, scenario, *a, **k))
    moved = run_configuration(config)
    unchanged = run_configuration(dataclasses.replace(config, scenario="static"))
    at_new = in_view(truth.poses[obs_step], after[old], SensorParams()) & (lap == 2)
    start, n = int(np.flatnonzero(at_new)[0]), int(at_new.sum())
    window = slice(start, start + n + 10)   # the pass at the new place and ten steps after it

    def excess(variant):
        err = [df[df["variant"] == variant].pivot_table(index="step", columns="seed", values="position_error")
               .to_numpy() for df in (moved, unchanged)]
        return (err[0] - err[1])[window].mean(axis=0)    # per seed

    before = moved[(moved["lap"] == 2) & (moved["step"] < obs_step[start])]
    assert before[before["variant"] == "original"]["pruned"].sum() == 0
    assert before[before["variant"] == "counter"]["pruned"].sum() >= 100 * config.seeds // 2
    jump, kept = excess("original"), excess("counter")
    # Original: a rise above the unchanged world (one-sided 99 % lower confidence bound above 0).
    low = jump.mean() - st.t.ppf(0.99, len(jump) - 1) * jump.std(ddof=1) / math.sqrt(len(jump))
    assert low > 0, jump
    assert abs(kept.mean()) < 0.3 * jump.mean(), (kept, jump)


def test_the_memory_check_counts_the_clutter_scenarios_ids_and_unknown_associations_slots():
    base = dict(environment="2", landmarks=25, seeds=2)
    world = load_world(ExperimentConfig(**base))
    scenario = draws.count_false_detections(ExperimentConfig(**base, scenario="clutter"), world)
    assert scenario == draws.count_false_detections(ExperimentConfig(**base, clutter_rate=0.5), world) > 0
    # Three times (room for resampling's copies) the bytes of every (row, particle, slot) array that
    # ParticleSet really holds, for each combination of the arrays a batch may need.
    for association, variants, proposal in itertools.product(
            ("known", "unknown"), (("original", "counter"), ("original", "existence+weigh")),
            ("fastslam1", "fastslam2")):
        config = ExperimentConfig(**base, association=association, variants=variants, proposal=proposal)
        n_slots = (3 * 25 if association == "unknown" else 25) + 10
        ps = ParticleSet.start(np.zeros(3), 1, 1, n_slots, origin=association == "unknown",
                               existence="existence+weigh" in variants, tentative=proposal == "fastslam2")
        per_slot = sum(a.nbytes for a in ps if a.shape[:3] == (1, 1, n_slots)) / n_slots
        assert estimate_memory(config, 25, n_false=10) == \
            3 * config.seeds * len(variants) * config.particles * n_slots * per_slot, (association, variants, proposal)
