"""Unknown data association (per-particle maximum likelihood with a chi^2 gate): hand-built cases
whose answer the likelihoods dictate, the gate against scipy, and whole runs."""

import dataclasses
import math
from unittest import mock

import numpy as np
import pytest
from scipy.stats import chi2

from fastslam_lite import experiment, kernel
from fastslam_lite.experiment import ExperimentConfig, run_configuration
from fastslam_lite.filter import BatchInput, FilterParams, ParticleSet, run_batch
from fastslam_lite.negative import Counter, Original
from fastslam_lite.sensor import SensorParams, observe

SENSOR = SensorParams()
R = SENSOR.R


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999])
def test_gate_is_the_chi2_quantile(p):
    assert FilterParams(gate_probability=p).gate == pytest.approx(chi2.ppf(p, 2), rel=1e-12)


@pytest.mark.parametrize("p", [0.0, 1.0, -0.1, 1.5, math.nan, True])
def test_bad_gate_probability_is_refused(p):
    with pytest.raises(ValueError, match="gate_probability"):
        FilterParams(gate_probability=p)


def _one_step(landmarks, covs, z_list, gate=FilterParams().gate, log_new=0.0):
    """One association step of one particle at the origin (heading 0) with the given map."""
    M = len(landmarks) + len(z_list) + 1
    ps = ParticleSet.start(np.zeros(3), 1, 1, M, origin=True)
    for m, (mu, P) in enumerate(zip(landmarks, covs)):
        ps.means[0, 0, m], ps.covs[0, 0, m], ps.exists[0, 0, m] = mu, P, True
        ps.seen[0, 0, m], ps.origin[0, 0, m] = 1, m
    z = np.zeros((M, 2))
    detected = np.zeros(M, dtype=bool)
    for s, zz in enumerate(z_list):  # detections carry ids after the map's (the filter never reads them)
        z[len(landmarks) + s], detected[len(landmarks) + s] = zz, True
    cand = np.ones((1, M), dtype=bool)
    expect = ps.exists.copy()
    counts = np.zeros((1, kernel.N_COUNTS))
    kernel.associate_row(ps.poses, ps.logw, ps.means, ps.covs, ps.exists, ps.seen, ps.missed, ps.streak, ps.logodds,
                         ps.origin, ps.anchor, ps.spread, z, 0, detected, M, R, gate, log_new, kernel.ORIGINAL,
                         np.zeros(kernel.N_PARAMETERS), np.ones(4), cand, expect, np.zeros((1, M), dtype=np.int64),
                         counts)
    return ps, counts


def test_two_landmarks_in_each_others_gate_associate_as_the_likelihoods_say():
    # Two landmarks 0.15 m apart, both within the gate of both detections; the joint assignment
    # that maximises the likelihoods greedily is: the detection closest in Mahalanobis terms to
    # the tighter landmark first.
    P_tight, P_wide = np.diag([0.004, 0.004]), np.diag([0.05, 0.05])
    l0, l1 = np.array([3.0, 0.0]), np.array([3.0, 0.15])
    z_a = observe(np.zeros(3), np.array([3.02, 0.01]))     # close to l0
    z_b = observe(np.zeros(3), np.array([3.0, 0.12]))      # close to l1
    ps, counts = _one_step([l0, l1], [P_tight, P_wide], [z_a, z_b])
    # Expected: likelihoods of all four pairs computed independently from the textbook formulas.
    def loglik(mu, P, z):
        H = np.array([[mu[0] / 3.0, mu[1] / 3.0], [-mu[1] / 9.0, mu[0] / 9.0]])
        r = np.hypot(*mu)
        H = np.array([[mu[0] / r, mu[1] / r], [-mu[1] / r ** 2, mu[0] / r ** 2]])
        S = H @ P @ H.T + R
        v = z - observe(np.zeros(3), mu)
        return -0.5 * v @ np.linalg.solve(S, v) - 0.5 * np.log(np.linalg.det(S)) - np.log(2 * np.pi), v @ np.linalg.solve(S, v)
    ll = {(i, j): loglik(mu, P, z) for i, (mu, P) in enumerate([(l0, P_tight), (l1, P_wide)])
          for j, z in enumerate([z_a, z_b])}
    assert all(d2 <= chi2.ppf(0.99, 2) for _, d2 in ll.values())  # the case really is ambiguous
    first = max(ll, key=lambda k: ll[k][0])
    second = (1 - first[0], 1 - first[1])
    # Both landmarks were updated (seen 2), nothing was created, and the weight is the sum of the
    # two chosen pairs' log likelihoods.
    assert list(ps.seen[0, 0, :2]) == [2, 2] and ps.exists[0, 0].sum() == 2
    assert ps.logw[0, 0] - math.log(1.0) == pytest.approx(ll[first][0] + ll[second][0], rel=1e-9)
    assert counts[0, kernel.COUNT_UPDATES] == 2


def test_a_detection_outside_every_gate_starts_a_landmark_with_weight_p0():
    P = np.diag([0.004, 0.004])
    z_far = observe(np.zeros(3), np.array([3.0, 2.0]))
    ps, counts = _one_step([np.array([3.0, 0.0])], [P], [z_far], log_new=math.log(0.3))
    assert ps.exists[0, 0].sum() == 2 and ps.seen[0, 0, 0] == 1   # the old one missed, not updated
    assert ps.logw[0, 0] == pytest.approx(math.log(0.3))
    assert ps.missed[0, 0, 0] == 1                                  # it was expected and missed
    np.testing.assert_allclose(ps.means[0, 0, 1], [3.0, 2.0], atol=1e-12)


def _run(config, unknown=True):
    """run_configuration with every row's association set to unknown."""
    real = experiment.run_batch
    out = {}

    def with_unknown(inp, *args, **kwargs):
        inp = dataclasses.replace(inp, unknown_association=np.full(len(inp.policies), unknown))
        out["result"] = real(inp, *args, **kwargs)
        return out["result"]

    with mock.patch.object(experiment, "run_batch", with_unknown):
        df = run_configuration(config)
    return df, out["result"]


@pytest.mark.slow
def test_counter_equals_original_before_its_first_prune_under_unknown_association():
    config = ExperimentConfig(environment="3", landmarks=25, miss_rate=0.5, seeds=(1,), variants=("original", "counter"))
    df, _ = _run(config)
    a, b = (df[df.variant == v].reset_index(drop=True) for v in ("original", "counter"))
    first = int(np.argmax(b["pruned"].to_numpy() > 0))
    assert b["pruned"].sum() > 0 and first > 0
    for col in ("x_est", "y_est", "heading_est", "neff", "map_size"):
        assert np.array_equal(a[col].to_numpy()[:first], b[col].to_numpy()[:first]), col


@pytest.mark.slow
@pytest.mark.parametrize("environment", list("123456"))
def test_unknown_association_within_a_pass_is_nearly_always_right(environment):
    # Lap 1, before the loop closes: each landmark is seen in one stretch, so a particle's own
    # recent estimate is close; at least 95 % of detections (particles x detections) must go to
    # the entry of their true landmark, and no map may overflow.  (Closing the loop is another
    # matter: the drift of a lap puts the old landmarks outside the gate; see the README.)
    config = ExperimentConfig(environment=environment, landmarks=50, miss_rate=0.0, seeds=(0,), laps=2,
                              variants=("original",))
    df, result = _run(config)
    lap1 = (df["lap"] == 1).to_numpy()
    rec = result.records
    acc = rec["associations_correct"][lap1].sum() / rec["associations"][lap1].sum()
    assert acc >= 0.95
    assert not rec["map_overflow"][lap1].any()
