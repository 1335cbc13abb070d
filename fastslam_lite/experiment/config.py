"""The configuration of one run of a simulated study: every parameter declared once.

:class:`ExperimentConfig` is the single declaration of the parameters of a configuration: each field
says its default, what it means, its unit and what is allowed (:mod:`fastslam_lite.experiment.parameters`).
The configuration notebook's parameters cell, the ``run`` options and ``sweep --set``, the checks
and the documentation's table (``docs/parameters.md``) all come from it.  Around it: the variant and
reference names (:data:`ALL_VARIANTS`, :data:`REFERENCES`), the policy of a variant
(:func:`policy_for`), the world of a configuration (:func:`load_world`) and the memory check.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment import parameters
from fastslam_lite.experiment.parameters import parameter
from fastslam_lite.model.detection import DETECTION_MODELS, DetectionModel
from fastslam_lite.model.environments import DENSITIES, ENVIRONMENTS, make_world
from fastslam_lite.model.scenarios import DEFAULT_SEVERITY, SCENARIOS, WORLD_CHANGES
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.model.world import World
from fastslam_lite.slam.policies import Counter, Ellipse, Existence, Original, false_alarm_probability
from fastslam_lite.slam.state import PROPOSALS, RESAMPLERS, check_confirm_window

VARIANTS = ("original-nomiss", "original", "counter", "ellipse")
#: Ablations of method 2: its two effects separately.
ABLATIONS = ("ellipse-inflate-only", "ellipse-prune-only")
#: Methods beyond the thesis: method 3, the log-odds existence filter; the likelihood of what was not
#: seen in the particle weight, on its own (``weigh``: original + the term) and with method 3.
EXTRA_METHODS = ("existence", "weigh", "existence+weigh")
#: The variants that weigh their particles by what they did not see whatever ``miss_likelihood`` is.
WEIGHED_VARIANTS = ("weigh", "existence+weigh")
ALL_VARIANTS = VARIANTS + ABLATIONS + EXTRA_METHODS
ASSOCIATIONS = ("known", "unknown")
#: ``association="both"`` runs every variant with each mode on the same data (the run tables' column
#: ``association`` tells them apart).
ASSOCIATION_MODES = ASSOCIATIONS + ("both",)
#: Runs for context on the same data (:mod:`fastslam_lite.experiment.baselines`): ``original`` with known
#: association in the world without the scenario, localisation with the true current map, and dead
#: reckoning.
REFERENCES = ("unchanged", "true-map", "dead-reckoning")
MISS_MODELS = ("per-pass", "per-observation")
#: Refuse a batch whose particle arrays would need more than this share of physical memory.
MEMORY_SHARE = 0.8


def confirm_hits_in_effect(proposal: str, confirm_hits: int | None) -> int:
    """``confirm_hits`` as given, else 1 for FastSLAM 1.0 (the thesis) and 2 for FastSLAM 2.0 (run
    with tentative landmarks, as against clutter it is); the simulated and the real runs' rule."""
    if confirm_hits is not None:
        return int(confirm_hits)
    return 2 if proposal == "fastslam2" else 1


