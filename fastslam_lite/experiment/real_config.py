"""The configuration of a real-data run (:class:`RealConfig`): every parameter declared once, as
:class:`~fastslam_lite.experiment.config.ExperimentConfig` declares the simulated studies'.

Light to import (the command line and the study registry read it): the data set loaders, numpy and
the filter are imported where a configuration is checked or run (:mod:`fastslam_lite.experiment.real`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from fastslam_lite.errors import ConfigError, DatasetError
from fastslam_lite.experiment import parameters
from fastslam_lite.experiment.config import confirm_hits_in_effect
from fastslam_lite.experiment.parameters import parameter
from fastslam_lite.slam.state import PROPOSALS, check_confirm_window

#: MRCLAM's command lag (s), :data:`fastslam_lite.model.datasets.mrclam.DEFAULT_COMMAND_LAG` (a test
#: holds them equal; repeated here so that the declaration imports no loader).
DEFAULT_COMMAND_LAG = 0.17

#: The recordings: the five robots of MRCLAM data set 6, and Victoria Park.
MRCLAM_ROBOTS = (1, 2, 3, 4, 5)
RECORDINGS = tuple(f"mrclam-{r}" for r in MRCLAM_ROBOTS) + ("victoria-park",)
REAL_VARIANTS = ("original", "counter", "ellipse", "existence", "weigh", "existence+weigh")
#: The variants whose particle weights take the likelihood of what was and was not detected (issue
#: 24's term, with the recording's detection model: MRCLAM's fitted table, Victoria Park's constant).
REAL_WEIGHED = ("weigh", "existence+weigh")
REAL_REFERENCES = ("true-map", "dead-reckoning")
ASSOCIATION_CHOICES = ("known", "unknown", "both")

#: The window (s) over which the calibration measures MRCLAM's command noise (the filter's noise is
#: white noise whose average over this window has the calibrated standard deviation).
MRCLAM_NOISE_WINDOW = 0.5
#: Victoria Park's stated noise: encoder speed (m/s) and steering angle (rad) averaged over
#: :data:`VP_NOISE_WINDOW` seconds, range (m) and bearing (rad).
# Per encoder sample (40 Hz): white noise stated over a 1 s window would put 0.25 rad of steering
# noise on each 25 ms step, and tan(G) in the Ackermann model then flings particles away (the whole
# cloud was 0.2-2 km off after ~850 s).
VP_NOISE_WINDOW = 0.025
VP_MOTION_SIGMA = (0.3, 0.02)
VP_SENSOR_SIGMA = (1.0, math.radians(2.0))
#: Victoria Park's detection probability for the existence policy (no truth to fit one to) and the
#: false-alarm probability of both data sets' existence policies (MRCLAM: known barcodes).
VP_DETECTION_PROBABILITY = 0.5
VP_FALSE_ALARM = 0.1
MRCLAM_FALSE_ALARM = 0.0
#: Victoria Park's unknown-association maps may hold up to this many entries per particle.
VP_MAP_LIMIT = 4000
#: The true-map localisation's landmarks: standard deviation (m) of their (fixed) positions.
TRUE_MAP_SIGMA = 1e-6


@dataclass(frozen=True)
class RealConfig:
    """One recording run: the recording, its slice, the runs, the filter and the noise factors.

    Declared like :class:`~fastslam_lite.experiment.config.ExperimentConfig`
    (:func:`~fastslam_lite.experiment.parameters.parameter`); the configuration notebook's
    parameters cell (``notebooks/50_real_configuration.ipynb``) and ``docs/parameters.md`` come
    from it.  Values are checked at construction with messages that name the parameter.
    """

    # ----------------------------------------------------------------------- the recording
    recording: str = parameter("mrclam-1", "the drive: mrclam-R (robot R of the MRCLAM data set in dataset_folder) or "
                               "victoria-park", "recording", choices=RECORDINGS, column=True)
    dataset_folder: str | None = parameter(
        None, "the data set's folder; None: ../shared/datasets/mrclam/MRCLAM_Dataset6 (MRCLAM) or "
        "../shared/datasets/victoria-park beside the repository, or under $FASTSLAM_LITE_DATASETS", "recording",
        kind=str, optional=True)
    start: float = parameter(0.0, "seconds into the drive at which the run starts (MRCLAM only; the pose there is "
                             "Vicon's)", "recording", low=0.0, unit="s")
    duration: float | None = parameter(None, "seconds of the drive to run; None: to its end", "recording",
                                       kind=float, optional=True, low=0.0, low_open=True, unit="s")
    command_lag: float = parameter(DEFAULT_COMMAND_LAG, "MRCLAM: the logged command at t is held from t + this",
                                   "recording", low=-1.0, high=1.0, unit="s")
    # ----------------------------------------------------------------------- runs
    seeds: int = parameter(10, "number of seeds, consecutive from first_seed", "runs", low=1)
    first_seed: int = parameter(0, "first seed", "runs", low=0)
    variants: tuple = parameter(REAL_VARIANTS, "variants to run", "runs", choices=REAL_VARIANTS, min_items=1)
    association: str = parameter("both", "data association: known (barcodes; MRCLAM only), unknown (ids ignored), "
                                 "both (every mode the recording has: Victoria Park has unknown only)", "runs",
                                 choices=ASSOCIATION_CHOICES)
    references: tuple = parameter(REAL_REFERENCES, "runs for context: true-map (localisation with the Vicon "
                                  "landmarks; MRCLAM only), dead-reckoning", "runs", choices=REAL_REFERENCES)
    # ----------------------------------------------------------------------- the filter
    particles: int = parameter(100, "N, particles per run", "filter", low=1)
    resampler: str = parameter("stratified", "resampling scheme", "filter", choices=("stratified", "systematic"))
    proposal: str = parameter("fastslam1", "where each particle's pose is drawn from: fastslam1, the motion model; "
                              "fastslam2, the motion model refined by the scan's associated landmarks (Montemerlo et "
                              "al. 2003; the true-map reference stays fastslam1)", "filter", choices=PROPOSALS)
    confirm_hits: int | None = parameter(None, "tentative landmarks: a new entry joins the map at its confirm_hits-th "
                                         "detection; 1: at once; None: 1 with fastslam1, 2 with fastslam2", "filter",
                                         kind=int, optional=True, low=1)
    confirm_window: int = parameter(3, "tentative landmarks: a tentative entry not confirmed within this many scans "
                                    "of its start is dropped (at least confirm_hits)", "filter", low=1)
    gate_probability: float = parameter(0.99, "unknown association: chi-square gate probability", "filter",
                                        low=0.0, low_open=True, high=1.0, high_open=True)
    gate_drift: float | None = parameter(
        None, "unknown association: factor on the dead-reckoning drift since a landmark was last seen that widens "
        "its gate and sighting test; None: 1 for MRCLAM (gaps of a minute without an image), 0 for Victoria Park "
        "(a scan every fraction of a second among trees a few metres apart, which wider gates merge)", "filter",
        kind=float, optional=True, low=0.0)
    evaluate_every: int = parameter(10, "GOSPA, spurious and missing entries and NEES at every this many scans "
                                    "(and the last); NaN between", "filter", low=1)
    merge_commands: bool = parameter(True, "MRCLAM: merge consecutive equal commands between scans into one "
                                     "control step (the same arc; the noise over it has the same distribution)",
                                     "filter")
    # ----------------------------------------------------------------------- the models
    motion_noise: float = parameter(2.0, "factor on the motion noise: MRCLAM's calibrated command noise, Victoria "
                                    "Park's stated one", "models", low=0.0, low_open=True)
    sensor_noise: float = parameter(1.0, "factor on the range and bearing noise: MRCLAM's calibrated, Victoria "
                                    "Park's stated", "models", low=0.0, low_open=True)
    detection_probability: float | None = parameter(
        None, "Pd of the existence policy; None: MRCLAM's per-image rate in the field of view fitted against Vicon, "
        "0.5 for Victoria Park", "models", kind=float, optional=True, low=0.0, low_open=True, high=1.0,
        high_open=True)
    presence: float = parameter(1.0, "weigh: r, the probability that a map entry exists, for the variants without "
                                "an existence filter", "models", low=0.0, high=1.0)
    miss_floor: float = parameter(1e-3, "weigh: epsilon, the floor of r Pd and 1 - r Pd in the weight's term",
                                  "models", low=0.0, low_open=True, high=1.0, high_open=True)
    # ----------------------------------------------------------------------- the policies
    counter_threshold: float = parameter(1.0, "counter: prune when seen / missed < this", "policies", low=0.0,
                                         low_open=True)
    ellipse_factor: float = parameter(2.0, "ellipse: covariance multiplied by this per miss", "policies", low=1.0)
    ellipse_threshold: float = parameter(0.5, "ellipse: prune when P[0,0] * P[1,1] > this", "policies", low=0.0,
                                         low_open=True, unit="m^4")

    def __post_init__(self):
        parameters.validate(self)
        check_confirm_window(self.hits_to_confirm, self.confirm_window)
        if self.is_victoria_park:
            if self.association == "known":
                raise ConfigError("association: Victoria Park's trees carry no identity; use unknown or both")
            if "true-map" in self.references:
                object.__setattr__(self, "references", tuple(r for r in self.references if r != "true-map"))
            if self.start != 0.0:
                raise ConfigError("start: Victoria Park runs from its start (the frame's origin); give duration only")

    @classmethod
    def from_parameters(cls, values: dict) -> "RealConfig":
        """The configuration of a notebook's (or a sweep's) parameters; unknown names are refused."""
        return parameters.from_parameters(cls, values)

    @classmethod
    def from_namespace(cls, namespace: dict) -> "RealConfig":
        """``RealConfig.from_namespace(globals())`` in the configuration notebook."""
        return cls.from_parameters({name: namespace[name] for name in parameters.declared(cls) if name in namespace})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def is_victoria_park(self) -> bool:
        return self.recording == "victoria-park"

    @property
    def robot(self) -> int | None:
        return None if self.is_victoria_park else int(self.recording.split("-")[1])

    @property
    def seed_list(self) -> tuple:
        return tuple(range(self.first_seed, self.first_seed + self.seeds))

    @property
    def associations(self) -> tuple:
        """The association modes run: Victoria Park has unknown only."""
        if self.is_victoria_park:
            return ("unknown",)
        return ("known", "unknown") if self.association == "both" else (self.association,)

    @property
    def hits_to_confirm(self) -> int:
        """``confirm_hits`` in effect (:func:`~fastslam_lite.experiment.config.confirm_hits_in_effect`)."""
        return confirm_hits_in_effect(self.proposal, self.confirm_hits)

    @property
    def gate_drift_factor(self) -> float:
        """``gate_drift``, or its default for the recording."""
        if self.gate_drift is not None:
            return float(self.gate_drift)
        return 0.0 if self.is_victoria_park else 1.0

    @property
    def folder(self) -> Path:
        """The data set's folder (``dataset_folder`` or the default)."""
        if self.dataset_folder is not None:
            return Path(self.dataset_folder).expanduser()
        from fastslam_lite.model.datasets import default_folder

        return default_folder("victoria-park" if self.is_victoria_park else "mrclam6")


