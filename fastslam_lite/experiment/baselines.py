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

from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.model.vehicle import VehicleParams, propagate
from fastslam_lite.slam.evaluation import nees
from fastslam_lite.slam.filter import localise as compiled_localise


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
    with the map known there is no mapping diversity to keep.  The filter is compiled
    (:func:`fastslam_lite.slam.filter.localise`); the NEES of its cloud is computed here.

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
    est, cloud, resampled = compiled_localise(start_pose, odometry, obs_step, z, detected, landmarks, rngs,
                                              n_particles, vehicle, sensor, neff_fraction)
    names = ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean", "neff")
    out = {name: est[..., i].copy() for i, name in enumerate(names)}
    out["resampled"] = resampled
    J, S = resampled.shape
    mean = est[..., 3:6].reshape(J * S, 3)
    truth = np.repeat(np.asarray(truth_poses, dtype=float), S, axis=0)
    out["nees"] = nees(cloud.reshape(J * S, 9), mean, truth).reshape(J, S)
    return out
