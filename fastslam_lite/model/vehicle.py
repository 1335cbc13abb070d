"""Vehicle: bicycle kinematics, the waypoint steering controller, the true path and odometry.

The model and every default follow Bailey & Nieto's FastSLAM 1.0 simulator.  For a pose
``(x, y, phi)``, speed ``V`` and steering angle ``G`` over one control step ``dt``::

    x   <- x + V dt cos(phi + G)
    y   <- y + V dt sin(phi + G)
    phi <- wrap(phi + V dt sin(G) / B)

with wheelbase ``B``.  The truth follows the commanded controls exactly; the filter only receives
odometry, the commanded controls plus one Gaussian draw per control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fastslam_lite.model.angles import wrap_angle, wrap_scalar
from fastslam_lite.model.world import World


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle, controller and odometry-noise parameters (Bailey & Nieto's defaults).

    Attributes
    ----------
    speed : float
        Commanded speed V (m/s).
    wheelbase : float
        Wheelbase B (m).
    max_steer : float
        Steering angle limit (rad), default 30 deg.
    max_steer_rate : float
        Steering rate limit (rad/s), default 20 deg/s.
    dt : float
        Control step (s).
    waypoint_tolerance : float
        Switch to the next waypoint when the current one is this close (m).
    sigma_speed : float
        Odometry speed noise standard deviation (m/s).
    sigma_steer : float
        Odometry steering noise standard deviation (rad), default 3 deg.
    bailey_lap_end : bool
        Reproduce Bailey & Nieto's lap end exactly (default False: the behaviour of every result
        so far). Their controller returns without steering when its waypoint list runs out, so
        on the step that reaches the first waypoint again the steering G is held (ours turns
        towards the next waypoint at once, a transient of about 5 cm that decays within the
        lap), and their loop moves the vehicle once more after the last lap's end (ours stops).
    """

    speed: float = 3.0
    wheelbase: float = 4.0
    max_steer: float = math.radians(30.0)
    max_steer_rate: float = math.radians(20.0)
    dt: float = 0.025
    waypoint_tolerance: float = 1.0
    sigma_speed: float = 0.3
    sigma_steer: float = math.radians(3.0)
    bailey_lap_end: bool = False

    def __post_init__(self):
        if not isinstance(self.bailey_lap_end, bool):
            raise ValueError(f"bailey_lap_end: must be True or False, got {self.bailey_lap_end!r}")
        for name in ("speed", "wheelbase", "max_steer", "max_steer_rate", "dt", "waypoint_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {v!r}")
        for name in ("sigma_speed", "sigma_steer"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a non-negative finite number, got {v!r}")


def motion_model(poses, speed, steer, dt, wheelbase):
    """Move poses by one control step of the bicycle model.

    Parameters
    ----------
    poses : (..., 3) ndarray
        ``[x, y, phi]``.
    speed, steer : ndarray or float
        V (m/s) and G (rad), broadcastable to ``poses.shape[:-1]``.
    dt, wheelbase : float

    Returns
    -------
    (..., 3) ndarray
        New poses, heading wrapped to [-pi, pi).
    """
    x, y, phi = poses[..., 0], poses[..., 1], poses[..., 2]
    step = speed * dt
    return np.stack(
        [
            x + step * np.cos(phi + steer),
            y + step * np.sin(phi + steer),
            wrap_angle(phi + step * np.sin(steer) / wheelbase),
        ],
        axis=-1,
    )


def jacobian_motion(pose, speed, steer, dt, wheelbase):
    """Jacobian of :func:`motion_model` with respect to the pose, ``(3, 3)``.

    ``d(x', y', phi') / d(x, y, phi)``: identity plus the heading column
    ``[-V dt sin(phi + G), V dt cos(phi + G), 1]``.
    """
    a = pose[2] + steer
    return np.array(
        [[1.0, 0.0, -speed * dt * math.sin(a)], [0.0, 1.0, speed * dt * math.cos(a)], [0.0, 0.0, 1.0]]
    )


def propagate(poses, speeds, steers, dt, wheelbase):
    """Apply :func:`motion_model` for K consecutive control steps at once.

    The K steps are unrolled with cumulative sums, which is what makes the particle prediction cheap:
    one pass of array operations per observation interval instead of one per control step.

    Parameters
    ----------
    poses : (..., 3) ndarray
    speeds, steers : (..., K) ndarray
        Per-step controls; leading dimensions broadcast with ``poses.shape[:-1]``.

    Returns
    -------
    (..., 3) ndarray
        Poses after the K steps (heading wrapped).
    """
    step = speeds * dt
    # Heading before each step: phi_0, phi_0 + d_1, ..., phi_0 + d_1 + ... + d_{K-1}.
    dphi = np.cumsum(step * np.sin(steers) / wheelbase, axis=-1)
    phi0 = poses[..., 2:3]
    before = phi0 + np.concatenate([np.zeros_like(dphi[..., :1]), dphi[..., :-1]], axis=-1)
    a = before + steers
    x = poses[..., 0] + np.sum(step * np.cos(a), axis=-1)
    y = poses[..., 1] + np.sum(step * np.sin(a), axis=-1)
    phi = wrap_angle(phi0[..., 0] + dphi[..., -1])
    return np.stack([x, y, phi], axis=-1)


@dataclass(frozen=True)
class Trajectory:
    """The noise-free true path, sampled at every control step.

    Attributes
    ----------
    poses : (T + 1, 3) ndarray
        True pose before step 1 (row 0) and after each control step.
    controls : (T, 2) ndarray
        Commanded ``[V, G]`` of each control step.
    lap : (T + 1,) int ndarray
        1-based lap index of each pose; a lap ends when the vehicle reaches the first waypoint again.
    """

    poses: np.ndarray
    controls: np.ndarray
    lap: np.ndarray

    @property
    def n_steps(self) -> int:
        return len(self.controls)


def steer_towards(pose, steer, target, params: VehicleParams):
    """Bailey's steering controller: turn the wheels towards ``target`` within the limits.

    ``dG = wrap(bearing(target) - phi - G)`` clipped to the rate limit, then ``G`` clipped to
    ``max_steer``.  Returns the new steering angle (rad).
    """
    bearing = math.atan2(target[1] - pose[1], target[0] - pose[0])
    dg = wrap_scalar(bearing - pose[2] - steer)
    max_dg = params.max_steer_rate * params.dt
    dg = min(max(dg, -max_dg), max_dg)
    return min(max(steer + dg, -params.max_steer), params.max_steer)


def simulate_truth(world: World, laps: int = 3, params: VehicleParams = VehicleParams(),
                   max_steps: int | None = None) -> Trajectory:
    """Drive ``laps`` laps of the waypoint loop with the noise-free vehicle.

    The vehicle starts on waypoint 0 heading at waypoint 1.  A lap is complete when waypoint 0 is
    reached again (within ``waypoint_tolerance``). With ``params.bailey_lap_end`` the step that
    completes a lap keeps the previous steering angle, and after the last lap one more step is
    driven with it (Bailey & Nieto's ``compute_steering`` and main loop); the extra step belongs to
    the last lap.

    Raises
    ------
    RuntimeError
        If the vehicle has not completed the laps after ``max_steps`` control steps (default: ten
        times the nominal time), which means the controller cannot follow the loop.
    """
    return _simulate_truth_cached(world.waypoints.tobytes(), world.waypoints.shape, laps, params, max_steps)


@lru_cache(maxsize=64)
def _simulate_truth_cached(wp_bytes, wp_shape, laps, params, max_steps):
    wp = np.frombuffer(wp_bytes).reshape(wp_shape)
    w = len(wp)
    loop = np.sum(np.linalg.norm(np.diff(np.vstack([wp, wp[:1]]), axis=0), axis=1))
    if max_steps is None:
        max_steps = int(10 * laps * loop / (params.speed * params.dt)) + 1000
    heading = math.atan2(wp[1, 1] - wp[0, 1], wp[1, 0] - wp[0, 0])
    wp = wp.tolist()  # Python floats: the loop below steps one pose at a time
    pose = (wp[0][0], wp[0][1], heading)
    steer, target, lap, finished = 0.0, 1, 1, False
    poses, controls, lap_index = [pose], [], [1]
    tol2 = params.waypoint_tolerance ** 2
    while True:
        # Bailey's order: advance the target when it is reached, then steer, then move.
        d2 = (wp[target][0] - pose[0]) ** 2 + (wp[target][1] - pose[1]) ** 2
        hold = False
        if d2 < tol2:
            if target == 0:
                if lap == laps and not params.bailey_lap_end:
                    break
                # Bailey: the waypoint list ran out; compute_steering returns G unchanged.
                hold = params.bailey_lap_end
                if lap == laps:
                    finished = True
                else:
                    lap += 1
            target = (target + 1) % w
        if not hold:
            steer = steer_towards(pose, steer, wp[target], params)
        pose = _step(pose, params.speed, steer, params.dt, params.wheelbase)
        poses.append(pose)
        controls.append((params.speed, steer))
        lap_index.append(lap)
        if finished:
            break  # Bailey's loop tests its end condition after moving: one step past the lap end
        if len(controls) >= max_steps:
            raise RuntimeError(
                f"the vehicle did not complete {laps} laps within {max_steps} control steps; "
                "the waypoint loop is too tight for the steering limits"
            )
    out = Trajectory(np.array(poses), np.array(controls), np.array(lap_index))
    for a in (out.poses, out.controls, out.lap):
        a.setflags(write=False)
    return out


def _step(pose, speed, steer, dt, wheelbase):
    """:func:`motion_model` of one pose as Python floats (the same arithmetic, libm's sin and cos)."""
    x, y, phi = pose
    step = speed * dt
    return (x + step * math.cos(phi + steer), y + step * math.sin(phi + steer),
            wrap_scalar(phi + step * math.sin(steer) / wheelbase))


def odometry(controls, params: VehicleParams, rng: np.random.Generator):
    """Noisy odometry: commanded ``[V, G]`` plus one Gaussian draw per control step.

    Parameters
    ----------
    controls : (T, 2) ndarray
    rng : numpy.random.Generator
        The world's odometry stream; draws exactly ``(T, 2)`` standard normals.

    Returns
    -------
    (T, 2) ndarray
    """
    noise = rng.standard_normal((len(controls), 2))
    return controls + noise * np.array([params.sigma_speed, params.sigma_steer])