@dataclass(frozen=True)
class ExperimentConfig:
    """One configuration: a world, its misses, the filter and policy parameters, the seeds and the
    variants to run on them (every default is the protocol's, ``docs/protocol.md``).

    Each field is declared with :func:`~fastslam_lite.experiment.parameters.parameter`; the
    declarations are the documentation (``docs/parameters.md`` is made from them).  Values are
    checked once, here, with messages that name the parameter.  Build one from a notebook's or a
    sweep's parameters with :meth:`from_parameters`.
    """

    # ----------------------------------------------------------------------- the world
    environment: str = parameter("5", "study environment", "world", choices=ENVIRONMENTS, column=True,
                                 ignored_with="map_path")
    landmarks: int = parameter(50, "landmark density: landmarks in the world", "world", choices=DENSITIES,
                               column=True, ignored_with="map_path")
    map_path: str | None = parameter(None, "a kind,x,y map CSV instead of environment and landmarks, or None",
                                     "world", kind=str, optional=True, flags=("--map",))
    laps: int = parameter(3, "laps to drive (the headline metric is the last lap's)", "world", low=2)
    scenario: str = parameter("static", "the world: static (the thesis); vanish or relocate (a share of the "
                              "landmarks vanishes or moves after lap 1); clutter; dropout", "world",
                              choices=SCENARIOS, column=True)
    severity: float | None = parameter(None, "the scenario's share q (vanish, relocate), false detections per "
                                       "scan (clutter) or Pd (dropout); None: 0.3, 0.3, 0.5, 0.8", "world",
                                       kind=float, optional=True)
    # ----------------------------------------------------------------------- the thesis's misses
    miss_rate: float = parameter(0.25, "probability p that a landmark is missed, laps 2 and later (the "
                                 "thesis's injected misses)", "misses", low=0.0, high=1.0, column=True)
    miss_model: str = parameter("per-pass", "per-pass (a landmark missed for a whole lap) or per-observation "
                                "(each detection dropped)", "misses", choices=MISS_MODELS)
    # ----------------------------------------------------------------------- runs
    seeds: int = parameter(1, "number of seeds, consecutive from first_seed", "runs", low=1)
    first_seed: int = parameter(0, "first seed", "runs", low=0, flags=("--seed",))
    variants: tuple = parameter(VARIANTS, "variants to run", "runs", choices=ALL_VARIANTS, min_items=1)
    references: tuple = parameter((), "runs for context on the same data: unchanged (original in the world "
                                  "without the scenario), true-map (localisation with the true map), "
                                  "dead-reckoning", "runs", choices=REFERENCES)
    # ----------------------------------------------------------------------- the sensor
    sensor_every: int = parameter(8, "control steps per observation step (Bailey's code in effect uses 9)",
                                  "sensor", low=1)
    detection_probability: float = parameter(1.0, "Pd: each landmark in view is detected with this probability, "
                                             "every lap and variant", "sensor", low=0.0, low_open=True, high=1.0)
    clutter_rate: float = parameter(0.0, "false detections per scan (Poisson mean), uniform over the field of "
                                    "view", "sensor", low=0.0, unit="per scan")
    # ----------------------------------------------------------------------- the filter
    particles: int = parameter(100, "N, particles per run", "filter", low=1)
    resampler: str = parameter("stratified", "resampling scheme", "filter", choices=RESAMPLERS)
    association: str = parameter("known", "data association: known (observations carry their landmark's id, "
                                 "the thesis), unknown (each particle associates by maximum likelihood), or both "
                                 "(every variant with each, on the same data)", "filter",
                                 choices=ASSOCIATION_MODES, column=True)
    gate_probability: float = parameter(0.99, "unknown association: chi-square gate probability (0.99 accepts a "
                                        "squared Mahalanobis distance up to 9.21)", "filter", low=0.0,
                                        low_open=True, high=1.0, high_open=True)
    gate_drift: float = parameter(1.0, "unknown association: factor on the dead-reckoning drift since a "
                                  "landmark was last seen that its gate allows for (0: none)", "filter", low=0.0)
    new_landmark_likelihood: float | None = parameter(
        None, "p0, weight factor of an observation that starts a landmark; None: 1 (known association) or "
        "the likelihood of a re-observation at the gate's edge (unknown)", "filter", kind=float, optional=True,
        low=0.0, low_open=True)
    proposal: str = parameter("fastslam1", "where each particle's pose is drawn from: fastslam1, the motion model "
                              "(the thesis); fastslam2, the motion model refined by the scan's associated landmarks "
                              "(Montemerlo et al. 2003)", "filter", choices=PROPOSALS, column=True)
    confirm_hits: int | None = parameter(None, "tentative landmarks: a new entry joins the map at its confirm_hits-th "
                                         "detection (until then it is associated but neither weighed nor expected); "
                                         "1: at once; None: 1 with fastslam1, 2 with fastslam2", "filter", kind=int,
                                         optional=True, low=1)
    confirm_window: int = parameter(3, "tentative landmarks: a tentative entry not confirmed within this many "
                                    "observation steps of its start is dropped (at least confirm_hits)", "filter",
                                    low=1)
    evaluate_every: int = parameter(1, "the costly evaluation records (GOSPA and its parts, spurious and missing "
                                    "entries, NEES) at every this many observation steps and at every lap's end, NaN "
                                    "between; 1: every step", "filter", low=1)
    # ----------------------------------------------------------------------- the miss likelihood
    miss_likelihood: bool = parameter(False, "weigh every variant's particles by what they did and did not "
                                      "detect: r Pd per detected entry, 1 - r Pd per expected entry not detected "
                                      "(the variants weigh and existence+weigh always do)", "miss likelihood")
    detection_model: str = parameter("constant", "Pd(x, m) the weight assumes: constant (detection_pd), range "
                                     "(detection_pd (1 - r / r_max)) or table (detection_table)", "miss likelihood",
                                     choices=DETECTION_MODELS)
    detection_pd: float | None = parameter(None, "Pd of the constant model, at range 0 of the range model; None: "
                                           "the detection probability in effect times 1 - miss_rate",
                                           "miss likelihood", kind=float, optional=True, low=0.0, high=1.0)
    detection_edge: float = parameter(0.5, "width of the edge buffer in which Pd falls smoothly to 0 at the "
                                      "border of the field of view (0: a hard border)", "miss likelihood",
                                      low=0.0, unit="m")
    detection_table: str | None = parameter(None, "the table model's CSV range_lo,range_hi,bearing_lo,bearing_hi,pd "
                                            "(metres, radians), or None", "miss likelihood", kind=str, optional=True)
    existence_probability: float = parameter(1.0, "r, the probability that a map entry exists, for the variants "
                                             "without an existence filter (method 3 takes its own)",
                                             "miss likelihood", low=0.0, high=1.0)
    miss_floor: float = parameter(1e-3, "epsilon: r Pd and 1 - r Pd are clamped below by it, so that one miss "
                                  "costs at most log(epsilon) (-6.9 for 1e-3)", "miss likelihood", low=0.0,
                                  low_open=True, high=1.0, high_open=True)
    # ----------------------------------------------------------------------- method 1
    counter_threshold: float = parameter(1.0, "method 1 (counter): prune when seen / missed < this",
                                         "counter (method 1)", low=0.0, low_open=True)
    # ----------------------------------------------------------------------- method 2
    ellipse_factor: float = parameter(2.0, "method 2 (ellipse): covariance multiplied by this per miss",
                                      "ellipse (method 2)", low=1.0)
    ellipse_threshold: float = parameter(0.5, "method 2 (ellipse): prune when P[0,0] * P[1,1] > this; each miss "
                                         "multiplies the product by ellipse_factor^2 (4), so 0.3 gives the errors of "
                                         "0.5; try 0.05", "ellipse (method 2)",
                                         low=0.0, low_open=True, unit="m^4")
    # ----------------------------------------------------------------------- method 3
    existence_initial: float | None = parameter(None, "method 3 (existence): log odds of a new landmark; None: "
                                                "logit(0.5) + existence_hit", "existence (method 3)", kind=float,
                                                optional=True)
    existence_hit: float | None = parameter(None, "method 3: log-odds step of a detection; None: log(Pd / Pfa) "
                                            "from the sensor model", "existence (method 3)", kind=float,
                                            optional=True)
    existence_miss: float | None = parameter(None, "method 3: log-odds step of an expected miss; None: "
                                             "log((1 - Pd) / (1 - Pfa))", "existence (method 3)", kind=float,
                                             optional=True)
    existence_prune: float | None = parameter(None, "method 3: prune below these log odds; None: logit(0.05)",
                                              "existence (method 3)", kind=float, optional=True)
    existence_clamp: float | None = parameter(None, "method 3: upper bound of the log odds; None: no bound",
                                              "existence (method 3)", kind=float, optional=True)

    def __post_init__(self):
        parameters.validate(self)
        self._check_scenario()
        if "existence" in self.variants or "existence+weigh" in self.variants:
            try:
                self.existence_policy()
            except ValueError as e:
                raise ConfigError(f"{e} (derived from detection_probability and clutter_rate unless set)") from None
        if self.map_path is not None and not Path(self.map_path).is_file():
            raise ConfigError(f"map_path: no such file {self.map_path!r}")
        if (self.detection_model == "table") != (self.detection_table is not None):
            raise ConfigError("detection_table: give a table file exactly when detection_model is 'table' "
                              f"(detection_model {self.detection_model!r}, detection_table {self.detection_table!r})")
        self.detection()
        check_confirm_window(self.hits_to_confirm, self.confirm_window)

    @classmethod
    def from_parameters(cls, values: dict) -> "ExperimentConfig":
        """The configuration of a notebook's (or a sweep's) parameters; unknown names are refused,
        missing ones take their defaults."""
        return parameters.from_parameters(cls, values)

    @classmethod
    def from_namespace(cls, namespace: dict) -> "ExperimentConfig":
        """The configuration of the parameters a notebook defines (its parameters cell and the values
        papermill injected after it): ``ExperimentConfig.from_namespace(globals())``."""
        return cls.from_parameters({name: namespace[name] for name in parameters.declared(cls) if name in namespace})

    @property
    def seed_list(self) -> tuple:
        """The seeds run: ``first_seed .. first_seed + seeds - 1``."""
        return tuple(range(self.first_seed, self.first_seed + self.seeds))

    @property
    def associations(self) -> tuple:
        """The association modes run: ``('known',)``, ``('unknown',)`` or both."""
        return ASSOCIATIONS if self.association == "both" else (self.association,)

    @property
    def runs(self) -> tuple:
        """The filter rows of each seed, in batch order: ``(variant, association)`` for every mode,
        then every variant."""
        return tuple((v, mode) for mode in self.associations for v in self.variants)

    def _check_scenario(self):
        if self.severity is not None:
            if self.scenario == "static":
                raise ConfigError("severity: the static scenario has none; leave it None")
            if self.scenario in WORLD_CHANGES:
                parameters.check("severity", parameters.Parameter("", "", float, low=0.0, high=1.0), self.severity)
            elif self.scenario == "clutter":
                parameters.check("severity", parameters.Parameter("", "", float, low=0.0), self.severity)
            else:
                parameters.check("severity", parameters.Parameter("", "", float, low=0.0, low_open=True, high=1.0),
                                 self.severity)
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
    def hits_to_confirm(self) -> int:
        """``confirm_hits`` in effect (:func:`confirm_hits_in_effect`)."""
        return confirm_hits_in_effect(self.proposal, self.confirm_hits)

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

    def detection(self) -> DetectionModel:
        """The detection model of the weight's miss term (checked against the sensor's field of view)."""
        if self.detection_model == "table":
            return DetectionModel.from_csv(self.detection_table, edge=self.detection_edge).check(SensorParams())
        pd = (self.sensor_detection_probability * (1.0 - self.miss_rate) if self.detection_pd is None
              else self.detection_pd)
        return DetectionModel(self.detection_model, float(pd), float(self.detection_edge)).check(SensorParams())

    def weighs(self, variant: str) -> bool:
        """Whether a variant's particles are weighed by what they did not see."""
        return self.miss_likelihood or variant in WEIGHED_VARIANTS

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
    if variant in ("existence", "existence+weigh"):
        return config.existence_policy(), True
    if variant == "weigh":
        return Original(), True
    raise ConfigError(f"variants: unknown {variant!r}; allowed: {', '.join(ALL_VARIANTS)}")


