"""FastSLAM 1.0 building blocks: EKF against the dense formula, weights, resampling, the expected set."""

import math

import numpy as np
import pytest
from scipy import stats

from fastslam_lite.model.sensor import SensorParams, jacobian_inverse, jacobian_landmark, observe
from fastslam_lite.slam.filter import ParticleSet
from fastslam_lite.slam.oracle import (
    ekf_update,
    expected_candidates,
    initialise_landmark,
    log_normalise,
    neff,
    observation_step,
    resample_rows,
    stratified_resample,
    systematic_resample,
)
from fastslam_lite.slam.policies import Counter, Ellipse, Original, expected

R = SensorParams().R


def random_case(rng):
    pose = rng.uniform([-3, -3, -math.pi], [3, 3, math.pi])
    m = pose[:2] + rng.uniform(1, 5) * np.array([math.cos(a := rng.uniform(-3, 3)), math.sin(a)])
    A = rng.normal(size=(2, 2)) * 0.3
    P = A @ A.T + 0.01 * np.eye(2)
    z = observe(pose, m + rng.normal(scale=0.2, size=2))
    return pose, m, P, z


@pytest.mark.parametrize("case", range(25))
def test_ekf_update_equals_dense_kalman_formula(case):
    rng = np.random.default_rng(case)
    pose, m, P, z = random_case(rng)
    loglik, m2, P2 = ekf_update(pose, m, P, z, R)
    # Textbook EKF with numpy's general linear algebra.
    H = jacobian_landmark(pose, m)
    S = H @ P @ H.T + R
    v = z - observe(pose, m)
    v[1] = (v[1] + np.pi) % (2 * np.pi) - np.pi
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(m2, m + K @ v, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P2, (np.eye(2) - K @ H) @ P, rtol=1e-8, atol=1e-12)
    assert loglik == pytest.approx(stats.multivariate_normal(mean=np.zeros(2), cov=S).logpdf(v), rel=1e-10)
    assert P2[0, 1] == P2[1, 0] and np.all(np.linalg.eigvalsh(P2) > 0)


def test_ekf_update_survives_hugely_inflated_covariance():
    # An ellipse-inflated landmark (P ~ 2**60 * P0) must still give a finite SPD posterior near R-size.
    rng = np.random.default_rng(7)
    pose, m, P, z = random_case(rng)
    loglik, m2, P2 = ekf_update(pose, m, P * 2.0 ** 60, z, R)
    assert np.isfinite(loglik) and np.all(np.isfinite(m2)) and np.all(np.isfinite(P2))
    assert np.all(np.linalg.eigvalsh(P2) > 0)
    # With a flat prior the posterior is (H^T R^-1 H)^-1 = G R G^T, G = H^-1 taken at the prior mean.
    G = jacobian_inverse(pose, observe(pose, m))
    np.testing.assert_allclose(P2, G @ R @ G.T, rtol=1e-3)


