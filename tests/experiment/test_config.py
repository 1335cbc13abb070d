"""The Python API refuses every impossible parameter at construction, naming it."""

import math

import pytest

from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.slam.filter import FilterParams
from fastslam_lite.slam.policies import Counter, Ellipse

BAD = [
    ({"environment": "0"}, "environment: unknown '0'"),
    ({"landmarks": 60}, "landmarks: 60 is not allowed"),
    ({"landmarks": True}, "landmarks"),
    ({"miss_rate": 1.5}, "miss_rate: must be <= 1.0"),
    ({"miss_rate": -0.01}, "miss_rate: must be >= 0.0"),
    ({"miss_rate": math.nan}, "miss_rate: must be finite"),
    ({"miss_rate": "0.2"}, "miss_rate: must be a number"),
    ({"seeds": 0}, "seeds: must be >= 1"),
    ({"seeds": (1, 2)}, "seeds: must be an integer"),
    ({"seeds": 1.5}, "seeds: must be an integer"),
    ({"first_seed": -1}, "first_seed: must be >= 0"),
    ({"first_seed": 0.5}, "first_seed: must be an integer"),
    ({"particles": 0}, "particles: must be >= 1"),
    ({"particles": 2.5}, "particles: must be an integer"),
    ({"variants": ()}, "variants: at least one is needed"),
    ({"variants": ("original", "fancy")}, "variants: unknown 'fancy'"),
    ({"variants": ("original", "original")}, "variants: must be distinct"),
    ({"counter_threshold": 0.0}, "counter_threshold: must be > 0.0"),
    ({"counter_threshold": math.inf}, "counter_threshold: must be finite"),
    ({"ellipse_factor": 0.9}, "ellipse_factor: must be >= 1.0"),
    ({"ellipse_factor": math.inf}, "ellipse_factor: must be finite"),
    ({"ellipse_threshold": -1.0}, "ellipse_threshold: must be > 0.0"),
    ({"miss_model": "sometimes"}, "miss_model: unknown 'sometimes'"),
    ({"laps": 1}, "laps: must be >= 2"),
    ({"sensor_every": 0}, "sensor_every: must be >= 1"),
    ({"resampler": "multinomial"}, "resampler: unknown 'multinomial'"),
    ({"map_path": "/no/such/map.csv"}, "map_path: no such file"),
    ({"scenario": "earthquake"}, "scenario: unknown 'earthquake'"),
    ({"scenario": "vanish", "severity": 1.5}, "severity: must be <= 1.0"),
    ({"scenario": "relocate", "severity": -0.1}, "severity: must be >= 0.0"),
    ({"scenario": "clutter", "severity": math.inf}, "severity: must be finite"),
    ({"scenario": "dropout", "severity": 0.0}, "severity: must be > 0.0"),
    ({"scenario": "static", "severity": 0.3}, "severity: the static scenario has none"),
    ({"scenario": "clutter", "clutter_rate": 0.5}, "clutter_rate: the clutter scenario sets the rate"),
    ({"scenario": "dropout", "detection_probability": 0.9}, "detection_probability: the dropout scenario"),
    ({"association": "sometimes"}, "association: unknown 'sometimes'"),
    ({"references": ("oracle",)}, "references: unknown 'oracle'"),
    ({"references": "true-map"}, "references: must be a list"),
    ({"gate_probability": 1.0}, "gate_probability: must be < 1.0"),
    ({"new_landmark_likelihood": 0.0}, "new_landmark_likelihood: must be > 0.0"),
    ({"particles": None}, "particles: must be given"),
    ({"references": ("true-map", "true-map")}, "references: must be distinct"),
    ({"proposal": "fastslam3"}, "proposal: unknown 'fastslam3'; allowed: fastslam1, fastslam2"),
    ({"confirm_hits": 0}, "confirm_hits: must be >= 1"),
    ({"confirm_hits": 4, "confirm_window": 3}, "confirm_hits: 4 detections cannot come within confirm_window 3"),
    ({"confirm_window": 1.5}, "confirm_window: must be an integer"),
    ({"proposal": "fastslam2", "confirm_window": 1}, "confirm_hits: 2 detections cannot come within confirm_window 1"),
]


def test_fastslam2_comes_with_tentative_landmarks_unless_told_otherwise():
    assert ExperimentConfig().hits_to_confirm == 1
    assert ExperimentConfig(proposal="fastslam2").hits_to_confirm == 2
    assert ExperimentConfig(proposal="fastslam2", confirm_hits=1).hits_to_confirm == 1
    assert ExperimentConfig(confirm_hits=3).hits_to_confirm == 3


@pytest.mark.parametrize("kwargs, message", BAD, ids=[m.split(":")[0] + str(i) for i, (_, m) in enumerate(BAD)])
def test_bad_parameter_is_refused_by_name(kwargs, message):
    with pytest.raises(ConfigError) as e:
        ExperimentConfig(**kwargs)
    assert message in str(e.value)


def test_a_batch_too_large_for_memory_is_refused_with_the_estimate():
    config = ExperimentConfig(particles=10**8, seeds=10)
    with pytest.raises(ConfigError, match=r"particles: .* need about [0-9.]+ GiB"):
        run_configuration(config)


@pytest.mark.parametrize("make, message", [
    (lambda: Counter(0.0), "counter_threshold"),
    (lambda: Ellipse(0.5, 0.5), "ellipse_factor: must be >= 1"),
    (lambda: Ellipse(2.0, math.nan), "ellipse_threshold"),
    (lambda: FilterParams(n_particles=0), "particles"),
    (lambda: FilterParams(resampler="residual"), "resampler: unknown 'residual'"),
    (lambda: FilterParams(neff_fraction=1.5), "neff_fraction"),
])
def test_model_parameters_are_validated(make, message):
    with pytest.raises(ValueError, match=message):
        make()
