"""One configuration of the study: a world, its misses, every variant and seed, one tidy table.

A configuration is (environment, landmark density, miss rate) plus the filter and policy parameters
(:class:`ExperimentConfig`).  :func:`run_configuration` simulates the truth once, draws each seed's
world randomness (odometry noise, sensor noise, miss draws, the sensor's detections and clutter), and
runs every (seed, variant) pair as one row of a single batched filter.  Variants of one seed share
everything random (common random numbers); that is what makes the paired comparisons of
:mod:`fastslam_lite.stats` meaningful.

Random streams, per seed ``s``::

    SeedSequence(s) -> world -> odometry, sensor, misses, detection, clutter
                    -> filter -> motion (shared by the seed's variants), resampling (one per variant,
                                 all identically seeded)

``detection`` and ``clutter`` are the world's children 4 and 5: ``SeedSequence.spawn`` numbers its
children, so adding them left the first three, and every result made before them, unchanged.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import subprocess
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import poisson

from . import __version__
from .angles import wrap_angle
from .environments import ENVIRONMENTS, make_world
from .files import atomic_target
from .filter import BatchInput, BatchResult, FilterParams, ParticleSet, RESAMPLERS, run_batch
from .negative import Counter, Ellipse, Existence, Original, false_alarm_probability
from .references import dead_reckoning, localise
from .scenarios import DEFAULT_SEVERITY, SCENARIOS, WORLD_CHANGES, WorldChange, draw_world_change
from .sensor import SensorParams, in_view, observe
from .vehicle import VehicleParams, odometry, simulate_truth
from .world import World

VARIANTS = ("original-nomiss", "original", "counter", "ellipse")
#: Ablations of method 2: its two effects separately.
ABLATIONS = ("ellipse-inflate-only", "ellipse-prune-only")
#: Methods beyond the thesis: method 3, the log-odds existence filter.
EXTRA_METHODS = ("existence",)
ALL_VARIANTS = VARIANTS + ABLATIONS + EXTRA_METHODS
ASSOCIATIONS = ("known", "unknown")
#: ``association="both"`` runs every variant with each mode, labelled ``variant/known`` and
#: ``variant/unknown``, on the same data.
ASSOCIATION_MODES = ASSOCIATIONS + ("both",)
#: Runs for context on the same data (:mod:`fastslam_lite.references`): ``original`` with known
#: association in the world without the scenario, localisation with the true current map, and dead
#: reckoning.
REFERENCES = ("unchanged", "true-map", "dead-reckoning")
MISS_MODELS = ("per-pass", "per-observation")
LANDMARK_DENSITIES = (25, 50, 75)
#: Refuse a batch whose particle arrays would need more than this share of physical memory.
MEMORY_SHARE = 0.8
#: Candidate false detections drawn per scan, whatever the clutter rate, so that the positions do not
#: depend on it; a scan's count exceeds it with probability below 1e-12 for rates up to 40 per scan.
CLUTTER_POOL = 100


class ConfigError(ValueError):
    """A parameter outside what is allowed; the message names the parameter, its value and the range."""


def _check_number(name, value, *, low=None, high=None, low_open=False, integer=False, allow_inf=False):
    ok_type = (isinstance(value, (int, np.integer)) if integer
               else isinstance(value, (int, float, np.integer, np.floating)))
    if isinstance(value, bool) or not ok_type:
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{name}: must be {kind}, got {value!r}")
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise ConfigError(f"{name}: must be finite, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        bound = f"> {low}" if low_open else f">= {low}"
        raise ConfigError(f"{name}: must be {bound}, got {value!r}")
    if high is not None and value > high:
        raise ConfigError(f"{name}: must be <= {high}, got {value!r}")


@dataclass(frozen=True)
class ExperimentConfig:
    """Parameters of one configuration (every default is the protocol's).

    Attributes
    ----------
    environment : str
        One of the study's environments ``'1'``..``'6'``; ignored when ``map_path`` is given.
    landmarks : int
        Landmark density, one of 25, 50, 75; ignored when ``map_path`` is given.
    miss_rate : float
        p in [0, 1]: probability of a miss in laps 2 and onwards.
    seeds : tuple of int
        Seeds (>= 0) to run; each gives its own odometry, sensor noise, misses and filter draws.
    particles : int
        N, particles per run.
    variants : tuple of str
        Any of ``ALL_VARIANTS``.
    counter_threshold : float
        Method 1: prune when seen / missed < threshold.
    ellipse_factor, ellipse_threshold : float
        Method 2: covariance inflation per miss (>= 1; 1 inflates nothing), and the bound on
        P[0,0] * P[1,1].
    miss_model : {'per-pass', 'per-observation'}
    laps : int
        Laps driven (>= 2, so that there is a last lap to compare after a lap without misses).
    map_path : str or None
        A user's ``kind,x,y`` map file instead of a study environment.
    sensor_every : int
        Control steps per observation step (8; Bailey's code in effect uses 9).
    resampler : {'stratified', 'systematic'}
    detection_probability : float
        Pd in (0, 1]: the sensor detects each landmark in its field of view independently with this
        probability at every observation step of every lap, for every variant (the study's injected
        misses of laps 2+ come on top).  1 detects every landmark in view.
    clutter_rate : float
        lambda >= 0 (finite): false detections per scan, Poisson(lambda), uniform in area over the field
        of view.  With known association each becomes a landmark id of its own.
    association : {'known', 'unknown'}
        ``known``: observations carry their landmark's id (the thesis).  ``unknown``: each particle
        associates them by maximum likelihood within a chi^2 gate (:mod:`fastslam_lite.kernel`).
    gate_probability : float
        Unknown association's gate, in (0, 1): 0.99 accepts ``d^2 <= 9.21``.
    gate_drift : float
        Unknown association: the factor (>= 0) on the dead-reckoning drift since a landmark was
        last seen that its gate allows for (:func:`fastslam_lite.filter.drift_rates`; 0: none).
    new_landmark_likelihood : float or None
        p0 > 0, the weight factor of an observation that starts a landmark.  None: 1 with known
        association (the thesis), and with unknown association the likelihood of a re-observation
        at the edge of the gate (:func:`gate_likelihood`), so that a particle gains nothing by
        starting a landmark rather than taking an association the gate still allows.
    existence_initial, existence_hit, existence_miss, existence_prune : float or None
        Method 3's log odds (:class:`~fastslam_lite.negative.Existence`); None derives them from
        the sensor model (``detection_probability``, the false-alarm probability of
        ``clutter_rate`` in the gate; :meth:`Existence.from_sensor`).
    existence_clamp : float or None
        Method 3's upper bound on the log odds (None: no bound).
    scenario : str
        One of ``SCENARIOS`` (:mod:`fastslam_lite.scenarios`): ``static`` (the thesis), ``vanish``
        or ``relocate`` (a fraction of the landmarks vanishes or moves after lap 1), ``clutter``
        (false detections at the rate ``severity``) or ``dropout`` (detection probability
        ``severity``).
    severity : float or None
        The scenario's q (vanish, relocate; in [0, 1]), lambda (clutter; >= 0) or Pd (dropout; in
        (0, 1]); None takes ``DEFAULT_SEVERITY``.  Static has none.
    references : tuple of str
        Any of ``REFERENCES``, run on the same data for context (rows labelled by the reference).
    """

    environment: str = "5"
    landmarks: int = 50
    miss_rate: float = 0.25
    seeds: tuple = (0,)
    particles: int = 100
    variants: tuple = VARIANTS
    counter_threshold: float = 1.0
    ellipse_factor: float = 2.0
    ellipse_threshold: float = 0.5
    miss_model: str = "per-pass"
    laps: int = 3
    map_path: str | None = None
    sensor_every: int = 8
    resampler: str = "stratified"
    detection_probability: float = 1.0
    clutter_rate: float = 0.0
    association: str = "known"
    gate_probability: float = 0.99
    gate_drift: float = 1.0
    new_landmark_likelihood: float | None = None
    existence_initial: float | None = None
    existence_hit: float | None = None
    existence_miss: float | None = None
    existence_prune: float | None = None
    existence_clamp: float | None = None
    scenario: str = "static"
    severity: float | None = None
    references: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "environment", str(self.environment))
        object.__setattr__(self, "seeds", tuple(self.seeds) if not isinstance(self.seeds, (int, np.integer)) else (self.seeds,))
        object.__setattr__(self, "variants", tuple(self.variants))
        if not isinstance(self.references, (list, tuple)):
            raise ConfigError(f"references: must be a list of reference names, got {self.references!r}")
        object.__setattr__(self, "references", tuple(self.references))
        if self.map_path is None:
            if self.environment not in ENVIRONMENTS:
                raise ConfigError(f"environment: unknown {self.environment!r}; allowed: {', '.join(ENVIRONMENTS)}")
            if self.landmarks not in LANDMARK_DENSITIES or isinstance(self.landmarks, bool):
                raise ConfigError(f"landmarks: {self.landmarks!r} is not allowed; allowed: "
                                  f"{', '.join(map(str, LANDMARK_DENSITIES))}")
        _check_number("miss_rate", self.miss_rate, low=0.0, high=1.0)
        if not self.seeds:
            raise ConfigError("seeds: at least one seed is needed")
        for s in self.seeds:
            _check_number("seeds", s, low=0, integer=True)
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"seeds: must be distinct, got {self.seeds!r}")
        _check_number("particles", self.particles, low=1, integer=True)
        if not self.variants:
            raise ConfigError("variants: at least one variant is needed")
        for v in self.variants:
            if v not in ALL_VARIANTS:
                raise ConfigError(f"variants: unknown {v!r}; allowed: {', '.join(ALL_VARIANTS)}")
        if len(set(self.variants)) != len(self.variants):
            raise ConfigError(f"variants: must be distinct, got {self.variants!r}")
        _check_number("counter_threshold", self.counter_threshold, low=0.0, low_open=True)
        _check_number("ellipse_factor", self.ellipse_factor, low=1.0)
        _check_number("ellipse_threshold", self.ellipse_threshold, low=0.0, low_open=True)
        if self.miss_model not in MISS_MODELS:
            raise ConfigError(f"miss_model: unknown {self.miss_model!r}; allowed: {', '.join(MISS_MODELS)}")
        _check_number("laps", self.laps, low=2, integer=True)
        _check_number("sensor_every", self.sensor_every, low=1, integer=True)
        if self.resampler not in RESAMPLERS:
            raise ConfigError(f"resampler: unknown {self.resampler!r}; allowed: {', '.join(RESAMPLERS)}")
        _check_number("detection_probability", self.detection_probability, low=0.0, low_open=True, high=1.0)
        _check_number("clutter_rate", self.clutter_rate, low=0.0)
        if self.association not in ASSOCIATION_MODES:
            raise ConfigError(f"association: unknown {self.association!r}; allowed: {', '.join(ASSOCIATION_MODES)}")
        self._check_scenario()
        for r in self.references:
            if r not in REFERENCES:
                raise ConfigError(f"references: unknown {r!r}; allowed: {', '.join(REFERENCES)}")
        if len(set(self.references)) != len(self.references):
            raise ConfigError(f"references: must be distinct, got {self.references!r}")
        _check_number("gate_probability", self.gate_probability, low=0.0, low_open=True, high=1.0)
        if self.gate_probability == 1.0:
            raise ConfigError("gate_probability: must be below 1 (a gate of probability 1 accepts everything)")
        _check_number("gate_drift", self.gate_drift, low=0.0)
        if self.new_landmark_likelihood is not None:
            _check_number("new_landmark_likelihood", self.new_landmark_likelihood, low=0.0, low_open=True)
        for name in ("existence_initial", "existence_hit", "existence_miss", "existence_prune"):
            if getattr(self, name) is not None:
                _check_number(name, getattr(self, name))
        if self.existence_clamp is not None:
            _check_number("existence_clamp", self.existence_clamp)
        if "existence" in self.variants:
            try:
                self.existence_policy()
            except ValueError as e:
                raise ConfigError(f"{e} (derived from detection_probability and clutter_rate unless set)") from None
        if self.map_path is not None:
            object.__setattr__(self, "map_path", str(self.map_path))
            if not Path(self.map_path).is_file():
                raise ConfigError(f"map_path: no such file {self.map_path!r}")

    @property
    def row_labels(self) -> tuple:
        """The filter rows' labels of each seed, in batch order: the variants, or with ``association
        = 'both'`` each variant with ``/known``, then each with ``/unknown``."""
        if self.association != "both":
            return self.variants
        return tuple(f"{v}/{mode}" for mode in ASSOCIATIONS for v in self.variants)

    @property
    def labels(self) -> tuple:
        """Every label of the configuration's run table: :attr:`row_labels`, then the references."""
        return self.row_labels + self.references

    def _check_scenario(self):
        if self.scenario not in SCENARIOS:
            raise ConfigError(f"scenario: unknown {self.scenario!r}; allowed: {', '.join(SCENARIOS)}")
        if self.severity is not None:
            if self.scenario == "static":
                raise ConfigError("severity: the static scenario has none; leave it None")
            if self.scenario in WORLD_CHANGES:
                _check_number("severity", self.severity, low=0.0, high=1.0)
            elif self.scenario == "clutter":
                _check_number("severity", self.severity, low=0.0)
            else:
                _check_number("severity", self.severity, low=0.0, low_open=True, high=1.0)
        if self.scenario == "clutter" and self.clutter_rate != 0:
            raise ConfigError("clutter_rate: the clutter scenario sets the rate through severity; leave clutter_rate 0")
        if self.scenario == "dropout" and self.detection_probability != 1:
            raise ConfigError("detection_probability: the dropout scenario sets it through severity; "
                              "leave detection_probability 1")

    @property
    def level(self) -> float | None:
        """The scenario's severity in effect (``severity`` or ``DEFAULT_SEVERITY``)."""
        return DEFAULT_SEVERITY[self.scenario] if self.severity is None else float(self.severity)

    @property
    def sensor_clutter_rate(self) -> float:
        """lambda in effect: ``clutter_rate``, or the clutter scenario's severity."""
        return self.level if self.scenario == "clutter" else float(self.clutter_rate)

    @property
    def sensor_detection_probability(self) -> float:
        """Pd in effect: ``detection_probability``, or the dropout scenario's severity."""
        return self.level if self.scenario == "dropout" else float(self.detection_probability)

    @property
    def label(self) -> str:
        """Environment label written into the records: the environment, or the map file's stem."""
        return Path(self.map_path).stem if self.map_path else self.environment

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def existence_policy(self) -> Existence:
        """Method 3 with this configuration's parameters, each None derived from the sensor model."""
        derived = Existence.from_sensor(self.sensor_detection_probability,
                                        false_alarm_probability(self.sensor_clutter_rate, SensorParams(),
                                                                self.gate_probability))
        given = {k: getattr(self, f"existence_{k}") for k in ("initial", "hit", "miss", "prune", "clamp")}
        # Replaced together, so that a clamp is checked against the initial log odds in effect.
        return dataclasses.replace(derived, **{k: v for k, v in given.items() if v is not None})

    def p0_for(self, association: str) -> float:
        """The new-landmark weight factor of one association mode."""
        if self.new_landmark_likelihood is not None:
            return float(self.new_landmark_likelihood)
        return 1.0 if association == "known" else gate_likelihood(SensorParams(), self.gate_probability)


def gate_likelihood(sensor: SensorParams, gate_probability: float) -> float:
    """The likelihood of a re-observation at the edge of the gate, for a landmark known as well as
    one observation can make it (``S = 2 R``):  ``exp(-g / 2) / (2 pi sqrt(det 2R))`` with
    ``g = chi2.ppf(gate_probability, 2) = -2 log(1 - gate_probability)``, i.e.
    ``(1 - gate_probability) / (4 pi sigma_r sigma_b)`` (about 0.46 in m, rad for the defaults)."""
    return (1.0 - gate_probability) / (4.0 * math.pi * sensor.sigma_range * sensor.sigma_bearing)


def load_world(config: ExperimentConfig) -> World:
    """The configuration's world: a study environment or the user's map file."""
    if config.map_path:
        return World.from_csv(config.map_path)
    return make_world(config.environment, config.landmarks)


def policy_for(variant: str, config: ExperimentConfig):
    """The negative-information policy of a variant, and whether misses are injected for it."""
    if variant == "original-nomiss":
        return Original(), False
    if variant == "original":
        return Original(), True
    if variant == "counter":
        return Counter(config.counter_threshold), True
    if variant == "ellipse":
        return Ellipse(config.ellipse_factor, config.ellipse_threshold), True
    if variant == "ellipse-inflate-only":
        return Ellipse(config.ellipse_factor, math.inf), True
    if variant == "ellipse-prune-only":
        return Ellipse(config.ellipse_factor, config.ellipse_threshold, inflate=False), True
    if variant == "existence":
        return config.existence_policy(), True
    raise ConfigError(f"variants: unknown {variant!r}; allowed: {', '.join(ALL_VARIANTS)}")


def estimate_memory(config: ExperimentConfig, n_landmarks: int, n_variants: int | None = None,
                    n_false: int = 0) -> int:
    """Bytes the batch's particle arrays need, with room for resampling's copies.

    Per (row, particle, map slot): mean 16 B, covariance 32 B, existence 1 B, three counters 12 B,
    and with unknown association the entry's origin 4 B, last consistent sighting 8 B and last
    sighting 24 B.  The slots are the ``n_landmarks`` true landmarks and ``n_false`` false
    detections (known association gives each false detection an id of its own,
    :func:`count_false_detections`), and with unknown association three per true landmark, the
    most its maps can grow to (:func:`fastslam_lite.filter.run_batch` allocates them as they
    fill).  The rows are ``n_variants`` (default: the variants) per seed: each association mode
    is a batch of its own.
    """
    rows = len(config.seeds) * (n_variants or len(config.variants))
    unknown = config.association in ("unknown", "both")
    slots = (3 if unknown else 1) * n_landmarks + n_false
    return int(3 * rows * config.particles * max(slots, 1) * (61 + 36 * unknown))


def check_memory(config: ExperimentConfig, n_landmarks: int, n_variants: int | None = None,
                 n_false: int = 0) -> None:
    """Refuse, before any work, a batch whose arrays would not fit in memory (message with the estimate)."""
    n_variants = n_variants or len(config.variants)
    need = estimate_memory(config, n_landmarks, n_variants, n_false)
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > MEMORY_SHARE * total:
        ids = f"{n_landmarks} landmarks" + (f" + {n_false} false detections" if n_false else "")
        advice = "use fewer particles or seeds" + (", or a lower clutter_rate" if n_false else "")
        raise ConfigError(
            f"particles: {config.particles} particles x {len(config.seeds)} seeds x {n_variants} "
            f"variants x {ids} need about {need / 2**30:.1f} GiB, more than "
            f"{MEMORY_SHARE:.0%} of this machine's {total / 2**30:.1f} GiB; {advice}"
        )


def seed_streams(seed: int):
    """The seed's independent streams.

    World: odometry, sensor (noise), misses, detection (Pd dropouts), clutter, change (the
    scenario's world change); filter: motion, resampling, reference (the true-map localisation of
    :mod:`fastslam_lite.references`).  Later children leave the earlier ones unchanged
    (``SeedSequence.spawn`` numbers its children), so each addition kept every result before it.
    """
    world, filt = np.random.SeedSequence(seed).spawn(2)
    odo, sens, miss, detection, clutter, change = world.spawn(6)
    motion, resample, reference = filt.spawn(3)
    return {"odometry": odo, "sensor": sens, "misses": miss, "detection": detection, "clutter": clutter,
            "change": change, "motion": motion, "resample": resample, "reference": reference}


def draw_misses(rng: np.random.Generator, model: str, p: float, obs_lap, n_landmarks: int):
    """Which landmarks the sensor drops at each observation step, (J, M) bool.

    Both models draw all their uniforms whatever p is, so that the draws are nested across p: a
    landmark dropped at p = 0.10 is also dropped at 0.25 and 0.50.  Lap 1 never drops anything.
    Draws are landmark-major, so landmark m's draws do not change when landmarks are appended.

    ``per-pass``: one uniform per (landmark, lap); the landmark is not detected at all during that
    lap when it is below p.  ``per-observation``: one uniform per (landmark, observation step).
    """
    obs_lap = np.asarray(obs_lap)
    laps = int(obs_lap.max())
    per_pass = rng.random((n_landmarks, laps))
    per_obs = rng.random((n_landmarks, len(obs_lap)))
    u = per_pass[:, obs_lap - 1] if model == "per-pass" else per_obs
    return (u.T < p) & (obs_lap[:, None] >= 2)


def draw_detections(rng: np.random.Generator, detection_probability: float, n_steps: int, n_landmarks: int):
    """Which landmarks the sensor would detect if in view, (J, M) bool: ``u[m, j] < Pd``.

    One uniform per (landmark, observation step), drawn whatever Pd is and landmark-major (as the
    sensor noise), so detections are nested across Pd (detected at Pd = 0.8 implies detected at 0.9)
    and landmark m's draws do not change when landmarks are appended.  ``u < 1`` always holds, so
    Pd = 1 detects everything.
    """
    return rng.random((n_landmarks, n_steps)).T < detection_probability


@dataclass(frozen=True)
class Clutter:
    """One seed's false detections, in scan order (and pool order within a scan).

    Attributes
    ----------
    counts : (J,) int ndarray
        False detections per scan.
    scan : (C,) int ndarray
        Observation step index of each false detection, ``C = counts.sum()``, non-decreasing.
    z : (C, 2) ndarray
        Its noisy measurement ``[range, bearing]`` (bearing wrapped).
    """

    counts: np.ndarray
    scan: np.ndarray
    z: np.ndarray


def _clutter_counts(u, rate: float):
    """Poisson(rate) counts by the inverse CDF of the uniforms ``u``; refuses a count above the pool."""
    # ppf(0) is -1 (one below the support); the smallest k with F(k) >= 0 is 0.
    counts = np.maximum(poisson.ppf(u, rate), 0).astype(np.int64)
    if counts.size and counts.max() > CLUTTER_POOL:
        raise ConfigError(f"clutter_rate: {rate!r} gave {int(counts.max())} false detections in one scan, "
                          f"more than the {CLUTTER_POOL} drawn per scan; use a clutter_rate of at most 40")
    return counts


def draw_clutter(rng: np.random.Generator, rate: float, n_steps: int, sensor: SensorParams) -> Clutter:
    """Poisson false detections per scan, uniform in area over the field of view, with sensor noise.

    The stream is consumed in a fixed order whatever the rate: J count uniforms ``u_j``, then a pool
    of ``CLUTTER_POOL`` candidates per scan (range uniforms, bearing uniforms, then the (J, K, 2)
    standard normals of their noise).  Scan j's count is the inverse CDF
    ``c_j = F^-1(u_j; lambda) = min{k : F(k; lambda) >= u_j}``, non-decreasing in lambda because the
    Poisson CDF decreases in lambda, and its detections are the first ``c_j`` of its pool: so the
    clutter at a lower rate is a subset of the clutter at a higher one.

    A candidate is uniform over the sector of radius ``r_max`` and half-angle ``alpha``: its area
    element is ``r dr db``, so ``P(range <= r) = (r / r_max)^2`` and ``r = r_max sqrt(u)``, with the
    bearing ``b = alpha (2 u' - 1)`` uniform.  Noise as for a landmark: ``[r + sigma_r n, wrap(b +
    sigma_b n')]``.

    Raises
    ------
    ConfigError
        If a scan's count exceeds the pool (the rate is far beyond any study's).
    """
    counts = _clutter_counts(rng.random(n_steps), rate)
    u_range = rng.random((n_steps, CLUTTER_POOL))
    u_bearing = rng.random((n_steps, CLUTTER_POOL))
    noise = rng.standard_normal((n_steps, CLUTTER_POOL, 2))
    take = np.arange(CLUTTER_POOL)[None, :] < counts[:, None]
    r = sensor.max_range * np.sqrt(u_range[take]) + sensor.sigma_range * noise[take][:, 0]
    b = sensor.fov_half_angle * (2.0 * u_bearing[take] - 1.0) + sensor.sigma_bearing * noise[take][:, 1]
    return Clutter(counts=counts, scan=np.nonzero(take)[0], z=np.stack([r, wrap_angle(b)], axis=-1))


def count_false_detections(config: ExperimentConfig, world: World, vehicle: VehicleParams = VehicleParams()) -> int:
    """C: the most false detections of any seed of the configuration, the batch's extra landmark ids.

    The counts :func:`run_configuration` will draw (so that memory can be checked before a sweep
    starts): :func:`draw_clutter` takes them from the first J uniforms of the seed's clutter stream,
    so only those are drawn here.  0 without clutter.
    """
    rate = config.sensor_clutter_rate
    if rate == 0:
        return 0
    sensor = SensorParams(every=config.sensor_every)
    n_scans = len(_visibility(world, config.laps, vehicle, sensor)[1])
    return max(int(_clutter_counts(np.random.default_rng(seed_streams(s)["clutter"]).random(n_scans),
                                   rate).sum()) for s in config.seeds)


@lru_cache(maxsize=32)
def _visibility(world: World, laps: int, vehicle: VehicleParams, sensor: SensorParams):
    truth = simulate_truth(world, laps, vehicle)
    obs_step = np.arange(sensor.every, truth.n_steps + 1, sensor.every)
    poses = truth.poses[obs_step]
    visible = in_view(poses[:, None, :], world.landmarks[None, :, :], sensor)
    z_true = observe(poses[:, None, :], world.landmarks[None, :, :])
    return truth, obs_step, visible, z_true


def run_configuration(config: ExperimentConfig, vehicle: VehicleParams = VehicleParams(),
                      return_result: bool = False, policies=None):
    """Run every (seed, variant) of a configuration as one batch; return the tidy per-step table.

    Parameters
    ----------
    config : ExperimentConfig
    vehicle : VehicleParams
        Vehicle and odometry noise (also the filter's prediction noise).
    return_result : bool
        Also return the :class:`~fastslam_lite.filter.BatchResult` (final particle sets, prune
        counts per landmark); its rows are seed-major: ``b = seed_index * n_variants + variant_index``.
    policies : sequence of (label, policy, inject_misses), optional
        Run these variants instead of ``config.variants`` (e.g. a grid of thresholds in one batch,
        :mod:`fastslam_lite.sensitivity`); ``label`` goes into the ``variant`` column.

    Returns
    -------
    pandas.DataFrame
        One row per (variant, seed, observation step); columns in ``SCHEMA``.  ``df.attrs`` holds
        ``config`` (the configuration as a dict) and ``seconds`` (wall time of the filter).
    (DataFrame, BatchResult) if ``return_result``.

    Notes
    -----
    The filter's landmark ids are the M true landmarks ``0 .. M-1`` and C false-detection ids
    ``M .. M+C-1``, C the most false detections of any seed of the batch (known association: a
    false detection is a landmark of its own).  A seed's k-th false detection is id ``M + k``,
    detected only at its scan, by every variant row of the seed; the ids a seed does not use are
    never detected.  So ``z`` is (J, G, M + C, 2) and ``detected`` (J, B, M + C), and a true
    landmark in view is detected when the sensor detects it (Pd) and, for the variants with
    injected misses, the miss model does not drop it.
    """
    if policies is None:
        policies = [(v, *policy_for(v, config)) for v in config.variants]
    modes = ASSOCIATIONS if config.association == "both" else (config.association,)
    # One row per (variant, association mode); with both modes the label names the mode.
    rows = [(f"{label}/{mode}" if len(modes) > 1 else label, policy, inject, mode)
            for mode in modes for label, policy, inject in policies]
    labels = [label for label, _, _, _ in rows]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"variants: labels must be distinct, got {labels}")
    world = load_world(config)
    sensor = SensorParams(every=config.sensor_every)
    fparams = FilterParams(n_particles=config.particles, resampler=config.resampler,
                           gate_probability=config.gate_probability, gate_drift=float(config.gate_drift))
    truth, obs_step, visible, z_true = _visibility(world, config.laps, vehicle, sensor)
    obs_lap = truth.lap[obs_step]
    M, S, V = world.n_landmarks, len(config.seeds), len(rows)

    data = [seed_data(config, seed, world, truth, obs_step, visible, z_true, vehicle, sensor) for seed in config.seeds]
    C = max(len(d.clutter.scan) for d in data)
    check_memory(config, M, len(policies), n_false=C)
    detected = [_detected(d, rows, M, C) for d in data]   # per seed, (J, V, M + C)

    # Batches: a changing world has a truth per seed, so each seed is a batch of its own; and the
    # association modes run apart, because unknown association's maps need room for duplicates that
    # known association's copies would carry for nothing.  Rows are independent given their
    # group's streams, so the numbers do not depend on the batching.
    seed_chunks = [list(range(S))] if config.scenario not in WORLD_CHANGES else [[s] for s in range(S)]
    mode_chunks = [[v for v, row in enumerate(rows) if row[3] == mode] for mode in modes]
    results, order, seconds = [], [], 0.0
    for seeds in seed_chunks:
        for subset in mode_chunks:
            chunk = [data[s] for s in seeds]
            inp, motion_rngs, resample_rngs = _batch_input(chunk, [rows[v] for v in subset],
                                                           [detected[s][:, subset] for s in seeds], truth,
                                                           obs_step, obs_lap, M, C, config)
            tic = time.perf_counter()
            # A static world's truth is one array (what the numpy oracle of the tests takes too).
            truth_kw = ({"truth_landmarks": world.landmarks} if not len(chunk[0].change.changed) else
                        {"truth_landmarks": chunk[0].change.positions(obs_lap),
                         "truth_present": chunk[0].change.exists(obs_lap)})
            results.append(run_batch(inp, motion_rngs, resample_rngs, vehicle, sensor, fparams, **truth_kw))
            seconds += time.perf_counter() - tic
            order.extend(s * V + v for s in seeds for v in subset)
    result = results[0] if len(results) == 1 else _concat_results(results, np.argsort(order))

    detected = np.concatenate(detected, axis=1)
    clutter_counts = np.stack([d.clutter.counts for d in data], axis=1)
    visible_rows = np.stack([d.visible for d in data], axis=1)
    df = _tidy(config, labels, truth, obs_step, obs_lap, result, visible_rows, detected, clutter_counts, vehicle)
    if config.references:
        df = pd.concat([df, *_reference_runs(config, data, truth, obs_step, obs_lap, vehicle, sensor)],
                       ignore_index=True)
    df.attrs["config"] = config.to_dict()
    df.attrs["seconds"] = seconds
    return (df, result) if return_result else df


