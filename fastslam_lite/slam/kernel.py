"""TODO docstring (from kernel)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LOG_2PI = math.log(2.0 * math.pi)


TWO_PI = 2.0 * math.pi


#: Policy codes (``negative.Policy.code``) and the length of a policy's parameter vector.
ORIGINAL, COUNTER, ELLIPSE, EXISTENCE = 0, 1, 2, 3


N_PARAMETERS = 5


#: Columns of the per-row counts a step returns (``counts[b, COUNT_...]``).
(COUNT_OBSERVED, COUNT_UPDATES, COUNT_EXPECTED, COUNT_CHECKS, COUNT_MISSED, COUNT_PRUNED,
 COUNT_PRUNED_STREAK, COUNT_TRUE_DETECTIONS, COUNT_CORRECT, COUNT_OVERFLOW) = range(10)


N_COUNTS = 10


@njit(cache=True)
def wrap(angle):
    """Wrap an angle to [-pi, pi): ``(a + pi) mod 2 pi - pi``, with numpy's floored modulo.

    ``x mod 2 pi`` is exactly ``x`` for ``0 <= x < 2 pi`` (fmod returns its argument unchanged
    there), so the common case skips the costly fmod and still gives numpy's very double.
    """
    shifted = angle + math.pi
    if 0.0 <= shifted < TWO_PI:
        wrapped = shifted - math.pi
    else:
        wrapped = shifted % TWO_PI - math.pi
    if wrapped >= math.pi:
        return -math.pi
    return wrapped


@njit(cache=True)
def block_sum(a, lo, n):
    """``sum(a[lo:lo + n])`` for ``n <= 128`` in numpy's order: below 8 terms one after the other,
    otherwise eight interleaved partial sums combined pairwise, then the remainder."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(a, lo, n):
    """``sum(a[lo:lo + n])`` in the order of numpy's ``pairwise_sum``, so that it is the very double
    ``np.sum`` gives: blocks of up to 128 terms by :func:`block_sum`, longer runs split into halves
    (the first a multiple of 8) summed separately.

    The halving recursion is unrolled onto an explicit stack: numba cannot load recursive functions
    from its on-disk cache.
    """
    if n <= 128:
        return block_sum(a, lo, n)
    depth = 64
    f_lo = np.empty(depth, dtype=np.int64)
    f_n = np.empty(depth, dtype=np.int64)
    f_left = np.empty(depth)
    f_state = np.zeros(depth, dtype=np.int64)  # 0: left half pending, 1: right half pending
    top = 0
    f_lo[0], f_n[0], f_state[0] = lo, n, 0
    result = 0.0
    while top >= 0:
        cl, cn = f_lo[top], f_n[top]
        if cn <= 128:
            result = block_sum(a, cl, cn)
            top -= 1
        else:
            n2 = cn // 2
            n2 -= n2 % 8
            if f_state[top] == 0:
                f_state[top] = 1
                top += 1
                f_lo[top], f_n[top], f_state[top] = cl, n2, 0
                continue
            if f_state[top] == 1:
                f_left[top] = result
                f_state[top] = 2
                top += 1
                f_lo[top], f_n[top], f_state[top] = cl + n2, cn - n2, 0
                continue
            result = f_left[top] + result
            top -= 1
    return result


@njit(cache=True)
def inverse_symmetric(p, s, t):
    """Inverse ``[[i00, i01], [i01, i11]]`` of SPD ``[[p, s], [s, t]]`` and its scaled determinant.

    Scaled by ``c = max(p, t)`` so that the determinant neither under- nor overflows;
    ``det [[p, s], [s, t]] = det_n * c^2`` with the returned ``det_n``.
    """
    c = max(p, t)
    pn, sn, tn = p / c, s / c, t / c
    det = pn * tn - sn * sn
    k = 1.0 / (det * c)
    return tn * k, -sn * k, pn * k, det, c


@njit(cache=True)
def predict_row(poses, b, odometry, g, start, K, noise, off, sigma_v, sigma_g, dt, wheelbase, work):
    """Sample the K control steps of every particle of row ``b`` (bicycle model, Bailey's noise).

    Particle n moves at step k with ``V = odometry[g, start + k, 0] + sigma_v * e_V`` and
    ``G = odometry[g, start + k, 1] + sigma_g * e_G``, the standard normals ``e`` taken from
    ``noise[g, off:]`` laid out as numpy's ``(2, N, K)`` block.  With ``s_k = V_k dt``::

        phi_k = phi_0 + sum_{i<k} s_i sin(G_i) / B
        x'    = x + sum_k s_k cos(phi_k + G_k),   y' = y + sum_k s_k sin(phi_k + G_k)
        phi'  = wrap(phi_0 + sum_k s_k sin(G_k) / B)

    ``work`` is scratch of at least 2 K doubles.
    """
    N = poses.shape[1]
    NK = N * K
    for n in range(N):
        x0, y0, phi0 = poses[b, n, 0], poses[b, n, 1], poses[b, n, 2]
        dphi = 0.0
        for k in range(K):
            speed = odometry[g, start + k, 0] + sigma_v * noise[g, off + n * K + k]
            steer = odometry[g, start + k, 1] + sigma_g * noise[g, off + NK + n * K + k]
            step = speed * dt
            if k == 0:
                before = phi0 + 0.0
            else:
                before = phi0 + dphi
            a = before + steer
            work[k] = step * math.cos(a)
            work[K + k] = step * math.sin(a)
            turn = step * math.sin(steer) / wheelbase
            # numpy's cumsum starts from the first term, not from 0.0 + it (which differs for -0.0).
            dphi = turn if k == 0 else dphi + turn
        poses[b, n, 0] = x0 + pairwise_sum(work, 0, K)
        poses[b, n, 1] = y0 + pairwise_sum(work, K, K)
        poses[b, n, 2] = wrap(phi0 + dphi)


@njit(cache=True)
def in_view(dx, dy, cos_h, sin_h, max_range, cos_fov, half_disc):
    """Landmark at offset ``(dx, dy)`` within ``max_range`` and inside the field of view.

    The bearing test without atan2: ``|bearing| < alpha`` iff ``along > r cos(alpha)``, ``along``
    the offset's coordinate along the heading (``sensor.in_view_offsets``).
    """
    q = dx * dx + dy * dy
    along = dx * cos_h + dy * sin_h
    if not q <= max_range * max_range:
        return False
    if half_disc:
        return along > 0.0
    return along > math.sqrt(q) * cos_fov


