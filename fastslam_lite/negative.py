"""Negative landmark information: which landmarks were expected but missed, and when to prune.

At every observation step, and separately for every particle, a landmark of that particle's map is
*expected* when its estimated mean lies in the sensor's field of view from that particle's predicted
pose (:func:`expected`).  An expected landmark that was not observed is *missed*.  A policy decides
what a miss does (thesis, section 2.5):

``Original``
    Nothing: FastSLAM 1.0 as published.
``Counter`` (method 1)
    Every landmark counts how often it was seen (1 at creation, +1 per observation) and missed
    (+1 per miss); it is pruned when ``seen / missed < threshold``.
``Ellipse`` (method 2)
    A missed landmark's 2x2 covariance is multiplied by ``factor``; it is pruned when the product of
    the diagonal, ``P[0,0] * P[1,1]``, exceeds ``threshold``.

A policy only acts on the landmarks missed at this step, so a landmark observed now is never pruned
now.  Pruning removes the landmark from that one particle's map.  Policies are small frozen
dataclasses that validate and carry their parameters; the compiled filter applies them by their
``code`` and ``parameters`` (:func:`fastslam_lite.kernel.on_miss` holds the rules as executed, and
:func:`fastslam_lite.reference.on_miss` the same rules in numpy for the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernel
from .sensor import SensorParams, in_view


def _positive_finite(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class Original:
    """FastSLAM 1.0 without negative information: a miss changes nothing."""

    name = "original"
    code = kernel.ORIGINAL

    @property
    def parameters(self) -> tuple:
        """The three numbers the kernel's rule reads (unused here)."""
        return (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Counter:
    """Method 1: prune when ``seen / missed < threshold`` (default 1: missed more often than seen).

    The counts themselves are kept by the filter for every variant, so that they can be reported;
    this policy only reads them.
    """

    threshold: float = 1.0
    name = "counter"
    code = kernel.COUNTER

    def __post_init__(self):
        _positive_finite("counter_threshold", self.threshold)

    @property
    def parameters(self) -> tuple:
        """``(threshold, -, -)`` for the kernel's rule."""
        return (float(self.threshold), 0.0, 0.0)


@dataclass(frozen=True)
class Ellipse:
    """Method 2: inflate a missed landmark's covariance by ``factor``; prune past ``threshold``.

    The two effects can be separated (the ablations of :mod:`fastslam_lite.experiment`):
    ``threshold = inf`` inflates without pruning; ``inflate = False`` prunes without inflating: the
    covariance the filter uses is left alone and the bound is applied to the covariance the method
    *would* have, ``P[0,0] * P[1,1] * factor^(2 k)`` after ``k`` consecutive misses.  With no
    observation between the misses that is exactly the product the inflating method tests.
    """

    factor: float = 2.0
    threshold: float = 0.5
    inflate: bool = True
    name = "ellipse"
    code = kernel.ELLIPSE

    def __post_init__(self):
        _positive_finite("ellipse_factor", self.factor)
        if self.factor < 1.0:
            raise ValueError(f"ellipse_factor: must be >= 1 (a miss cannot make a landmark more certain), "
                             f"got {self.factor!r}")
        if not (isinstance(self.threshold, (int, float)) and self.threshold > 0 and not math.isnan(self.threshold)):
            raise ValueError(f"ellipse_threshold: must be a positive number (inf allowed), got {self.threshold!r}")

    @property
    def parameters(self) -> tuple:
        """``(factor, threshold, inflate)`` for the kernel's rule."""
        return (float(self.factor), float(self.threshold), 1.0 if self.inflate else 0.0)


def expected(poses, means, exists, params: SensorParams):
    """Expected set: landmarks of each particle's map in view from that particle's pose.

    Parameters
    ----------
    poses : (..., N, 3) ndarray
        Predicted particle poses.
    means : (..., N, M, 2) ndarray
        Landmark means of each particle's map.
    exists : (..., N, M) bool ndarray
        Which landmarks each particle's map holds.

    Returns
    -------
    (..., N, M) bool ndarray
    """
    return exists & in_view(poses[..., None, :], means, params)