def _reference_runs(config, data, truth, obs_step, obs_lap, vehicle, sensor):
    """The tidy tables of the configuration's ``references`` (the rows after the variants').

    ``unchanged``: ``original`` with known association in the world without the scenario (the
    same seeds, so the same odometry, noise and filter draws).  ``true-map``:
    :func:`~fastslam_lite.references.localise` with the current true map and the detections of
    the ``original`` variant.  ``dead-reckoning``: :func:`~fastslam_lite.references.dead_reckoning`.
    The references have no map: their map and association columns are NaN (counts 0).
    """
    frames = []
    M = data[0].visible.shape[1]
    for ref in config.references:
        if ref == "unchanged":
            static = dataclasses.replace(config, scenario="static", severity=None, association="known",
                                         variants=("original",), references=())
            df = run_configuration(static, vehicle)
            df["variant"] = "unchanged"
            df["scenario"] = config.scenario
            frames.append(df)
            continue
        odo = np.stack([d.odometry for d in data])
        if ref == "dead-reckoning":
            poses = dead_reckoning(truth.poses[0], odo, obs_step, vehicle)
            est = {"x_est": poses[..., 0], "y_est": poses[..., 1], "heading_est": poses[..., 2]}
            est.update({"x_mean": poses[..., 0], "y_mean": poses[..., 1], "heading_mean": poses[..., 2]})
            detected = np.zeros((len(obs_step), len(data), M), dtype=bool)
        else:
            detected = np.stack([d.detections(inject=True) for d in data], axis=1)
            landmarks = np.stack([d.change.positions(obs_lap) for d in data], axis=1)
            rngs = [np.random.default_rng(seed_streams(d.seed)["reference"]) for d in data]
            est = localise(truth.poses[0], odo, obs_step, np.stack([d.z for d in data], axis=1), detected,
                           landmarks, truth.poses[obs_step], rngs, config.particles, vehicle, sensor)
        frames.append(_pose_table(config, ref, data, truth, obs_step, obs_lap, est, detected, vehicle))
    return frames