@njit(cache=True)
def expect_row(poses, means, exists, anchor, spread, b, max_range, cos_fov, half_disc, expect, cand, counts, trig):
    """Expected set of row ``b`` from its map before the update, tested exactly only on candidates.

    A landmark m is a candidate when ``|anchor_m - centre| - spread_m - radius <= max_range``
    (``centre`` the particles' mean position, ``radius`` their largest distance from it): by the
    triangle inequality no particle can expect any other.  Sets ``cand[b, m]`` and
    ``expect[b, n, m]`` (False off the candidates) and counts the expected entries and the map
    entries tested exactly.  ``trig`` (N, 2) is scratch for each particle's heading cosine and sine,
    computed once per step rather than once per candidate.
    """
    N, M = exists.shape[1], exists.shape[2]
    for n in range(N):
        trig[n, 0] = math.cos(poses[b, n, 2])
        trig[n, 1] = math.sin(poses[b, n, 2])
    cx, cy = poses[b, 0, 0], poses[b, 0, 1]
    for n in range(1, N):
        cx += poses[b, n, 0]
        cy += poses[b, n, 1]
    cx /= N
    cy /= N
    r2 = 0.0
    for n in range(N):
        ex, ey = poses[b, n, 0] - cx, poses[b, n, 1] - cy
        r2 = max(r2, ex * ex + ey * ey)
    radius = math.sqrt(r2)
    expected = 0
    checks = 0
    for m in range(M):
        gx, gy = anchor[b, m, 0] - cx, anchor[b, m, 1] - cy
        cand[b, m] = math.sqrt(gx * gx + gy * gy) - spread[b, m] - radius <= max_range
        if not cand[b, m]:
            continue
        for n in range(N):
            seen = False
            if exists[b, n, m]:
                checks += 1
                seen = in_view(means[b, n, m, 0] - poses[b, n, 0], means[b, n, m, 1] - poses[b, n, 1],
                               trig[n, 0], trig[n, 1], max_range, cos_fov, half_disc)
            expect[b, n, m] = seen
            expected += seen
    counts[b, COUNT_EXPECTED] = expected
    counts[b, COUNT_CHECKS] = checks


@njit(cache=True)
def landmark_geometry(poses, means, covs, b, n, m, R):
    """The observation geometry of landmark m for particle (b, n), shared by the update and the
    association: the offset ``(dx, dy)``, the range ``r``, the Jacobian ``H = [[a, b], [c, d]]``
    (``sensor.jacobian_landmark``), ``H P`` and ``S = H P H^T + R`` (its three entries), each in
    the numpy filter's order of operations.

    Returns ``dx, dy, r, a, b, c, d, hp00, hp01, hp10, hp11, s00, s01, s11``.
    """
    ddx = means[b, n, m, 0] - poses[b, n, 0]
    ddy = means[b, n, m, 1] - poses[b, n, 1]
    q = ddx * ddx + ddy * ddy
    r = math.sqrt(q)
    a, bb, c, d = ddx / r, ddy / r, -ddy / q, ddx / q
    p, s, t = covs[b, n, m, 0, 0], covs[b, n, m, 0, 1], covs[b, n, m, 1, 1]
    hp00, hp01 = a * p + bb * s, a * s + bb * t
    hp10, hp11 = c * p + d * s, c * s + d * t
    s00 = hp00 * a + hp01 * bb + R[0, 0]
    s01 = hp00 * c + hp01 * d
    s11 = hp10 * c + hp11 * d + R[1, 1]
    return ddx, ddy, r, a, bb, c, d, hp00, hp01, hp10, hp11, s00, s01, s11


@njit(cache=True)
def prior_geometry(poses, means, covs, exists, b, m, R, k, dx, dy, det, scale):
    """Prior offset ``(dx, dy)`` and innovation covariance ``S = H P H^T + R`` (as its scaled
    determinant and scale) of landmark m for every particle of row b that holds it: the inputs of
    the numpy ``arctan2`` and ``log`` that the update needs.  Entries of particles that do not hold
    the landmark are set to harmless values."""
    N = poses.shape[1]
    for n in range(N):
        if not exists[b, n, m]:
            dx[k, n], dy[k, n], det[k, n], scale[k, n] = 1.0, 0.0, 1.0, 1.0
            continue
        ddx, ddy, _, _, _, _, _, _, _, _, _, s00, s01, s11 = landmark_geometry(poses, means, covs, b, n, m, R)
        _, _, _, det_n, sc = inverse_symmetric(s00, s01, s11)
        dx[k, n], dy[k, n], det[k, n], scale[k, n] = ddx, ddy, det_n, sc


@njit(cache=True)
def predict_and_expect(poses, odometry, group, start, K, noise, off, sigma_v, sigma_g, dt, wheelbase,
                       means, covs, exists, anchor, spread, detected, max_range, cos_fov, half_disc, R,
                       expect, cand, pair_row, pair_id, dx, dy, det, scale, counts, work, trig, unknown):
    """Phase 1 of an observation step for every row: prediction, expected set, prior geometry.

    Parameters
    ----------
    poses : (B, N, 3) ndarray, updated in place
    odometry : (G, T, 2) ndarray
    group : (B,) int ndarray
        Odometry and noise group of each row.
    start, K : int
        The step's control steps are ``start .. start + K - 1``.
    noise : (G, L) ndarray
        Standard normals; this step's ``(2, N, K)`` block starts at column ``off``.
    detected : (B, M) bool ndarray
        Landmarks each row observes now.
    expect, cand : (B, N, M), (B, M) bool ndarrays, written
    pair_row, pair_id : (B M,) int ndarrays, written
        The observed (row, landmark) pairs of the rows with known association, row-major (numpy's
        ``nonzero`` order).
    unknown : (B,) bool ndarray
        Rows with unknown data association: their observations are associated per particle in
        phase 2 (:func:`associate_row`), not paired by id here.
    dx, dy, det, scale : (B M, N) ndarrays, written
        :func:`prior_geometry` of each pair.
    counts : (B, N_COUNTS) ndarray, written
    work, trig : (2 K,), (N, 2) ndarrays
        Scratch.

    Returns
    -------
    int
        The number of observed pairs.
    """
    B, M = detected.shape
    counts[:] = 0.0
    n_pairs = 0
    M = min(M, exists.shape[2])
    for b in range(B):
        predict_row(poses, b, odometry, group[b], start, K, noise, off, sigma_v, sigma_g, dt, wheelbase, work)
        expect_row(poses, means, exists, anchor, spread, b, max_range, cos_fov, half_disc, expect, cand, counts,
                   trig)
        for m in range(M):
            if detected[b, m] and not unknown[b]:
                pair_row[n_pairs], pair_id[n_pairs] = b, m
                prior_geometry(poses, means, covs, exists, b, m, R, n_pairs, dx, dy, det, scale)
                n_pairs += 1
        counts[b, COUNT_OBSERVED] = np.sum(detected[b])
    return n_pairs


