"""The vectorised-numpy FastSLAM 1.0 that the compiled kernel replaced: the test oracle, not an engine.

:func:`run_batch` here is the filter as it was before :mod:`fastslam_lite.slam.kernel`: every phase of an
observation step written as whole-array numpy operations over ``(K, N)`` blocks of (row, landmark)
pairs.  It is kept for two reasons only:

* the tests compare the compiled filter (:func:`fastslam_lite.slam.filter.run_batch`) with it bit for bit,
  for every variant, both miss models and both resamplers; its building blocks (:func:`ekf_update`,
  :func:`initialise_landmark`, :func:`expected_candidates`, :func:`observation_step`) are themselves
  tested against dense textbook formulas and brute force;
* ``benchmarks/`` times it beside the kernel in the same process, so that the speed-up is a ratio.

New features (association, clutter, new policies) are written for the kernel only; this module does
not grow with them.  Array shapes are those of :mod:`fastslam_lite.slam.filter`.
"""

from __future__ import annotations

import math

import numpy as np

from fastslam_lite.model.angles import circular_mean, wrap_angle
from fastslam_lite.model.sensor import SensorParams, in_view_offsets
from fastslam_lite.model.vehicle import VehicleParams, propagate
from fastslam_lite.slam.evaluation import TrueMaps, cloud_covariance, evaluate_maps, nees
from fastslam_lite.slam.filter import ASSOCIATION_FIELDS, RECORD_FIELDS, BatchInput, BatchResult, FilterParams
from fastslam_lite.slam.policies import Counter, Ellipse, Original
from fastslam_lite.slam.state import ParticleSet

LOG_2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------------------- weights and resampling


def log_normalise(logw):
    """Normalise log weights along the last axis with log-sum-exp; (..., N) -> (..., N)."""
    # Shift first: subtracting the large maximum and the small log-sum separately keeps full precision.
    shifted = logw - np.max(logw, axis=-1, keepdims=True)
    return shifted - np.log(np.sum(np.exp(shifted), axis=-1, keepdims=True))


def neff(logw):
    """Effective sample size ``1 / sum w^2`` of normalised log weights; (..., N) -> (...), in [1, N]."""
    return 1.0 / np.sum(np.exp(2.0 * logw), axis=-1)


def stratified_resample(weights, uniforms):
    """Stratified resampling: one uniform draw in each stratum ``[i/N, (i+1)/N)``.

    Parameters
    ----------
    weights : (..., N) ndarray
        Normalised weights.
    uniforms : (..., N) ndarray
        U(0, 1) draws.

    Returns
    -------
    (..., N) int ndarray
        Ancestor indices, sorted.
    """
    n = weights.shape[-1]
    points = (np.arange(n) + uniforms) / n
    return _inverse_cdf(weights, points)


def systematic_resample(weights, uniform):
    """Systematic resampling: ``points = (i + U) / N`` with one U(0, 1) draw ``uniform`` of shape (...)."""
    n = weights.shape[-1]
    points = (np.arange(n) + np.asarray(uniform)[..., None]) / n
    return _inverse_cdf(weights, points)


def _inverse_cdf(weights, points):
    cdf = np.cumsum(weights, axis=-1)
    flat_cdf = cdf.reshape(-1, cdf.shape[-1])
    flat_pts = points.reshape(-1, points.shape[-1])
    idx = np.empty(flat_pts.shape, dtype=np.intp)
    for row in range(len(flat_cdf)):  # rows are runs (a handful), never particles
        idx[row] = np.searchsorted(flat_cdf[row], flat_pts[row], side="right")
    # Rounding can leave cdf[-1] a hair below 1.
    return np.minimum(idx, weights.shape[-1] - 1).reshape(points.shape)