def estimate_memory(config: ExperimentConfig, n_landmarks: int, n_variants: int | None = None,
                    n_false: int = 0) -> int:
    """Bytes the batch's particle arrays need, with room for resampling's copies.

    Per (row, particle, map slot): mean 16 B, covariance 32 B, existence 1 B, three counters 12 B;
    with unknown association the entry's origin 4 B, last consistent sighting 8 B and last sighting
    24 B; with an existence variant (method 3) the log odds 8 B; with tentative landmarks
    (``confirm_hits`` > 1 in effect) the step an entry was started 4 B.  The slots are the
    ``n_landmarks`` true landmarks and ``n_false`` false detections (known association gives each
    false detection an id of its own, :func:`count_false_detections`), and with unknown
    association three per true landmark, the most its maps can grow to
    (:func:`fastslam_lite.slam.filter.run_batch` allocates them as they fill).  The rows are
    ``n_variants`` (default: the variants) per seed: each association mode is a batch of its own.
    """
    rows = config.seeds * (n_variants or len(config.variants))
    unknown = config.association in ("unknown", "both")
    existence = any(isinstance(policy_for(v, config)[0], Existence) for v in config.variants)
    tentative = config.hits_to_confirm > 1
    slots = (3 if unknown else 1) * n_landmarks + n_false
    per_slot = 61 + 36 * unknown + 8 * existence + 4 * tentative
    return int(3 * rows * config.particles * max(slots, 1) * per_slot)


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
            f"particles: {config.particles} particles x {config.seeds} seeds x {n_variants} "
            f"variants x {ids} need about {need / 2**30:.1f} GiB, more than "
            f"{MEMORY_SHARE:.0%} of this machine's {total / 2**30:.1f} GiB; {advice}"
        )