@njit(cache=True)
def ekf_update(poses, means, covs, b, n, m, zr, zb, bearing, logdet_s, R):
    """EKF update of landmark m of particle (b, n), the pose taken as exact; returns the log
    likelihood of the innovation.

    With ``H = dh/dm`` at the prior mean, ``v = z - h(x, m)`` (bearing wrapped) and
    ``S = H P H^T + R``::

        log l = -1/2 v^T S^-1 v - 1/2 log det S - log 2 pi
        m'    = m + P H^T S^-1 v
        P'    = (P^-1 + H^T R^-1 H)^-1

    The information form keeps P' symmetric and positive-definite even for a prior inflated far
    above R (the ellipse policy).  ``bearing = arctan2(dy, dx)`` and ``log det S`` come from numpy.
    """
    _, _, r, a, bb, c, d, hp00, hp01, hp10, hp11, s00, s01, s11 = landmark_geometry(poses, means, covs, b, n, m, R)
    i00, i01, i11, _, _ = inverse_symmetric(s00, s01, s11)
    return ekf_apply(poses, means, covs, b, n, m, zr, zb, bearing, logdet_s, R, r, a, bb, c, d, hp00, hp01, hp10,
                     hp11, i00, i01, i11)


@njit(cache=True)
def ekf_apply(poses, means, covs, b, n, m, zr, zb, bearing, logdet_s, R, r, a, bb, c, d, hp00, hp01, hp10, hp11,
              i00, i01, i11):
    """:func:`ekf_update` given the prior's geometry (:func:`landmark_geometry`): the range r, the
    Jacobian ``[[a, b], [c, d]]``, ``H P`` and ``S^-1 = [[i00, i01], [i01, i11]]`` (for association,
    which has them already)."""
    r0, r1 = R[0, 0], R[1, 1]
    p, s, t = covs[b, n, m, 0, 0], covs[b, n, m, 0, 1], covs[b, n, m, 1, 1]
    v0 = zr - r
    v1 = wrap(zb - (bearing - poses[b, n, 2]))
    w0 = i00 * v0 + i01 * v1
    w1 = i01 * v0 + i11 * v1
    loglik = -0.5 * (v0 * w0 + v1 * w1) - 0.5 * logdet_s - LOG_2PI
    means[b, n, m, 0] = means[b, n, m, 0] + hp00 * w0 + hp10 * w1
    means[b, n, m, 1] = means[b, n, m, 1] + hp01 * w0 + hp11 * w1
    q00, q01, q11, _, _ = inverse_symmetric(p, s, t)
    j00 = q00 + a * a / r0 + c * c / r1
    j01 = q01 + a * bb / r0 + c * d / r1
    j11 = q11 + bb * bb / r0 + d * d / r1
    n00, n01, n11, _, _ = inverse_symmetric(j00, j01, j11)
    covs[b, n, m, 0, 0] = n00
    covs[b, n, m, 0, 1] = n01
    covs[b, n, m, 1, 0] = n01
    covs[b, n, m, 1, 1] = n11
    return loglik


@njit(cache=True)
def initialise_landmark(poses, means, covs, b, n, m, zr, zb, R):
    """New landmark m of particle (b, n): inverse-model mean and covariance ``G R G^T``.

    With ``a = phi + bearing`` and ``G = [[cos a, -r sin a], [sin a, r cos a]]`` and diagonal R,
    ``G R G^T = [[c^2 r0 + s^2 r1', c s (r0 - r1')], [., s^2 r0 + c^2 r1']]`` with ``r1' = R11 r^2``.
    """
    a = poses[b, n, 2] + zb
    c, s = math.cos(a), math.sin(a)
    r0, r1 = R[0, 0], R[1, 1] * zr * zr
    means[b, n, m, 0] = poses[b, n, 0] + zr * c
    means[b, n, m, 1] = poses[b, n, 1] + zr * s
    cc, ss = c * c, s * s
    off = c * s * (r0 - r1)
    covs[b, n, m, 0, 0] = cc * r0 + ss * r1
    covs[b, n, m, 0, 1] = off
    covs[b, n, m, 1, 0] = off
    covs[b, n, m, 1, 1] = ss * r0 + cc * r1


@njit(cache=True)
def on_observe(kind, par, logodds, b, n, m):
    """Policy update of a landmark the particle holds and observed now (``seen`` is counted by the
    filter for every policy).  ``existence``: ``l <- min(l + par[1], par[4])``, the log odds of
    existence after a detection, clamped so that a long-seen landmark can still be deleted."""
    if kind == EXISTENCE:
        logodds[b, n, m] = min(logodds[b, n, m] + par[1], par[4])


@njit(cache=True)
def on_create(kind, par, logodds, b, n, m):
    """Policy state of a landmark created now: ``existence`` starts at ``l = par[0]``."""
    if kind == EXISTENCE:
        logodds[b, n, m] = par[0]


@njit(cache=True)
def on_miss(kind, par, virtual, covs, seen, missed, streak, logodds, b, n, m):
    """Negative-information policy for the miss of landmark m of particle (b, n) (already counted in
    ``missed`` and ``streak``); returns whether to prune it (:mod:`fastslam_lite.slam.policies`).

    ``counter``: prune when ``seen / missed < par[0]``.  ``ellipse``: multiply P by ``par[0]`` and
    prune when ``P00 P11 > par[1]``; with ``par[2] == 0`` (prune-only ablation) P is left alone and
    the bound applies to ``P00 P11 factor^(2 streak)``, ``virtual[k] = factor^(2k)`` from numpy.
    ``existence``: ``l <- l + par[2]`` (the log-likelihood ratio of a miss), prune when
    ``l < par[3]``.
    """
    if kind == COUNTER:
        return seen[b, n, m] / missed[b, n, m] < par[0]
    if kind == ELLIPSE:
        if par[2] == 0.0:
            return covs[b, n, m, 0, 0] * covs[b, n, m, 1, 1] * virtual[streak[b, n, m]] > par[1]
        f = par[0]
        if f != 1.0:
            covs[b, n, m, 0, 0] *= f
            covs[b, n, m, 0, 1] *= f
            covs[b, n, m, 1, 0] *= f
            covs[b, n, m, 1, 1] *= f
        return covs[b, n, m, 0, 0] * covs[b, n, m, 1, 1] > par[1]
    if kind == EXISTENCE:
        logodds[b, n, m] += par[2]
        return logodds[b, n, m] < par[3]
    return False


@njit(cache=True)
def drift_covariance(distance, drift):
    """Pose drift of dead reckoning over ``distance`` metres, ``(q_xy, q_h)``: the variance added to
    each of x and y, and to the heading.

    ``drift = (q_s, q_phi)`` are the along-track position and heading variances per metre of the
    vehicle's noise (:func:`fastslam_lite.slam.filter.drift_rates`).  A heading random walk of variance
    ``q_phi s`` displaces the position sideways by ``q_phi s^3 / 3``, and the speed noise along the
    track by ``q_s s``; both are given to x and y alike (a circle around the ellipse).
    """
    s = max(distance, 0.0)
    return drift[0] * s + drift[1] * s * s * s / 3.0, drift[1] * s