def choose_ancestors(logw, n_eff, params: FilterParams, resample_rngs):
    """Rows due for resampling (``Neff < neff_fraction * N``) and their ancestors.

    Parameters
    ----------
    logw : (B, N) ndarray
        Normalised log weights.
    n_eff : (B,) ndarray
    resample_rngs : sequence of B numpy.random.Generator
        Row b's resampling stream: N uniforms (stratified) or one (systematic) per resampling.

    Returns
    -------
    due : (D,) int ndarray
    ancestors : (D, N) int ndarray
    """
    N = logw.shape[1]
    due = np.flatnonzero(n_eff < params.neff_fraction * N)
    if not len(due):
        return due, np.empty((0, N), dtype=np.intp)
    w = np.exp(logw[due])
    if params.resampler == "stratified":
        return due, stratified_resample(w, np.stack([resample_rngs[b].random(N) for b in due]))
    return due, systematic_resample(w, np.array([resample_rngs[b].random() for b in due]))


def estimate(ps: ParticleSet):
    """Highest-weight particle's pose and the weighted mean pose (circular mean heading), (B, 3) each."""
    best = np.argmax(ps.logw, axis=1)
    best_pose = ps.poses[np.arange(len(best)), best]
    w = np.exp(ps.logw)
    mean_xy = np.einsum("bn,bnk->bk", w, ps.poses[..., :2])
    mean_pose = np.concatenate([mean_xy, circular_mean(ps.poses[..., 2], w, axis=1)[:, None]], axis=1)
    return best, best_pose, mean_pose


def map_rmse(ps: ParticleSet, best, truth_landmarks):
    """RMSE of particle ``best[b]``'s landmark means against the truth, per row, (B,).

    NaN for a row whose particle holds no landmark (the RMSE of nothing is undefined).
    """
    B = len(best)
    if truth_landmarks is None:
        return np.full(B, np.nan)
    rows = np.arange(B)
    held = ps.exists[rows, best]                                                # (B, M)
    err = ps.means[rows, best] - truth_landmarks                                # (B, M, 2)
    sq = (err * err).sum(axis=-1)
    count = held.sum(axis=1)
    rmse = np.sqrt((sq * held).sum(axis=1) / np.maximum(count, 1))
    rmse[count == 0] = np.nan
    return rmse



# --------------------------------------------------------------------------- policies


def on_miss(policy, ps: ParticleSet, b, n, m):
    """Apply a miss to entries ``(b, n, m)`` of ``ps`` under ``policy``; return a bool mask of those to prune."""
    if isinstance(policy, Original):
        return np.zeros(len(b), dtype=bool)
    if isinstance(policy, Counter):
        return ps.seen[b, n, m] / ps.missed[b, n, m] < policy.threshold
    if isinstance(policy, Ellipse):
        if not policy.inflate:
            virtual = policy.factor ** (2.0 * ps.streak[b, n, m])
            return ps.covs[b, n, m, 0, 0] * ps.covs[b, n, m, 1, 1] * virtual > policy.threshold
        if policy.factor != 1.0:
            ps.covs[b, n, m] *= policy.factor
        return ps.covs[b, n, m, 0, 0] * ps.covs[b, n, m, 1, 1] > policy.threshold
    raise TypeError(f"the reference filter has no rule for {type(policy).__name__}")


# --------------------------------------------------------------------------- landmark EKF


