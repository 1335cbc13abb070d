"""TODO docstring (from experiment, studies)."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fastslam_lite.errors import ConfigError
from fastslam_lite.model.environments import ENVIRONMENTS, make_world
from fastslam_lite.model.scenarios import DEFAULT_SEVERITY, SCENARIOS, WORLD_CHANGES
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.model.world import World
from fastslam_lite.slam.filter import RESAMPLERS
from fastslam_lite.slam.policies import Counter, Ellipse, Existence, Original, false_alarm_probability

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


#: Runs for context on the same data (:mod:`fastslam_lite.experiment.baselines`): ``original`` with known
#: association in the world without the scenario, localisation with the true current map, and dead
#: reckoning.
REFERENCES = ("unchanged", "true-map", "dead-reckoning")


MISS_MODELS = ("per-pass", "per-observation")


LANDMARK_DENSITIES = (25, 50, 75)


#: Refuse a batch whose particle arrays would need more than this share of physical memory.
MEMORY_SHARE = 0.8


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
        associates them by maximum likelihood within a chi^2 gate (:mod:`fastslam_lite.slam.kernel`).
    gate_probability : float
        Unknown association's gate, in (0, 1): 0.99 accepts ``d^2 <= 9.21``.
    gate_drift : float
        Unknown association: the factor (>= 0) on the dead-reckoning drift since a landmark was
        last seen that its gate allows for (:func:`fastslam_lite.slam.filter.drift_rates`; 0: none).
    new_landmark_likelihood : float or None
        p0 > 0, the weight factor of an observation that starts a landmark.  None: 1 with known
        association (the thesis), and with unknown association the likelihood of a re-observation
        at the edge of the gate (:func:`gate_likelihood`), so that a particle gains nothing by
        starting a landmark rather than taking an association the gate still allows.
    existence_initial, existence_hit, existence_miss, existence_prune : float or None
        Method 3's log odds (:class:`~fastslam_lite.slam.policies.Existence`); None derives them from
        the sensor model (``detection_probability``, the false-alarm probability of
        ``clutter_rate`` in the gate; :meth:`Existence.from_sensor`).
    existence_clamp : float or None
        Method 3's upper bound on the log odds (None: no bound).
    scenario : str
        One of ``SCENARIOS`` (:mod:`fastslam_lite.model.scenarios`): ``static`` (the thesis), ``vanish``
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
    most its maps can grow to (:func:`fastslam_lite.slam.filter.run_batch` allocates them as they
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


#: Configuration-notebook parameters added after the thesis study: a notebook copied before they
#: existed builds its configuration with :class:`ExperimentConfig`'s defaults for them.
OPTIONAL_PARAMETERS = ("detection_probability", "clutter_rate", "association", "gate_probability", "gate_drift",
                       "new_landmark_likelihood", "existence_initial", "existence_hit", "existence_miss",
                       "existence_prune", "existence_clamp", "scenario", "severity", "references")


def config_from_parameters(p: dict) -> ExperimentConfig:
    """The :class:`ExperimentConfig` that ``10_configuration.ipynb`` builds from its parameters.

    The notebook builds it explicitly, with the same mapping (``seeds`` is a count from
    ``first_seed``); the sweep calls this to validate values before any work, and to recognise a
    finished configuration by the configuration stored in its parquet file.  The
    :data:`OPTIONAL_PARAMETERS` take :class:`ExperimentConfig`'s defaults when the cell lacks them,
    as a notebook copied before they existed builds its configuration.
    """
    for name in ("seeds", "first_seed"):
        v = p.get(name)
        low = 1 if name == "seeds" else 0
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ConfigError(f"{name}: must be an integer >= {low}, got {v!r}")
    variants = p.get("variants")
    if not isinstance(variants, (list, tuple)) or not all(isinstance(v, str) for v in variants):
        raise ConfigError(f"variants: must be a list of variant names, got {variants!r}")
    sensor = {k: p[k] for k in OPTIONAL_PARAMETERS if k in p}
    try:
        return ExperimentConfig(
            environment=p["environment"], landmarks=p["landmarks"], miss_rate=p["miss_rate"],
            seeds=tuple(range(p["first_seed"], p["first_seed"] + p["seeds"])), particles=p["particles"],
            variants=tuple(variants), counter_threshold=p["counter_threshold"],
            ellipse_factor=p["ellipse_factor"], ellipse_threshold=p["ellipse_threshold"],
            miss_model=p["miss_model"], laps=p["laps"], map_path=p["map_path"], **sensor,
        )
    except KeyError as e:
        raise ConfigError(f"notebook: the parameters cell lacks {e.args[0]!r}") from None
    except TypeError as e:
        raise ConfigError(f"invalid parameter value ({e})") from None



