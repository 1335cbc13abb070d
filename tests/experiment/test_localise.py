"""The compiled true-map localisation (``slam.kernel.localise_run`` behind
``experiment.baselines.localise``) against the vectorised-numpy localisation it replaced, kept here as
the oracle: the same numbers bit for bit, on synthetic inputs and on the references of study
configurations."""

import copy

import numpy as np
import pytest

from fastslam_lite.experiment import baselines
from fastslam_lite.experiment import run as run_module
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.sensor import SensorParams, observe
from fastslam_lite.model.vehicle import VehicleParams, propagate
from fastslam_lite.slam.evaluation import cloud_covariance, nees
from fastslam_lite.study.dynamic import DYNAMIC_METHODS

FIELDS = ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean", "neff", "nees", "resampled")


def numpy_localise(start_pose, odometry, obs_step, z, detected, landmarks, truth_poses, rngs, n_particles,
                   vehicle=VehicleParams(), sensor=SensorParams(), neff_fraction=0.5):
    """The vectorised-numpy localisation (all runs at once), as the package had it before the kernel."""
    S, N = odometry.shape[0], n_particles
    J = len(obs_step)
    poses = np.tile(np.asarray(start_pose, dtype=float), (S, N, 1))
    logw = np.full((S, N), -np.log(N))
    R_inv = 1.0 / np.array([sensor.sigma_range, sensor.sigma_bearing]) ** 2
    log_norm = -np.log(2 * np.pi * sensor.sigma_range * sensor.sigma_bearing)
    sigma = np.array([vehicle.sigma_speed, vehicle.sigma_steer])
    out = {k: np.zeros((J, S)) for k in FIELDS[:-1]}
    out["resampled"] = np.zeros((J, S), dtype=bool)
    done = 0
    rows = np.arange(S)
    for j, step in enumerate(obs_step):
        K = step - done
        noise = np.stack([rng.standard_normal((2, N, K)) for rng in rngs])
        speeds = odometry[:, None, done:step, 0] + sigma[0] * noise[:, 0]
        steers = odometry[:, None, done:step, 1] + sigma[1] * noise[:, 1]
        poses = propagate(poses, speeds, steers, vehicle.dt, vehicle.wheelbase)
        done = step
        runs, ids = np.nonzero(detected[j])
        h = observe(poses[runs], landmarks[j, runs, ids][:, None, :])
        v = z[j, runs, ids][:, None, :] - h
        v[..., 1] = wrap_angle(v[..., 1])
        ll = np.zeros((S, N, detected.shape[2]))
        ll[runs, :, ids] = log_norm - 0.5 * (v ** 2 * R_inv).sum(axis=-1)
        logw = logw + ll.sum(axis=-1)
        logw -= logw.max(axis=1, keepdims=True)
        logw -= np.log(np.exp(logw).sum(axis=1, keepdims=True))
        w = np.exp(logw)
        best = np.argmax(logw, axis=1)
        out["x_est"][j], out["y_est"][j], out["heading_est"][j] = poses[rows, best].T
        mean_xy = np.einsum("sn,snk->sk", w, poses[..., :2])
        heading = np.arctan2((w * np.sin(poses[..., 2])).sum(1), (w * np.cos(poses[..., 2])).sum(1))
        out["x_mean"][j], out["y_mean"][j], out["heading_mean"][j] = mean_xy[:, 0], mean_xy[:, 1], heading
        out["neff"][j] = 1.0 / (w ** 2).sum(axis=1)
        mean = np.concatenate([mean_xy, heading[:, None]], axis=1)
        out["nees"][j] = nees(cloud_covariance(poses, w, mean), mean, truth_poses[j])
        for s in np.flatnonzero(out["neff"][j] < neff_fraction * N):
            u = (np.arange(N) + rngs[s].random(N)) / N
            a = np.minimum(np.searchsorted(np.cumsum(w[s]), u), N - 1)
            poses[s] = poses[s, a]
            logw[s] = -np.log(N)
            out["resampled"][j, s] = True
    return out


def assert_same(compiled, oracle):
    for name in FIELDS:
        assert compiled[name].shape == oracle[name].shape, name
        assert np.array_equal(compiled[name], oracle[name], equal_nan=name == "nees"), name