@njit(cache=True)
def pose_terms(a, bb, c, d, pose_cov, q_xy, q_h):
    """``H_x Sigma H_x^T`` (its three entries) for the pose covariance ``Sigma = pose_cov +
    diag(q_xy, q_xy, q_h)`` ((3, 3) plus a drift), where ``H_x = [[-a, -b, 0], [-c, -d, -1]]`` is
    the observation's Jacobian in the pose: minus the landmark Jacobian ``[[a, b], [c, d]]`` in
    x, y, and the bearing falls one for one with the heading.

    With ``u = (a, b)``, ``w = (c, d)`` (``|u| = 1``, ``u . w = 0``, ``|w|^2 = 1 / r^2``) and the
    blocks ``P`` (x, y), ``p`` (x, y with heading), ``s`` (heading) of ``pose_cov``::

        g00 = u P u + q_xy,   g01 = u P w + u . p,   g11 = w P w + 2 w . p + s + q_xy |w|^2 + q_h
    """
    p00, p01, p11 = pose_cov[0, 0], pose_cov[0, 1], pose_cov[1, 1]
    ph0, ph1 = pose_cov[0, 2], pose_cov[1, 2]
    pu0, pu1 = p00 * a + p01 * bb, p01 * a + p11 * bb     # P u
    pw0, pw1 = p00 * c + p01 * d, p01 * c + p11 * d       # P w
    g00 = a * pu0 + bb * pu1 + q_xy
    g01 = c * pu0 + d * pu1 + a * ph0 + bb * ph1
    g11 = c * pw0 + d * pw1 + 2.0 * (c * ph0 + d * ph1) + pose_cov[2, 2] + q_xy * (c * c + d * d) + q_h
    return g00, g01, g11


@njit(cache=True)
def sighting_distance(poses, sighting, b, n, m, zr, zb, R, pose_cov, q_xy, q_h, gate):
    """Squared Mahalanobis distance of observation ``(zr, zb)`` from entry m's last sighting, or
    ``inf`` beyond ``gate``.

    The sighting ``sighting[b, n, m, 1:]`` is where particle (b, n) placed the detection it last
    associated with the entry.  Seen from the particle's pose now, the next detection of the same
    landmark differs from it by two sensor noises and by the pose drift since (the cloud's
    covariance ``pose_cov`` and the drift ``q_xy, q_h`` since the sighting), so the covariance is
    ``2 R + H_x Sigma H_x^T`` with ``H_x`` at the sighting (:func:`pose_terms`); the range alone is
    tested first.
    """
    ddx = sighting[b, n, m, 1] - poses[b, n, 0]
    ddy = sighting[b, n, m, 2] - poses[b, n, 1]
    q = ddx * ddx + ddy * ddy
    r = math.sqrt(q)
    g00, g01, g11 = pose_terms(ddx / r, ddy / r, -ddy / q, ddx / q, pose_cov, q_xy, q_h)
    g00 += 2.0 * R[0, 0]
    g11 += 2.0 * R[1, 1]
    v0 = zr - r
    if v0 * v0 > gate * g00:
        return np.inf
    v1 = wrap(zb - (math.atan2(ddy, ddx) - poses[b, n, 2]))
    j00, j01, j11, _, _ = inverse_symmetric(g00, g01, g11)
    d2 = v0 * (j00 * v0 + j01 * v1) + v1 * (j01 * v0 + j11 * v1)
    return d2 if d2 <= gate else np.inf


@njit(cache=True)
def pose_covariance(poses, unknown, out):
    """Covariance of each unknown-association row's particle poses, every particle counted alike,
    (B, N, 3) -> (B, 3, 3), about their mean with the heading's deviations wrapped around the
    circular mean (the rows with known association are left alone).

    Unweighted, because in lap 1 the weights are never reset and the weighted cloud collapses onto
    one particle, while the spread of the poses is what the gate must allow for.
    """
    B, N, _ = poses.shape
    w = 1.0 / N
    for b in range(B):
        if not unknown[b]:
            continue
        mx, my, sn, cs = 0.0, 0.0, 0.0, 0.0
        for n in range(N):
            mx += w * poses[b, n, 0]
            my += w * poses[b, n, 1]
            sn += w * math.sin(poses[b, n, 2])
            cs += w * math.cos(poses[b, n, 2])
        mh = math.atan2(sn, cs)
        out[b, :, :] = 0.0
        for n in range(N):
            e = (poses[b, n, 0] - mx, poses[b, n, 1] - my, wrap(poses[b, n, 2] - mh))
            for i in range(3):
                for k in range(3):
                    out[b, i, k] += w * e[i] * e[k]


@njit(cache=True)
def widen_bound(means, anchor, spread, b, n, m):
    """Widen the candidate bound of slot m of row b to cover particle n's mean."""
    if spread[b, m] == -np.inf:
        anchor[b, m, 0] = means[b, n, m, 0]
        anchor[b, m, 1] = means[b, n, m, 1]
    ex = means[b, n, m, 0] - anchor[b, m, 0]
    ey = means[b, n, m, 1] - anchor[b, m, 1]
    spread[b, m] = max(spread[b, m], math.sqrt(ex * ex + ey * ey))


@njit(cache=True)
def gate_bounds(tr, r, pose_cov, skew, q_xy, q_h, R):
    """Upper bounds ``(s_rr, s_bb)`` of the diagonal of the gate covariance ``S' = H P H^T + R +
    H_x Sigma H_x^T`` of an entry at range ``r`` with ``tr = tr P``, without its Jacobians.

    ``Sigma = pose_cov + diag(q_xy, q_xy, q_h)`` (:func:`pose_terms`); ``skew`` is ``|(Sigma_x phi,
    Sigma_y phi)|``.  The range row of ``H`` is a unit vector and the bearing row has length
    ``1 / r``; the pose's rows are minus those in x, y, and ``-1`` in the heading.  So ``u^T A u <=
    |u|^2 tr A`` for each block, and the cross term by Cauchy-Schwarz::

        s_rr = tr P + tr Sigma_xy + q_xy + R_rr
        s_bb = (tr P + tr Sigma_xy + q_xy) / r^2 + 2 skew / r + Sigma_phi phi + q_h + R_bb
    """
    spread = tr + pose_cov[0, 0] + pose_cov[1, 1] + q_xy
    return spread + R[0, 0], spread / (r * r) + 2.0 * skew / r + pose_cov[2, 2] + q_h + R[1, 1]


@njit(cache=True)
def near_detection(zr, r, dx, dy, s_rr, s_bb, d2_max):
    """Whether a detection at range ``zr``, placed ``(dx, dy)`` from an entry at range ``r``, can
    be within ``v^T S'^-1 v <= d2_max`` of it, given ``s_rr >= S'_rr`` and ``s_bb >= S'_bb`` and
    that its range innovation ``v_r`` passes ``v_r^2 <= d2_max s_rr``.

    Inside that ellipse each innovation component is bounded by its marginal, ``v_r^2 <= d2_max
    S'_rr`` and ``v_b^2 <= d2_max S'_bb``, and the two points lie ``|d|^2 = v_r^2 + 2 zr r (1 -
    cos v_b) <= v_r^2 + zr r v_b^2`` apart; a pair failing this test is outside the gate (the
    factor ``1 + 1e-9`` and ``1e-12`` m^2 cover rounding).  Cheaper than the bearing's ``atan2``,
    it keeps detections at the right range but in another direction from opening the entry.
    """
    return zr < 0.0 or dx * dx + dy * dy <= d2_max * (s_rr + zr * r * s_bb) * (1.0 + 1e-9) + 1e-12