def _pose_table(config, label, data, truth, obs_step, obs_lap, est, detected, vehicle):
    """A reference's tidy table: the pose columns from ``est`` ((J, S) arrays), no map."""
    J, S = len(obs_step), len(data)
    true = truth.poses[obs_step]
    n = J * S
    cols = {
        "environment": np.full(n, config.label, dtype=object),
        "landmarks": np.full(n, data[0].visible.shape[1]),
        "miss_rate": np.full(n, float(config.miss_rate)),
        "seed": np.repeat([d.seed for d in data], J),
        "variant": np.full(n, label, dtype=object),
        "step": np.tile(obs_step, S),
        "time": np.tile(obs_step * vehicle.dt, S),
        "lap": np.tile(obs_lap, S),
        "x_true": np.tile(true[:, 0], S), "y_true": np.tile(true[:, 1], S), "heading_true": np.tile(true[:, 2], S),
    }
    for name in ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean"):
        cols[name] = est[name].T.ravel()
    cols["position_error"] = np.hypot(cols["x_est"] - cols["x_true"], cols["y_est"] - cols["y_true"])
    cols["heading_error"] = wrap_angle(cols["heading_est"] - cols["heading_true"])
    cols["position_error_mean"] = np.hypot(cols["x_mean"] - cols["x_true"], cols["y_mean"] - cols["y_true"])
    nan = np.full(n, np.nan)
    zero = np.zeros(n, dtype=np.int64)
    visible = np.stack([d.visible for d in data], axis=1)
    detected_true = detected.sum(axis=2).T.ravel()
    for name in ("map_size", "map_rmse", "expected", "missed", "associations", "associations_correct", "map_overflow",
                 "spurious", "missing", "gospa", "gospa_localisation", "gospa_false", "gospa_missed"):
        cols[name] = nan
    for name in ("pruned", "pruned_streak", "updates", "checks"):
        cols[name] = zero
    cols["observed"] = detected_true
    cols["dropped"] = (visible & ~detected).sum(axis=2).T.ravel() if label != "dead-reckoning" else zero
    cols["clutter"] = zero
    cols["neff"] = est["neff"].T.ravel() if "neff" in est else nan
    cols["resampled"] = est["resampled"].T.ravel() if "resampled" in est else np.zeros(n, dtype=bool)
    cols["nees"] = est["nees"].T.ravel() if "nees" in est else nan
    cols["scenario"] = np.full(n, config.scenario, dtype=object)
    return pd.DataFrame(cols)[list(SCHEMA)]


