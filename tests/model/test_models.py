"""Vehicle and sensor models: hand-worked values, finite-difference Jacobians, the view."""

import math

import numpy as np
import pytest

from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.sensor import (
    SensorParams,
    in_view,
    inverse_observe,
    jacobian_inverse,
    jacobian_landmark,
    jacobian_pose,
    observe,
)
from fastslam_lite.model.vehicle import (
    VehicleParams,
    jacobian_motion,
    motion_model,
    propagate,
    simulate_truth,
    steer_towards,
)
from fastslam_lite.model.world import World


def test_motion_model_hand_worked():
    # V = 2 m/s, dt = 0.5 s, G = 30 deg, phi = 0, B = 4 m:
    # x = 1 cos 30 = 0.8660254, y = 1 sin 30 = 0.5, phi = 1 * sin 30 / 4 = 0.125.
    out = motion_model(np.array([0.0, 0.0, 0.0]), 2.0, math.radians(30), 0.5, 4.0)
    np.testing.assert_allclose(out, [math.sqrt(3) / 2, 0.5, 0.125], rtol=0, atol=1e-15)


def test_motion_model_wraps_heading():
    out = motion_model(np.array([0.0, 0.0, math.pi - 0.01]), 3.0, 0.5, 0.1, 0.2)
    assert -math.pi <= out[2] < math.pi
    assert out[2] < 0  # crossed +pi


def test_propagate_equals_repeated_motion_model():
    rng = np.random.default_rng(3)
    poses = rng.normal(size=(7, 3))
    v = rng.uniform(2, 4, size=(7, 9))
    g = rng.uniform(-0.5, 0.5, size=(7, 9))
    expected = poses.copy()
    for k in range(9):
        expected = motion_model(expected, v[:, k], g[:, k], 0.025, 4.0)
    got = propagate(poses, v, g, 0.025, 4.0)
    np.testing.assert_allclose(got[:, :2], expected[:, :2], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(got[:, 2] - expected[:, 2]), 0, atol=1e-12)


