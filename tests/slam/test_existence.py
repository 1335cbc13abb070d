"""Method 3, the log-odds existence filter: the counter as its special case, its sensor-model
defaults, its parameters, and what it does to a run."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from fastslam_lite.analysis.metrics import headline
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.slam.policies import (
    MODEL_PD_CAP,
    MODEL_PFA_FLOOR,
    Counter,
    Existence,
    Original,
    existence_increments,
    false_alarm_probability,
    logit,
)

POSE = ["x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean", "map_size", "map_rmse", "pruned",
        "pruned_streak", "missed", "expected", "updates", "checks", "neff", "resampled"]


@pytest.mark.parametrize("environment, miss_model", [("5", "per-pass"), ("2", "per-observation")])
def test_existence_with_unit_steps_makes_the_counters_decisions(environment, miss_model):
    # l = 1 + hits - misses = seen - missed, pruned when < 0: the counter's seen / missed < 1.
    config = ExperimentConfig(environment=environment, landmarks=50, miss_rate=0.5, miss_model=miss_model,
                              seeds=2)
    df = run_configuration(config, policies=[("counter", Counter(1.0), True),
                                             ("existence", Existence(1.0, 1.0, -1.0, 0.0), True)])
    a, b = (df[df.variant == v].reset_index(drop=True) for v in ("counter", "existence"))
    assert a["pruned"].sum() > 0
    for col in POSE:
        assert np.array_equal(a[col].to_numpy(), b[col].to_numpy(), equal_nan=True), col


def test_existence_prunes_missed_landmarks_and_matches_original_until_then():
    config = ExperimentConfig(environment="5", landmarks=50, miss_rate=0.5, seeds=1, first_seed=3)
    df = run_configuration(config, policies=[("original", Original(), True), ("existence", Existence(), True)])
    head = headline(df).set_index("variant")
    assert head.loc["existence", "pruned"] > 0 and head.loc["original", "pruned"] == 0
    # Like the counter, the existence filter leaves the particles untouched until it prunes.
    assert head.loc["existence", "identical_before_prune"]
    assert head.loc["existence", "map_size"] < head.loc["original", "map_size"]


def test_defaults_follow_the_sensor_model():
    hit, miss = existence_increments(0.8, 0.002)
    assert hit == pytest.approx(math.log(0.8 / MODEL_PFA_FLOOR))
    assert miss == pytest.approx(math.log(0.2 / (1 - MODEL_PFA_FLOOR)))
    hit, miss = existence_increments(1.0, 0.05)
    assert hit == pytest.approx(math.log(MODEL_PD_CAP / 0.05)) and miss == pytest.approx(math.log(0.1 / 0.95))
    e = Existence.from_sensor(0.7, 0.2, prior=0.3, prune_probability=0.1, clamp=8.0)
    assert e.hit == pytest.approx(math.log(0.7 / 0.2)) and e.miss == pytest.approx(math.log(0.3 / 0.8))
    assert e.initial == pytest.approx(math.log(0.3 / 0.7) + e.hit) and e.prune == pytest.approx(logit(0.1))
    assert Existence() == Existence.from_sensor()


def test_false_alarm_probability_against_monte_carlo():
    # Clutter uniform over the half-disc; the share of it inside the chi^2 gate of a well-known
    # landmark at the mean range, in (range, bearing) with the sensor's noise, times lambda.
    sensor, lam = SensorParams(), 0.5
    rng = np.random.default_rng(0)
    n = 4_000_000
    r = sensor.max_range * np.sqrt(rng.random(n))
    b = rng.uniform(-sensor.fov_half_angle, sensor.fov_half_angle, n)
    r0 = 2 * sensor.max_range / 3
    d2 = ((r - r0) / sensor.sigma_range) ** 2 + (b / sensor.sigma_bearing) ** 2
    share = np.mean(d2 <= chi2.ppf(0.99, 2))
    assert false_alarm_probability(lam, sensor) == pytest.approx(lam * share, rel=0.05)
    assert false_alarm_probability(0.0, sensor) == 0.0


@pytest.mark.parametrize("kwargs, named", [
    ({"hit": 0.0}, "existence_hit"), ({"miss": 0.5}, "existence_miss"), ({"prune": 10.0}, "existence_prune"),
    ({"initial": math.nan}, "existence_initial"), ({"clamp": 1.0}, "existence_clamp"),
    ({"hit": math.inf}, "existence_hit"),
])
def test_bad_parameters_are_refused_by_name(kwargs, named):
    with pytest.raises(ValueError, match=named):
        Existence(**kwargs)
