"""Which GPS fixes to trust: agreement with the dead-reckoned path, locally and rigidly aligned.

GPS in Victoria Park has gaps, the first fixes after a gap are often metres off, some fixes jump by
tens or a hundred metres, and there are stretches of seconds with a constant offset of a few metres
(multipath).  Speed tests between consecutive fixes catch the jumps but not the offset stretches,
whose fixes agree with each other.  The test here compares every fix with the dead-reckoned path
instead, which is accurate in shape over a few seconds but not in position or heading:

1. for fix i, fit a rigid motion (rotation + translation, least squares) that maps the dead-reckoned
   positions of the *other* trusted fixes within ``window`` seconds onto their GPS positions;
2. the residual of fix i is its distance from its own mapped dead-reckoned position;
3. trusted fixes are those with a residual within a threshold, starting from a generous threshold
   (so that gross jumps do not pull the first fits) and halving it down to ``tolerance``.

A fix with fewer than ``min_fixes`` trusted neighbours in its window cannot be checked and is not
trusted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fastslam_lite.errors import DatasetError


@dataclass(frozen=True)
class GpsRule:
    """Parameters of the GPS check.

    Attributes
    ----------
    window : float
        Half-width (s) of the window of neighbours each fix is aligned with.
    tolerance : float
        Largest residual (m) of a trusted fix.
    start_threshold : float
        The first pass's threshold (m); halved each pass down to ``tolerance``.
    min_fixes : int
        Fewest trusted neighbours a fix needs to be checked.
    heading_distance : float
        The start heading is fitted on the trusted fixes of the first this many metres travelled.
    """

    window: float = 10.0
    tolerance: float = 3.0
    start_threshold: float = 50.0
    min_fixes: int = 5
    heading_distance: float = 20.0

    def __post_init__(self):
        for name in ("window", "tolerance", "start_threshold", "heading_distance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise DatasetError(f"{name}: must be a positive finite number, got {v!r}")
        if not (isinstance(self.min_fixes, int) and self.min_fixes >= 2):
            raise DatasetError(f"min_fixes: must be an integer >= 2, got {self.min_fixes!r}")

    @property
    def thresholds(self) -> list[float]:
        """The passes' thresholds: ``start_threshold`` halved down to ``tolerance``, which ends twice."""
        out = [self.start_threshold]
        while out[-1] / 2 > self.tolerance:
            out.append(out[-1] / 2)
        return [max(t, self.tolerance) for t in out] + [self.tolerance, self.tolerance]


@dataclass(frozen=True)
class GpsCheck:
    """Outcome of :func:`check_gps`.

    Attributes
    ----------
    valid : (G,) bool ndarray
    residual : (G,) ndarray
        Distance (m) of each fix from its locally aligned dead-reckoned position (inf if unchecked).
    neighbours : (G,) int ndarray
        Trusted neighbours in each fix's window at the last pass.
    """

    valid: np.ndarray
    residual: np.ndarray
    neighbours: np.ndarray


def rigid_fit(source, target):
    """Least-squares rotation and translation mapping ``source`` (n, 2) onto ``target`` (n, 2).

    With centred points ``a = source - mean``, ``b = target - mean``, the rotation angle is
    ``atan2(sum a x b, sum a . b)`` (2-D Procrustes) and the translation maps the means.

    Returns
    -------
    theta : float
        Rotation (rad).
    translation : (2,) ndarray
    """
    source, target = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    a = source - source.mean(axis=0)
    b = target - target.mean(axis=0)
    theta = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a * b)))
    c, s = math.cos(theta), math.sin(theta)
    rotated_mean = np.array([[c, -s], [s, c]]) @ source.mean(axis=0)
    return theta, target.mean(axis=0) - rotated_mean


def windowed_residuals(time, gps_xy, reference_xy, trusted, window: float):
    """Residual of each fix against the reference rigidly fitted to its trusted neighbours.

    The window sums of the Procrustes fit are differences of cumulative sums, and a fix's own term
    is subtracted (leave one out), so all G fits cost O(G).

    Parameters
    ----------
    time : (G,) ndarray
        Increasing fix times (s).
    gps_xy, reference_xy : (G, 2) ndarray
        GPS and dead-reckoned positions at the fix times.
    trusted : (G,) bool ndarray
        Fixes that may take part in the fits.
    window : float
        Half-width (s).

    Returns
    -------
    residual : (G,) ndarray
        ``|g_i - (R(theta_i) (x_i - xbar_i) + gbar_i)|``.
    neighbours : (G,) int ndarray
        Trusted fixes (other than i) in the window.
    """
    # Centre on the first point so the cumulative sums stay small.
    g = gps_xy - gps_xy[0]
    x = reference_xy - reference_xy[0]
    m = trusted.astype(float)
    terms = np.column_stack([m, m * x[:, 0], m * x[:, 1], m * g[:, 0], m * g[:, 1],
                             m * (x[:, 0] * g[:, 0] + x[:, 1] * g[:, 1]),
                             m * (x[:, 0] * g[:, 1] - x[:, 1] * g[:, 0])])
    total = np.vstack([np.zeros((1, terms.shape[1])), np.cumsum(terms, axis=0)])
    lo = np.searchsorted(time, time - window, side="left")
    hi = np.searchsorted(time, time + window, side="right")
    sums = total[hi] - total[lo] - terms
    n = sums[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        xbar = sums[:, 1:3] / n[:, None]
        gbar = sums[:, 3:5] / n[:, None]
        dot = sums[:, 5] - n * np.sum(xbar * gbar, axis=1)
        cross = sums[:, 6] - n * (xbar[:, 0] * gbar[:, 1] - xbar[:, 1] * gbar[:, 0])
        theta = np.arctan2(cross, dot)
        d = x - xbar
        c, s = np.cos(theta), np.sin(theta)
        predicted = np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]]) + gbar
        residual = np.hypot(*(g - predicted).T)
    return np.where(n > 0, residual, np.inf), np.rint(n).astype(np.int64)


def check_gps(time, gps_xy, reference_xy, rule: GpsRule = GpsRule()) -> GpsCheck:
    """Mark the fixes that agree with the reference path (see the module's docstring).

    Parameters
    ----------
    time : (G,) ndarray
    gps_xy, reference_xy : (G, 2) ndarray
    rule : GpsRule

    Returns
    -------
    GpsCheck
    """
    time = np.asarray(time, dtype=float)
    if len(time) == 0:
        return GpsCheck(np.zeros(0, bool), np.zeros(0), np.zeros(0, np.int64))
    trusted = np.ones(len(time), dtype=bool)
    for threshold in rule.thresholds:
        residual, neighbours = windowed_residuals(time, gps_xy, reference_xy, trusted, rule.window)
        trusted = (residual <= threshold) & (neighbours >= rule.min_fixes)
    return GpsCheck(trusted, residual, neighbours)