@njit(cache=True)
def associate_row(poses, logw, means, covs, exists, seen, missed, streak, logodds, origin, anchor, spread,
                  z, b, detected, n_true, R, gate, log_new, kind, par, virtual, cand, expect, pruned_ids, counts,
                  pose_cov, last_seen, sighting, travelled, drift):
    """Unknown data association for row b: per particle maximum likelihood with a chi^2 gate.

    For each particle (Montemerlo & Thrun 2003): every detection (the ids s with ``detected[s]``;
    the filter uses only their measurements ``z[s]``) is compared with every landmark of the
    particle's map that may be in view (the row's candidate bound).  A pair is in the gate when

    * its innovation ``v`` passes ``v^T (S + H_x Sigma H_x^T)^-1 v <= gate``, where ``Sigma`` (3, 3)
      is the cloud's pose covariance ``pose_cov`` plus the drift (:func:`drift_covariance`) since
      the particle last saw the landmark where its own ``S`` expected it (``travelled -
      last_seen``: an association with ``v^T S^-1 v <= gate``), :func:`pose_terms`; or
    * it passes that test at twice the gate (the chi^2 quantile of ``1 - (1 - p)^2``, 0.9999 for
      p = 0.99) and lies within the gate of the entry's last sighting
      (:func:`sighting_distance`, the drift counted since that sighting).

    FastSLAM 1.0 never corrects a particle's pose, so after a loop closes the whole cloud can sit
    off its old map by more than ``S`` allows, and the offset stays in every later innovation of
    those entries.  The drift since the last *consistent* sighting keeps their gates open for as
    long as that lasts, and the last sighting, which carries the same offset, predicts the next
    detection to within two sensor noises; the looser test on the mean keeps a sighting from
    following a landmark onto a neighbour's entry.  Pairs are taken greedily by the particle's own
    likelihood (``S`` alone), each landmark and each detection at most once; an associated
    landmark is weighted by that likelihood and EKF-updated; a detection left over starts a new
    landmark in the first free slot, with the weight factor ``log_new = log p0``.  Landmarks
    expected before the update and left without a detection are missed and go to the policy.

    The geometry of each (particle, entry) pair (Jacobians, both covariances and their inverses,
    the predicted bearing) is computed once per scan and shared by its detections, and only for
    entries some detection's gate can reach: its range, and its distance from where the particle
    places the detection, against upper bounds of the gate covariance (:func:`gate_bounds`,
    :func:`near_detection`), tests that every pair in the gate passes, so none is lost and the
    association is the one without them.

    For evaluation only, each entry keeps the true id of the detection that created it
    (``origin``, -1 for a false detection), and the counts record the detections of true landmarks
    (``N`` per detection) and how many went to their own landmark: to the entry created by that
    landmark, or to a new entry when no candidate entry of that landmark existed.  A full map
    (no free slot) drops the new landmark and counts an overflow.
    """
    N, M = exists.shape[1], exists.shape[2]
    n_obs = 0
    for s in range(detected.shape[0]):
        n_obs += detected[s]
    obs = np.empty(n_obs, dtype=np.int64)
    k = 0
    for s in range(detected.shape[0]):
        if detected[s]:
            obs[k] = s
            k += 1
    slots = np.empty(M, dtype=np.int64)
    n_cand = 0
    for m in range(M):
        if cand[b, m]:
            slots[n_cand] = m
            n_cand += 1
    W = max(n_cand, 1)
    loose = 2.0 * gate
    pair_ok = np.zeros((n_obs, W), dtype=np.bool_)
    pair_ll = np.empty((n_obs, W))
    pair_d2 = np.empty((n_obs, W))    # v^T S^-1 v, for the consistency of the sighting
    taken_obs = np.empty(n_obs, dtype=np.int64)      # slot given to each detection, -1 none
    taken_k = np.empty(n_obs, dtype=np.int64)
    slot_used = np.zeros(M, dtype=np.bool_)
    # Per near entry (``landmark_geometry`` and more): 0 r, 1-4 Jacobian a, b, c, d, 5-8 H P, 9-11 S,
    # 12-14 H_x Sigma H_x^T, 15 bearing, 16-18 (S + H_x Sigma H_x^T)^-1, 19-21 S^-1, 22 log det S;
    # the last eight once ``opened``.
    near = np.empty(W, dtype=np.int64)
    geo = np.empty((W, 23))
    opened = np.zeros(W, dtype=np.bool_)
    n_true_obs = 0
    for o in range(n_obs):
        n_true_obs += obs[o] < n_true
    counts[b, COUNT_OBSERVED] = n_obs
    counts[b, COUNT_TRUE_DETECTIONS] = N * n_true_obs
    correct = 0
    updates = 0
    overflow = 0
    n_missed = 0
    n_pruned = 0
    pruned_streak = 0
    pose_skew = math.sqrt(pose_cov[0, 2] * pose_cov[0, 2] + pose_cov[1, 2] * pose_cov[1, 2])
    cos_zb, sin_zb = np.empty(n_obs), np.empty(n_obs)
    for o in range(n_obs):
        cos_zb[o] = math.cos(z[obs[o], 1])
        sin_zb[o] = math.sin(z[obs[o], 1])
    at_x, at_y = np.empty(n_obs), np.empty(n_obs)   # where the particle places each detection
    for n in range(N):
        cos_h, sin_h = math.cos(poses[b, n, 2]), math.sin(poses[b, n, 2])
        for o in range(n_obs):
            zr = z[obs[o], 0]
            at_x[o] = poses[b, n, 0] + zr * (cos_h * cos_zb[o] - sin_h * sin_zb[o])
            at_y[o] = poses[b, n, 1] + zr * (sin_h * cos_zb[o] + cos_h * sin_zb[o])
        n_near = 0
        for c in range(n_cand):
            m = slots[c]
            if not exists[b, n, m]:
                continue
            q_xy, q_h = drift_covariance(travelled - last_seen[b, n, m], drift)
            ex, ey = means[b, n, m, 0] - poses[b, n, 0], means[b, n, m, 1] - poses[b, n, 1]
            r = math.sqrt(ex * ex + ey * ey)
            # Tests every pair in the gate passes; an entry no detection passes is not opened.
            bound_rr, bound_bb = gate_bounds(covs[b, n, m, 0, 0] + covs[b, n, m, 1, 1], r, pose_cov, pose_skew,
                                             q_xy, q_h, R)
            within = False
            for o in range(n_obs):
                v0 = z[obs[o], 0] - r
                within = within or (v0 * v0 <= loose * bound_rr * (1.0 + 1e-9) and near_detection(
                    z[obs[o], 0], r, at_x[o] - means[b, n, m, 0], at_y[o] - means[b, n, m, 1], bound_rr, bound_bb,
                    loose))
            if not within:
                continue
            g = geo[n_near]
            _, _, g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8], g[9], g[10], g[11] = landmark_geometry(
                poses, means, covs, b, n, m, R)
            g[12], g[13], g[14] = pose_terms(g[1], g[2], g[3], g[4], pose_cov, q_xy, q_h)
            opened[n_near] = False
            near[n_near] = c
            n_near += 1
        for o in range(n_obs):
            taken_obs[o] = -1
            zr, zb = z[obs[o], 0], z[obs[o], 1]
            for k in range(n_near):
                pair_ok[o, k] = False
                g = geo[k]
                v0 = zr - g[0]
                m = slots[near[k]]
                if v0 * v0 > loose * (g[9] + g[12]) or not near_detection(
                        zr, g[0], at_x[o] - means[b, n, m, 0], at_y[o] - means[b, n, m, 1], g[9] + g[12], g[11] + g[14],
                        loose):
                    continue
                if not opened[k]:
                    g[15] = math.atan2(means[b, n, m, 1] - poses[b, n, 1], means[b, n, m, 0] - poses[b, n, 0])
                    g[16], g[17], g[18], _, _ = inverse_symmetric(g[9] + g[12], g[10] + g[13], g[11] + g[14])
                    g[19], g[20], g[21], det_n, sc = inverse_symmetric(g[9], g[10], g[11])
                    g[22] = math.log(det_n) + 2.0 * math.log(sc)
                    opened[k] = True
                v1 = wrap(zb - (g[15] - poses[b, n, 2]))
                d2_gate = v0 * (g[16] * v0 + g[17] * v1) + v1 * (g[17] * v0 + g[18] * v1)
                if not d2_gate <= loose:
                    continue
                if d2_gate > gate:
                    q_xy, q_h = drift_covariance(travelled - sighting[b, n, m, 0], drift)
                    if not sighting_distance(poses, sighting, b, n, m, zr, zb, R, pose_cov, q_xy, q_h, gate) <= gate:
                        continue
                d2 = v0 * (g[19] * v0 + g[20] * v1) + v1 * (g[20] * v0 + g[21] * v1)
                pair_ok[o, k] = True
                pair_d2[o, k] = d2
                pair_ll[o, k] = -0.5 * d2 - 0.5 * g[22] - LOG_2PI
        for c in range(n_cand):
            slot_used[slots[c]] = False
        # Greedy by likelihood over the gated pairs.
        while True:
            best_o, best_k, best_ll = -1, -1, -np.inf
            for o in range(n_obs):
                if taken_obs[o] >= 0:
                    continue
                for k in range(n_near):
                    if pair_ok[o, k] and not slot_used[slots[near[k]]] and pair_ll[o, k] > best_ll:
                        best_o, best_k, best_ll = o, k, pair_ll[o, k]
            if best_o < 0:
                break
            taken_obs[best_o] = slots[near[best_k]]
            taken_k[best_o] = best_k
            slot_used[slots[near[best_k]]] = True
        for o in range(n_obs):
            s = obs[o]
            zr, zb = z[s, 0], z[s, 1]
            m = taken_obs[o]
            if m >= 0:
                k = taken_k[o]
                g = geo[k]
                logw[b, n] += ekf_apply(poses, means, covs, b, n, m, zr, zb, g[15], g[22], R, g[0], g[1], g[2], g[3],
                                        g[4], g[5], g[6], g[7], g[8], g[19], g[20], g[21])
                seen[b, n, m] += 1
                streak[b, n, m] = 0
                if pair_d2[o, k] <= gate:
                    last_seen[b, n, m] = travelled
                place_sighting(poses, sighting, b, n, m, zr, zb, travelled)
                on_observe(kind, par, logodds, b, n, m)
                widen_bound(means, anchor, spread, b, n, m)
                updates += 1
                if s < n_true and origin[b, n, m] == s:
                    correct += 1
                continue
            own = -1  # a candidate entry created by this detection's landmark, if any
            if s < n_true:
                for c in range(n_cand):
                    if exists[b, n, slots[c]] and origin[b, n, slots[c]] == s:
                        own = slots[c]
                        break
            free = -1
            for mm in range(M):
                if not exists[b, n, mm]:
                    free = mm
                    break
            if free < 0:
                overflow += 1
                continue
            initialise_landmark(poses, means, covs, b, n, free, zr, zb, R)
            logw[b, n] += log_new
            seen[b, n, free] = 1
            missed[b, n, free] = 0
            streak[b, n, free] = 0
            exists[b, n, free] = True
            origin[b, n, free] = s if s < n_true else -1
            last_seen[b, n, free] = travelled
            place_sighting(poses, sighting, b, n, free, zr, zb, travelled)
            on_create(kind, par, logodds, b, n, free)
            widen_bound(means, anchor, spread, b, n, free)
            if s < n_true and own < 0:
                correct += 1
        # Misses: expected before the update (and so not just created) and left without a detection.
        for c in range(n_cand):
            m = slots[c]
            if slot_used[m] or not expect[b, n, m] or not exists[b, n, m]:
                continue
            missed[b, n, m] += 1
            streak[b, n, m] += 1
            n_missed += 1
            if on_miss(kind, par, virtual, covs, seen, missed, streak, logodds, b, n, m):
                exists[b, n, m] = False
                n_pruned += 1
                pruned_streak += streak[b, n, m]
                if 0 <= origin[b, n, m] < pruned_ids.shape[1]:
                    pruned_ids[b, origin[b, n, m]] += 1
    counts[b, COUNT_UPDATES] = updates
    counts[b, COUNT_CORRECT] = correct
    counts[b, COUNT_OVERFLOW] = overflow
    counts[b, COUNT_MISSED] = n_missed
    counts[b, COUNT_PRUNED] = n_pruned
    counts[b, COUNT_PRUNED_STREAK] = pruned_streak