#: The tables each data set's loader reads (checked before any work).
_TABLES = {"mrclam": ("Barcodes", "Landmark_Groundtruth", "Robot{r}_Groundtruth", "Robot{r}_Odometry",
                      "Robot{r}_Measurement"),
           "victoria-park": ("inputs", "measurements", "gps")}


def check_real_configurations(configs) -> None:
    """Refuse, before any work, a configuration whose data set folder lacks a file it needs
    (:class:`~fastslam_lite.errors.DatasetError` naming the parameter ``dataset_folder`` and the file)."""
    from fastslam_lite.model.datasets.tables import find_table

    for config in configs:
        kind = "victoria-park" if config.is_victoria_park else "mrclam"
        for stem in _TABLES[kind]:
            try:
                find_table(config.folder, stem.format(r=config.robot))
            except DatasetError as e:
                raise DatasetError(f"dataset_folder: {e} (recording {config.recording}; download the data set "
                                   "from its publisher and give its folder)") from None


#: The tidy table of a recording run: one row per (variant, association, seed, scan).
REAL_SCHEMA = {
    "environment": "the recording (mrclam-R or victoria-park)",
    "dataset": "the recording's name (MRCLAM6 robot R, Victoria Park)",
    "seed": "seed of the run",
    "variant": "original, counter, ellipse, existence, weigh, existence+weigh; a reference: true-map, dead-reckoning",
    "association": "known (barcodes), unknown (per-particle maximum likelihood), none (dead reckoning)",
    "step": "scan index (0-based)",
    "time": "seconds since the drive's start",
    "x_true": "reference x (m): Vicon (MRCLAM) or GPS interpolated between valid fixes (Victoria Park; NaN without)",
    "y_true": "reference y (m)", "heading_true": "reference heading (rad; Vicon; NaN for Victoria Park)",
    "x_est": "x of the highest-weight particle (m)", "y_est": "y of the highest-weight particle (m)",
    "heading_est": "heading of the highest-weight particle (rad)",
    "x_mean": "weighted mean x (m)", "y_mean": "weighted mean y (m)", "heading_mean": "weighted circular mean heading (rad)",
    "position_error": "distance of the highest-weight particle from the reference (m)",
    "heading_error": "wrapped heading error (rad)",
    "position_error_mean": "distance of the weighted mean from the reference (m)",
    "map_size": "landmarks per particle map, mean over particles",
    "map_rmse": "RMSE of the best map's entries of true landmarks (m; NaN without landmark truth)",
    "pruned": "prunes at this scan, summed over particles",
    "observed": "detections at this scan",
    "expected": "landmarks expected in view, mean per particle",
    "missed": "expected but not observed, mean per particle",
    "updates": "landmark EKF updates, summed over particles",
    "neff": "effective sample size before the resampling test",
    "resampled": "whether the particles were resampled",
    "associations": "detections of true landmarks, times the particles",
    "associations_correct": "of them, those that went to their own landmark's entry (unknown association)",
    "map_overflow": "new landmarks dropped because a particle's map was full, summed",
    "spurious": "best-map entries of no true landmark, plus duplicates (NaN between evaluated scans)",
    "missing": "true landmarks without an entry in the best map",
    "gospa": "GOSPA of the best map to the true landmarks (c = 1 m, order 2; m)",
    "gospa_localisation": "GOSPA's localisation part (m^2)", "gospa_false": "GOSPA's false part",
    "gospa_missed": "GOSPA's missed part",
    "nees": "NEES of the weighted particle cloud against Vicon (3 dof)",
    "recording": "the recording parameter",
}