@dataclass(frozen=True)
class SeedData:
    """Everything one seed's world draws for a configuration (the same for all its variants).

    ``visible`` (J, M) and ``z_true`` (J, M, 2) are the true landmarks' visibility and noise-free
    measurements in the seed's world (after its change, if any); ``z`` the noisy ones; ``dropped``
    the injected misses, ``sensed`` the sensor's detections (Pd), ``clutter`` its false detections.
    """

    seed: int
    odometry: np.ndarray
    change: WorldChange
    visible: np.ndarray
    z: np.ndarray
    dropped: np.ndarray
    sensed: np.ndarray
    clutter: "Clutter"

    def detections(self, inject: bool) -> np.ndarray:
        """(J, M) true landmarks detected: in view and sensed, and not dropped when misses are injected."""
        seen = self.visible & self.sensed
        return seen & ~self.dropped if inject else seen


def seed_data(config: ExperimentConfig, seed: int, world: World, truth, obs_step, visible, z_true,
              vehicle: VehicleParams, sensor: SensorParams) -> SeedData:
    """Draw one seed's world: odometry, the scenario's change, sensor noise, misses, detections, clutter."""
    st = seed_streams(seed)
    J, M = visible.shape
    obs_lap = truth.lap[obs_step]
    change = (draw_world_change(np.random.default_rng(st["change"]), config.scenario, config.level,
                                world.landmarks, truth, truth.poses[obs_step], obs_lap, sensor)
              if config.scenario in WORLD_CHANGES else WorldChange.none(world.landmarks))
    if len(change.changed):
        positions = change.positions(obs_lap)
        poses = truth.poses[obs_step][:, None, :]
        visible = in_view(poses, positions, sensor) & change.exists(obs_lap)
        z_true = observe(poses, positions)
    # Landmark-major draws: a landmark's noise does not depend on how many others the world has.
    noise = np.random.default_rng(st["sensor"]).standard_normal((M, J, 2)).swapaxes(0, 1)
    z = z_true + noise * np.array([sensor.sigma_range, sensor.sigma_bearing])
    z[..., 1] = wrap_angle(z[..., 1])
    return SeedData(
        seed=seed,
        odometry=odometry(truth.controls, vehicle, np.random.default_rng(st["odometry"])),
        change=change,
        visible=visible,
        z=z,
        dropped=draw_misses(np.random.default_rng(st["misses"]), config.miss_model, config.miss_rate, obs_lap, M),
        sensed=draw_detections(np.random.default_rng(st["detection"]), config.sensor_detection_probability, J, M),
        clutter=draw_clutter(np.random.default_rng(st["clutter"]), config.sensor_clutter_rate, J, sensor),
    )