def ekf_update(poses, means, covs, z, R):
    """EKF update of one landmark per particle, the pose taken as exact, in closed-form 2x2 algebra.

    With ``H = dh/dm`` at the prior mean, innovation ``v = z - h(x, m)`` (bearing wrapped) and
    ``S = H P H^T + R``::

        log l = -1/2 v^T S^-1 v - 1/2 log det S - log 2 pi     (weight factor, before the update)
        K     = P H^T S^-1
        m'    = m + K v
        P'    = (P^-1 + H^T R^-1 H)^-1

    The information form of the covariance update is symmetric by construction and stays
    positive-definite without the cancellation ``P - K S K^T`` suffers when P >> R, which happens to
    landmarks inflated by the ellipse policy.

    Parameters
    ----------
    poses : (..., 3) ndarray
    means : (..., 2) ndarray
    covs : (..., 2, 2) ndarray
    z : (..., 2) ndarray
        Measured ``[range, bearing]``.
    R : (2, 2) ndarray
        Diagonal observation noise covariance.

    Returns
    -------
    loglik : (...) ndarray
    means : (..., 2) ndarray
    covs : (..., 2, 2) ndarray
    """
    dx = means[..., 0] - poses[..., 0]
    dy = means[..., 1] - poses[..., 1]
    q = dx * dx + dy * dy
    r = np.sqrt(q)
    # H = [[a, b], [c, d]] (sensor.jacobian_landmark).
    a, b, c, d = dx / r, dy / r, -dy / q, dx / q
    p, s, t = covs[..., 0, 0], covs[..., 0, 1], covs[..., 1, 1]
    r0, r1 = R[0, 0], R[1, 1]
    # HP = [[hp00, hp01], [hp10, hp11]]; P H^T is its transpose.
    hp00, hp01 = a * p + b * s, a * s + b * t
    hp10, hp11 = c * p + d * s, c * s + d * t
    s00 = hp00 * a + hp01 * b + r0
    s01 = hp00 * c + hp01 * d
    s11 = hp10 * c + hp11 * d + r1
    i00, i01, i11, logdet_s = _inverse_symmetric(s00, s01, s11)
    v0 = z[..., 0] - r
    v1 = wrap_angle(z[..., 1] - (np.arctan2(dy, dx) - poses[..., 2]))
    # S^-1 v
    w0 = i00 * v0 + i01 * v1
    w1 = i01 * v0 + i11 * v1
    loglik = -0.5 * (v0 * w0 + v1 * w1) - 0.5 * logdet_s - LOG_2PI
    # m' = m + P H^T S^-1 v
    new_means = np.empty(means.shape)
    new_means[..., 0] = means[..., 0] + hp00 * w0 + hp10 * w1
    new_means[..., 1] = means[..., 1] + hp01 * w0 + hp11 * w1
    # Information form: J = P^-1 + H^T R^-1 H, P' = J^-1.
    q00, q01, q11, _ = _inverse_symmetric(p, s, t)
    j00 = q00 + a * a / r0 + c * c / r1
    j01 = q01 + a * b / r0 + c * d / r1
    j11 = q11 + b * b / r0 + d * d / r1
    n00, n01, n11, _ = _inverse_symmetric(j00, j01, j11)
    return loglik, new_means, _symmetric(n00, n01, n11)


def _inverse_symmetric(p, s, t):
    """Inverse and log-determinant of symmetric positive-definite ``[[p, s], [s, t]]``.

    The matrix is scaled by ``c = max(p, t)`` first, so that the determinant neither underflows nor
    overflows for covariances far from 1 (a landmark inflated by hundreds of misses, or shrunk).

    Returns
    -------
    i00, i01, i11 : ndarray
        Entries of the inverse.
    logdet : ndarray
        ``log det``.
    """
    c = np.maximum(p, t)
    pn, sn, tn = p / c, s / c, t / c
    det = pn * tn - sn * sn
    k = 1.0 / (det * c)
    return tn * k, -sn * k, pn * k, np.log(det) + 2.0 * np.log(c)


def initialise_landmark(poses, z, R):
    """New landmark from one observation: inverse-model mean and covariance ``G R G^T``.

    With ``a = phi + b`` and ``G = [[cos a, -r sin a], [sin a, r cos a]]`` (sensor.jacobian_inverse)
    and diagonal ``R``, ``G R G^T`` is written out in closed form.

    Shapes (..., 3), (..., 2) -> means (..., 2), covs (..., 2, 2).
    """
    a = poses[..., 2] + z[..., 1]
    c, s, r = np.cos(a), np.sin(a), z[..., 0]
    r0, r1 = R[0, 0], R[1, 1] * r * r
    means = np.empty(z.shape)
    means[..., 0] = poses[..., 0] + r * c
    means[..., 1] = poses[..., 1] + r * s
    cc, ss = c * c, s * s
    return means, _symmetric(cc * r0 + ss * r1, c * s * (r0 - r1), ss * r0 + cc * r1)


def _symmetric(p, s, t):
    """The (..., 2, 2) matrices ``[[p, s], [s, t]]`` (exactly symmetric by construction)."""
    out = np.empty(p.shape + (2, 2))
    out[..., 0, 0] = p
    out[..., 0, 1] = out[..., 1, 0] = s
    out[..., 1, 1] = t
    return out




