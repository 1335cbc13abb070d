"""Motion models of the real data sets and dead reckoning of a :class:`Recording`.

* :func:`unicycle` - MRCLAM's iRobot Create, commanded by ``(v, w)``, moved along the exact arc;
* :func:`ackermann` - Victoria Park's car, ``(V, G)`` from the rear-left wheel encoder and the
  steering, with the data set's published model (Guivant & Nebot, 2001) of the *laser's* pose;
* :func:`dead_reckoning` - the commands of a recording integrated from its start pose.

Both models take a held command over a step ``dt`` and work on any leading shape, so that one call
moves a whole particle set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fastslam_lite.errors import DatasetError
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.datasets.recording import BOUNDARY_TOLERANCE


def unicycle(poses, controls, dt):
    """Move poses along the exact arc of a held ``(v, w)``.

    For ``theta = w dt``::

        x'   = x + (v / w) (sin(phi + theta) - sin(phi))
        y'   = y + (v / w) (cos(phi) - cos(phi + theta))
        phi' = phi + theta

    computed as ``x' = x + v dt sinc(theta / 2) cos(phi + theta / 2)`` (and ``sin`` for y), the same
    identity written without the division, whose ``w -> 0`` limit is the straight line
    ``x + v dt cos(phi)``.

    Parameters
    ----------
    poses : (..., 3) ndarray
        ``(x [m], y [m], phi [rad])``.
    controls : (..., 2) ndarray
        ``(v [m/s], w [rad/s])``, broadcastable with ``poses``.
    dt : float or ndarray
        Step length (s), broadcastable with ``poses.shape[:-1]``.

    Returns
    -------
    (..., 3) ndarray
        Moved poses, heading wrapped to [-pi, pi).
    """
    poses, controls = np.asarray(poses, dtype=float), np.asarray(controls, dtype=float)
    v, w = controls[..., 0], controls[..., 1]
    theta = w * dt
    # np.sinc(x) = sin(pi x) / (pi x): this is sin(theta / 2) / (theta / 2).
    chord = v * dt * np.sinc(theta / (2.0 * np.pi))
    mid = poses[..., 2] + 0.5 * theta
    return np.stack([poses[..., 0] + chord * np.cos(mid),
                     poses[..., 1] + chord * np.sin(mid),
                     wrap_angle(poses[..., 2] + theta)], axis=-1)


@dataclass(frozen=True)
class AckermannParams:
    """Geometry of the Victoria Park car (the data set's own notes).

    Attributes
    ----------
    wheelbase : float
        L, rear to front axle (m).
    encoder_offset : float
        H, lateral distance of the (rear-left) wheel encoder from the rear axle's centre (m).
    laser_ahead : float
        a, the laser ahead of the rear axle (m).
    laser_side : float
        b, the laser to the side of the centre line (m, to the left in the model's equations).
    """

    wheelbase: float = 2.83
    encoder_offset: float = 0.76
    laser_ahead: float = 3.78
    laser_side: float = 0.50

    def __post_init__(self):
        for name in ("wheelbase", "encoder_offset", "laser_ahead", "laser_side"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise DatasetError(f"{name}: must be a non-negative finite number, got {v!r}")
        if self.wheelbase <= 0:
            raise DatasetError(f"wheelbase: must be > 0, got {self.wheelbase!r}")

    def axle_speed(self, speed, steer):
        """Speed of the rear axle's centre from the encoder's, ``Vc = V / (1 - tan(G) H / L)``."""
        return speed / (1.0 - np.tan(steer) * self.encoder_offset / self.wheelbase)


def ackermann(poses, controls, dt, params: AckermannParams = AckermannParams(), exact: bool = False):
    """Move the laser's pose by a held ``(V, G)``: the data set's published model.

    With ``Vc = V / (1 - tan(G) H / L)`` and ``r = Vc tan(G) / L`` (the turn rate), the continuous
    model of the laser at ``(a, b)`` from the rear axle's centre is::

        dx/dt   = Vc cos(phi) - r (a sin(phi) + b cos(phi))
        dy/dt   = Vc sin(phi) + r (a cos(phi) - b sin(phi))
        dphi/dt = r

    The default is the published prediction, one Euler step of these equations (``x += dt dx/dt``,
    with ``phi`` at the start of the step).  ``exact=True`` gives their exact solution for the held
    command instead: the axle centre ``c = p - R(phi) (a, b)`` moves along the unicycle arc of
    ``(Vc, r)`` and the laser is carried rigidly, ``p' = c' + R(phi') (a, b)``.

    Parameters
    ----------
    poses : (..., 3) ndarray
        Laser pose ``(x [m], y [m], phi [rad])``.
    controls : (..., 2) ndarray
        ``(V [m/s], G [rad])``, encoder speed and steering angle.
    dt : float or ndarray
        Step length (s), broadcastable with ``poses.shape[:-1]``.
    params : AckermannParams
    exact : bool

    Returns
    -------
    (..., 3) ndarray
        Moved laser poses, heading wrapped to [-pi, pi).
    """
    poses, controls = np.asarray(poses, dtype=float), np.asarray(controls, dtype=float)
    steer = controls[..., 1]
    vc = params.axle_speed(controls[..., 0], steer)
    rate = vc * np.tan(steer) / params.wheelbase
    a, b = params.laser_ahead, params.laser_side
    phi = poses[..., 2]
    c, s = np.cos(phi), np.sin(phi)
    if not exact:
        return np.stack([poses[..., 0] + dt * (vc * c - rate * (a * s + b * c)),
                         poses[..., 1] + dt * (vc * s + rate * (a * c - b * s)),
                         wrap_angle(phi + dt * rate)], axis=-1)
    centre = np.stack([poses[..., 0] - (a * c - b * s), poses[..., 1] - (a * s + b * c), phi], axis=-1)
    moved = unicycle(centre, np.stack([vc, rate], axis=-1), dt)
    c2, s2 = np.cos(moved[..., 2]), np.sin(moved[..., 2])
    return np.stack([moved[..., 0] + a * c2 - b * s2, moved[..., 1] + a * s2 + b * c2, moved[..., 2]], axis=-1)


def _steps(recording, params, exact):
    """Per-segment heading change (T,) and displacement (T, 2) as a function of the start heading.

    Both models move a pose by an amount that depends on the heading at the start of the step only
    through a rotation, so a whole drive integrates with cumulative sums: the heading before each
    segment is ``phi0 + cumsum(dphi)``, and each displacement is its local one rotated by it.
    """
    T = len(recording.control_dt)
    origin = np.zeros((T, 3))
    if recording.motion_model == "unicycle":
        local = unicycle(origin, recording.controls, recording.control_dt)
    else:
        local = ackermann(origin, recording.controls, recording.control_dt, params, exact)
    # Heading change from the controls, not from the wrapped output (a step may turn more than pi).
    if recording.motion_model == "unicycle":
        dphi = recording.controls[:, 1] * recording.control_dt
    else:
        vc = params.axle_speed(recording.controls[:, 0], recording.controls[:, 1])
        dphi = vc * np.tan(recording.controls[:, 1]) / params.wheelbase * recording.control_dt
    return dphi, local[:, :2]


def segment_poses(recording, params: AckermannParams = AckermannParams(), exact: bool = False) -> np.ndarray:
    """Dead-reckoned poses at every segment boundary, (T + 1, 3): row k after k segments.

    Parameters
    ----------
    recording : Recording
    params : AckermannParams
        Used for ``"ackermann"`` recordings only.
    exact : bool
        Ackermann only: the exact arc rather than the published Euler step.
    """
    dphi, local = _steps(recording, params, exact)
    phi = recording.start_pose[2] + np.concatenate([[0.0], np.cumsum(dphi)])
    c, s = np.cos(phi[:-1]), np.sin(phi[:-1])
    # For the Euler step the local displacement is already at heading 0, so rotating it by phi is
    # exactly the step taken at heading phi; likewise for the arc.
    step = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]], axis=-1)
    xy = recording.start_pose[:2] + np.concatenate([np.zeros((1, 2)), np.cumsum(step, axis=0)])
    return np.column_stack([xy, wrap_angle(phi)])


def dead_reckoning(recording, times=None, params: AckermannParams = AckermannParams(),
                   exact: bool = False) -> np.ndarray:
    """Integrate a recording's commands from its start pose.

    Parameters
    ----------
    recording : Recording
    times : (n,) array_like, optional
        Seconds since ``t0`` inside ``[0, duration]``; default the scan times.
    params : AckermannParams
        Used for ``"ackermann"`` recordings only.
    exact : bool
        Ackermann only: the exact arc rather than the published Euler step.

    Returns
    -------
    (n, 3) ndarray
        Poses at ``times`` (or (J, 3) at the scans): the pose at the boundary before each time moved
        by the held command for the rest of the way.
    """
    poses = segment_poses(recording, params, exact)
    if times is None:
        return poses[recording.scan_after]
    times = np.atleast_1d(np.asarray(times, dtype=float))
    boundaries = recording.segment_time
    if times.size and (times.min() < -BOUNDARY_TOLERANCE or times.max() > boundaries[-1] + BOUNDARY_TOLERANCE
                       or np.isnan(times).any()):
        raise DatasetError(f"times: must lie in [0, duration = {boundaries[-1]}] s")
    k = np.clip(np.searchsorted(boundaries, times, side="right") - 1, 0, len(recording.control_dt) - 1)
    rest = times - boundaries[k]
    if recording.motion_model == "unicycle":
        return unicycle(poses[k], recording.controls[k], rest)
    return ackermann(poses[k], recording.controls[k], rest, params, exact)


def compose(poses, deltas):
    """``poses (+) deltas``: apply a relative pose in the frame of ``poses``, both (..., 3).

    ``(x + cos(phi) dx - sin(phi) dy, y + sin(phi) dx + cos(phi) dy, wrap(phi + dphi))``.
    """
    poses, deltas = np.asarray(poses, dtype=float), np.asarray(deltas, dtype=float)
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    return np.stack([poses[..., 0] + c * deltas[..., 0] - s * deltas[..., 1],
                     poses[..., 1] + s * deltas[..., 0] + c * deltas[..., 1],
                     wrap_angle(poses[..., 2] + deltas[..., 2])], axis=-1)


def between(a, b):
    """The relative pose ``a^-1 (+) b`` (b seen from a), both (..., 3): the inverse of :func:`compose`."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def dead_reckoning_from(recording, starts, length: float, start_poses,
                        params: AckermannParams = AckermannParams(), exact: bool = False) -> np.ndarray:
    """Dead reckoning over windows ``[s, s + length]`` from given poses at their starts.

    Both motion models commute with rigid motions of the plane, so the pose reached from
    ``start_poses`` is ``start_poses (+) (DR(s)^-1 (+) DR(s + length))`` for the dead reckoning DR of
    the whole drive.

    Parameters
    ----------
    starts : (n,) ndarray
        Window starts (s since ``t0``), with ``starts + length <= duration``.
    length : float
    start_poses : (n, 3) ndarray

    Returns
    -------
    (n, 3) ndarray
        Poses at ``starts + length``.
    """
    starts = np.asarray(starts, dtype=float)
    a = dead_reckoning(recording, starts, params, exact)
    b = dead_reckoning(recording, starts + length, params, exact)
    return compose(start_poses, between(a, b))
