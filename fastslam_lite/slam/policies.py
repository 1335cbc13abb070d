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
``Existence`` (method 3)
    A binary Bayes filter on "the landmark exists" in log odds (Probabilistic Robotics, 13.4;
    Montemerlo & Thrun 2003): created at ``initial``, ``+hit`` per detection, ``+miss`` per expected
    miss, pruned below ``prune``.  The thesis's counter is the special case (1, +1, -1, 0).

A policy only acts on the landmarks missed at this step, so a landmark observed now is never pruned
now.  Pruning removes the landmark from that one particle's map.  Policies are small frozen
dataclasses that validate and carry their parameters; the compiled filter applies them by their
``code`` and ``parameters`` (:func:`fastslam_lite.slam.kernel.on_miss` holds the rules as executed, and
:func:`fastslam_lite.slam.oracle.on_miss` the same rules in numpy for the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fastslam_lite.model.sensor import SensorParams, chi2_gate, in_view
from fastslam_lite.slam import state


def _positive_finite(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class Original:
    """FastSLAM 1.0 without negative information: a miss changes nothing."""

    name = "original"
    code = state.ORIGINAL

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
    code = state.COUNTER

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
    code = state.ELLIPSE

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


#: The existence model's guards: a sensor model with Pd = 1 deletes a landmark at its first miss
#: (log(1 - Pd) = -inf) and one with Pfa = 0 trusts a detection infinitely (log(Pd / 0) = +inf).
MODEL_PD_CAP = 0.9
MODEL_PFA_FLOOR = 0.01


def logit(p: float) -> float:
    """``log(p / (1 - p))``."""
    return math.log(p / (1.0 - p))


def false_alarm_probability(clutter_rate: float, sensor: SensorParams = SensorParams(),
                            gate_probability: float = 0.99) -> float:
    """Pfa: the chance that a scan's clutter puts a false detection inside one landmark's gate.

    Clutter is uniform over the field of view (a sector of area ``alpha r_max^2``, alpha the half
    angle).  A landmark's chi^2 gate ``d^2 <= g`` (2 dof) is, for a landmark known far better than the
    sensor, the ellipse with semi-axes ``sqrt(g) sigma_r`` and ``sqrt(g) r sigma_b`` in the plane,
    of area ``pi g sigma_r sigma_b r``; at the mean range of a point uniform in the sector,
    ``r = 2 r_max / 3``::

        Pfa = lambda * pi g sigma_r sigma_b (2 r_max / 3) / (alpha r_max^2)      (capped below 1)
    """
    gate = chi2_gate(gate_probability)
    area_gate = math.pi * gate * sensor.sigma_range * sensor.sigma_bearing * (2.0 * sensor.max_range / 3.0)
    area_fov = sensor.fov_half_angle * sensor.max_range ** 2
    return min(clutter_rate * area_gate / area_fov, 0.99)


def existence_increments(detection_probability: float, false_alarm_probability: float):
    """``(hit, miss)`` log-likelihood ratios of the existence filter (negative-information notes):

        hit  = log(Pd / Pfa),    miss = log((1 - Pd) / (1 - Pfa))

    with the model's Pd capped at :data:`MODEL_PD_CAP` and its Pfa floored at
    :data:`MODEL_PFA_FLOOR`, so that both stay finite.
    """
    pd_ = min(detection_probability, MODEL_PD_CAP)
    pfa = max(false_alarm_probability, MODEL_PFA_FLOOR)
    return math.log(pd_ / pfa), math.log((1.0 - pd_) / (1.0 - pfa))


_HIT, _MISS = existence_increments(1.0, 0.0)


@dataclass(frozen=True)
class Existence:
    """Method 3: the log odds ``l`` that a landmark exists, a binary Bayes filter per landmark.

    ``l`` starts at ``initial`` when the landmark is created, adds ``hit`` for each detection
    associated with it (then is clamped to at most ``clamp``, so that a landmark seen for a long
    time can still be deleted after a few misses) and ``miss`` for each expected miss; the landmark
    is pruned when ``l < prune``.  The defaults come from the sensor model of the thesis's
    regime (Pd = 1, no clutter) through :func:`existence_increments`: ``hit = log(0.9 / 0.01)``,
    ``miss = log(0.1 / 0.99)``; ``initial = logit(0.5) + hit`` (the creating detection is the
    first hit) and ``prune = logit(0.05)``.  :meth:`from_sensor` derives them for another sensor.
    With ``(1, 1, -1, 0, inf)`` it makes exactly the counter's decisions (threshold 1).
    """

    initial: float = _HIT
    hit: float = _HIT
    miss: float = _MISS
    prune: float = field(default_factory=lambda: logit(0.05))
    clamp: float = math.inf
    name = "existence"
    code = state.EXISTENCE

    def __post_init__(self):
        for name in ("initial", "hit", "miss", "prune"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"existence_{name}: must be a finite number, got {v!r}")
        if self.hit <= 0:
            raise ValueError(f"existence_hit: must be > 0 (a detection is evidence for the landmark), got {self.hit!r}")
        if self.miss >= 0:
            raise ValueError(f"existence_miss: must be < 0 (a miss is evidence against it), got {self.miss!r}")
        if not self.prune < self.initial:
            raise ValueError(f"existence_prune: must be below existence_initial ({self.initial!r}), got {self.prune!r}")
        if isinstance(self.clamp, bool) or not isinstance(self.clamp, (int, float)) or not self.clamp >= self.initial:
            raise ValueError(f"existence_clamp: must be >= existence_initial ({self.initial!r}; inf allowed), "
                             f"got {self.clamp!r}")

    @classmethod
    def from_sensor(cls, detection_probability=1.0, false_alarm_probability=0.0, prior=0.5,
                    prune_probability=0.05, clamp=math.inf):
        """The filter for a sensor with detection probability Pd and false-alarm probability Pfa
        (:func:`false_alarm_probability`); ``initial = logit(prior) + hit``, ``prune =
        logit(prune_probability)``."""
        hit, miss = existence_increments(detection_probability, false_alarm_probability)
        return cls(initial=logit(prior) + hit, hit=hit, miss=miss, prune=logit(prune_probability), clamp=clamp)

    @property
    def parameters(self) -> tuple:
        """``(initial, hit, miss, prune, clamp)`` for the kernel's rule."""
        return (float(self.initial), float(self.hit), float(self.miss), float(self.prune), float(self.clamp))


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