def observe_landmarks(ps: ParticleSet, rows, ids, z, R):
    """Weights, EKF updates and initialisations for K observations ``(rows[k], ids[k], z[k])``.

    A (row, id) pair occurs at most once per step, so the K blocks of N particles are independent and
    are written back with one scatter.  Particles whose map holds the landmark are weighted by the
    innovation likelihood and updated; the others initialise it (no weight factor).

    Returns
    -------
    (K, N) bool ndarray
        True where the landmark was re-observed (updated), False where it was created.
    """
    poses = ps.poses[rows]                                        # (K, N, 3)
    known = ps.exists[rows, :, ids]                               # (K, N)
    zk = np.broadcast_to(z[:, None, :], known.shape + (2,))
    if known.all():
        # The common case after lap 1: every particle holds every observed landmark.
        loglik, means, covs = ekf_update(poses, ps.means[rows, :, ids], ps.covs[rows, :, ids], zk, R)
        np.add.at(ps.logw, rows, loglik)
        ps.seen[rows, :, ids] += 1
    else:
        new_means, new_covs = initialise_landmark(poses, zk, R)
        # New landmarks are run through the update too (with themselves as prior) so that every lane
        # holds finite numbers; their results are discarded below.
        prior_means = np.where(known[..., None], ps.means[rows, :, ids], new_means)
        prior_covs = np.where(known[..., None, None], ps.covs[rows, :, ids], new_covs)
        loglik, post_means, post_covs = ekf_update(poses, prior_means, prior_covs, zk, R)
        np.add.at(ps.logw, rows, np.where(known, loglik, 0.0))
        means = np.where(known[..., None], post_means, new_means)
        covs = np.where(known[..., None, None], post_covs, new_covs)
        ps.seen[rows, :, ids] = np.where(known, ps.seen[rows, :, ids] + 1, 1)
        ps.missed[rows, :, ids] = np.where(known, ps.missed[rows, :, ids], 0)
        ps.exists[rows, :, ids] = True
    ps.means[rows, :, ids] = means
    ps.covs[rows, :, ids] = covs
    ps.streak[rows, :, ids] = 0
    # Widen the candidate bound to cover the new means.
    first = ps.spread[rows, ids] == -np.inf
    ps.anchor[rows[first], ids[first]] = means[first, 0]
    dist = np.sqrt(np.sum((means - ps.anchor[rows, ids][:, None, :]) ** 2, axis=-1)).max(axis=1)
    ps.spread[rows, ids] = np.maximum(ps.spread[rows, ids], dist)
    return known


def expected_candidates(ps: ParticleSet, params: SensorParams):
    """Expected set, tested exactly only on (row, landmark) pairs a cheap bound cannot rule out.

    By the triangle inequality a particle's distance to its landmark mean is at least
    ``|anchor - centre| - spread - radius``, with ``centre`` the row's mean particle position and
    ``radius`` the largest particle distance from it; pairs for which that exceeds the range cannot
    be expected by any particle.

    Returns
    -------
    rows, ids : (C,) int ndarrays
        Candidate pairs.
    expect : (C, N) bool ndarray
        :func:`negative.expected` on those pairs; every other pair is expected by no particle.
    """
    xy = ps.poses[..., :2]
    centre = xy.mean(axis=1)                                                # (B, 2)
    radius = np.sqrt(np.max(np.sum((xy - centre[:, None]) ** 2, axis=-1), axis=1))  # (B,)
    gap = np.sqrt(np.sum((ps.anchor - centre[:, None, :]) ** 2, axis=-1))   # (B, M)
    near = gap - ps.spread - radius[:, None] <= params.max_range
    rows, ids = np.nonzero(near)
    # negative.expected on the candidates, with the heading's trigonometry done once per particle.
    heading = ps.poses[..., 2]
    cos_h, sin_h = np.cos(heading)[rows], np.sin(heading)[rows]               # (C, N)
    means = ps.means[rows, :, ids]                                          # (C, N, 2)
    dx = means[..., 0] - ps.poses[rows, :, 0]
    dy = means[..., 1] - ps.poses[rows, :, 1]
    expect = ps.exists[rows, :, ids] & in_view_offsets(dx, dy, cos_h, sin_h, params)
    return rows, ids, expect