def _detected(d: SeedData, rows, M: int, C: int) -> np.ndarray:
    """(J, V, M + C) detections of one seed's rows: true landmarks in view that the sensor detects
    (and, for rows with injected misses, the miss model does not drop), then its false detections."""
    J = d.visible.shape[0]
    out = np.zeros((J, len(rows), M + C), dtype=bool)
    ids = M + np.arange(len(d.clutter.scan))
    for v, (_, _, inject, _) in enumerate(rows):
        out[:, v, :M] = d.detections(inject)
        out[d.clutter.scan, v, ids] = True
    return out


def _batch_input(chunk, rows, detected, truth, obs_step, obs_lap, M, C, config):
    """The filter's input for the seeds of ``chunk`` (one group each) and their streams;
    ``detected`` holds each seed's (J, len(rows), M + C) detections of these rows."""
    J, S = len(obs_step), len(chunk)
    z_ids = np.zeros((J, S, M + C, 2))
    for s, d in enumerate(chunk):
        z_ids[:, s, :M] = d.z
        z_ids[d.clutter.scan, s, M + np.arange(len(d.clutter.scan))] = d.clutter.z
    streams = [seed_streams(d.seed) for d in chunk]
    inp = BatchInput(
        start_pose=truth.poses[0],
        odometry=np.stack([d.odometry for d in chunk]),
        group=np.repeat(np.arange(S), len(rows)),
        obs_step=obs_step,
        obs_lap=obs_lap,
        z=z_ids,
        detected=np.concatenate(detected, axis=1),
        policies=tuple(policy for _ in chunk for _, policy, _, _ in rows),
        n_true=M,
        new_landmark_likelihood=np.array([config.p0_for(mode) for _ in chunk for _, _, _, mode in rows]),
        unknown_association=np.array([mode == "unknown" for _ in chunk for _, _, _, mode in rows]),
        truth_poses=truth.poses[obs_step],
    )
    motion = [np.random.default_rng(st["motion"]) for st in streams]
    resample = [np.random.default_rng(st["resample"]) for st in streams for _ in rows]
    return inp, motion, resample


