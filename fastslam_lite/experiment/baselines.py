"""Pose references on a configuration's data: what no mapping filter beats, and what it must beat.

* :func:`localise` - Monte Carlo localisation with the true current map and known association:
  FastSLAM's prediction and weighting with landmarks that are exact and never updated.  It is the
  lower bound of a mapping filter on the same odometry and detections.
* :func:`dead_reckoning` - the odometry integrated from the start pose: the upper bound.

The third reference of a study, ``original`` in the world without the scenario's change, is a
configuration run of its own (:func:`fastslam_lite.experiment.run_configuration`).
"""

from __future__ import annotations

import numpy as np

from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.sensor import SensorParams, observe
from fastslam_lite.model.vehicle import VehicleParams, propagate
from fastslam_lite.slam.evaluation import cloud_covariance, nees


def dead_reckoning(start_pose, odometry, obs_step, vehicle: VehicleParams = VehicleParams()):
    """Integrate the odometry from the start pose; the poses at the observation steps.

    Parameters
    ----------
    start_pose : (3,) ndarray
    odometry : (S, T, 2) ndarray
        ``[V, G]`` per control step of each run.
    obs_step : (J,) int ndarray
        Control steps after which the poses are taken, increasing.

    Returns
    -------
    (J, S, 3) ndarray
    """
    S = odometry.shape[0]
    pose = np.tile(np.asarray(start_pose, dtype=float), (S, 1))
    out = np.empty((len(obs_step), S, 3))
    done = 0
    for j, step in enumerate(obs_step):
        pose = propagate(pose, odometry[:, done:step, 0], odometry[:, done:step, 1], vehicle.dt, vehicle.wheelbase)
        done = step
        out[j] = pose
    return out


def localise(start_pose, odometry, obs_step, z, detected, landmarks, truth_poses, rngs, n_particles: int,
             vehicle: VehicleParams = VehicleParams(), sensor: SensorParams = SensorParams(),
             neff_fraction: float = 0.5):
    """Monte Carlo localisation with a known map and known association.

    Every particle of a run moves like FastSLAM's (odometry plus ``sigma_V``, ``sigma_G`` noise per
    control step) and is weighted by the detected landmarks at their true current places::

        log w_n += sum_{m detected} log N(z_m; h(x_n, l_m), R)      (bearing innovation wrapped)

    The estimate is the highest-weight particle (the thesis's estimator) and the weighted mean; the
    particles are resampled (stratified) whenever ``Neff < neff_fraction N``, from the first lap:
    with the map known there is no mapping diversity to keep.

    Parameters
    ----------
    start_pose : (3,) ndarray
    odometry : (S, T, 2) ndarray
    obs_step : (J,) int ndarray
    z : (J, S, M, 2) ndarray
        Measurements of the true landmarks.
    detected : (J, S, M) bool ndarray
    landmarks : (J, S, M, 2) ndarray
        The true landmark positions at each step of each run.
    truth_poses : (J, 3) ndarray
        The true poses, for the cloud's NEES only.
    rngs : sequence of S numpy.random.Generator
        Each run's stream: per observation interval of K steps a ``(2, N, K)`` standard-normal
        block, then N uniforms when it resamples.

    Returns
    -------
    dict of (J, S) ndarrays
        ``x_est, y_est, heading_est`` (best particle), ``x_mean, y_mean, heading_mean`` (weighted
        mean, circular heading), ``neff``, ``resampled`` and the cloud's ``nees``
        (:func:`fastslam_lite.slam.evaluation.nees`).
    """
    S, N = odometry.shape[0], n_particles
    J = len(obs_step)
    poses = np.tile(np.asarray(start_pose, dtype=float), (S, N, 1))
    logw = np.full((S, N), -np.log(N))
    R_inv = 1.0 / np.array([sensor.sigma_range, sensor.sigma_bearing]) ** 2
    log_norm = -np.log(2 * np.pi * sensor.sigma_range * sensor.sigma_bearing)
    sigma = np.array([vehicle.sigma_speed, vehicle.sigma_steer])
    out = {k: np.zeros((J, S)) for k in ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean",
                                         "neff", "nees")}
    out["resampled"] = np.zeros((J, S), dtype=bool)
    done = 0
    rows = np.arange(S)
    for j, step in enumerate(obs_step):
        K = step - done
        noise = np.stack([rng.standard_normal((2, N, K)) for rng in rngs])          # (S, 2, N, K)
        speeds = odometry[:, None, done:step, 0] + sigma[0] * noise[:, 0]
        steers = odometry[:, None, done:step, 1] + sigma[1] * noise[:, 1]
        poses = propagate(poses, speeds, steers, vehicle.dt, vehicle.wheelbase)
        done = step
        # Only the detected landmarks are scored; the others add exact zeros to the same sum (over
        # M, in numpy's order), so that the weights do not depend on how many are undetected.
        runs, ids = np.nonzero(detected[j])
        h = observe(poses[runs], landmarks[j, runs, ids][:, None, :])                # (D, N, 2)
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
