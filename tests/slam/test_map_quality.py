"""Evaluation of maps and poses without known ids: GOSPA, spurious and missing entries, NEES."""

import itertools
import math

import numpy as np
import pytest

from fastslam_lite.analysis.metrics import gospa
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.slam import evaluation_kernel
from fastslam_lite.slam.evaluation import TrueMaps, cloud_covariance, evaluate_maps, nees
from fastslam_lite.slam.state import ParticleSet


def brute_gospa(X, Y, c=1.0):
    """Minimum over every partial assignment, by enumeration (tiny sets only)."""
    best = math.inf
    for k in range(min(len(X), len(Y)) + 1):
        for xs in itertools.combinations(range(len(X)), k):
            for ys in itertools.permutations(range(len(Y)), k):
                d = [np.linalg.norm(X[i] - Y[j]) for i, j in zip(xs, ys)]
                if any(x >= c for x in d):
                    continue
                best = min(best, sum(x * x for x in d) + c * c / 2 * (len(X) + len(Y) - 2 * k))
    return math.sqrt(best)


@pytest.mark.parametrize("seed", range(30))
def test_gospa_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    Y = rng.uniform(0, 2.5, (rng.integers(0, 5), 2))
    # Some true landmarks estimated with errors around the cut-off, plus false ones, all crowded
    # into a small square so that the assignment is not obvious.
    X = np.vstack([Y[: rng.integers(0, len(Y) + 1)], rng.uniform(0, 2.5, (rng.integers(0, 3), 2))])
    X = X + rng.normal(0, 0.3, X.shape)
    out = gospa(X, Y)
    assert out["gospa"] == pytest.approx(brute_gospa(X, Y), rel=1e-12, abs=1e-12)
    assert out["gospa"] ** 2 == pytest.approx(out["localisation"] + 0.5 * (out["false"] + out["missed"]))


def test_gospa_of_a_perfect_map_is_zero_and_of_nothing_counts_every_landmark():
    Y = np.random.default_rng(0).uniform(0, 50, (20, 2))
    assert gospa(Y, Y)["gospa"] == 0.0
    assert gospa(np.zeros((0, 2)), Y) == {"gospa": math.sqrt(10.0), "localisation": 0.0, "false": 0, "missed": 20}


@pytest.mark.parametrize("seed", range(20))
def test_kernel_map_quality_equals_scipy_gospa(seed):
    # Best-particle maps with well-localised, poorly localised, duplicated and false entries, under
    # known (slot = id) and unknown (origin) association.
    rng = np.random.default_rng(seed)
    n_true, M, B = 12, 30, 4
    truth = rng.uniform(0, 40, (n_true, 2))
    ps = ParticleSet.start(np.zeros(3), B, 2, M, origin=True)
    unknown = np.array([False, True, False, True])
    for b in range(B):
        for j in range(n_true):
            if rng.random() < 0.8:
                ps.exists[b, 1, j] = True
                ps.means[b, 1, j] = truth[j] + rng.normal(0, 0.5, 2)
                ps.origin[b, 1, j] = j
        for m in range(n_true, n_true + rng.integers(0, 8)):
            ps.exists[b, 1, m] = True
            dup = rng.integers(0, n_true)
            ps.means[b, 1, m] = truth[dup] + rng.normal(0, 0.3, 2) if rng.random() < 0.5 else rng.uniform(0, 40, 2)
            ps.origin[b, 1, m] = dup if unknown[b] and rng.random() < 0.5 else -1
    # The kernel's snapshot of each row's best map (particle 1): an entry's landmark is its slot under
    # known association, its origin under unknown.
    origin = np.where(unknown[:, None], ps.origin[:, 1], np.where(np.arange(M) < n_true, np.arange(M), -1))
    maps = TrueMaps.of(truth[None], np.ones((1, n_true), dtype=bool))
    # Contiguous, as the kernel's snapshots are: the strided views would make numba compile map_quality
    # a second time (for 'A' layout arrays) in every fresh cache.
    out = evaluate_maps(np.ascontiguousarray(ps.means[None, :, 1]), np.ascontiguousarray(ps.exists[None, :, 1]),
                        origin[None].astype(np.int32), np.zeros(1), maps, True)
    spurious, missing = out["spurious"][0], out["missing"][0]
    parts = np.stack([out["gospa_localisation"][0], out["gospa_false"][0], out["gospa_missed"][0]], axis=1)
    for b in range(B):
        held = ps.exists[b, 1]
        origins = np.where(np.arange(M) < n_true, np.arange(M), -1) if not unknown[b] else ps.origin[b, 1]
        o = origins[held]
        assert spurious[b] == np.sum(o < 0) + sum(np.sum(o == j) - 1 for j in range(n_true) if np.sum(o == j) > 1)
        assert missing[b] == n_true - len(set(o[o >= 0]))
        exact = gospa(ps.means[b, 1][held], truth)
        assert parts[b, 0] == pytest.approx(exact["localisation"], rel=1e-9, abs=1e-12)
        assert (parts[b, 1], parts[b, 2]) == (exact["false"], exact["missed"])


@pytest.mark.parametrize("seed", range(40))
def test_kernel_gospa_with_crowded_components_equals_scipy(seed):
    # Landmarks closer than twice the cut-off and estimates between them: components of several
    # entries and landmarks, which need the assignment, not the nearest pair.
    rng = np.random.default_rng(seed)
    truth = rng.uniform(0, 3, (rng.integers(1, 8), 2))
    points = np.vstack([truth + rng.normal(0, 0.5, truth.shape), rng.uniform(0, 3, (rng.integers(0, 5), 2))])
    exact = gospa(points, truth)
    loc, false, missed = evaluation_kernel.gospa_parts(points, truth, np.argsort(truth[:, 0]), 1.0)
    assert loc == pytest.approx(exact["localisation"], rel=1e-9, abs=1e-12)
    assert (false, missed) == (exact["false"], exact["missed"])
    if len(points) <= 7 and len(truth) <= 5:  # where enumeration stays affordable
        assert math.sqrt(loc + 0.5 * (false + missed)) == pytest.approx(brute_gospa(points, truth), rel=1e-9)


def test_nees_against_a_direct_computation():
    rng = np.random.default_rng(4)
    B, N = 3, 200
    poses = rng.normal([1.0, -2.0, 3.1], [0.3, 0.2, 0.05], (B, N, 3))
    poses[..., 2] = wrap_angle(poses[..., 2])          # headings straddle +-pi
    w = rng.dirichlet(np.ones(N), B)
    mean_xy = np.einsum("bn,bnk->bk", w, poses[..., :2])
    heading = np.arctan2((w * np.sin(poses[..., 2])).sum(1), (w * np.cos(poses[..., 2])).sum(1))
    truth = np.array([1.1, -2.1, -3.1])
    mean_pose = np.concatenate([mean_xy, heading[:, None]], axis=1)
    got = nees(cloud_covariance(poses, w, mean_pose), mean_pose, truth)
    for b in range(B):
        mean = np.r_[mean_xy[b], heading[b]]
        P = np.zeros((3, 3))
        for n in range(N):
            d = poses[b, n] - mean
            d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi
            P += w[b, n] * np.outer(d, d)
        e = mean - truth
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
        assert got[b] == pytest.approx(e @ np.linalg.inv(P) @ e, rel=1e-9)
    collapsed = np.repeat(poses[:, :1], N, axis=1)
    assert np.isnan(nees(cloud_covariance(collapsed, w, mean_pose), mean_pose, truth)).all()