def _concat_results(results, rows):
    """One :class:`BatchResult` of batches run apart: their rows concatenated, then taken in the
    order ``rows`` (indices into the concatenation).  A smaller map (known association's) is padded
    with empty slots to the largest, and a field that a batch did not need (its (1, 1, 1)
    placeholder) with zeros."""
    sizes = [r.records["neff"].shape[1] for r in results]
    slots = max(r.final.exists.shape[2] for r in results)
    n = results[0].final.exists.shape[1]
    final = {}
    for f in dataclasses.fields(ParticleSet):
        parts = [np.asarray(getattr(r.final, f.name)) for r in results]
        # Every batch has the fields without a (B, N, M, ...) shape; the others are, where a batch
        # did not need them, a (1, 1, 1, ...) placeholder (told apart by (B, N), which a batch of
        # one row of one particle shares with it).
        axis = ParticleSet.slot_axis(f.name)
        placeholder = [axis == 2 and p.shape[:2] != (b, n) for p, b in zip(parts, sizes)]
        if all(placeholder):
            final[f.name] = parts[0]
            continue
        fixed = []
        for p, b, empty in zip(parts, sizes, placeholder):
            if empty:
                p = np.zeros((b, n, slots) + p.shape[3:], dtype=p.dtype)
            elif axis is not None and p.shape[axis] < slots:
                pad = list(p.shape)
                pad[axis] = slots - p.shape[axis]
                p = np.concatenate([p, np.zeros(pad, dtype=p.dtype)], axis=axis)
            fixed.append(p)
        final[f.name] = np.concatenate(fixed)[rows]
    records = {k: np.concatenate([r.records[k] for r in results], axis=1)[:, rows] for k in results[0].records}
    return BatchResult(records=records, pruned_ids=np.concatenate([r.pruned_ids for r in results])[rows],
                       final=ParticleSet(**final), best=np.concatenate([r.best for r in results])[rows])