@njit(cache=True)
def place_sighting(poses, sighting, b, n, m, zr, zb, travelled):
    """Record where particle (b, n) places detection ``(zr, zb)`` of entry m, and when
    (``sighting[b, n, m] = (travelled, x, y)``)."""
    a = poses[b, n, 2] + zb
    sighting[b, n, m, 0] = travelled
    sighting[b, n, m, 1] = poses[b, n, 0] + zr * math.cos(a)
    sighting[b, n, m, 2] = poses[b, n, 1] + zr * math.sin(a)


@njit(cache=True)
def update_and_miss(poses, logw, means, covs, exists, seen, missed, streak, logodds, origin, anchor, spread, z,
                    group, n_pairs, pair_row, pair_id, bearing, logdet_s, R, detected, expect, cand,
                    kind, par, virtual, log_new, pruned_ids, counts, unknown, n_true, gate, pose_cov, last_seen, sighting,
                    travelled, drift):
    """Phase 2 of an observation step: observed landmarks, then misses and the policies.

    For each observed pair (b, m), particle by particle: a landmark the map holds is weighted by its
    innovation likelihood (``logw += log l``) and EKF-updated; one it does not hold is created
    (``seen = 1``, ``missed = 0``) with the weight factor ``p0`` of a new landmark,
    ``logw += log_new[b]`` (0 for the thesis's p0 = 1: no factor).  Then the candidate bound of (b, m) is widened
    to cover the new means (anchored at particle 0's mean the first time).  Then every expected but
    unobserved entry counts a miss (``missed``, ``streak`` + 1) and its row's policy may prune it.

    Parameters
    ----------
    z : (G, M, 2) ndarray
        This step's measurements of each group.
    bearing, logdet_s : (B M, N) ndarrays
        ``arctan2(dy, dx)`` and ``log det S`` of each pair, from numpy.
    kind : (B,) int ndarray
        Policy code of each row; ``par`` (B, N_PARAMETERS) its parameters, ``virtual`` (B, L) its
        ``factor^(2k)`` table (prune-only ellipse).
    logodds : (B, N, M) ndarray
        Existence log odds (read and written for ``existence`` rows only).
    origin : (B, N, M) int ndarray
        For evaluation only: the true id of the detection that created each entry (-1: a false
        detection); written for the rows with unknown association, never read by the filter.
    log_new : (B,) ndarray
        ``log p0`` of each row.
    unknown, n_true, gate : (B,) bool ndarray, int, float
        Rows with unknown association (:func:`associate_row`), the number of true landmark ids,
        the chi^2 gate on the squared Mahalanobis distance.
    pruned_ids : (B, M) int ndarray
        Prune counts per landmark, accumulated.
    """
    B, N, M = exists.shape
    n_ids = detected.shape[1]
    for b in range(B):
        if unknown[b]:
            associate_row(poses, logw, means, covs, exists, seen, missed, streak, logodds, origin, anchor, spread,
                          z[group[b]], b, detected[b], n_true, R, gate, log_new[b], kind[b], par[b], virtual[b],
                          cand, expect, pruned_ids, counts, pose_cov[b], last_seen, sighting, travelled[group[b]], drift)
    for k in range(n_pairs):
        b, m = pair_row[k], pair_id[k]
        g = group[b]
        zr, zb = z[g, m, 0], z[g, m, 1]
        updates = 0
        for n in range(N):
            if exists[b, n, m]:
                logw[b, n] += ekf_update(poses, means, covs, b, n, m, zr, zb, bearing[k, n], logdet_s[k, n], R)
                seen[b, n, m] += 1
                on_observe(kind[b], par[b], logodds, b, n, m)
                updates += 1
            else:
                initialise_landmark(poses, means, covs, b, n, m, zr, zb, R)
                if log_new[b] != 0.0:
                    logw[b, n] += log_new[b]
                seen[b, n, m] = 1
                missed[b, n, m] = 0
                exists[b, n, m] = True
                on_create(kind[b], par[b], logodds, b, n, m)
            streak[b, n, m] = 0
        counts[b, COUNT_UPDATES] += updates
        if spread[b, m] == -np.inf:
            anchor[b, m, 0] = means[b, 0, m, 0]
            anchor[b, m, 1] = means[b, 0, m, 1]
        far = -np.inf
        for n in range(N):
            ex = means[b, n, m, 0] - anchor[b, m, 0]
            ey = means[b, n, m, 1] - anchor[b, m, 1]
            far = max(far, math.sqrt(ex * ex + ey * ey))
        spread[b, m] = max(spread[b, m], far)
    for b in range(B):
        if unknown[b]:
            continue
        counts[b, COUNT_TRUE_DETECTIONS] = N * np.sum(detected[b, :n_true])
        counts[b, COUNT_CORRECT] = counts[b, COUNT_TRUE_DETECTIONS]  # known association: by definition
        n_missed = 0
        n_pruned = 0
        pruned_streak = 0
        for m in range(min(M, n_ids)):
            if not cand[b, m] or detected[b, m]:
                continue
            for n in range(N):
                if not expect[b, n, m]:
                    continue
                missed[b, n, m] += 1
                streak[b, n, m] += 1
                n_missed += 1
                if on_miss(kind[b], par[b], virtual[b], covs, seen, missed, streak, logodds, b, n, m):
                    exists[b, n, m] = False
                    n_pruned += 1
                    pruned_streak += streak[b, n, m]
                    pruned_ids[b, m] += 1
        counts[b, COUNT_MISSED] = n_missed
        counts[b, COUNT_PRUNED] = n_pruned
        counts[b, COUNT_PRUNED_STREAK] = pruned_streak