def test_initial_covariance_is_g_r_gt():
    rng = np.random.default_rng(11)
    poses = rng.uniform([-3, -3, -3], [3, 3, 3], size=(50, 3))
    z = np.c_[rng.uniform(0.5, 5, 50), rng.uniform(-1.5, 1.5, 50)]
    means, covs = initialise_landmark(poses, z, R)
    G = jacobian_inverse(poses, z)
    np.testing.assert_allclose(covs, G @ R @ np.swapaxes(G, -1, -2), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(observe(poses, means), z, atol=1e-12)


def test_log_weights_survive_total_underflow():
    # Log weights around -1e4: exp underflows to 0 for every particle in linear space.
    logw = np.array([[-10000.0, -10001.0, -10005.0, -10000.5]])
    assert np.all(np.exp(logw) == 0)
    lw = log_normalise(logw)
    w = np.exp(lw)
    assert np.all(np.isfinite(w)) and w.sum() == pytest.approx(1.0, abs=1e-15)
    # Ratios are kept: w0 / w1 = e.
    assert w[0, 0] / w[0, 1] == pytest.approx(math.e)
    assert 1.0 <= neff(lw)[0] <= 4.0


def test_neff_bounds():
    n = 50
    assert neff(np.full((1, n), -math.log(n)))[0] == pytest.approx(n)
    one_hot = np.full((1, n), -np.inf)
    one_hot[0, 3] = 0.0
    assert neff(one_hot)[0] == pytest.approx(1.0)


def test_stratified_offspring_counts_have_the_right_expectation():
    rng = np.random.default_rng(2024)
    n, draws = 20, 4000
    w = rng.dirichlet(np.ones(n))
    counts = np.zeros((draws, n))
    for d in range(draws):
        idx = stratified_resample(w, rng.random(n))
        counts[d] = np.bincount(idx, minlength=n)
    mean = counts.mean(axis=0)
    # Each count is bounded by |c - N w| < 2 (one stratum either side), so its sd is <= 1; a 5-sigma
    # band around N w for the mean of 4000 draws is 5 / sqrt(4000) = 0.079 (false alarm ~ 1e-5).
    np.testing.assert_array_less(np.abs(mean - n * w), 5 / math.sqrt(draws))
    assert np.all(np.abs(counts - n * w) < 2)


def test_systematic_counts_are_floor_or_ceil():
    rng = np.random.default_rng(5)
    n = 30
    for _ in range(200):
        w = rng.dirichlet(np.ones(n) * 0.5)
        c = np.bincount(systematic_resample(w, rng.random()), minlength=n)
        assert np.all((c == np.floor(n * w)) | (c == np.ceil(n * w)))
        assert c.sum() == n


def test_one_hot_weights_give_a_single_ancestor():
    w = np.zeros(10)
    w[6] = 1.0
    assert set(stratified_resample(w, np.random.default_rng(1).random(10))) == {6}


def _filled_set(rng, B=2, N=6, M=5):
    ps = ParticleSet.start(np.zeros(3), B, N, M)
    ps.means[:] = rng.normal(size=ps.means.shape)
    ps.exists[:] = rng.random(ps.exists.shape) < 0.7
    ps.seen[:] = rng.integers(1, 5, size=ps.seen.shape)
    return ps


def test_resampling_copies_maps_so_particles_share_no_memory():
    rng = np.random.default_rng(3)
    ps = _filled_set(rng)
    ancestors = np.array([[2, 2, 2, 0, 0, 5]])
    resample_rows(ps, np.array([1]), ancestors)
    before = ps.means.copy()
    # Changing one copy of particle 2 leaves its siblings (and row 0) untouched.
    ps.means[1, 0, :, :] += 100.0
    ps.covs[1, 0] *= 3.0
    np.testing.assert_array_equal(ps.means[1, 1:], before[1, 1:])
    np.testing.assert_array_equal(ps.means[0], before[0])
    assert np.allclose(ps.logw[1], -math.log(6))
    for name in ("means", "covs", "exists", "seen", "missed", "poses"):
        assert not np.shares_memory(getattr(ps, name)[1, 1], getattr(ps, name)[1, 2])


def test_candidate_filter_gives_the_exact_expected_set():
    rng = np.random.default_rng(9)
    sensor = SensorParams()
    ps = ParticleSet.start(np.zeros(3), 3, 40, 30)
    truth = rng.uniform(-12, 12, size=(30, 2))
    # Build maps through real observations so the candidate bound is maintained as in a run.
    for _ in range(4):
        ps.poses[:] = rng.normal(scale=[4, 4, 2], size=ps.poses.shape)
        det = np.zeros((3, 30), dtype=bool)
        det[:, rng.choice(30, 12, replace=False)] = True
        z = observe(np.zeros(3), truth)  # measured from the origin, applied from each particle's pose
        z = np.broadcast_to(z, (3, 30, 2)).copy()
        observation_step(ps, det, z, [Original()] * 3, sensor)
    ps.poses[:] = rng.normal(scale=[3, 3, 2], size=ps.poses.shape)
    naive = expected(ps.poses, ps.means, ps.exists, sensor)
    rows, ids, exp = expected_candidates(ps, sensor)
    rebuilt = np.zeros_like(naive)
    rebuilt[rows, :, ids] = exp
    assert naive.any()
    assert np.array_equal(rebuilt, naive)


def _single_landmark_set(policy_cov=0.01):
    """One row, 3 particles, one landmark 3 m ahead of every particle."""
    ps = ParticleSet.start(np.zeros(3), 1, 3, 2)
    det = np.zeros((1, 2), dtype=bool)
    det[0, 0] = True
    z = np.zeros((1, 2, 2))
    z[0, 0] = [3.0, 0.0]
    observation_step(ps, det, z, [Original()], SensorParams())
    return ps


def test_ellipse_inflates_by_exactly_the_factor_once_per_missed_step_and_prunes_at_the_threshold():
    ps = _single_landmark_set()
    p0 = ps.covs[0, :, 0].copy()
    product0 = p0[0, 0, 0] * p0[0, 1, 1]
    factor, threshold = 2.0, product0 * 2.0 ** 5 * 1.5  # crosses between miss 5 and miss 6 (product x4 per miss)
    policy = Ellipse(factor, threshold)
    none = np.zeros((1, 2), dtype=bool)
    z = np.zeros((1, 2, 2))
    crossed = None
    for k in range(1, 10):
        out = observation_step(ps, none, z, [policy], SensorParams())
        if ps.exists[0, :, 0].any():
            np.testing.assert_array_equal(ps.covs[0, :, 0], p0 * factor ** k)  # exact: powers of two
        else:
            crossed = k
            break
    # Product after k misses: product0 * 4**k; first k with that > threshold = product0 * 48 is k = 3.
    first = next(k for k in range(1, 10) if product0 * 4.0 ** k > threshold)
    assert crossed == first
    assert out["pruned"][0] == 3


def test_counter_prunes_when_missed_more_often_than_seen_and_only_there():
    ps = _single_landmark_set()
    ps.exists[0, 1, 0] = True
    ps.seen[0, :, 0] = [1, 3, 1]
    # Move particle 2 so that the landmark is behind it: not expected there, so never missed.
    ps.poses[0, 2] = [6.0, 0.0, 0.0]
    none = np.zeros((1, 2), dtype=bool)
    z = np.zeros((1, 2, 2))
    observation_step(ps, none, z, [Counter(1.0)], SensorParams())  # seen/missed: 1/1, 3/1 -> keep
    assert ps.exists[0, :, 0].tolist() == [True, True, True]
    observation_step(ps, none, z, [Counter(1.0)], SensorParams())  # 1/2 < 1 -> prune particle 0 only
    assert ps.exists[0, :, 0].tolist() == [False, True, True]
    assert ps.missed[0, :, 0].tolist() == [2, 2, 0]


def test_pruning_in_one_particle_leaves_the_others_alone():
    ps = _single_landmark_set()
    before = (ps.means.copy(), ps.covs.copy())
    ps.seen[0, 0, 0] = 0  # particle 0 will fail seen/missed at its first miss, the others not
    none = np.zeros((1, 2), dtype=bool)
    observation_step(ps, none, np.zeros((1, 2, 2)), [Counter(1.0)], SensorParams())
    assert ps.exists[0, :, 0].tolist() == [False, True, True]
    np.testing.assert_array_equal(ps.means[0, 1:], before[0][0, 1:])
    np.testing.assert_array_equal(ps.covs[0, 1:], before[1][0, 1:])


def test_a_pruned_landmark_observed_again_is_created_anew():
    ps = _single_landmark_set()
    ps.exists[0, 0, 0] = False
    ps.seen[0, 0, 0] = 7
    ps.missed[0, 0, 0] = 9
    det = np.zeros((1, 2), dtype=bool)
    det[0, 0] = True
    z = np.zeros((1, 2, 2))
    z[0, 0] = [2.0, 0.1]
    logw = ps.logw.copy()
    observation_step(ps, det, z, [Counter(1.0)], SensorParams())
    assert ps.exists[0, 0, 0] and ps.seen[0, 0, 0] == 1 and ps.missed[0, 0, 0] == 0
    mean, cov = initialise_landmark(ps.poses[0, 0], z[0, 0], R)
    np.testing.assert_array_equal(ps.means[0, 0, 0], mean)
    np.testing.assert_array_equal(ps.covs[0, 0, 0], cov)
    # New landmarks carry no weight factor; re-observed ones do.
    assert ps.logw[0, 0] == logw[0, 0] and ps.logw[0, 1] != logw[0, 1]


def test_prune_only_ablation_prunes_when_the_ellipse_would_but_leaves_the_covariance():
    none = np.zeros((1, 2), dtype=bool)
    z = np.zeros((1, 2, 2))
    ps_inflate, ps_virtual = _single_landmark_set(), _single_landmark_set()
    p0 = ps_virtual.covs[0, :, 0].copy()
    threshold = p0[0, 0, 0] * p0[0, 1, 1] * 4.0 ** 4 * 1.5  # crossed at the 5th consecutive miss
    inflating, virtual = Ellipse(2.0, threshold), Ellipse(2.0, threshold, inflate=False)
    for k in range(1, 8):
        observation_step(ps_inflate, none, z, [inflating], SensorParams())
        observation_step(ps_virtual, none, z, [virtual], SensorParams())
        assert np.array_equal(ps_inflate.exists, ps_virtual.exists), k
        np.testing.assert_array_equal(ps_virtual.covs[0, :, 0], p0)
    assert not ps_virtual.exists[0, :, 0].any() and ps_virtual.streak[0, 0, 0] == 5


def test_an_observation_resets_the_miss_streak():
    ps = _single_landmark_set()
    none = np.zeros((1, 2), dtype=bool)
    observation_step(ps, none, np.zeros((1, 2, 2)), [Original()], SensorParams())
    observation_step(ps, none, np.zeros((1, 2, 2)), [Original()], SensorParams())
    assert ps.streak[0, :, 0].tolist() == [2, 2, 2] and ps.missed[0, :, 0].tolist() == [2, 2, 2]
    det = np.zeros((1, 2), dtype=bool)
    det[0, 0] = True
    z = np.zeros((1, 2, 2))
    z[0, 0] = [3.0, 0.0]
    observation_step(ps, det, z, [Original()], SensorParams())
    assert ps.streak[0, :, 0].tolist() == [0, 0, 0] and ps.missed[0, :, 0].tolist() == [2, 2, 2]