def resample_rows(ps: ParticleSet, rows, ancestors):
    """Replace the particles of ``rows`` by copies of their ``ancestors`` (one gather per array).

    Fancy indexing copies, so after resampling no two particles share map memory.
    """
    sel = rows[:, None], ancestors
    for name in ("poses", "means", "covs", "exists", "seen", "missed", "streak"):
        arr = getattr(ps, name)
        arr[rows] = arr[sel]
    ps.logw[rows] = -math.log(ps.logw.shape[1])




def predict(ps: ParticleSet, odometry, noise, sigma, vehicle: VehicleParams):
    """Sample every particle's next pose through K control steps.

    Parameters
    ----------
    odometry : (B, K, 2) ndarray
        Odometry ``[V, G]`` of each row for the K steps.
    noise : (B, 2, N, K) ndarray
        Standard-normal draws for speed and steering; particle n of row b moves at step k with
        ``odometry[b, k] + sigma * noise[b, :, n, k]``.
    sigma : (2,) ndarray
        Prediction noise standard deviations ``[sigma_V, sigma_G]``.
    """
    speeds = odometry[:, None, :, 0] + sigma[0] * noise[:, 0]
    steers = odometry[:, None, :, 1] + sigma[1] * noise[:, 1]
    ps.poses[...] = propagate(ps.poses, speeds, steers, vehicle.dt, vehicle.wheelbase)


def observation_step(ps: ParticleSet, detected, z, policies, sensor: SensorParams):
    """One observation step for every row: expected set, updates, new landmarks, misses, pruning.

    Parameters
    ----------
    detected : (B, M) bool ndarray
        Landmarks each row observes now.
    z : (B, M, 2) ndarray
        Their measurements (entries of undetected landmarks are ignored).
    policies : sequence of B policy objects
        Negative-information policy of each row; rows sharing an equal policy are handled together.

    Returns
    -------
    dict of (B,) arrays
        ``observed``, ``updates``, ``expected``, ``checks``, ``missed``, ``pruned`` (see BatchResult),
        and ``pruned_pairs``: the (row, landmark id) of each prune.
    """
    B, N, M = ps.exists.shape
    # The expected set comes from the map before the update.
    c_rows, c_ids, expect = expected_candidates(ps, sensor)
    # The work of the expected set: map entries that had to be tested exactly.
    tested = ps.exists[c_rows, :, c_ids]
    rows, ids = np.nonzero(detected)
    updates = np.zeros(B)
    if len(rows):
        known = observe_landmarks(ps, rows, ids, z[rows, ids], sensor.R)
        updates = np.bincount(rows, weights=known.sum(axis=1), minlength=B)
    # Missed: expected and not observed.
    mc, mn = np.nonzero(expect & ~detected[c_rows, c_ids][:, None])
    mb, mm = c_rows[mc], c_ids[mc]
    ps.missed[mb, mn, mm] += 1
    ps.streak[mb, mn, mm] += 1
    prune = np.zeros(len(mb), dtype=bool)
    unique = list(dict.fromkeys(policies))
    which = np.array([unique.index(p) for p in policies])[mb]
    for i, policy in enumerate(unique):
        sel = which == i
        if sel.any():
            prune[sel] = on_miss(policy, ps, mb[sel], mn[sel], mm[sel])
    ps.exists[mb[prune], mn[prune], mm[prune]] = False
    return {
        "observed": np.bincount(rows, minlength=B),
        "updates": updates,
        "expected": np.bincount(c_rows, weights=expect.sum(axis=1), minlength=B) / N,
        "checks": np.bincount(c_rows, weights=tested.sum(axis=1), minlength=B),
        "missed": np.bincount(mb, minlength=B) / N,
        "pruned": np.bincount(mb[prune], minlength=B),
        "pruned_streak": np.bincount(mb[prune], weights=ps.streak[mb[prune], mn[prune], mm[prune]], minlength=B),
        "pruned_pairs": (mb[prune], mm[prune]),
    }