@njit(cache=True)
def shift_weights(logw, shifted):
    """``shifted = logw - max_n logw`` per row; subtracting the maximum first keeps full precision."""
    B, N = logw.shape
    for b in range(B):
        top = logw[b, 0]
        for n in range(1, N):
            top = max(top, logw[b, n])
        for n in range(N):
            shifted[b, n] = logw[b, n] - top


@njit(cache=True)
def row_sums(values, sums):
    """``sums[b] = sum_n values[b, n]`` in numpy's pairwise order."""
    for b in range(values.shape[0]):
        sums[b] = pairwise_sum(values[b], 0, values.shape[1])


@njit(cache=True)
def normalise_weights(shifted, log_sums, logw, twice):
    """``logw = shifted - log sum exp(shifted)`` (``log_sums`` from numpy) and ``twice = 2 logw``."""
    B, N = logw.shape
    for b in range(B):
        for n in range(N):
            logw[b, n] = shifted[b, n] - log_sums[b]
            twice[b, n] = 2.0 * logw[b, n]


@njit(cache=True)
def estimate(poses, logw, w, w2, means, exists, origin, unknown, truth, has_truth, neff, best, best_pose, sin_cos,
             rmse, work):
    """Per row: Neff, the highest-weight particle and its pose, the sums of the circular mean, and the
    best particle's map RMSE.

    With normalised weights ``w = exp(logw)`` and ``w2 = exp(2 logw)`` (from numpy)::

        Neff     = 1 / sum_n w2_n
        best     = argmax_n logw_n                          (the first on ties)
        sin_cos  = (sum_n w_n sin phi_n, sum_n w_n cos phi_n)   (numpy takes their arctan2)
        rmse     = sqrt(sum_{m held} |mu_m - m_true|^2 / #held)  (NaN for an empty map or no truth)

    over the true landmarks, ids ``0 .. len(truth) - 1``.

    ``work`` is scratch of at least ``max(N, M)`` doubles.
    """
    B, N, M = exists.shape
    for b in range(B):
        neff[b] = 1.0 / pairwise_sum(w2[b], 0, N)
        k = 0
        for n in range(1, N):
            if logw[b, n] > logw[b, k]:
                k = n
        best[b] = k
        for i in range(3):
            best_pose[b, i] = poses[b, k, i]
        for n in range(N):
            work[n] = w[b, n] * math.sin(poses[b, n, 2])
        sin_cos[b, 0] = pairwise_sum(work, 0, N)
        for n in range(N):
            work[n] = w[b, n] * math.cos(poses[b, n, 2])
        sin_cos[b, 1] = pairwise_sum(work, 0, N)
        if not has_truth:
            rmse[b] = np.nan
            continue
        held = 0
        if unknown[b]:  # entries against the landmark whose detection created them
            terms = 0
            for m in range(M):
                if exists[b, k, m] and origin[b, k, m] >= 0:
                    e0 = means[b, k, m, 0] - truth[origin[b, k, m], 0]
                    e1 = means[b, k, m, 1] - truth[origin[b, k, m], 1]
                    work[terms] = e0 * e0 + e1 * e1
                    terms += 1
            held = terms
        else:
            terms = truth.shape[0]
            for m in range(terms):  # the true landmarks' ids; false detections' come after
                if exists[b, k, m]:
                    e0 = means[b, k, m, 0] - truth[m, 0]
                    e1 = means[b, k, m, 1] - truth[m, 1]
                    work[m] = e0 * e0 + e1 * e1
                    held += 1
                else:
                    work[m] = 0.0
        rmse[b] = math.sqrt(pairwise_sum(work, 0, terms) / max(held, 1)) if held else np.nan