def time_variants(config: ExperimentConfig, repeats: int = 3) -> pd.DataFrame:
    """Filter seconds of each variant run on its own (the batch hides per-variant cost).

    Returns one row per (variant, seed) with the median ``seconds`` over ``repeats`` runs and the
    run's ``updates`` and ``checks`` counts, to weigh the thesis's claim that pruning saves work.
    """
    rows = []
    for seed in config.seeds:
        for v in config.variants:
            single = dataclasses.replace(config, seeds=(seed,), variants=(v,))
            runs = [run_configuration(single) for _ in range(repeats)]
            rows.append({"variant": v, "seed": seed,
                         "seconds": float(np.median([r.attrs["seconds"] for r in runs])),
                         "updates": int(runs[0]["updates"].sum()), "checks": int(runs[0]["checks"].sum())})
    return pd.DataFrame(rows)


SCHEMA = {
    "environment": "environment name, or the map file's stem",
    "landmarks": "landmark density (number of landmarks in the world)",
    "miss_rate": "miss probability p in laps 2+",
    "seed": "seed of the run",
    "variant": "original-nomiss, original, counter, ellipse (or an ablation, existence); with association "
               "'both' suffixed /known or /unknown; a reference: unchanged, true-map, dead-reckoning",
    "step": "control step after which the observation step happened",
    "time": "seconds since the start",
    "lap": "1-based lap of the true vehicle",
    "x_true": "true x (m)", "y_true": "true y (m)", "heading_true": "true heading (rad)",
    "x_est": "x of the highest-weight particle, the thesis's estimate (m)",
    "y_est": "y of the highest-weight particle (m)", "heading_est": "heading of the highest-weight particle (rad)",
    "x_mean": "weighted mean x (m)", "y_mean": "weighted mean y (m)",
    "heading_mean": "weighted circular mean heading (rad)",
    "position_error": "Euclidean distance estimate-truth (m)",
    "heading_error": "wrapped heading difference estimate-truth (rad)",
    "position_error_mean": "Euclidean error of the weighted mean pose (m)",
    "map_size": "landmarks per particle map, mean over particles",
    "map_rmse": "RMSE of the best particle's landmark means against the truth (m; NaN with an empty map)",
    "pruned": "prunes at this step, summed over particles",
    "pruned_streak": "consecutive misses of the landmarks pruned at this step, at their prune, summed",
    "observed": "landmarks observed at this step (false detections included)",
    "dropped": "true landmarks in view not detected: dropped by the miss model or by the sensor (Pd)",
    "clutter": "false detections at this step (the row's seed; each a landmark id of its own)",
    "expected": "landmarks expected (in view of the map), mean per particle",
    "missed": "expected but not observed, mean per particle",
    "updates": "landmark EKF updates, summed over particles",
    "checks": "map entries tested exactly for the expected set, summed over particles (others ruled out by a bound)",
    "neff": "effective sample size before the resampling test",
    "resampled": "whether the particles were resampled at this step",
    "associations": "detections of true landmarks, times the particles (the association accuracy's denominator)",
    "associations_correct": "of them, those that went to their own landmark's entry (or started it when the "
                            "particle had none near); equal to associations with known association",
    "map_overflow": "new landmarks dropped because a particle's map was full (unknown association), summed",
    "spurious": "entries of the best particle's map created by false detections, plus duplicates",
    "missing": "true landmarks without an entry in the best particle's map",
    "gospa": "GOSPA distance of the best particle's map to the true map (c = 1 m, order 2, alpha = 2; m)",
    "gospa_localisation": "GOSPA's localisation part: sum of squared distances of the assigned pairs (m^2)",
    "gospa_false": "GOSPA's false part: best-map entries not assigned to a true landmark",
    "gospa_missed": "GOSPA's missed part: true landmarks not assigned to an entry",
    "nees": "NEES of the weighted particle cloud's pose against the truth (3 dof; NaN if its covariance is singular)",
    "scenario": "the world's scenario: static, vanish, relocate, clutter or dropout (fastslam_lite.scenarios)",
}