def _central_difference(f, x, eps=1e-6):
    cols = []
    for i in range(len(x)):
        d = np.zeros_like(x)
        d[i] = eps
        diff = f(x + d) - f(x - d)
        if diff.shape[-1] == 2:  # bearing component of h: wrap the difference
            diff[..., 1] = wrap_angle(diff[..., 1])
        cols.append(diff / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("case", range(20))
def test_observation_jacobians_match_finite_differences(case):
    rng = np.random.default_rng(100 + case)
    pose = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
    lm = pose[:2] + rng.uniform(0.5, 6.0) * np.array([math.cos(a := rng.uniform(-3, 3)), math.sin(a)])
    hm = _central_difference(lambda m: observe(pose, m), lm)
    hx = _central_difference(lambda x: observe(x, lm), pose)
    np.testing.assert_allclose(jacobian_landmark(pose, lm), hm, atol=1e-7)
    np.testing.assert_allclose(jacobian_pose(pose, lm), hx, atol=1e-7)


@pytest.mark.parametrize("case", range(10))
def test_inverse_and_motion_jacobians_match_finite_differences(case):
    rng = np.random.default_rng(200 + case)
    pose = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
    z = np.array([rng.uniform(0.5, 5), rng.uniform(-1.5, 1.5)])
    gz = _central_difference(lambda zz: inverse_observe(pose, zz), z)
    np.testing.assert_allclose(jacobian_inverse(pose, z), gz, atol=1e-7)
    v, g = 3.0, rng.uniform(-0.5, 0.5)

    def move(x):
        out = motion_model(x, v, g, 0.025, 4.0)
        return out

    fx = []
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-6
        diff = move(pose + d) - move(pose - d)
        diff[2] = wrap_angle(diff[2])
        fx.append(diff / 2e-6)
    np.testing.assert_allclose(jacobian_motion(pose, v, g, 0.025, 4.0), np.stack(fx, -1), atol=1e-7)


def test_observe_hand_worked_and_inverse_roundtrip():
    # From (1, 1) heading 90 deg, a landmark at (4, 5): range 5, world bearing atan2(4, 3),
    # relative bearing atan2(4, 3) - pi/2.
    pose = np.array([1.0, 1.0, math.pi / 2])
    z = observe(pose, np.array([4.0, 5.0]))
    np.testing.assert_allclose(z, [5.0, math.atan2(4, 3) - math.pi / 2], atol=1e-15)
    np.testing.assert_allclose(inverse_observe(pose, z), [4.0, 5.0], atol=1e-12)


def test_in_view_front_half_disc():
    p = SensorParams()
    pose = np.array([0.0, 0.0, 0.0])
    pts = np.array([[4.9, 0.0], [0.1, 4.9], [0.1, -4.9], [-0.1, 1.0], [0.0, 2.0], [5.1, 0.0], [3.0, 3.0], [3.6, 3.6]])
    # range: 4.9, 4.901, 4.901, 1.005, 2 (bearing exactly 90 deg: not strictly in front), 5.1, 4.24, 5.09
    assert in_view(pose, pts, p).tolist() == [True, True, True, False, False, False, True, False]


def test_in_view_narrow_fov_agrees_with_bearing():
    p = SensorParams(fov_half_angle=math.radians(30))
    rng = np.random.default_rng(5)
    pts = rng.uniform(-6, 6, size=(500, 2))
    pose = np.array([0.3, -0.2, 0.7])
    z = observe(pose, pts)
    direct = (z[:, 0] <= 5.0) & (np.abs(z[:, 1]) < math.radians(30))
    assert np.array_equal(in_view(pose, pts, p), direct)


def test_steering_respects_rate_and_angle_limits():
    params = VehicleParams()
    g = steer_towards(np.array([0.0, 0.0, 0.0]), 0.0, np.array([0.0, 10.0]), params)
    assert g == pytest.approx(params.max_steer_rate * params.dt)
    g = steer_towards(np.array([0.0, 0.0, 0.0]), params.max_steer, np.array([0.0, 10.0]), params)
    assert g == pytest.approx(params.max_steer)


def test_truth_drives_three_laps_and_returns_to_start():
    th = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    world = World(np.c_[20 * np.cos(th), 20 * np.sin(th)], np.zeros((0, 2)))
    tr = simulate_truth(world, laps=3)
    assert tr.lap[0] == 1 and tr.lap[-1] == 3
    assert np.all(np.diff(tr.lap) >= 0) and set(np.unique(tr.lap)) == {1, 2, 3}
    assert np.hypot(*(tr.poses[-1, :2] - world.waypoints[0])) < VehicleParams().waypoint_tolerance + 0.1
    # Noise-free truth: steering within limits, speed constant.
    assert np.all(np.abs(tr.controls[:, 1]) <= VehicleParams().max_steer + 1e-12)
    assert np.all(np.abs(np.diff(tr.controls[:, 1])) <= VehicleParams().max_steer_rate * VehicleParams().dt + 1e-12)
    step = np.hypot(*np.diff(tr.poses[:, :2], axis=0).T)
    np.testing.assert_allclose(step, 3.0 * 0.025, rtol=1e-12)
    # Laps take (about) equally long on a circle.
    counts = np.bincount(tr.lap)[1:]
    assert counts.max() - counts.min() < 0.02 * counts.mean()


def test_parameters_refuse_bad_values():
    with pytest.raises(ValueError, match="speed"):
        VehicleParams(speed=-1)
    with pytest.raises(ValueError, match="sigma_steer"):
        VehicleParams(sigma_steer=float("nan"))
    with pytest.raises(ValueError, match="every"):
        SensorParams(every=0)
    with pytest.raises(ValueError, match="fov_half_angle"):
        SensorParams(fov_half_angle=4.0)


def _circle():
    th = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    return World(np.c_[20 * np.cos(th), 20 * np.sin(th)], np.zeros((0, 2)))


def test_bailey_lap_end_holds_the_steering_and_drives_one_step_more():
    world, params = _circle(), VehicleParams(bailey_lap_end=True)
    ours, bailey = simulate_truth(world, laps=2), simulate_truth(world, laps=2, params=params)
    k = int(np.argmax(ours.lap == 2))  # pose k, after control step k (row k - 1), is the first of lap 2
    # Identical through lap 1, the lap boundary at the same step.
    np.testing.assert_array_equal(bailey.poses[:k], ours.poses[:k])
    np.testing.assert_array_equal(bailey.controls[: k - 1], ours.controls[: k - 1])
    assert bailey.lap[k - 1] == 1 and bailey.lap[k] == 2
    # The lap-end step keeps the previous steering angle; ours turns towards waypoint 1 at once.
    assert bailey.controls[k - 1, 1] == bailey.controls[k - 2, 1]
    assert ours.controls[k - 1, 1] != ours.controls[k - 2, 1]
    # Every pose follows from the one before by the bicycle model with the recorded control.
    step = motion_model(bailey.poses[:-1], bailey.controls[:, 0], bailey.controls[:, 1], params.dt, params.wheelbase)
    np.testing.assert_allclose(bailey.poses[1:], step, rtol=0, atol=1e-12)
    # The last lap: ours stops on reaching waypoint 0; Bailey's drives one more step, steering held.
    tol = params.waypoint_tolerance
    assert np.hypot(*(ours.poses[-1, :2] - world.waypoints[0])) < tol
    assert np.hypot(*(ours.poses[-2, :2] - world.waypoints[0])) >= tol
    assert np.hypot(*(bailey.poses[-2, :2] - world.waypoints[0])) < tol
    assert np.hypot(*(bailey.poses[-3, :2] - world.waypoints[0])) >= tol
    assert bailey.controls[-1, 1] == bailey.controls[-2, 1] and bailey.lap[-1] == 2
    # The held step is a transient of centimetres that decays along the lap.
    n = min(len(ours.poses), len(bailey.poses))
    gap = np.hypot(*(bailey.poses[k:n, :2] - ours.poses[k:n, :2]).T)
    assert 0 < gap.max() < 0.06 and gap[-100:].max() < 0.5 * gap.max()


def test_bailey_lap_end_is_a_flag():
    assert VehicleParams().bailey_lap_end is False  # the default keeps every result as it was
    with pytest.raises(ValueError, match="bailey_lap_end"):
        VehicleParams(bailey_lap_end=1)