@njit(cache=True)
def ancestors_from_weights(w, uniforms, stratified, cdf, out):
    """Ancestor indices of one row by inverse-CDF resampling; sorted by construction.

    Stratified: one point ``(i + u_i) / N`` in every stratum; systematic: ``(i + u_0) / N``.
    ``out[i]`` is the number of CDF values ``<= point_i`` (numpy's ``searchsorted(side='right')``),
    capped at ``N - 1`` because rounding can leave ``cdf[-1]`` a hair below 1.
    """
    N = w.shape[0]
    cdf[0] = w[0]
    for n in range(1, N):
        cdf[n] = cdf[n - 1] + w[n]
    for i in range(N):
        point = (i + (uniforms[i] if stratified else uniforms[0])) / N
        lo, hi = 0, N
        while lo < hi:
            mid = (lo + hi) // 2
            if cdf[mid] <= point:
                lo = mid + 1
            else:
                hi = mid
        out[i] = min(lo, N - 1)


@njit(cache=True)
def copy_particle(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting, b, dst, src,
                  used):
    """Particle ``src`` of row b, map included, overwrites particle ``dst``.

    Only the first ``used`` map slots are copied: no particle of the row holds an entry beyond
    them, and an empty slot is never read before a new entry initialises it.  The arrays are
    C-contiguous, so each particle's map is one contiguous block per array: copied through flat
    views, which compile to block moves.
    """
    M = exists.shape[2]
    for i in range(3):
        poses[b, dst, i] = poses[b, src, i]
    flat_means = means[b].reshape(means.shape[1], 2 * M)
    flat_covs = covs[b].reshape(covs.shape[1], 4 * M)
    for k in range(2 * used):
        flat_means[dst, k] = flat_means[src, k]
    for k in range(4 * used):
        flat_covs[dst, k] = flat_covs[src, k]
    for m in range(used):
        exists[b, dst, m] = exists[b, src, m]
        seen[b, dst, m] = seen[b, src, m]
        missed[b, dst, m] = missed[b, src, m]
        streak[b, dst, m] = streak[b, src, m]
    if logodds.shape == exists.shape:  # a (1, 1, 1) placeholder when no row tracks existence
        for m in range(used):
            logodds[b, dst, m] = logodds[b, src, m]
    if origin.shape == exists.shape:  # likewise when no row has unknown association
        flat_sighting = sighting[b].reshape(sighting.shape[1], 3 * M)
        for m in range(used):
            origin[b, dst, m] = origin[b, src, m]
            last_seen[b, dst, m] = last_seen[b, src, m]
        for k in range(3 * used):
            flat_sighting[dst, k] = flat_sighting[src, k]


@njit(cache=True)
def used_slots(exists, b):
    """One past the highest map slot any particle of row b holds (0 for empty maps)."""
    N, M = exists.shape[1], exists.shape[2]
    used = 0
    for n in range(N):
        m = M - 1
        while m >= used and not exists[b, n, m]:
            m -= 1
        used = max(used, m + 1)
    return used


@njit(cache=True)
def slots_in_use(exists):
    """One past the highest map slot any particle of any row holds (0 for empty maps)."""
    used = 0
    for b in range(exists.shape[0]):
        used = max(used, used_slots(exists, b))
    return used


@njit(cache=True)
def resample_and_count(poses, logw, w, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting, due,
                       uniforms,
                       stratified,
                       map_size, cdf, ancestors):
    """Resample each row ``due[i]`` from its weights ``w`` with its ``uniforms[i]``; reset its weights
    to 1/N; then the mean map size of every row.

    The ancestors are sorted, which allows the copy in place, touching only the particles that
    change: first, in increasing n, every n with ``a[n] > n`` (its source lies ahead and is still
    unwritten), then, in decreasing n, every n with ``a[n] < n``.  A source of the second pass is
    never a destination of the first (``n > s`` and ``a[n] = s < a[s]`` would contradict the order),
    and particles with ``a[n] = n`` stay where they are.

    Each particle owns its map, so a copy moves all M landmarks (Montemerlo's tree-structured maps
    would share them instead).  ``map_size`` (B,) is written with the landmarks per particle,
    averaged over particles; ``cdf`` and ``ancestors`` are (N,) scratch.
    """
    B, N, M = exists.shape
    for i in range(len(due)):
        b = due[i]
        ancestors_from_weights(w[b], uniforms[i], stratified, cdf, ancestors)
        resample_row(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting, b, ancestors)
        for n in range(N):
            logw[b, n] = -math.log(N)
    for b in range(B):
        flat = exists[b].reshape(N * M)
        total = 0
        for k in range(N * M):
            total += flat[k]
        map_size[b] = total / N


@njit(cache=True)
def resample_row(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting, b, a):
    """Particles of row b replaced in place by copies of their sorted ancestors ``a`` (N,)."""
    N = a.shape[0]
    for n in range(1, N):
        if a[n] < a[n - 1]:
            raise ValueError("resample_row: ancestors must be sorted")
    used = used_slots(exists, b)
    for n in range(N):
        if a[n] > n:
            copy_particle(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting, b, n, a[n],
                          used)
    for n in range(N - 1, -1, -1):
        if a[n] < n:
            copy_particle(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting, b, n, a[n],
                          used)

