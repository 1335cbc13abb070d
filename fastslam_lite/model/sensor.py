"""Range-bearing sensor: observation model h(x, m), its Jacobians, the inverse model and the view.

For a pose ``x = (x, y, phi)`` and a landmark ``m = (mx, my)``, with ``d = m - (x, y)`` and
``q = |d|^2``::

    h(x, m) = [ sqrt(q), wrap(atan2(dy, dx) - phi) ]

The field of view is a disc sector: range at most ``max_range`` and relative bearing strictly inside
``(-fov_half_angle, fov_half_angle)``; the default is the front half-disc of 5 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fastslam_lite.model.angles import wrap_angle


@dataclass(frozen=True)
class SensorParams:
    """Sensor parameters (Bailey & Nieto's defaults and the thesis's 5 m range).

    Attributes
    ----------
    max_range : float
        Maximum detection range (m).
    fov_half_angle : float
        Half the field of view (rad); default 90 deg, the front half-disc.
    sigma_range : float
        Range noise standard deviation (m).
    sigma_bearing : float
        Bearing noise standard deviation (rad), default 1 deg.
    every : int
        Control steps per observation step.  8 steps of 0.025 s give the nominal 0.2 s; Bailey's
        MATLAB code accumulates a float timer and in fact fires every 9th step, so set 9 to match it.
    """

    max_range: float = 5.0
    fov_half_angle: float = math.radians(90.0)
    sigma_range: float = 0.1
    sigma_bearing: float = math.radians(1.0)
    every: int = 8

    def __post_init__(self):
        for name in ("max_range", "sigma_range", "sigma_bearing"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {v!r}")
        if not (0 < self.fov_half_angle <= math.pi):
            raise ValueError(f"fov_half_angle: must be in (0, pi], got {self.fov_half_angle!r}")
        if not (isinstance(self.every, int) and self.every >= 1):
            raise ValueError(f"every: must be an integer >= 1, got {self.every!r}")

    @property
    def R(self) -> np.ndarray:
        """Observation noise covariance ``diag(sigma_r^2, sigma_b^2)``, (2, 2)."""
        return np.diag([self.sigma_range ** 2, self.sigma_bearing ** 2])


def chi2_gate(probability: float) -> float:
    """The chi^2 gate on a range-bearing innovation's squared Mahalanobis distance ``d^2``: the
    ``probability`` quantile of chi^2 with 2 degrees of freedom, ``-2 log(1 - probability)`` in
    closed form (9.21 for 0.99)."""
    return -2.0 * math.log1p(-probability)


def observe(poses, landmarks):
    """Observation model h(x, m): range and wrapped relative bearing.

    Parameters
    ----------
    poses : (..., 3) ndarray
    landmarks : (..., 2) ndarray
        Broadcastable with ``poses[..., :2]``.

    Returns
    -------
    (..., 2) ndarray
        ``[range, bearing]``.
    """
    dx = landmarks[..., 0] - poses[..., 0]
    dy = landmarks[..., 1] - poses[..., 1]
    return np.stack([np.hypot(dx, dy), wrap_angle(np.arctan2(dy, dx) - poses[..., 2])], axis=-1)


def jacobian_landmark(poses, landmarks):
    """Jacobian of h with respect to the landmark, ``dh/dm``, shape (..., 2, 2).

    ``[[dx/r, dy/r], [-dy/q, dx/q]]`` with ``q = r^2``.
    """
    dx = landmarks[..., 0] - poses[..., 0]
    dy = landmarks[..., 1] - poses[..., 1]
    q = dx * dx + dy * dy
    r = np.sqrt(q)
    return np.stack([np.stack([dx / r, dy / r], -1), np.stack([-dy / q, dx / q], -1)], -2)


def jacobian_pose(poses, landmarks):
    """Jacobian of h with respect to the pose, ``dh/dx``, shape (..., 2, 3).

    ``[[-dx/r, -dy/r, 0], [dy/q, -dx/q, -1]]``.  FastSLAM 1.0 takes the sampled pose as exact, so
    only FastSLAM 2.0-style proposals would need it; it is kept for completeness and tested.
    """
    dx = landmarks[..., 0] - poses[..., 0]
    dy = landmarks[..., 1] - poses[..., 1]
    q = dx * dx + dy * dy
    r = np.sqrt(q)
    zero = np.zeros_like(q)
    return np.stack(
        [np.stack([-dx / r, -dy / r, zero], -1), np.stack([dy / q, -dx / q, zero - 1.0], -1)], -2
    )


def inverse_observe(poses, z):
    """Inverse observation model: the landmark position that would produce ``z`` from ``poses``.

    ``m = (x, y) + r [cos(phi + b), sin(phi + b)]``; shapes (..., 3), (..., 2) -> (..., 2).
    """
    a = poses[..., 2] + z[..., 1]
    return np.stack([poses[..., 0] + z[..., 0] * np.cos(a), poses[..., 1] + z[..., 0] * np.sin(a)], -1)


def jacobian_inverse(poses, z):
    """Jacobian of :func:`inverse_observe` with respect to ``z = (r, b)``, shape (..., 2, 2).

    ``G = [[cos a, -r sin a], [sin a, r cos a]]`` with ``a = phi + b``; a new landmark's covariance
    is ``G R G^T``.
    """
    a = poses[..., 2] + z[..., 1]
    c, s, r = np.cos(a), np.sin(a), z[..., 0]
    return np.stack([np.stack([c, -r * s], -1), np.stack([s, r * c], -1)], -2)


def in_view(poses, landmarks, params: SensorParams):
    """Whether each landmark lies in the sensor's field of view from each pose.

    In view means ``range <= max_range`` and ``|relative bearing| < fov_half_angle``.  The bearing
    test is done without ``atan2``: the angle between heading and landmark is below ``alpha`` exactly
    when ``along > r cos(alpha)``, with ``along`` the landmark's coordinate along the heading.

    Parameters
    ----------
    poses : (..., 3) ndarray
    landmarks : (..., 2) ndarray
        Broadcastable with ``poses[..., :2]``; e.g. poses ``(B, N, 1, 3)`` with landmarks
        ``(B, N, M, 2)`` gives ``(B, N, M)``.

    Returns
    -------
    (...) bool ndarray
    """
    return in_view_offsets(landmarks[..., 0] - poses[..., 0], landmarks[..., 1] - poses[..., 1],
                           np.cos(poses[..., 2]), np.sin(poses[..., 2]), params)


def in_view_offsets(dx, dy, cos_heading, sin_heading, params: SensorParams):
    """:func:`in_view` from the landmark offsets ``(dx, dy)`` and the heading's cosine and sine.

    For callers that test many landmarks from the same poses and compute the trigonometry once.
    All arguments broadcast; returns a bool array.
    """
    q = dx * dx + dy * dy
    along = dx * cos_heading + dy * sin_heading
    inside = q <= params.max_range ** 2
    if params.fov_half_angle == math.pi / 2:
        # The default half-disc: strictly in front.
        return inside & (along > 0.0)
    return inside & (along > np.sqrt(q) * math.cos(params.fov_half_angle))