def resample_due(ps: ParticleSet, n_eff, params: FilterParams, resample_rngs):
    """Resample the rows whose ``Neff < neff_fraction * N``; returns the (B,) bool mask of those rows."""
    due, ancestors = choose_ancestors(ps.logw, n_eff, params, resample_rngs)
    if len(due):
        resample_rows(ps, due, ancestors)
    mask = np.zeros(ps.logw.shape[0], dtype=bool)
    mask[due] = True
    return mask


def run_batch(inp: BatchInput, motion_rngs, resample_rngs, vehicle: VehicleParams = VehicleParams(),
              sensor: SensorParams = SensorParams(), params: FilterParams = FilterParams(),
              truth_landmarks=None) -> BatchResult:
    """:func:`fastslam_lite.slam.filter.run_batch` (same arguments, the same records bit for bit) in
    whole-array numpy, for the thesis's policies and known association only."""
    if inp.miss_likelihood is not None and np.any(inp.miss_likelihood):
        raise ValueError("miss_likelihood: the numpy oracle has no miss term; use the compiled filter")
    G, T, _ = inp.odometry.shape
    J, B, M = inp.detected.shape
    N = params.n_particles
    ps = ParticleSet.start(inp.start_pose, B, N, M)
    group = np.asarray(inp.group)
    sigma = np.array([vehicle.sigma_speed, vehicle.sigma_steer])
    rec = {k: np.zeros((J, B)) for k in RECORD_FIELDS}
    # The evaluation-only records, for the tidy table (known association: every detection right).
    extra = {k: np.zeros((J, B)) for k in ASSOCIATION_FIELDS}
    has_truth = truth_landmarks is not None
    truth = np.asarray(truth_landmarks, dtype=float) if has_truth else np.zeros((M, 2))
    maps = TrueMaps.of(np.broadcast_to(truth, (J, *truth.shape)), np.ones((J, len(truth)), dtype=bool))
    origin = np.broadcast_to(np.arange(M, dtype=np.int32), (1, B, M))  # known association: an entry's id
    rec["resampled"] = np.zeros((J, B), dtype=bool)
    pruned_ids = np.zeros((B, M), dtype=np.int64)
    rows = np.arange(B)
    done = 0
    for j in range(J):
        k = int(inp.obs_step[j])
        noise = np.stack([rng.standard_normal((2, N, k - done)) for rng in motion_rngs])  # (G, 2, N, K)
        predict(ps, inp.odometry[group, done:k], noise[group], sigma, vehicle)
        done = k
        out = observation_step(ps, inp.detected[j], inp.z[j, group], inp.policies, sensor)
        np.add.at(pruned_ids, out.pop("pruned_pairs"), 1)
        for name, value in out.items():
            rec[name][j] = value
        ps.logw[...] = log_normalise(ps.logw)
        n_eff = neff(ps.logw)
        rec["neff"][j] = n_eff
        best, best_pose, mean_pose = estimate(ps)
        for col, name in enumerate(("x", "y", "heading")):
            rec[f"{name}_est"][j] = best_pose[:, col]
            rec[f"{name}_mean"][j] = mean_pose[:, col]
        rec["map_rmse"][j] = map_rmse(ps, best, truth_landmarks)
        rec["associations"][j] = rec["associations_correct"][j] = N * inp.detected[j].sum(axis=1)
        held = ps.exists[rows, best]
        snapshot = np.where(held[..., None], ps.means[rows, best], 0.0)
        for name, value in evaluate_maps(snapshot[None], held[None], np.ascontiguousarray(origin),
                                         maps.state_of[j:j + 1], maps, has_truth).items():
            extra[name][j] = value[0]
        if inp.truth_poses is not None:
            extra["nees"][j] = nees(cloud_covariance(ps.poses, np.exp(ps.logw), mean_pose), mean_pose,
                                    inp.truth_poses[j])
        else:
            extra["nees"][j] = np.nan
        if inp.obs_lap[j] >= params.first_resampling_lap:
            rec["resampled"][j] = resample_due(ps, n_eff, params, resample_rngs)
        rec["map_size"][j] = ps.map_size.mean(axis=1)
    return BatchResult(records={**rec, **extra}, pruned_ids=pruned_ids, final=ps, best=np.argmax(ps.logw, axis=1))