def synthetic(seed, S=3, N=30, M=12, J=40):
    """A drive along a circle past M landmarks that move a little at every step; uneven intervals."""
    rng = np.random.default_rng(seed)
    intervals = rng.integers(1, 10, J)
    obs_step = np.cumsum(intervals)
    T = int(obs_step[-1])
    odometry = np.stack([np.column_stack([3.0 + 0.2 * rng.standard_normal(T),
                                          0.05 + 0.05 * rng.standard_normal(T)]) for _ in range(S)])
    base = rng.uniform(-30, 30, (M, 2))
    landmarks = base + 0.01 * np.cumsum(rng.standard_normal((J, S, M, 2)), axis=0)
    detected = rng.random((J, S, M)) < 0.3
    z = np.stack([rng.uniform(0.5, 30, (J, S, M)), rng.uniform(-np.pi, np.pi, (J, S, M))], axis=-1)
    truth = np.column_stack([rng.uniform(-5, 5, (J, 2)), rng.uniform(-np.pi, np.pi, J)])
    return np.array([0.0, 0.0, 0.3]), odometry, obs_step, z, detected, landmarks, truth


@pytest.mark.parametrize("seed, neff_fraction", [(0, 0.5), (1, 0.5), (2, 0.95), (3, 0.0)])
def test_compiled_localisation_is_the_numpy_one_bit_for_bit(seed, neff_fraction):
    start, odometry, obs_step, z, detected, landmarks, truth = synthetic(seed)
    rngs = [np.random.default_rng([seed, s]) for s in range(odometry.shape[0])]
    twins = copy.deepcopy(rngs)
    compiled = baselines.localise(start, odometry, obs_step, z, detected, landmarks, truth, rngs, 30,
                                  neff_fraction=neff_fraction)
    oracle = numpy_localise(start, odometry, obs_step, z, detected, landmarks, truth, twins, 30,
                            neff_fraction=neff_fraction)
    assert_same(compiled, oracle)
    # Both left each stream at the same place: the same draws, in the same order.
    assert all(a.random() == b.random() for a, b in zip(rngs, twins))
    if neff_fraction == 0.0:
        assert not compiled["resampled"].any()
    else:
        assert compiled["resampled"].any() and not compiled["resampled"].all()


@pytest.mark.parametrize("scenario", ["static", "vanish", "relocate", "clutter", "dropout"])
def test_the_true_map_reference_of_a_configuration_is_the_numpy_one(monkeypatch, scenario):
    # run_configuration's true-map reference, with the numpy oracle run beside it on the very inputs.
    calls = []

    def both(start, odometry, obs_step, z, detected, landmarks, truth, rngs, n, vehicle, sensor):
        twins = copy.deepcopy(rngs)
        compiled = baselines.localise(start, odometry, obs_step, z, detected, landmarks, truth, rngs, n, vehicle,
                                      sensor)
        assert_same(compiled, numpy_localise(start, odometry, obs_step, z, detected, landmarks, truth, twins, n,
                                             vehicle, sensor))
        calls.append(detected.sum())
        return compiled

    monkeypatch.setattr(run_module, "localise", both)
    config = ExperimentConfig(environment="4", landmarks=25, seeds=2, particles=20, laps=2, miss_rate=0.0,
                              scenario=scenario, variants=("original",), references=("true-map",))
    df = run_configuration(config)
    assert calls and calls[0] > 0
    assert (df["variant"] == "true-map").sum() == 2 * df["step"].nunique()


def test_localisation_refuses_an_empty_interval():
    start, odometry, obs_step, z, detected, landmarks, truth = synthetic(0, J=5)
    obs_step = obs_step.copy()
    obs_step[2] = obs_step[1]
    with pytest.raises(ValueError, match="obs_step"):
        baselines.localise(start, odometry, obs_step, z, detected, landmarks, truth,
                           [np.random.default_rng(0) for _ in range(3)], 10)


def test_a_configurations_reference_uses_the_kernel_warm_up_compiled():
    # warm_up compiles localise_run for C-ordered arrays; a study's inputs (its z is not C-ordered)
    # must reach the kernel in that layout, or every sweep worker compiles it again (about 6 s).
    from numba import types

    from fastslam_lite.slam import kernel

    config = ExperimentConfig(environment="5", landmarks=75, seeds=2, particles=10, laps=2, miss_rate=0.0,
                              scenario="vanish", variants=list(DYNAMIC_METHODS),
                              references=("unchanged", "true-map", "dead-reckoning"))
    run_configuration(config)
    assert kernel.localise_run.signatures
    for signature in kernel.localise_run.signatures:
        layouts = [t.layout for t in signature if isinstance(t, types.Array)]
        assert layouts and set(layouts) == {"C"}, signature