def _tidy(config, labels, truth, obs_step, obs_lap, result, visible, detected, clutter_counts, vehicle):
    """The per-step records as one table; ``visible`` (J, S, M) covers the true landmarks only (per
    seed, whose world may change), ``detected`` (J, B, M + C) every id, ``clutter_counts`` (J, S)
    the false detections per seed."""
    rec = result.records
    J, B = rec["neff"].shape
    S, V = len(config.seeds), len(labels)
    true = truth.poses[obs_step]
    cols = {
        "environment": np.full(J * B, config.label, dtype=object),
        "landmarks": np.full(J * B, visible.shape[2]),
        "miss_rate": np.full(J * B, float(config.miss_rate)),
        "seed": np.tile(np.repeat(np.asarray(config.seeds), V), J),
        "variant": np.tile(np.tile(np.asarray(labels, dtype=object), S), J),
        "step": np.repeat(obs_step, B),
        "time": np.repeat(obs_step * vehicle.dt, B),
        "lap": np.repeat(obs_lap, B),
        "x_true": np.repeat(true[:, 0], B),
        "y_true": np.repeat(true[:, 1], B),
        "heading_true": np.repeat(true[:, 2], B),
    }
    for name in ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean"):
        cols[name] = rec[name].ravel()
    cols["position_error"] = np.hypot(cols["x_est"] - cols["x_true"], cols["y_est"] - cols["y_true"])
    cols["heading_error"] = wrap_angle(cols["heading_est"] - cols["heading_true"])
    cols["position_error_mean"] = np.hypot(cols["x_mean"] - cols["x_true"], cols["y_mean"] - cols["y_true"])
    cols["map_size"] = rec["map_size"].ravel()
    cols["map_rmse"] = rec["map_rmse"].ravel()
    for name in ("pruned", "pruned_streak", "observed", "updates", "checks"):
        cols[name] = rec[name].ravel().astype(np.int64)
    M = visible.shape[2]
    cols["dropped"] = (np.repeat(visible, V, axis=1) & ~detected[:, :, :M]).sum(axis=2).ravel()
    cols["clutter"] = np.repeat(clutter_counts, V, axis=1).ravel()
    cols["expected"] = rec["expected"].ravel()
    cols["missed"] = rec["missed"].ravel()
    cols["neff"] = rec["neff"].ravel()
    cols["resampled"] = rec["resampled"].ravel()
    for name in ("associations", "associations_correct", "map_overflow", "spurious", "missing", "gospa_false",
                 "gospa_missed"):
        cols[name] = rec[name].ravel().astype(np.int64)
    for name in ("gospa", "gospa_localisation", "nees"):
        cols[name] = rec[name].ravel()
    cols["scenario"] = np.full(J * B, config.scenario, dtype=object)
    df = pd.DataFrame(cols)
    # (variant, seed, step) order reads best.
    df["variant"] = pd.Categorical(df["variant"], categories=labels)
    df = df.sort_values(["variant", "seed", "step"], kind="stable").reset_index(drop=True)
    df["variant"] = df["variant"].astype(str)
    return df


# --------------------------------------------------------------------------- provenance and files


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[1]


@lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 of the package's source files: the code version a result depends on."""
    h = hashlib.sha256()
    for p in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def provenance() -> dict:
    """Package version, code hash, git commit and dirtiness, and the hash of ``environment.lock``."""
    root = _repo_root()
    info = {"package_version": __version__, "code_hash": code_hash(), "git_commit": None,
            "git_dirty": None, "lock_sha256": None}
    try:
        info["git_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                            text=True, check=True, timeout=10).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, check=True, timeout=10).stdout
        info["git_dirty"] = bool(status.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    lock = root / "environment.lock"
    if lock.is_file():
        info["lock_sha256"] = hashlib.sha256(lock.read_bytes()).hexdigest()
    return info


METADATA_KEY = b"fastslam_lite"


def check_writable(path) -> Path:
    """Refuse an output path that cannot be written, before any work (creates missing parents)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"out: {str(path)!r} is a directory; give a file name ending in .parquet")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"out: cannot create the folder {str(path.parent)!r} ({e.strerror})") from None
    if not os.access(path.parent, os.W_OK):
        raise ConfigError(f"out: the folder {str(path.parent)!r} is not writable")
    return path


def write_parquet(df: pd.DataFrame, path, extra: dict | None = None) -> Path:
    """Write a run table with its metadata, atomically (temporary name, then rename).

    The metadata (key ``fastslam_lite``) holds the configuration, the seeds, :func:`provenance` and
    ``extra``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    meta = {"config": df.attrs.get("config"), "seconds": df.attrs.get("seconds"), **provenance(), **(extra or {})}
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), METADATA_KEY: json.dumps(meta).encode()})
    with atomic_target(path) as tmp:
        pq.write_table(table, tmp)
    return path


def read_metadata(path) -> dict:
    """The ``fastslam_lite`` metadata of a run file (raises on a corrupt or foreign file)."""
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    if METADATA_KEY not in meta:
        raise ValueError(f"{path}: not a fastslam_lite run file (no metadata)")
    return json.loads(meta[METADATA_KEY])


def read_run(path) -> tuple[pd.DataFrame, dict]:
    """Read a run file: the table and its metadata."""
    return pd.read_parquet(path), read_metadata(path)
