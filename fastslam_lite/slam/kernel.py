"""The compiled filter: one numba kernel runs a group of runs through every observation step.

:func:`run_group` advances the V rows of one odometry group (the variants of one seed, which share
its odometry and prediction noise) through the observation steps, and for each step and row, in the
order of the protocol (``docs/protocol.md``)::

    predict            the step's control steps, noise drawn here from the group's numpy Generator
                       (Bailey's bicycle at a fixed step, or a recording's unicycle or Ackermann car
                       at each step's own duration, :func:`predict_recorded`); FastSLAM 2.0: the
                       noiseless motion and its covariance (:func:`predict_proposal_row`)
    expected set       the map before the update, tested exactly only on the candidates of a bound
    update             known association: weight and EKF-update each detected id, or start it;
                       unknown association: per-particle maximum likelihood (:func:`associate_row`);
                       FastSLAM 2.0 first draws the pose from the proposal the scan refines
                       (:func:`refine_proposal`, :func:`sample_proposal`); tentative landmarks
                       join the map when confirmed, or expire (:func:`expire_tentative`)
    misses             expected and not detected: count, then the row's policy may inflate or prune
    weights            log-sum-exp normalisation, Neff
    estimate           best particle, weighted mean pose and circular mean heading, the cloud's
                       covariance, the best map's RMSE and a snapshot of it (for the evaluation)
    resample           stratified or systematic when Neff < neff_fraction * N (from the given lap),
                       the uniforms taken in turn from the row's block of its Generator's draws;
                       map sizes

A row is finished with one step before the next row starts it, so that its arrays stay in the
cache.  The kernel returns early, at the step it has not done, when a map could outgrow its slots
(unknown association) or a row has used up its block of resampling uniforms; the caller grows the
arrays or draws the row's next block and calls it again from there.

Bit for bit: every expression is evaluated in the order of the vectorised-numpy oracle
(:mod:`fastslam_lite.slam.oracle`) - no ``fastmath``, sums of K control steps and of the weights in
numpy's pairwise order (:func:`pairwise_sum`), the weighted means in ``einsum``'s order - and the
transcendental functions (``exp``, ``log``, ``atan2``, ``sin``, ``cos``) are the C library's, as the
oracle's numpy calls on a machine without AVX-512 (``docs/architecture.md``).  The Generators' streams are numpy's own.

All compiled code of the filter lives in this one module on purpose: numba's on-disk cache
(``cache=True``) is invalidated by changes to the file of the function compiled, not to the files of
the functions it calls.  The evaluation of the snapshots (GOSPA, spurious and missing entries) runs
after the kernel, in :mod:`fastslam_lite.slam.evaluation_kernel`.  :func:`localise_run`, the
``true-map`` pose reference (localisation with the true map), reuses the filter's prediction and sums.

State and inputs are the named tuples of :mod:`fastslam_lite.slam.state`; shapes there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fastslam_lite.model.detection import CONSTANT as PD_CONSTANT
from fastslam_lite.model.detection import RANGE as PD_RANGE
from fastslam_lite.slam.state import (
    ACKERMANN,
    BICYCLE,
    COUNTER,
    COUNTER_THRESHOLD,
    ELLIPSE,
    ELLIPSE_FACTOR,
    ELLIPSE_INFLATES,
    ELLIPSE_THRESHOLD,
    EXISTENCE,
    EXISTENCE_CLAMP,
    EXISTENCE_HIT,
    EXISTENCE_INITIAL,
    EXISTENCE_MISS,
    EXISTENCE_PRUNE,
    FASTSLAM2,
    UNICYCLE,
)

LOG_2PI = math.log(2.0 * math.pi)
TWO_PI = 2.0 * math.pi

#: Columns of ``Scratch.geo``: the geometry of one map entry near a detection (unknown association).
#: From :func:`landmark_geometry`: range, Jacobian ``[[a, b], [c, d]]``, ``H P`` and ``S``; then the
#: pose's term ``H_x Sigma H_x^T``; once the entry is *opened* for a pair: the predicted bearing,
#: the inverse of the gate covariance ``S + H_x Sigma H_x^T``, ``S^-1`` and ``log det S``.
(GEO_R, GEO_A, GEO_B, GEO_C, GEO_D, GEO_HP00, GEO_HP01, GEO_HP10, GEO_HP11, GEO_S00, GEO_S01, GEO_S11,
 GEO_X00, GEO_X01, GEO_X11, GEO_BEARING, GEO_G00, GEO_G01, GEO_G11, GEO_I00, GEO_I01, GEO_I11,
 GEO_LOGDET) = range(23)
N_GEO = 23


# --------------------------------------------------------------------------- arithmetic in numpy's order


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def pairwise_sum(a, lo, n):
    """``sum(a[lo:lo + n])`` in the order of numpy's ``pairwise_sum``, so that it is the very double
    ``np.sum`` gives: blocks of up to 128 terms by :func:`block_sum`, longer runs split into halves
    (the first a multiple of 8) summed separately (:func:`pairwise_sum_long`, not inlined: rare)."""
    if n <= 128:
        return block_sum(a, lo, n)
    return pairwise_sum_long(a, lo, n)


@njit(cache=True)
def pairwise_sum_long(a, lo, n):
    """:func:`pairwise_sum` of more than 128 terms.

    The halving recursion is unrolled onto an explicit stack: numba cannot load recursive functions
    from its on-disk cache.
    """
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


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def in_sector(dx, dy, cos_h, sin_h, min_range, max_range, bearing_min, bearing_max):
    """Landmark at offset ``(dx, dy)`` inside the sector ``min_range <= r <= max_range``,
    ``bearing_min <= bearing <= bearing_max`` (a recorded sensor's field of view, which need not be
    symmetric: MRCLAM's cameras look up to 0.1 rad to one side).  The bearing is that of the offset
    in the vehicle frame, ``atan2(-dx sin + dy cos, dx cos + dy sin)``."""
    q = dx * dx + dy * dy
    if not (min_range * min_range <= q <= max_range * max_range):
        return False
    bearing = math.atan2(dy * cos_h - dx * sin_h, dx * cos_h + dy * sin_h)
    return bearing_min <= bearing <= bearing_max


@njit(cache=True, inline="always")
def detection_probability(dx, dy, cos_h, sin_h, settings):
    """``Pd`` of a landmark at world offset ``(dx, dy)`` from a particle with heading cosine and sine
    ``(cos_h, sin_h)``: the detection model times the edge taper, 0 outside the field of view
    (:meth:`fastslam_lite.model.detection.DetectionModel.probability`, whose arithmetic this is).  With
    a recorded sensor's sector (``settings.sector``) the field of view is :func:`in_sector`'s and the
    taper only knows the range edge (a fitted table already falls towards the bearing edges)."""
    along = dx * cos_h + dy * sin_h
    lateral = dy * cos_h - dx * sin_h
    r = math.hypot(along, lateral)
    d = settings.max_range - r
    if settings.sector:  # a recorded sensor's sector: Pd is 0 wherever the expected set is not tested
        if not in_sector(dx, dy, cos_h, sin_h, settings.min_range, settings.max_range, settings.bearing_min,
                         settings.bearing_max):
            return 0.0
    elif settings.cos_fov != -1.0:  # a full circle has no bearing edge
        side = settings.sin_fov * along - settings.cos_fov * abs(lateral)
        if settings.cos_fov * along + settings.sin_fov * abs(lateral) < 0.0:
            side = r
        d = min(d, side)
    if not d > 0.0:
        return 0.0
    if settings.pd_kind == PD_CONSTANT:
        pd = settings.pd0
    elif settings.pd_kind == PD_RANGE:
        pd = settings.pd0 * (1.0 - r / settings.max_range)
    else:
        pd = 0.0
        edges_r, edges_b = settings.pd_range_edges, settings.pd_bearing_edges
        bearing = math.atan2(lateral, along)
        if edges_r[0] <= r < edges_r[-1] and edges_b[0] <= bearing < edges_b[-1]:
            i = 0
            while edges_r[i + 1] <= r:
                i += 1
            k = 0
            while edges_b[k + 1] <= bearing:
                k += 1
            pd = settings.pd_table[i, k]
    pd = min(max(pd, 0.0), 1.0)
    if settings.pd_edge > 0.0:
        u = d / settings.pd_edge
        if u < 1.0:
            pd *= u * u * (3.0 - 2.0 * u)
    return pd


@njit(cache=True, inline="always")
def presence_of(kind, presence, logodds, v, n, m):
    """``r``, the probability that entry m of particle (v, n) exists: from the existence filter's log
    odds where the row has one, else the row's constant."""
    if kind == EXISTENCE:
        return 1.0 / (1.0 + math.exp(-logodds[v, n, m]))
    return presence


@njit(cache=True, inline="always")
def log_detection(detected, poses, means, logodds, trig, kind, presence, v, n, m, settings):
    """The weight's detection factor of entry m for particle (v, n), before the entry is updated::

        detected:      log max(r Pd, epsilon)
        not detected:  log max(1 - r Pd, epsilon)

    the Bernoulli likelihood of the detection given the particle's pose and map (``r`` from
    :func:`presence_of`, ``Pd`` from :func:`detection_probability`, epsilon ``settings.miss_floor``).
    """
    pd = detection_probability(means[v, n, m, 0] - poses[v, n, 0], means[v, n, m, 1] - poses[v, n, 1],
                               trig[n, 0], trig[n, 1], settings)
    r_pd = presence_of(kind, presence, logodds, v, n, m) * pd
    if detected:
        return math.log(max(r_pd, settings.miss_floor))
    return math.log(max(1.0 - r_pd, settings.miss_floor))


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


@njit(cache=True, inline="always")
def search_sorted(values, point, right):
    """numpy's ``searchsorted`` of ``point`` in the sorted ``values``: the number of values below it
    (``side='left'``) or not above it (``right``)."""
    lo, hi = 0, values.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if values[mid] < point or (right and values[mid] == point):
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def ancestors_from_weights(w, uniforms, stratified, cdf, out, right=True):
    """Ancestor indices of one row by inverse-CDF resampling; sorted by construction.

    Stratified: one point ``(i + u_i) / N`` in every stratum; systematic: ``(i + u_0) / N``.
    ``out[i]`` is the number of CDF values ``<= point_i`` (numpy's ``searchsorted(side='right')``;
    ``right=False``: ``< point_i``, side 'left'), capped at ``N - 1`` because rounding can leave
    ``cdf[-1]`` a hair below 1.
    """
    N = w.shape[0]
    cdf[0] = w[0]
    for n in range(1, N):
        cdf[n] = cdf[n - 1] + w[n]
    for i in range(N):
        point = (i + (uniforms[i] if stratified else uniforms[0])) / N
        out[i] = min(search_sorted(cdf, point, right), N - 1)


# --------------------------------------------------------------------------- prediction


@njit(cache=True)
def draw_noise(rng, noise, n):
    """``n`` standard normals from ``rng`` into ``noise[:n]``: numpy's stream, as ``rng.standard_normal(n)``."""
    for i in range(n):
        noise[i] = rng.standard_normal()


@njit(cache=True)
def predict_row(poses, v, odometry, start, K, noise, settings, work):
    """Sample the K control steps of every particle of row ``v`` (bicycle model, Bailey's noise).

    Particle n moves at step k with ``V = odometry[start + k, 0] + sigma_V e_V`` and
    ``G = odometry[start + k, 1] + sigma_G e_G``, the standard normals ``e`` laid out as numpy's
    ``(2, N, K)`` block in ``noise``.  With ``s_k = V_k dt``::

        phi_k = phi_0 + sum_{i<k} s_i sin(G_i) / B
        x'    = x + sum_k s_k cos(phi_k + G_k),   y' = y + sum_k s_k sin(phi_k + G_k)
        phi'  = wrap(phi_0 + sum_k s_k sin(G_k) / B)

    The turns are taken first and the headings' sines and cosines after them, so that the libm calls
    of one step do not wait for the previous step's.  ``work`` is scratch of at least 4 K doubles.
    """
    N = poses.shape[1]
    NK = N * K
    sigma_v, sigma_g, dt, wheelbase = settings.sigma_speed, settings.sigma_steer, settings.dt, settings.wheelbase
    for n in range(N):
        x0, y0, phi0 = poses[v, n, 0], poses[v, n, 1], poses[v, n, 2]
        for k in range(K):
            speed = odometry[start + k, 0] + sigma_v * noise[n * K + k]
            steer = odometry[start + k, 1] + sigma_g * noise[NK + n * K + k]
            step = speed * dt
            work[2 * K + k] = step
            work[3 * K + k] = steer
            work[k] = step * math.sin(steer) / wheelbase  # the turn, until the loop below
        dphi = 0.0
        for k in range(K):
            step, steer, turn = work[2 * K + k], work[3 * K + k], work[k]
            if k == 0:
                before = phi0 + 0.0
            else:
                before = phi0 + dphi
            a = before + steer
            # numpy's cumsum starts from the first term, not from 0.0 + it (which differs for -0.0).
            dphi = turn if k == 0 else dphi + turn
            work[k] = step * math.cos(a)
            work[K + k] = step * math.sin(a)
        poses[v, n, 0] = x0 + pairwise_sum(work, 0, K)
        poses[v, n, 1] = y0 + pairwise_sum(work, K, K)
        poses[v, n, 2] = wrap(phi0 + dphi)


@njit(cache=True)
def predict_recorded(poses, v, odometry, segment_dt, noise_scale, start, K, noise, settings):
    """Sample the K recorded control steps of every particle of row ``v`` (unicycle or Ackermann).

    Step k (``t = start + k``) holds the command ``u_t = odometry[t]`` for ``dt_t = segment_dt[t]``
    seconds; particle n drives it with ``u_t + sigma * noise_scale[t] * e`` (``sigma = (sigma_speed,
    sigma_steer)``, ``noise_scale[t] = sqrt(noise_window / dt_t)``: white control noise whose
    average over ``noise_window`` seconds has the standard deviation ``sigma``, so that the pose's
    spread does not depend on how finely the log cuts the drive), the standard normals ``e`` laid
    out as the bicycle's ``(2, N, K)`` block.

    Unicycle (``u = (v, w)``), the exact arc (:func:`fastslam_lite.model.datasets.motion.unicycle`)
    with ``theta = w dt``::

        x' = x + v dt sinc(theta / 2) cos(phi + theta / 2),  y' likewise with sin,  phi' = phi + theta

    Ackermann (``u = (V, G)``, the encoder speed and the steering), the data set's published Euler
    step of the laser's pose (:func:`fastslam_lite.model.datasets.motion.ackermann`) with
    ``Vc = V / (1 - tan(G) H / L)`` and ``r = Vc tan(G) / L``::

        x' = x + dt (Vc cos phi - r (a sin phi + b cos phi))
        y' = y + dt (Vc sin phi + r (a cos phi - b sin phi)),   phi' = phi + dt r

    The heading is wrapped once, after the K steps.
    """
    N = poses.shape[1]
    NK = N * K
    sigma_0, sigma_1 = settings.sigma_speed, settings.sigma_steer
    unicycle = settings.motion == UNICYCLE
    L, H = settings.wheelbase, settings.encoder_offset
    a, b = settings.laser_ahead, settings.laser_side
    for n in range(N):
        x, y, phi = poses[v, n, 0], poses[v, n, 1], poses[v, n, 2]
        for k in range(K):
            t = start + k
            dt = segment_dt[t]
            u0 = odometry[t, 0] + sigma_0 * noise_scale[t] * noise[n * K + k]
            u1 = odometry[t, 1] + sigma_1 * noise_scale[t] * noise[NK + n * K + k]
            if unicycle:
                half = 0.5 * u1 * dt
                chord = u0 * dt * (math.sin(half) / half if half != 0.0 else 1.0)
                mid = phi + half
                x += chord * math.cos(mid)
                y += chord * math.sin(mid)
                phi += 2.0 * half
            else:
                tan_g = math.tan(u1)
                vc = u0 / (1.0 - tan_g * H / L)
                rate = vc * tan_g / L
                c, s = math.cos(phi), math.sin(phi)
                x += dt * (vc * c - rate * (a * s + b * c))
                y += dt * (vc * s + rate * (a * c - b * s))
                phi += dt * rate
        poses[v, n, 0] = x
        poses[v, n, 1] = y
        poses[v, n, 2] = wrap(phi)


# --------------------------------------------------------------------------- FastSLAM 2.0's proposal


@njit(cache=True, inline="always")
def grow_covariance(p00, p01, p02, p11, p12, p22, al, be, u0, u1, u2, w0, w1, w2, q0, q1):
    """One control step of a pose covariance (its upper triangle): ``P' = G_x P G_x^T + G_u Q G_u^T``
    with ``G_x = [[1, 0, al], [0, 1, be], [0, 0, 1]]`` (the heading's column moves x by ``al`` and y
    by ``be`` per radian), ``G_u``'s columns ``(u0, u1, u2)`` and ``(w0, w1, w2)`` and
    ``Q = diag(q0, q1)``."""
    p00, p01, p11, p02, p12 = (p00 + 2.0 * al * p02 + al * al * p22,
                               p01 + al * p12 + be * p02 + al * be * p22,
                               p11 + 2.0 * be * p12 + be * be * p22,
                               p02 + al * p22, p12 + be * p22)
    p00 += q0 * u0 * u0 + q1 * w0 * w0
    p01 += q0 * u0 * u1 + q1 * w0 * w1
    p02 += q0 * u0 * u2 + q1 * w0 * w2
    p11 += q0 * u1 * u1 + q1 * w1 * w1
    p12 += q0 * u1 * u2 + q1 * w1 * w2
    p22 += q0 * u2 * u2 + q1 * w2 * w2
    return p00, p01, p02, p11, p12, p22


@njit(cache=True)
def predict_proposal_row(poses, v, odometry, start, K, settings, cov):
    """FastSLAM 2.0's prediction of row v through K control steps: each particle's pose moves by
    the noiseless bicycle, and its covariance, zero after the last observation step's sample, grows
    by the linearised control noise (Bailey & Nieto's FastSLAM 2.0 ``predict`` with the prediction
    noise switched off).  Per step, with ``s = V dt``, ``a = phi + G`` and ``Q = diag(sigma_V^2,
    sigma_G^2)``::

        x' = x + s cos a,   y' = y + s sin a,   phi' = phi + s sin(G) / B
        P' = G_x P G_x^T + G_u Q G_u^T
        G_x = [[1, 0, -s sin a], [0, 1, s cos a], [0, 0, 1]]
        G_u = [[dt cos a, -s sin a], [dt sin a, s cos a], [dt sin(G) / B, s cos(G) / B]]

    (the Jacobians at the pose before the step).  ``cov[n]`` gets ``P00, P01, P02, P11, P12, P22``.
    """
    N = poses.shape[1]
    qv, qg = settings.sigma_speed * settings.sigma_speed, settings.sigma_steer * settings.sigma_steer
    dt, wheelbase = settings.dt, settings.wheelbase
    for n in range(N):
        x, y, phi = poses[v, n, 0], poses[v, n, 1], poses[v, n, 2]
        p00, p01, p02, p11, p12, p22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for k in range(K):
            speed, steer = odometry[start + k, 0], odometry[start + k, 1]
            s = speed * dt
            a = phi + steer
            ca, sa = math.cos(a), math.sin(a)
            al, be = -s * sa, s * ca
            p00, p01, p02, p11, p12, p22 = grow_covariance(
                p00, p01, p02, p11, p12, p22, al, be, dt * ca, dt * sa, dt * math.sin(steer) / wheelbase,
                al, be, s * math.cos(steer) / wheelbase, qv, qg)
            x += s * ca
            y += s * sa
            phi += s * math.sin(steer) / wheelbase
        poses[v, n, 0], poses[v, n, 1], poses[v, n, 2] = x, y, wrap(phi)
        cov[n, 0], cov[n, 1], cov[n, 2], cov[n, 3], cov[n, 4], cov[n, 5] = p00, p01, p02, p11, p12, p22


@njit(cache=True)
def predict_proposal_recorded(poses, v, odometry, segment_dt, noise_scale, start, K, settings, cov):
    """FastSLAM 2.0's prediction of row v through K recorded control steps (unicycle or Ackermann,
    :func:`predict_recorded` without its noise): each particle's pose moves by the noiseless model,
    and its covariance, zero after the last observation step's sample, grows by the linearised
    control noise of each step, ``Q_t = diag((sigma_0 s_t)^2, (sigma_1 s_t)^2)`` with
    ``s_t = noise_scale[t]``::

        P' = G_x P G_x^T + G_u Q_t G_u^T,   G_x = [[1, 0, dx/dphi], [0, 1, dy/dphi], [0, 0, 1]]

    (the Jacobians at the pose before the step).  Unicycle, ``h = w dt / 2``, ``c = v dt sinc h``,
    ``mid = phi + h``: ``dx/dphi = -c sin mid``, ``dy/dphi = c cos mid``; ``d/dv = dt sinc h (cos
    mid, sin mid, 0)``; ``d/dw = (c_w cos mid - c sin mid dt / 2, c_w sin mid + c cos mid dt / 2,
    dt)`` with ``c_w = v dt sinc'(h) dt / 2``.  Ackermann, ``Vc = V / D``, ``D = 1 - tan(G) H / L``,
    ``r = Vc tan(G) / L``: the derivatives of the published step through ``Vc`` and ``r``,
    ``dVc/dV = 1 / D``, ``dVc/dG = V H sec^2(G) / (L D^2)``, ``dr/dG = (dVc/dG tan G + Vc sec^2 G) / L``.
    ``cov[n]`` gets ``P00, P01, P02, P11, P12, P22``; the heading is wrapped once, after the K steps.
    """
    N = poses.shape[1]
    sigma_0, sigma_1 = settings.sigma_speed, settings.sigma_steer
    unicycle = settings.motion == UNICYCLE
    L, H = settings.wheelbase, settings.encoder_offset
    a, b = settings.laser_ahead, settings.laser_side
    for n in range(N):
        x, y, phi = poses[v, n, 0], poses[v, n, 1], poses[v, n, 2]
        p00, p01, p02, p11, p12, p22 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for k in range(K):
            t = start + k
            dt = segment_dt[t]
            u0, u1 = odometry[t, 0], odometry[t, 1]
            q0 = (sigma_0 * noise_scale[t]) ** 2
            q1 = (sigma_1 * noise_scale[t]) ** 2
            if unicycle:
                half = 0.5 * u1 * dt
                if half != 0.0:
                    sinc = math.sin(half) / half
                    dsinc = (half * math.cos(half) - math.sin(half)) / (half * half)
                else:
                    sinc, dsinc = 1.0, 0.0
                chord = u0 * dt * sinc
                mid = phi + half
                cm, sm = math.cos(mid), math.sin(mid)
                dx, dy, dphi = chord * cm, chord * sm, 2.0 * half
                al, be = -chord * sm, chord * cm
                u_x, u_y, u_h = dt * sinc * cm, dt * sinc * sm, 0.0
                c_w = u0 * dt * dsinc * 0.5 * dt
                w_x, w_y, w_h = c_w * cm - chord * sm * 0.5 * dt, c_w * sm + chord * cm * 0.5 * dt, dt
            else:
                tan_g = math.tan(u1)
                sec2 = 1.0 + tan_g * tan_g
                den = 1.0 - tan_g * H / L
                vc = u0 / den
                rate = vc * tan_g / L
                c, s = math.cos(phi), math.sin(phi)
                ox, oy = a * s + b * c, a * c - b * s  # the laser's lever arm, turned by the heading
                dx, dy, dphi = dt * (vc * c - rate * ox), dt * (vc * s + rate * oy), dt * rate
                al = dt * (-vc * s - rate * oy)
                be = dt * (vc * c - rate * ox)
                dvc_v, dr_v = 1.0 / den, tan_g / (L * den)
                dvc_g = u0 * H * sec2 / (L * den * den)
                dr_g = (dvc_g * tan_g + vc * sec2) / L
                u_x, u_y, u_h = dt * (dvc_v * c - dr_v * ox), dt * (dvc_v * s + dr_v * oy), dt * dr_v
                w_x, w_y, w_h = dt * (dvc_g * c - dr_g * ox), dt * (dvc_g * s + dr_g * oy), dt * dr_g
            p00, p01, p02, p11, p12, p22 = grow_covariance(p00, p01, p02, p11, p12, p22, al, be, u_x, u_y, u_h,
                                                           w_x, w_y, w_h, q0, q1)
            x += dx
            y += dy
            phi += dphi
        poses[v, n, 0], poses[v, n, 1], poses[v, n, 2] = x, y, wrap(phi)
        cov[n, 0], cov[n, 1], cov[n, 2], cov[n, 3], cov[n, 4], cov[n, 5] = p00, p01, p02, p11, p12, p22


@njit(cache=True, inline="always")
def refine_proposal(poses, means, covs, v, n, m, zr, zb, R, cov, gate):
    """One associated landmark refines FastSLAM 2.0's proposal of particle (v, n), the Gaussian
    ``N(x_v, P_v)`` of ``poses[v, n]`` and ``cov[n]``; returns the log likelihood of the detection
    under it, ``log N(nu; 0, L)``.

    At the current mean, with the landmark's Jacobian ``H_f`` and ``S_f = H_f P_f H_f^T + R``
    (:func:`landmark_geometry`), the pose's Jacobian ``H_v = [[-a, -b, 0], [-c, -d, -1]]`` and the
    innovation ``nu = z - h(x_v, m)`` (bearing wrapped)::

        L   = H_v P_v H_v^T + S_f
        x_v <- x_v + P_v H_v^T L^-1 nu,      P_v <- P_v - P_v H_v^T L^-1 H_v P_v

    the Kalman form of ``P_v <- (H_v^T S_f^-1 H_v + P_v^-1)^-1`` (Montemerlo et al. 2003), which
    needs no ``P_v^-1`` (singular after one control step).  Landmark after landmark, each ``L`` is
    the predictive covariance of its detection given the ones before, so the sum of the returned
    terms is the log marginal likelihood of the scan, ``log p(z | x_{t-1}, u, m)``, in the
    linearised model: the weight of FastSLAM 2.0 (Probabilistic Robotics, table 13.3).

    A detection outside the ``gate`` of its predictive covariance (``nu^T L^-1 nu > gate``, the
    association's chi^2 gate) leaves the proposal as it is and only weighs: the Gaussian would pull
    the pose by as much as the innovation, metres for a landmark that moved or a wrong association,
    while its likelihood already tells the particle's weight how unlikely it is.
    """
    ddx, ddy, r, a, bb, c, d, hp00, hp01, hp10, hp11, s00, s01, s11 = landmark_geometry(poses, means, covs, v, n, m, R)
    p00, p01, p02, p11, p12, p22 = cov[n, 0], cov[n, 1], cov[n, 2], cov[n, 3], cov[n, 4], cov[n, 5]
    # P H_v^T, one row per pose component.
    h00, h01 = -(a * p00 + bb * p01), -(c * p00 + d * p01 + p02)
    h10, h11 = -(a * p01 + bb * p11), -(c * p01 + d * p11 + p12)
    h20, h21 = -(a * p02 + bb * p12), -(c * p02 + d * p12 + p22)
    l00 = -(a * h00 + bb * h10) + s00
    l01 = -(a * h01 + bb * h11) + s01
    l11 = -(c * h01 + d * h11 + h21) + s11
    i00, i01, i11, det_n, sc = inverse_symmetric(l00, l01, l11)
    v0 = zr - r
    v1 = wrap(zb - (math.atan2(ddy, ddx) - poses[v, n, 2]))
    w0 = i00 * v0 + i01 * v1
    w1 = i01 * v0 + i11 * v1
    d2 = v0 * w0 + v1 * w1
    loglik = -0.5 * d2 - 0.5 * (math.log(det_n) + 2.0 * math.log(sc)) - LOG_2PI
    if not d2 <= gate:
        return loglik
    poses[v, n, 0] += h00 * w0 + h01 * w1
    poses[v, n, 1] += h10 * w0 + h11 * w1
    poses[v, n, 2] = wrap(poses[v, n, 2] + h20 * w0 + h21 * w1)
    # K = P H_v^T L^-1; P <- P - K (P H_v^T)^T.
    k00, k01 = h00 * i00 + h01 * i01, h00 * i01 + h01 * i11
    k10, k11 = h10 * i00 + h11 * i01, h10 * i01 + h11 * i11
    k20, k21 = h20 * i00 + h21 * i01, h20 * i01 + h21 * i11
    cov[n, 0] = p00 - (k00 * h00 + k01 * h01)
    cov[n, 1] = p01 - (k00 * h10 + k01 * h11)
    cov[n, 2] = p02 - (k00 * h20 + k01 * h21)
    cov[n, 3] = p11 - (k10 * h10 + k11 * h11)
    cov[n, 4] = p12 - (k10 * h20 + k11 * h21)
    cov[n, 5] = p22 - (k20 * h20 + k21 * h21)
    return loglik


@njit(cache=True, inline="always")
def sample_proposal(poses, v, n, cov, noise):
    """Draw particle (v, n)'s pose from its proposal ``N(x_v, P_v)``: ``x = x_v + C e`` with the
    Cholesky factor ``C`` of ``P_v`` and the standard normals ``e = noise[3 n : 3 n + 3]`` (numpy's
    ``(N, 3)`` block).  A pivot below ``1e-15 tr P_v`` (a direction the proposal has no spread in,
    such as every direction after zero control steps) is taken as zero, so rounding never makes a
    factor out of noise.  The covariance is reset to zero: the pose is now a sample."""
    p00, p01, p02, p11, p12, p22 = cov[n, 0], cov[n, 1], cov[n, 2], cov[n, 3], cov[n, 4], cov[n, 5]
    tiny = 1e-15 * (abs(p00) + abs(p11) + abs(p22))
    c00 = math.sqrt(p00) if p00 > tiny else 0.0
    c10 = p01 / c00 if c00 > 0.0 else 0.0
    c20 = p02 / c00 if c00 > 0.0 else 0.0
    t11 = p11 - c10 * c10
    c11 = math.sqrt(t11) if t11 > tiny else 0.0
    c21 = (p12 - c20 * c10) / c11 if c11 > 0.0 else 0.0
    t22 = p22 - c20 * c20 - c21 * c21
    c22 = math.sqrt(t22) if t22 > tiny else 0.0
    e0, e1, e2 = noise[3 * n], noise[3 * n + 1], noise[3 * n + 2]
    poses[v, n, 0] += c00 * e0
    poses[v, n, 1] += c10 * e0 + c11 * e1
    poses[v, n, 2] = wrap(poses[v, n, 2] + c20 * e0 + c21 * e1 + c22 * e2)
    for i in range(6):
        cov[n, i] = 0.0


@njit(cache=True, inline="always")
def tentative(born, v, n, m, hits):
    """Whether entry m of particle (v, n) is still tentative: only with tentative landmarks
    (``hits = Settings.confirm_hits`` > 1; ``born`` is a placeholder otherwise), until confirmed."""
    return hits > 1 and born[v, n, m] >= 0


@njit(cache=True, inline="always")
def confirm_hit(born, seen, v, n, m, hits):
    """A tentative entry's detection is counted (in ``seen``, by the caller); it joins the map at
    ``seen >= hits``."""
    if seen[v, n, m] >= hits:
        born[v, n, m] = -1


@njit(cache=True)
def expire_tentative(ps, v, j, settings):
    """Drop row v's tentative entries that were started ``confirm_window`` observation steps ago
    (at step ``j - confirm_window + 1`` or before) and have not been confirmed; returns how many."""
    exists, born = ps.exists, ps.born
    N, M = exists.shape[1], exists.shape[2]
    last = j - settings.confirm_window + 1
    dropped = 0
    for n in range(N):
        for m in range(M):
            if exists[v, n, m] and 0 <= born[v, n, m] <= last:
                exists[v, n, m] = False
                born[v, n, m] = -1
                dropped += 1
    return dropped


# --------------------------------------------------------------------------- the expected set


@njit(cache=True)
def expect_row(ps, v, settings, scratch):
    """Expected set of row ``v`` from its map before the update, tested exactly only on candidates.

    A slot m is a candidate when ``|anchor_m - centre| - spread_m - radius <= max_range``
    (``centre`` the particles' mean position, ``radius`` their largest distance from it): by the
    triangle inequality no particle can expect any other.  Writes ``cand[m]``, the candidates in
    increasing order into ``slots`` and, for them, ``expect[n, m]`` (the other entries are never
    read); ``trig`` (N, 2) gets each particle's heading cosine and sine.

    Tentative entries (:func:`tentative`) are never expected.

    Returns
    -------
    (int, int)
        The expected entries, and the map entries tested exactly.
    """
    poses, means, exists, anchor, spread, born = ps.poses, ps.means, ps.exists, ps.anchor, ps.spread, ps.born
    expect, cand, trig, slots = scratch.expect, scratch.cand, scratch.trig, scratch.slots
    hits = settings.confirm_hits
    N, M = exists.shape[1], exists.shape[2]
    max_range, cos_fov, half_disc = settings.max_range, settings.cos_fov, settings.half_disc
    sector, min_range, bearing_min, bearing_max = settings.sector, settings.min_range, settings.bearing_min, \
        settings.bearing_max
    for n in range(N):
        trig[n, 0] = math.cos(poses[v, n, 2])
        trig[n, 1] = math.sin(poses[v, n, 2])
    cx, cy = poses[v, 0, 0], poses[v, 0, 1]
    for n in range(1, N):
        cx += poses[v, n, 0]
        cy += poses[v, n, 1]
    cx /= N
    cy /= N
    r2 = 0.0
    for n in range(N):
        ex, ey = poses[v, n, 0] - cx, poses[v, n, 1] - cy
        r2 = max(r2, ex * ex + ey * ey)
    radius = math.sqrt(r2)
    n_cand = 0
    expected = 0
    checks = 0
    for m in range(M):
        gx, gy = anchor[v, m, 0] - cx, anchor[v, m, 1] - cy
        cand[m] = math.sqrt(gx * gx + gy * gy) - spread[v, m] - radius <= max_range
        if not cand[m]:
            continue
        slots[n_cand] = m
        n_cand += 1
        for n in range(N):
            seen = False
            # A tentative entry is not in the map yet: nothing expects it.
            if exists[v, n, m] and not tentative(born, v, n, m, hits):
                checks += 1
                if sector:
                    seen = in_sector(means[v, n, m, 0] - poses[v, n, 0], means[v, n, m, 1] - poses[v, n, 1],
                                     trig[n, 0], trig[n, 1], min_range, max_range, bearing_min, bearing_max)
                else:
                    seen = in_view(means[v, n, m, 0] - poses[v, n, 0], means[v, n, m, 1] - poses[v, n, 1],
                                   trig[n, 0], trig[n, 1], max_range, cos_fov, half_disc)
            expect[n, m] = seen
            expected += seen
    return expected, checks


# --------------------------------------------------------------------------- the EKF of one landmark


@njit(cache=True, inline="always")
def landmark_geometry(poses, means, covs, v, n, m, R):
    """The observation geometry of slot m for particle (v, n), shared by the update and the
    association: the offset ``(dx, dy)``, the range ``r``, the Jacobian ``H = [[a, b], [c, d]]``
    (``sensor.jacobian_landmark``), ``H P`` and ``S = H P H^T + R`` (its three entries), each in
    the numpy filter's order of operations.

    Returns ``dx, dy, r, a, b, c, d, hp00, hp01, hp10, hp11, s00, s01, s11``.
    """
    ddx = means[v, n, m, 0] - poses[v, n, 0]
    ddy = means[v, n, m, 1] - poses[v, n, 1]
    q = ddx * ddx + ddy * ddy
    r = math.sqrt(q)
    a, bb, c, d = ddx / r, ddy / r, -ddy / q, ddx / q
    p, s, t = covs[v, n, m, 0, 0], covs[v, n, m, 0, 1], covs[v, n, m, 1, 1]
    hp00, hp01 = a * p + bb * s, a * s + bb * t
    hp10, hp11 = c * p + d * s, c * s + d * t
    s00 = hp00 * a + hp01 * bb + R[0, 0]
    s01 = hp00 * c + hp01 * d
    s11 = hp10 * c + hp11 * d + R[1, 1]
    return ddx, ddy, r, a, bb, c, d, hp00, hp01, hp10, hp11, s00, s01, s11


@njit(cache=True, inline="always")
def ekf_update(poses, means, covs, v, n, m, zr, zb, R):
    """EKF update of slot m of particle (v, n), the pose taken as exact; returns the log likelihood
    of the innovation.

    With ``H = dh/dm`` at the prior mean, ``v = z - h(x, m)`` (bearing wrapped) and
    ``S = H P H^T + R``::

        log l = -1/2 v^T S^-1 v - 1/2 log det S - log 2 pi
        m'    = m + P H^T S^-1 v
        P'    = (P^-1 + H^T R^-1 H)^-1

    The information form keeps P' symmetric and positive-definite even for a prior inflated far
    above R (the ellipse policy).  ``log det S`` is taken of the scaled determinant, ``log det_n +
    2 log c`` (:func:`inverse_symmetric`).
    """
    ddx, ddy, r, a, bb, c, d, hp00, hp01, hp10, hp11, s00, s01, s11 = landmark_geometry(poses, means, covs, v, n, m, R)
    i00, i01, i11, det_n, sc = inverse_symmetric(s00, s01, s11)
    bearing = math.atan2(ddy, ddx)
    logdet_s = math.log(det_n) + 2.0 * math.log(sc)
    return ekf_apply(poses, means, covs, v, n, m, zr, zb, bearing, logdet_s, R, r, a, bb, c, d, hp00, hp01, hp10,
                     hp11, i00, i01, i11)


@njit(cache=True, inline="always")
def ekf_apply(poses, means, covs, v, n, m, zr, zb, bearing, logdet_s, R, r, a, bb, c, d, hp00, hp01, hp10, hp11,
              i00, i01, i11):
    """:func:`ekf_update` given the prior's geometry (:func:`landmark_geometry`): the range r, the
    Jacobian ``[[a, b], [c, d]]``, ``H P``, the bearing ``atan2(dy, dx)``, ``log det S`` and
    ``S^-1 = [[i00, i01], [i01, i11]]`` (for association, which has them already)."""
    r0, r1 = R[0, 0], R[1, 1]
    p, s, t = covs[v, n, m, 0, 0], covs[v, n, m, 0, 1], covs[v, n, m, 1, 1]
    v0 = zr - r
    v1 = wrap(zb - (bearing - poses[v, n, 2]))
    w0 = i00 * v0 + i01 * v1
    w1 = i01 * v0 + i11 * v1
    loglik = -0.5 * (v0 * w0 + v1 * w1) - 0.5 * logdet_s - LOG_2PI
    means[v, n, m, 0] = means[v, n, m, 0] + hp00 * w0 + hp10 * w1
    means[v, n, m, 1] = means[v, n, m, 1] + hp01 * w0 + hp11 * w1
    q00, q01, q11, _, _ = inverse_symmetric(p, s, t)
    j00 = q00 + a * a / r0 + c * c / r1
    j01 = q01 + a * bb / r0 + c * d / r1
    j11 = q11 + bb * bb / r0 + d * d / r1
    n00, n01, n11, _, _ = inverse_symmetric(j00, j01, j11)
    covs[v, n, m, 0, 0] = n00
    covs[v, n, m, 0, 1] = n01
    covs[v, n, m, 1, 0] = n01
    covs[v, n, m, 1, 1] = n11
    return loglik


@njit(cache=True, inline="always")
def initialise_landmark(poses, means, covs, v, n, m, zr, zb, R):
    """New landmark in slot m of particle (v, n): inverse-model mean and covariance ``G R G^T``.

    With ``a = phi + bearing`` and ``G = [[cos a, -r sin a], [sin a, r cos a]]`` and diagonal R,
    ``G R G^T = [[c^2 r0 + s^2 r1', c s (r0 - r1')], [., s^2 r0 + c^2 r1']]`` with ``r1' = R11 r^2``.
    """
    a = poses[v, n, 2] + zb
    c, s = math.cos(a), math.sin(a)
    r0, r1 = R[0, 0], R[1, 1] * zr * zr
    means[v, n, m, 0] = poses[v, n, 0] + zr * c
    means[v, n, m, 1] = poses[v, n, 1] + zr * s
    cc, ss = c * c, s * s
    off = c * s * (r0 - r1)
    covs[v, n, m, 0, 0] = cc * r0 + ss * r1
    covs[v, n, m, 0, 1] = off
    covs[v, n, m, 1, 0] = off
    covs[v, n, m, 1, 1] = ss * r0 + cc * r1


@njit(cache=True, inline="always")
def widen_bound(means, anchor, spread, v, n, m):
    """Widen the candidate bound of slot m of row v to cover particle n's mean (anchored there the
    first time)."""
    if spread[v, m] == -np.inf:
        anchor[v, m, 0] = means[v, n, m, 0]
        anchor[v, m, 1] = means[v, n, m, 1]
    ex = means[v, n, m, 0] - anchor[v, m, 0]
    ey = means[v, n, m, 1] - anchor[v, m, 1]
    spread[v, m] = max(spread[v, m], math.sqrt(ex * ex + ey * ey))


# --------------------------------------------------------------------------- the policies


@njit(cache=True, inline="always")
def on_observe(kind, par, logodds, v, n, m):
    """Policy update of an entry the particle holds and observed now (``seen`` is counted for every
    policy).  ``existence``: ``l <- min(l + hit, clamp)``, clamped so that a long-seen landmark can
    still be deleted."""
    if kind == EXISTENCE:
        logodds[v, n, m] = min(logodds[v, n, m] + par[EXISTENCE_HIT], par[EXISTENCE_CLAMP])


@njit(cache=True, inline="always")
def on_create(kind, par, logodds, v, n, m):
    """Policy state of an entry created now: ``existence`` starts at ``l = initial``."""
    if kind == EXISTENCE:
        logodds[v, n, m] = par[EXISTENCE_INITIAL]


@njit(cache=True, inline="always")
def on_miss(kind, par, virtual, covs, seen, missed, streak, logodds, v, n, m):
    """Negative-information policy for the miss of slot m of particle (v, n) (already counted in
    ``missed`` and ``streak``); returns whether to prune it (:mod:`fastslam_lite.slam.policies`).

    ``counter``: prune when ``seen / missed < threshold``.  ``ellipse``: multiply P by the factor
    and prune when ``P00 P11 > threshold``; the prune-only ablation (``inflates`` 0) leaves P alone
    and bounds ``P00 P11 factor^(2 streak)``, ``virtual[k] = factor^(2k)``.  ``existence``:
    ``l <- l + miss`` (the log-likelihood ratio of a miss), prune when ``l < prune``.
    """
    if kind == COUNTER:
        return seen[v, n, m] / missed[v, n, m] < par[COUNTER_THRESHOLD]
    if kind == ELLIPSE:
        if par[ELLIPSE_INFLATES] == 0.0:
            return covs[v, n, m, 0, 0] * covs[v, n, m, 1, 1] * virtual[streak[v, n, m]] > par[ELLIPSE_THRESHOLD]
        f = par[ELLIPSE_FACTOR]
        if f != 1.0:
            covs[v, n, m, 0, 0] *= f
            covs[v, n, m, 0, 1] *= f
            covs[v, n, m, 1, 0] *= f
            covs[v, n, m, 1, 1] *= f
        return covs[v, n, m, 0, 0] * covs[v, n, m, 1, 1] > par[ELLIPSE_THRESHOLD]
    if kind == EXISTENCE:
        logodds[v, n, m] += par[EXISTENCE_MISS]
        return logodds[v, n, m] < par[EXISTENCE_PRUNE]
    return False


@njit(cache=True, inline="always")
def miss(kind, par, virtual, covs, exists, seen, missed, streak, logodds, v, n, m):
    """Count the miss of slot m of particle (v, n) and apply the row's policy; a prune removes the
    entry.  Returns the entry's misses in a row when pruned, else 0."""
    missed[v, n, m] += 1
    streak[v, n, m] += 1
    if on_miss(kind, par, virtual, covs, seen, missed, streak, logodds, v, n, m):
        exists[v, n, m] = False
        return streak[v, n, m]
    return 0


# --------------------------------------------------------------------------- known association


@njit(cache=True)
def update_known(ps, policies, v, inputs, j, settings, scratch, rec):
    """Known association for row v at step j: each detected id is weighted by its innovation
    likelihood (``logw += log l``) and EKF-updated where a particle holds it, started there otherwise
    (``seen = 1``, ``missed = 0``, weight factor ``log p0``, none for the thesis's p0 = 1), and its
    candidate bound widened; then every expected but undetected entry is missed.  A row that weighs
    what it did not see also takes :func:`log_detection` of each updated and each missed entry.
    Particle by particle (each particle's ids in increasing order, as the weights' sums need), so
    that each map is read in order.

    FastSLAM 2.0 (``settings.proposal``): first the detected entries of the map refine the
    particle's proposal one after another (:func:`refine_proposal`, whose likelihoods are its
    weight instead of the innovations'), the pose is drawn from it (:func:`sample_proposal`, the
    normals in ``scratch.noise``), and the updates and new landmarks then start from that pose.
    Tentative landmarks (``settings.confirm_hits`` > 1): a new entry is tentative; a detection of a
    tentative entry updates it and weighs ``log p0``, as a new landmark's does, instead of its
    likelihood and detection term, and the entry joins the map at its ``confirm_hits``-th detection."""
    poses, logw, means, covs, exists = ps.poses, ps.logw, ps.means, ps.covs, ps.exists
    seen, missed, streak, logodds, anchor, spread = ps.seen, ps.missed, ps.streak, ps.logodds, ps.anchor, ps.spread
    born, hits, fastslam2 = ps.born, settings.confirm_hits, settings.proposal == FASTSLAM2
    proposal_cov, noise = scratch.proposal_cov, scratch.noise
    kind, par, virtual, log_new = policies.kind[v], policies.par[v], policies.virtual[v], policies.log_new[v]
    weigh, presence = policies.weigh[v], policies.presence[v]
    z, detected, R = inputs.z, inputs.detected, settings.R
    cand, expect, slots, ids, pruned_ids = scratch.cand, scratch.expect, scratch.slots, scratch.obs, rec.pruned_ids
    trig = scratch.trig
    N, M = exists.shape[1], exists.shape[2]
    n_ids = detected.shape[2]
    n_det = 0
    for m in range(min(M, n_ids)):
        if detected[j, v, m]:
            ids[n_det] = m
            n_det += 1
    updates = 0
    for n in range(N):
        if fastslam2:
            for k in range(n_det):
                m = ids[k]
                if exists[v, n, m] and not tentative(born, v, n, m, hits):
                    logw[v, n] += refine_proposal(poses, means, covs, v, n, m, z[j, m, 0], z[j, m, 1], R,
                                                  proposal_cov, settings.gate)
            sample_proposal(poses, v, n, proposal_cov, noise)
            trig[n, 0], trig[n, 1] = math.cos(poses[v, n, 2]), math.sin(poses[v, n, 2])
        for k in range(n_det):
            m = ids[k]
            zr, zb = z[j, m, 0], z[j, m, 1]
            if exists[v, n, m]:
                if tentative(born, v, n, m, hits):
                    ekf_update(poses, means, covs, v, n, m, zr, zb, R)
                    if log_new != 0.0:
                        logw[v, n] += log_new
                    seen[v, n, m] += 1
                    confirm_hit(born, seen, v, n, m, hits)
                else:
                    term = log_detection(True, poses, means, logodds, trig, kind, presence, v, n, m, settings) \
                        if weigh else 0.0
                    loglik = ekf_update(poses, means, covs, v, n, m, zr, zb, R)
                    if not fastslam2:
                        logw[v, n] += loglik
                    if weigh:
                        logw[v, n] += term
                    seen[v, n, m] += 1
                on_observe(kind, par, logodds, v, n, m)
                updates += 1
            else:
                initialise_landmark(poses, means, covs, v, n, m, zr, zb, R)
                if log_new != 0.0:
                    logw[v, n] += log_new
                seen[v, n, m] = 1
                missed[v, n, m] = 0
                exists[v, n, m] = True
                if hits > 1:
                    born[v, n, m] = j
                on_create(kind, par, logodds, v, n, m)
            streak[v, n, m] = 0
    for k in range(n_det):
        m = ids[k]
        if spread[v, m] == -np.inf:
            anchor[v, m, 0] = means[v, 0, m, 0]
            anchor[v, m, 1] = means[v, 0, m, 1]
        far = -np.inf
        for n in range(N):
            ex = means[v, n, m, 0] - anchor[v, m, 0]
            ey = means[v, n, m, 1] - anchor[v, m, 1]
            far = max(far, math.sqrt(ex * ex + ey * ey))
        spread[v, m] = max(spread[v, m], far)
    true_detections = 0
    for m in range(min(settings.n_true, n_ids)):
        true_detections += detected[j, v, m]
    # Misses: the candidates (expect_row's ``slots``) expected and not detected.
    n_cand = 0
    for m in range(M):
        n_cand += cand[m]
    n_missed, n_pruned, pruned_streak = 0, 0, 0
    for n in range(N):
        for c in range(n_cand):
            m = slots[c]
            if m >= n_ids or detected[j, v, m] or not expect[n, m]:
                continue
            n_missed += 1
            if weigh:
                logw[v, n] += log_detection(False, poses, means, logodds, trig, kind, presence, v, n, m, settings)
            k = miss(kind, par, virtual, covs, exists, seen, missed, streak, logodds, v, n, m)
            if k:
                n_pruned += 1
                pruned_streak += k
                pruned_ids[v, m] += 1
    rec.updates[j, v] = updates
    rec.associations[j, v] = N * true_detections
    rec.associations_correct[j, v] = N * true_detections  # known association: by definition
    rec.missed[j, v] = n_missed
    rec.pruned[j, v] = n_pruned
    rec.pruned_streak[j, v] = pruned_streak


# --------------------------------------------------------------------------- unknown association
#
# The steps of one particle's scan (place_detections .. apply_associations) are inlined into
# associate_scan, their only caller, which takes every array out of the named tuples once: the
# steps name the arrays they read and write, and a particle's step costs no reference counting.


@njit(cache=True, inline="always")
def sighting_distance(poses, sighting, v, n, m, zr, zb, R, pose_cov, q_xy, q_h, gate):
    """Squared Mahalanobis distance of observation ``(zr, zb)`` from slot m's last sighting, or
    ``inf`` beyond ``gate``.

    The sighting ``sighting[v, n, m, 1:]`` is where particle (v, n) placed the detection it last
    associated with the entry.  Seen from the particle's pose now, the next detection of the same
    landmark differs from it by two sensor noises and by the pose drift since (the cloud's
    covariance ``pose_cov`` and the drift ``q_xy, q_h`` since the sighting), so the covariance is
    ``2 R + H_x Sigma H_x^T`` with ``H_x`` at the sighting (:func:`pose_terms`); the range alone is
    tested first.
    """
    ddx = sighting[v, n, m, 1] - poses[v, n, 0]
    ddy = sighting[v, n, m, 2] - poses[v, n, 1]
    q = ddx * ddx + ddy * ddy
    r = math.sqrt(q)
    g00, g01, g11 = pose_terms(ddx / r, ddy / r, -ddy / q, ddx / q, pose_cov, q_xy, q_h)
    g00 += 2.0 * R[0, 0]
    g11 += 2.0 * R[1, 1]
    v0 = zr - r
    if v0 * v0 > gate * g00:
        return np.inf
    v1 = wrap(zb - (math.atan2(ddy, ddx) - poses[v, n, 2]))
    j00, j01, j11, _, _ = inverse_symmetric(g00, g01, g11)
    d2 = v0 * (j00 * v0 + j01 * v1) + v1 * (j01 * v0 + j11 * v1)
    return d2 if d2 <= gate else np.inf


@njit(cache=True)
def pose_covariance(poses, v, trig, out):
    """Covariance (3, 3) of row v's particle poses, every particle counted alike, about their mean
    with the heading's deviations wrapped around the circular mean (from the headings' cosines and
    sines ``trig`` (N, 2)).

    Unweighted, because in lap 1 the weights are never reset and the weighted cloud collapses onto
    one particle, while the spread of the poses is what the gate must allow for.
    """
    N = poses.shape[1]
    w = 1.0 / N
    mx, my, sn, cs = 0.0, 0.0, 0.0, 0.0
    for n in range(N):
        mx += w * poses[v, n, 0]
        my += w * poses[v, n, 1]
        sn += w * trig[n, 1]
        cs += w * trig[n, 0]
    mh = math.atan2(sn, cs)
    out[:, :] = 0.0
    for n in range(N):
        e = (poses[v, n, 0] - mx, poses[v, n, 1] - my, wrap(poses[v, n, 2] - mh))
        for i in range(3):
            for k in range(3):
                out[i, k] += w * e[i] * e[k]


@njit(cache=True, inline="always")
def place_sighting(poses, sighting, v, n, m, zr, zb, travelled):
    """Record where particle (v, n) places detection ``(zr, zb)`` of slot m, and when
    (``sighting[v, n, m] = (travelled, x, y)``)."""
    a = poses[v, n, 2] + zb
    sighting[v, n, m, 0] = travelled
    sighting[v, n, m, 1] = poses[v, n, 0] + zr * math.cos(a)
    sighting[v, n, m, 2] = poses[v, n, 1] + zr * math.sin(a)


@njit(cache=True, inline="always")
def place_detections(poses, v, n, zj, obs, n_obs, cos_zb, sin_zb, at_x, at_y):
    """Where particle (v, n) places each detection ``zj[obs[o]]``, ``(at_x[o], at_y[o])``, from its
    heading's and the detection bearing's cosines and sines (no atan2)."""
    cos_h, sin_h = math.cos(poses[v, n, 2]), math.sin(poses[v, n, 2])
    for o in range(n_obs):
        zr = zj[obs[o], 0]
        at_x[o] = poses[v, n, 0] + zr * (cos_h * cos_zb[o] - sin_h * sin_zb[o])
        at_y[o] = poses[v, n, 1] + zr * (sin_h * cos_zb[o] + cos_h * sin_zb[o])


@njit(cache=True, inline="always")
def near_entries(poses, means, covs, exists, last_seen, v, n, zj, obs, n_obs, slots, n_cand, at_x, at_y, geo, near,
                 opened, pose_cov, settings, travelled):
    """The candidate entries of particle (v, n) that some detection can reach: the range and the
    distance to where the particle places the detection against upper bounds of the gate
    covariance (:func:`gate_bounds`, :func:`near_detection`), tests that every pair in the gate
    passes.  Their geometry goes into ``scratch.geo`` (columns ``GEO_R`` .. ``GEO_X11``), their
    candidate index into ``scratch.near``; returns how many."""
    R, drift = settings.R, settings.drift
    loose = 2.0 * settings.gate
    pose_skew = math.sqrt(pose_cov[0, 2] * pose_cov[0, 2] + pose_cov[1, 2] * pose_cov[1, 2])
    n_near = 0
    for c in range(n_cand):
        m = slots[c]
        if not exists[v, n, m]:
            continue
        q_xy, q_h = drift_covariance(travelled - last_seen[v, n, m], drift)
        ex, ey = means[v, n, m, 0] - poses[v, n, 0], means[v, n, m, 1] - poses[v, n, 1]
        r = math.sqrt(ex * ex + ey * ey)
        bound_rr, bound_bb = gate_bounds(covs[v, n, m, 0, 0] + covs[v, n, m, 1, 1], r, pose_cov, pose_skew,
                                         q_xy, q_h, R)
        within = False
        for o in range(n_obs):
            v0 = zj[obs[o], 0] - r
            within = within or (v0 * v0 <= loose * bound_rr * (1.0 + 1e-9) and near_detection(
                zj[obs[o], 0], r, at_x[o] - means[v, n, m, 0], at_y[o] - means[v, n, m, 1], bound_rr, bound_bb,
                loose))
        if not within:
            continue
        g = geo[n_near]
        (_, _, g[GEO_R], g[GEO_A], g[GEO_B], g[GEO_C], g[GEO_D], g[GEO_HP00], g[GEO_HP01], g[GEO_HP10],
         g[GEO_HP11], g[GEO_S00], g[GEO_S01], g[GEO_S11]) = landmark_geometry(poses, means, covs, v, n, m, R)
        g[GEO_X00], g[GEO_X01], g[GEO_X11] = pose_terms(g[GEO_A], g[GEO_B], g[GEO_C], g[GEO_D], pose_cov, q_xy, q_h)
        opened[n_near] = False
        near[n_near] = c
        n_near += 1
    return n_near


@njit(cache=True, inline="always")
def gate_pairs(poses, means, sighting, v, n, zj, obs, n_obs, slots, near, n_near, at_x, at_y, geo, opened, pose_cov,
               pair_ok, pair_d2, pair_ll, taken_obs, settings, travelled):
    """Which (detection, near entry) pairs of particle (v, n) are in the gate, and their likelihood.

    A pair is in the gate when its innovation passes ``v^T (S + H_x Sigma H_x^T)^-1 v <= gate``
    (``Sigma`` the cloud's pose covariance plus the drift since the particle last saw the landmark
    where its own ``S`` expected it), or passes that test at twice the gate and lies within the gate
    of the entry's last sighting (:func:`sighting_distance`).  An entry's bearing, inverses and
    ``log det S`` are computed once, when its first pair reaches that far (*opened*).  Writes
    ``pair_ok``, ``pair_d2`` (``v^T S^-1 v``) and ``pair_ll`` (the particle's own likelihood,
    ``S`` alone) and sets every ``taken_obs`` to -1.
    """
    R, gate, drift = settings.R, settings.gate, settings.drift
    loose = 2.0 * gate
    for o in range(n_obs):
        taken_obs[o] = -1
        zr, zb = zj[obs[o], 0], zj[obs[o], 1]
        for k in range(n_near):
            pair_ok[o, k] = False
            g = geo[k]
            v0 = zr - g[GEO_R]
            m = slots[near[k]]
            if v0 * v0 > loose * (g[GEO_S00] + g[GEO_X00]) or not near_detection(
                    zr, g[GEO_R], at_x[o] - means[v, n, m, 0], at_y[o] - means[v, n, m, 1],
                    g[GEO_S00] + g[GEO_X00], g[GEO_S11] + g[GEO_X11], loose):
                continue
            if not opened[k]:
                g[GEO_BEARING] = math.atan2(means[v, n, m, 1] - poses[v, n, 1], means[v, n, m, 0] - poses[v, n, 0])
                g[GEO_G00], g[GEO_G01], g[GEO_G11], _, _ = inverse_symmetric(
                    g[GEO_S00] + g[GEO_X00], g[GEO_S01] + g[GEO_X01], g[GEO_S11] + g[GEO_X11])
                g[GEO_I00], g[GEO_I01], g[GEO_I11], det_n, sc = inverse_symmetric(g[GEO_S00], g[GEO_S01], g[GEO_S11])
                g[GEO_LOGDET] = math.log(det_n) + 2.0 * math.log(sc)
                opened[k] = True
            v1 = wrap(zb - (g[GEO_BEARING] - poses[v, n, 2]))
            d2_gate = v0 * (g[GEO_G00] * v0 + g[GEO_G01] * v1) + v1 * (g[GEO_G01] * v0 + g[GEO_G11] * v1)
            if not d2_gate <= loose:
                continue
            if d2_gate > gate:
                q_xy, q_h = drift_covariance(travelled - sighting[v, n, m, 0], drift)
                if not sighting_distance(poses, sighting, v, n, m, zr, zb, R, pose_cov, q_xy, q_h, gate) <= gate:
                    continue
            d2 = v0 * (g[GEO_I00] * v0 + g[GEO_I01] * v1) + v1 * (g[GEO_I01] * v0 + g[GEO_I11] * v1)
            pair_ok[o, k] = True
            pair_d2[o, k] = d2
            pair_ll[o, k] = -0.5 * d2 - 0.5 * g[GEO_LOGDET] - LOG_2PI


@njit(cache=True, inline="always")
def assign_greedy(n_obs, n_near, n_cand, slots, near, slot_used, taken_obs, taken_k, pair_ok, pair_ll):
    """Pairs taken greedily by likelihood over the gated ones, each entry and each detection at most
    once: ``taken_obs[o]`` the slot given to detection o (-1 none), ``taken_k[o]`` its near entry,
    ``slot_used[m]`` the slots taken."""
    for c in range(n_cand):
        slot_used[slots[c]] = False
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


@njit(cache=True, inline="always")
def apply_associations(poses, logw, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting,
                       anchor, spread, born, policies, trig, v, n, j, inputs, obs, n_obs, slots, n_cand, geo,
                       taken_obs, taken_k, pair_d2, settings):
    """Particle (v, n) takes its scan: an associated entry is weighted by its likelihood and
    EKF-updated (its last consistent sighting renewed when ``v^T S^-1 v <= gate``); a detection left
    over starts a landmark in the first free slot, with the weight factor ``log p0``; a row that
    weighs what it did not see also takes :func:`log_detection` of each associated entry.  For evaluation
    only, an entry keeps the true id of the detection that created it (``origin``, -1 for a false
    detection), and a true landmark's detection is *correct* when it goes to the entry its landmark
    created, or starts one when no candidate entry of that landmark existed.  A full map drops the
    new landmark (an overflow).  FastSLAM 2.0 has sampled the pose after the association: its
    updates start from that pose (their geometry computed again) and its weight has the proposal's
    likelihoods instead of theirs.  A tentative entry (:func:`tentative`) is updated and weighs
    ``log p0``, as in :func:`update_known`; a new entry is tentative (its ``born`` the step ``j``)
    when there are tentative landmarks.  Returns ``(updates, correct, overflow)``."""
    M = exists.shape[2]
    R, n_true = settings.R, settings.n_true
    hits, fastslam2 = settings.confirm_hits, settings.proposal == FASTSLAM2
    kind, par, log_new = policies.kind[v], policies.par[v], policies.log_new[v]
    weigh, presence = policies.weigh[v], policies.presence[v]
    # Taken from ``inputs`` here: CPython passes a call of more than 30 arguments as ``*args``,
    # which numba cannot inline.
    zj, travelled = inputs.z[j], inputs.travelled[j]
    updates, correct, overflow = 0, 0, 0
    for o in range(n_obs):
        s = obs[o]
        zr, zb = zj[s, 0], zj[s, 1]
        m = taken_obs[o]
        if m >= 0:
            k = taken_k[o]
            g = geo[k]
            is_tentative = tentative(born, v, n, m, hits)
            term = log_detection(True, poses, means, logodds, trig, kind, presence, v, n, m, settings) \
                if weigh and not is_tentative else 0.0
            if fastslam2:
                loglik = ekf_update(poses, means, covs, v, n, m, zr, zb, R)
            else:
                loglik = ekf_apply(poses, means, covs, v, n, m, zr, zb, g[GEO_BEARING], g[GEO_LOGDET], R, g[GEO_R],
                                   g[GEO_A], g[GEO_B], g[GEO_C], g[GEO_D], g[GEO_HP00], g[GEO_HP01], g[GEO_HP10],
                                   g[GEO_HP11], g[GEO_I00], g[GEO_I01], g[GEO_I11])
            if is_tentative:
                logw[v, n] += log_new
            else:
                if not fastslam2:
                    logw[v, n] += loglik
                if weigh:
                    logw[v, n] += term
            seen[v, n, m] += 1
            if is_tentative:
                confirm_hit(born, seen, v, n, m, hits)
            streak[v, n, m] = 0
            if pair_d2[o, k] <= settings.gate:
                last_seen[v, n, m] = travelled
            place_sighting(poses, sighting, v, n, m, zr, zb, travelled)
            on_observe(kind, par, logodds, v, n, m)
            widen_bound(means, anchor, spread, v, n, m)
            updates += 1
            if s < n_true and origin[v, n, m] == s:
                correct += 1
            continue
        own = -1  # a candidate entry created by this detection's landmark, if any
        if s < n_true:
            for c in range(n_cand):
                if exists[v, n, slots[c]] and origin[v, n, slots[c]] == s:
                    own = slots[c]
                    break
        free = -1
        for mm in range(M):
            if not exists[v, n, mm]:
                free = mm
                break
        if free < 0:
            overflow += 1
            continue
        initialise_landmark(poses, means, covs, v, n, free, zr, zb, R)
        logw[v, n] += log_new
        seen[v, n, free] = 1
        missed[v, n, free] = 0
        streak[v, n, free] = 0
        exists[v, n, free] = True
        if hits > 1:
            born[v, n, free] = j
        origin[v, n, free] = s if s < n_true else -1
        last_seen[v, n, free] = travelled
        place_sighting(poses, sighting, v, n, free, zr, zb, travelled)
        on_create(kind, par, logodds, v, n, free)
        widen_bound(means, anchor, spread, v, n, free)
        if s < n_true and own < 0:
            correct += 1
    return updates, correct, overflow


@njit(cache=True)
def associate_row(ps, policies, v, inputs, j, settings, scratch, rec):
    """Unknown data association for row v at step j: the cloud's pose covariance (the gate allows
    for it, :func:`pose_covariance`; with FastSLAM 2.0 plus the particles' mean proposal covariance,
    the spread the noiseless prediction has not drawn yet), then :func:`associate_scan`."""
    pose_covariance(ps.poses, v, scratch.trig, scratch.pose_cov)
    if settings.proposal == FASTSLAM2:
        add_mean_proposal(scratch.proposal_cov, scratch.pose_cov)
    associate_scan(ps, policies, v, inputs, j, settings, scratch, rec)


@njit(cache=True)
def add_mean_proposal(proposal_cov, pose_cov):
    """``pose_cov += mean_n P_v[n]`` ((3, 3), from the (N, 6) upper triangles)."""
    N = proposal_cov.shape[0]
    index = ((0, 1, 2), (1, 3, 4), (2, 4, 5))
    for i in range(3):
        for k in range(3):
            total = 0.0
            for n in range(N):
                total += proposal_cov[n, index[i][k]]
            pose_cov[i, k] += total / N


@njit(cache=True)
def associate_scan(ps, policies, v, inputs, j, settings, scratch, rec):
    """Unknown data association for row v at step j, the cloud's pose covariance in
    ``scratch.pose_cov``: per particle maximum likelihood with a chi^2 gate (Montemerlo & Thrun
    2003), then the misses.

    For each particle: place the detections (:func:`place_detections`), find the entries some
    detection can reach (:func:`near_entries`), gate and weigh the pairs (:func:`gate_pairs`), take
    them greedily (:func:`assign_greedy`), with FastSLAM 2.0 refine the proposal with the map
    entries taken and draw the pose from it (:func:`refine_proposal`, :func:`sample_proposal`: the
    association is decided at the predicted pose), update and start entries
    (:func:`apply_associations`); then every candidate entry expected before the update and left
    without a detection is missed.

    FastSLAM 1.0 never corrects a particle's pose, so after a loop closes the whole cloud can sit off
    its old map by more than ``S`` allows, and the offset stays in every later innovation of those
    entries.  The drift since the last *consistent* sighting keeps their gates open for as long as
    that lasts, and the last sighting, which carries the same offset, predicts the next detection to
    within two sensor noises; the looser test on the mean keeps a sighting from following a landmark
    onto a neighbour's entry.
    """
    # Every array taken out of the named tuples once: the per-particle steps below are inlined.
    poses, logw, means, covs, exists = ps.poses, ps.logw, ps.means, ps.covs, ps.exists
    seen, missed, streak, logodds, origin = ps.seen, ps.missed, ps.streak, ps.logodds, ps.origin
    last_seen, sighting, anchor, spread = ps.last_seen, ps.sighting, ps.anchor, ps.spread
    kind, par, virtual = policies.kind[v], policies.par[v], policies.virtual[v]
    weigh, presence, trig = policies.weigh[v], policies.presence[v], scratch.trig
    obs, slots, cand, expect, slot_used = scratch.obs, scratch.slots, scratch.cand, scratch.expect, scratch.slot_used
    cos_zb, sin_zb, at_x, at_y, pose_cov = scratch.cos_zb, scratch.sin_zb, scratch.at_x, scratch.at_y, scratch.pose_cov
    geo, near, opened, taken_obs, taken_k = scratch.geo, scratch.near, scratch.opened, scratch.taken_obs, scratch.taken_k
    pair_ok, pair_d2, pair_ll, pruned_ids = scratch.pair_ok, scratch.pair_d2, scratch.pair_ll, rec.pruned_ids
    born, hits, fastslam2 = ps.born, settings.confirm_hits, settings.proposal == FASTSLAM2
    proposal_cov, noise, R = scratch.proposal_cov, scratch.noise, settings.R
    N, M = exists.shape[1], exists.shape[2]
    zj = inputs.z[j]
    travelled = inputs.travelled[j]
    n_obs = 0
    n_true_obs = 0
    for s in range(inputs.detected.shape[2]):
        if inputs.detected[j, v, s]:
            obs[n_obs] = s
            n_obs += 1
            n_true_obs += s < settings.n_true
    n_cand = 0
    for m in range(M):
        if cand[m]:
            slots[n_cand] = m
            n_cand += 1
    for o in range(n_obs):
        cos_zb[o] = math.cos(zj[obs[o], 1])
        sin_zb[o] = math.sin(zj[obs[o], 1])
    updates, correct, overflow = 0, 0, 0
    n_missed, n_pruned, pruned_streak = 0, 0, 0
    for n in range(N):
        place_detections(poses, v, n, zj, obs, n_obs, cos_zb, sin_zb, at_x, at_y)
        n_near = near_entries(poses, means, covs, exists, last_seen, v, n, zj, obs, n_obs, slots, n_cand, at_x, at_y,
                              geo, near, opened, pose_cov, settings, travelled)
        gate_pairs(poses, means, sighting, v, n, zj, obs, n_obs, slots, near, n_near, at_x, at_y, geo, opened, pose_cov,
                   pair_ok, pair_d2, pair_ll, taken_obs, settings, travelled)
        assign_greedy(n_obs, n_near, n_cand, slots, near, slot_used, taken_obs, taken_k, pair_ok, pair_ll)
        if fastslam2:  # the associated map entries refine the proposal, in the order of the detections
            for o in range(n_obs):
                m = taken_obs[o]
                if m >= 0 and not tentative(born, v, n, m, hits):
                    logw[v, n] += refine_proposal(poses, means, covs, v, n, m, zj[obs[o], 0], zj[obs[o], 1], R,
                                                  proposal_cov, settings.gate)
            sample_proposal(poses, v, n, proposal_cov, noise)
            trig[n, 0], trig[n, 1] = math.cos(poses[v, n, 2]), math.sin(poses[v, n, 2])
        u, right, f = apply_associations(poses, logw, means, covs, exists, seen, missed, streak, logodds, origin,
                                         last_seen, sighting, anchor, spread, born, policies, trig, v, n, j, inputs,
                                         obs, n_obs, slots, n_cand, geo, taken_obs, taken_k, pair_d2, settings)
        updates += u
        correct += right
        overflow += f
        # Misses: expected before the update (and so not just created) and left without a detection.
        for c in range(n_cand):
            m = slots[c]
            if slot_used[m] or not expect[n, m] or not exists[v, n, m]:
                continue
            n_missed += 1
            if weigh:
                logw[v, n] += log_detection(False, poses, means, logodds, trig, kind, presence, v, n, m, settings)
            o = origin[v, n, m]
            k = miss(kind, par, virtual, covs, exists, seen, missed, streak, logodds, v, n, m)
            if k:
                n_pruned += 1
                pruned_streak += k
                if 0 <= o < pruned_ids.shape[1]:
                    pruned_ids[v, o] += 1
    rec.observed[j, v] = n_obs
    rec.associations[j, v] = N * n_true_obs
    rec.updates[j, v] = updates
    rec.associations_correct[j, v] = correct
    rec.map_overflow[j, v] = overflow
    rec.missed[j, v] = n_missed
    rec.pruned[j, v] = n_pruned
    rec.pruned_streak[j, v] = pruned_streak


# --------------------------------------------------------------------------- weights and the estimate


@njit(cache=True, inline="always")
def log_normalise(logw, v, shifted, w):
    """Log-sum-exp normalisation of row v, ``logw <- logw - max - log sum exp(logw - max)``
    (subtracting the maximum first keeps full precision), and ``w = exp(logw)``; ``shifted`` is
    scratch of N doubles."""
    N = logw.shape[1]
    top = logw[v, 0]
    for n in range(1, N):
        top = max(top, logw[v, n])
    for n in range(N):
        shifted[n] = logw[v, n] - top
        w[n] = math.exp(shifted[n])
    log_sum = math.log(pairwise_sum(w, 0, N))
    for n in range(N):
        logw[v, n] = shifted[n] - log_sum
        w[n] = math.exp(logw[v, n])


@njit(cache=True)
def normalise_weights(logw, v, scratch):
    """:func:`log_normalise` of row v, with ``w = exp(logw)`` and ``w2 = exp(2 logw)`` into the
    scratch; returns ``Neff = 1 / sum w2``."""
    N = logw.shape[1]
    w2 = scratch.w2
    log_normalise(logw, v, scratch.shifted, scratch.w)
    for n in range(N):
        w2[n] = math.exp(2.0 * logw[v, n])
    return 1.0 / pairwise_sum(w2, 0, N)


@njit(cache=True, inline="always")
def weighted_pose(poses, v, w, trig, work):
    """The weighted mean pose of row v: ``sum_n w_n (x_n, y_n)`` in ``einsum``'s order (one term
    after the other) and the circular mean heading ``atan2(sum w sin phi, sum w cos phi)``, its sums
    in numpy's pairwise order; ``trig`` (N, 2) holds the headings' cosines and sines, ``work`` is
    scratch of N doubles.  Returns ``x, y, heading``."""
    N = poses.shape[1]
    for n in range(N):
        work[n] = w[n] * trig[n, 1]
    sin_sum = pairwise_sum(work, 0, N)
    for n in range(N):
        work[n] = w[n] * trig[n, 0]
    cos_sum = pairwise_sum(work, 0, N)
    mx, my = 0.0, 0.0
    for n in range(N):
        mx += w[n] * poses[v, n, 0]
        my += w[n] * poses[v, n, 1]
    return mx, my, math.atan2(sin_sum, cos_sum)


@njit(cache=True, inline="always")
def cloud_about(poses, v, w, mx, my, mh, out):
    """``out`` (9,) <- the weighted covariance of row v's poses about ``(mx, my, mh)``, row-major:
    ``sum_n w_n d_n d_n^T``, ``d_n = (x_n - mx, y_n - my, wrap(phi_n - mh))``, each entry in
    ``einsum("n,ni,nj->ij")``'s order (so not exactly symmetric)."""
    N = poses.shape[1]
    for i in range(9):
        out[i] = 0.0
    for n in range(N):
        d = (poses[v, n, 0] - mx, poses[v, n, 1] - my, wrap(poses[v, n, 2] - mh))
        for a in range(3):
            wd = w[n] * d[a]
            for b in range(3):  # einsum multiplies left to right: (w d_a) d_b
                out[3 * a + b] += wd * d[b]


@njit(cache=True)
def estimate(ps, v, j, settings, inputs, scratch, rec, snapshot):
    """The estimates of row v at step j from its normalised weights ``w``:

        best       argmax_n logw_n (the first on ties); its pose is the estimate (the thesis's)
        mean       sum_n w_n (x_n, y_n), heading atan2(sum w sin phi, sum w cos phi)
        cloud      sum_n w_n d_n d_n^T, d_n = (x_n - x, y_n - y, wrap(phi_n - phi)) about the mean
                   (all nine entries, each in einsum's order, which is not exactly symmetric)
        map_rmse   sqrt(sum_{m held} |mu_m - m_true|^2 / #held) of the best particle's entries of
                   true landmarks (NaN for an empty map or no truth)

    The means sum in ``einsum``'s order (one term after the other), the trigonometric sums in
    numpy's pairwise order, from ``scratch.trig``: the cosines and sines of the headings that
    :func:`expect_row` took after the prediction, and that FastSLAM 2.0's update took again for the
    poses it drew (FastSLAM 1.0's update never moves a pose).  With ``snapshot`` >= 0 the best
    particle's map is copied into that snapshot for the evaluation after the run.  Tentative entries
    are not in the map.
    """
    poses, logw, means, exists = ps.poses, ps.logw, ps.means, ps.exists
    N, M = exists.shape[1], exists.shape[2]
    w, work = scratch.w, scratch.work
    k = 0
    for n in range(1, N):
        if logw[v, n] > logw[v, k]:
            k = n
    rec.best[j, v] = k
    rec.x_est[j, v], rec.y_est[j, v], rec.heading_est[j, v] = poses[v, k, 0], poses[v, k, 1], poses[v, k, 2]
    # scratch.trig: the headings' cosines and sines, set for the poses of this step
    mx, my, mh = weighted_pose(poses, v, w, scratch.trig, work)
    rec.x_mean[j, v], rec.y_mean[j, v], rec.heading_mean[j, v] = mx, my, mh
    cloud_about(poses, v, w, mx, my, mh, rec.cloud[j, v])
    unknown = inputs.unknown[v]
    born, hits = ps.born, settings.confirm_hits
    if snapshot >= 0:
        for m in range(M):
            held = exists[v, k, m] and not tentative(born, v, k, m, hits)
            rec.snapshot_exists[snapshot, v, m] = held
            rec.snapshot_means[snapshot, v, m, 0] = means[v, k, m, 0] if held else 0.0
            rec.snapshot_means[snapshot, v, m, 1] = means[v, k, m, 1] if held else 0.0
            rec.snapshot_origin[snapshot, v, m] = (ps.origin[v, k, m] if unknown else
                                                   (m if m < settings.n_true else -1))
    if not settings.has_truth:
        rec.map_rmse[j, v] = np.nan
        return
    truth = inputs.truth[inputs.truth_index[j]]
    held = 0
    if unknown:  # entries against the landmark whose detection created them
        terms = 0
        for m in range(M):
            o = ps.origin[v, k, m]
            if exists[v, k, m] and o >= 0 and not tentative(born, v, k, m, hits):
                e0 = means[v, k, m, 0] - truth[o, 0]
                e1 = means[v, k, m, 1] - truth[o, 1]
                work[terms] = e0 * e0 + e1 * e1
                terms += 1
        held = terms
    else:
        terms = truth.shape[0]
        for m in range(terms):  # the true landmarks' ids; false detections' come after
            if exists[v, k, m] and not tentative(born, v, k, m, hits):
                e0 = means[v, k, m, 0] - truth[m, 0]
                e1 = means[v, k, m, 1] - truth[m, 1]
                work[m] = e0 * e0 + e1 * e1
                held += 1
            else:
                work[m] = 0.0
    rec.map_rmse[j, v] = math.sqrt(pairwise_sum(work, 0, terms) / max(held, 1)) if held else np.nan


# --------------------------------------------------------------------------- resampling


@njit(cache=True, inline="always")
def copy_particle(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting, born, b,
                  dst, src, used):
    """Particle ``src`` of row b, map included, overwrites particle ``dst``: ``means``, ``covs`` and
    ``sighting`` as the row's flat (N, 2 M), (N, 4 M), (N, 3 M) views, the rest as they are.

    Only the first ``used`` map slots are copied: no particle of the row holds an entry beyond
    them, and an empty slot is never read before a new entry initialises it.  Each particle's map is
    one contiguous block per array, which the flat views copy as block moves.
    """
    for i in range(3):
        poses[b, dst, i] = poses[b, src, i]
    for k in range(2 * used):
        means[dst, k] = means[src, k]
    for k in range(4 * used):
        covs[dst, k] = covs[src, k]
    # One loop per array: each is then a block move.
    for m in range(used):
        exists[b, dst, m] = exists[b, src, m]
    for m in range(used):
        seen[b, dst, m] = seen[b, src, m]
    for m in range(used):
        missed[b, dst, m] = missed[b, src, m]
    for m in range(used):
        streak[b, dst, m] = streak[b, src, m]
    if logodds.shape == exists.shape:  # a (1, 1, 1) placeholder when no row tracks existence
        for m in range(used):
            logodds[b, dst, m] = logodds[b, src, m]
    if origin.shape == exists.shape:  # likewise when no row has unknown association
        for m in range(used):
            origin[b, dst, m] = origin[b, src, m]
        for m in range(used):
            last_seen[b, dst, m] = last_seen[b, src, m]
        for k in range(3 * used):
            sighting[dst, k] = sighting[src, k]
    if born.shape == exists.shape:  # likewise without tentative landmarks
        for m in range(used):
            born[b, dst, m] = born[b, src, m]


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
def resample_row(ps, b, a):
    """Particles of row b replaced in place by copies of their sorted ancestors ``a`` (N,).

    The ancestors are sorted, which allows the copy in place, touching only the particles that
    change: first, in increasing n, every n with ``a[n] > n`` (its source lies ahead and is still
    unwritten), then, in decreasing n, every n with ``a[n] < n``.  A source of the second pass is
    never a destination of the first (``n > s`` and ``a[n] = s < a[s]`` would contradict the order),
    and particles with ``a[n] = n`` stay where they are.  Each particle owns its map, so a copy moves
    its entries (Montemerlo's tree-structured maps would share them instead).
    """
    N = a.shape[0]
    for n in range(1, N):
        if a[n] < a[n - 1]:
            raise ValueError("resample_row: ancestors must be sorted")
    poses, exists, seen, missed, streak = ps.poses, ps.exists, ps.seen, ps.missed, ps.streak
    logodds, origin, last_seen, born = ps.logodds, ps.origin, ps.last_seen, ps.born
    M = exists.shape[2]
    means = ps.means[b].reshape(N, 2 * M)
    covs = ps.covs[b].reshape(N, 4 * M)
    sighting = ps.sighting[b].reshape(ps.sighting.shape[1], 3 * ps.sighting.shape[2])
    used = used_slots(exists, b)
    for n in range(N):
        if a[n] > n:
            copy_particle(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting,
                          born, b, n, a[n], used)
    for n in range(N - 1, -1, -1):
        if a[n] < n:
            copy_particle(poses, means, covs, exists, seen, missed, streak, logodds, origin, last_seen, sighting,
                          born, b, n, a[n], used)


@njit(cache=True)
def resample(ps, v, draws, settings, scratch):
    """Resample row v from its weights ``w``: the row's next uniforms (N for stratified, one for
    systematic: :class:`~fastslam_lite.slam.state.ResampleDraws`), ancestors by the inverse CDF, the
    particles copied in place (:func:`resample_row`), weights reset to 1/N."""
    N = ps.logw.shape[1]
    u = draws.uniforms[v, draws.used[v]]
    draws.used[v] += 1
    ancestors_from_weights(scratch.w, u, settings.stratified, scratch.cdf, scratch.ancestors)
    resample_row(ps, v, scratch.ancestors)
    for n in range(N):
        ps.logw[v, n] = -settings.log_n


@njit(cache=True)
def slots_in_use(exists):
    """One past the highest map slot any particle of any row holds (0 for empty maps)."""
    used = 0
    for b in range(exists.shape[0]):
        used = max(used, used_slots(exists, b))
    return used


# --------------------------------------------------------------------------- the run


@njit(cache=True)
def needs_room(exists, scan_size, j, max_slots):
    """Whether the maps must grow before step j: they have fewer than ``max_slots`` slots, and the
    slots in use plus the step's largest scan ``scan_size[j]`` could overfill them.  The kernel
    returns before such a step; the caller grows the arrays when this holds."""
    M = exists.shape[2]
    return M < max_slots and slots_in_use(exists) + scan_size[j] > M


@njit(cache=True)
def run_group(ps, policies, inputs, settings, motion_rng, draws, scratch, rec, snapshot_of, first, start,
              max_slots):
    """Advance the rows of one odometry group from observation step ``first`` to the last.

    Parameters
    ----------
    ps : ParticleSet
        The group's V rows, updated in place.
    policies, inputs, settings : Policies, Inputs, Settings
    motion_rng : numpy.random.Generator
        The group's prediction noise: one ``(2, N, K)`` standard-normal block per step, shared by its rows.
    draws : ResampleDraws
        Each row's block of resampling uniforms; a step is not begun while a row has none left.
    scratch, rec : Scratch, Records
    snapshot_of : (J,) int64
        The snapshot each step's best map goes to, -1 for none (steps not evaluated).
    first, start : int
        The step to begin with, and the control steps done before it.
    max_slots : int
        The most map slots the maps may have; while they have fewer, a step that could fill them
        (the slots in use plus the step's largest scan) is not begun.

    Returns
    -------
    (int, int)
        The first step not done (J when finished) and the control steps done before it.
    """
    J = inputs.intervals.shape[0]
    V, N, M = ps.exists.shape
    done = start
    for j in range(first, J):
        if needs_room(ps.exists, inputs.scan_size, j, max_slots):
            return j, done
        for v in range(V):
            if draws.used[v] == draws.uniforms.shape[1]:
                return j, done
        K = inputs.intervals[j]
        fastslam2 = settings.proposal == FASTSLAM2
        # FastSLAM 1.0 draws the step's control noise, FastSLAM 2.0 the samples of its proposals.
        draw_noise(motion_rng, scratch.noise, 3 * N if fastslam2 else 2 * N * K)
        for v in range(V):
            if fastslam2 and settings.motion == BICYCLE:
                predict_proposal_row(ps.poses, v, inputs.odometry, done, K, settings, scratch.proposal_cov)
            elif fastslam2:
                predict_proposal_recorded(ps.poses, v, inputs.odometry, inputs.segment_dt, inputs.noise_scale, done,
                                          K, settings, scratch.proposal_cov)
            elif settings.motion == BICYCLE:
                predict_row(ps.poses, v, inputs.odometry, done, K, scratch.noise, settings, scratch.work)
            else:
                predict_recorded(ps.poses, v, inputs.odometry, inputs.segment_dt, inputs.noise_scale, done, K,
                                 scratch.noise, settings)
            expected, checks = expect_row(ps, v, settings, scratch)
            rec.expected[j, v] = expected / N
            rec.checks[j, v] = checks
            if inputs.unknown[v]:
                associate_row(ps, policies, v, inputs, j, settings, scratch, rec)
            else:
                observed = 0
                for m in range(inputs.detected.shape[2]):
                    observed += inputs.detected[j, v, m]
                rec.observed[j, v] = observed
                update_known(ps, policies, v, inputs, j, settings, scratch, rec)
            if settings.confirm_hits > 1:
                expire_tentative(ps, v, j, settings)
            rec.missed[j, v] /= N  # the misses of the step's particles, per particle
            neff = normalise_weights(ps.logw, v, scratch)
            rec.neff[j, v] = neff
            estimate(ps, v, j, settings, inputs, scratch, rec, snapshot_of[j])
            due = inputs.obs_lap[j] >= settings.resample_from_lap and neff < settings.neff_fraction * N
            rec.resampled[j, v] = due
            if due:
                resample(ps, v, draws, settings, scratch)
            total = 0
            for n in range(N):
                for m in range(M):
                    total += ps.exists[v, n, m] and not tentative(ps.born, v, n, m, settings.confirm_hits)
            rec.map_size[j, v] = total / N
        done += K
    return J, done


# --------------------------------------------------------------------------- true-map localisation


@njit(cache=True)
def localise_run(rng, poses, odometry, intervals, z, detected, landmarks, settings, log_norm, r_inv, neff_fraction,
                 est, cloud, resampled):
    """Monte Carlo localisation of one run with the true map and known association (the
    ``true-map`` reference, :func:`fastslam_lite.experiment.baselines.localise`), in place.

    Per observation step j: every particle of ``poses`` (1, N, 3) moves through the interval's K
    control steps like FastSLAM's (:func:`predict_row`, a ``(2, N, K)`` standard-normal block from
    ``rng``) and is weighted by the detected landmarks at their true places ``landmarks[j]`` (M, 2)::

        log w_n += sum_m [detected_m] (log_norm - (v_r^2 / s_r^2 + v_b^2 / s_b^2) / 2)

    with ``v = z[j, m] - h(x_n, l_m)``, range by ``hypot``, bearings wrapped, ``r_inv`` = ``1 / s^2``;
    the sum over all M ids in numpy's pairwise order, the undetected adding exact zeros.  Then the
    log-sum-exp normalisation (:func:`log_normalise`), the estimates into ``est[j]`` (best
    particle's x, y, heading; :func:`weighted_pose`; Neff = 1 / sum w^2), the cloud's covariance
    about the mean into ``cloud[j]`` (:func:`cloud_about`), and, when ``Neff < neff_fraction N``, a
    stratified resampling with N uniforms from ``rng``: ancestors by ``searchsorted(cumsum(w), (i +
    u_i) / N)`` (side 'left', capped at N - 1), weights reset to 1/N.
    """
    N = poses.shape[1]
    J, M = detected.shape
    K_max = 1
    for j in range(J):
        K_max = max(K_max, intervals[j])
    noise = np.empty(2 * N * K_max)
    work = np.empty(max(4 * K_max, N))
    ll = np.empty(M)
    logw = np.full((1, N), -math.log(N))
    shifted, w, cdf, uniforms = np.empty(N), np.empty(N), np.empty(N), np.empty(N)
    ancestors = np.empty(N, dtype=np.int64)
    trig = np.empty((N, 2))
    picked = np.empty((N, 3))
    r_inv0, r_inv1 = r_inv[0], r_inv[1]
    start = 0
    for j in range(J):
        K = intervals[j]
        draw_noise(rng, noise, 2 * N * K)
        predict_row(poses, 0, odometry, start, K, noise, settings, work)
        start += K
        for n in range(N):
            x, y, phi = poses[0, n, 0], poses[0, n, 1], poses[0, n, 2]
            for m in range(M):
                if detected[j, m]:
                    dx, dy = landmarks[j, m, 0] - x, landmarks[j, m, 1] - y
                    v0 = z[j, m, 0] - math.hypot(dx, dy)
                    v1 = wrap(z[j, m, 1] - wrap(math.atan2(dy, dx) - phi))
                    ll[m] = log_norm - 0.5 * (v0 * v0 * r_inv0 + v1 * v1 * r_inv1)
                else:
                    ll[m] = 0.0
            logw[0, n] = logw[0, n] + pairwise_sum(ll, 0, M)
        log_normalise(logw, 0, shifted, w)
        best = 0
        for n in range(1, N):
            if logw[0, n] > logw[0, best]:
                best = n
        est[j, 0], est[j, 1], est[j, 2] = poses[0, best, 0], poses[0, best, 1], poses[0, best, 2]
        for n in range(N):
            trig[n, 0], trig[n, 1] = math.cos(poses[0, n, 2]), math.sin(poses[0, n, 2])
        mx, my, mh = weighted_pose(poses, 0, w, trig, work)
        est[j, 3], est[j, 4], est[j, 5] = mx, my, mh
        for n in range(N):  # w ** 2, as the numpy localisation had it (the filter's Neff uses exp(2 logw))
            shifted[n] = w[n] * w[n]
        neff = 1.0 / pairwise_sum(shifted, 0, N)
        est[j, 6] = neff
        cloud_about(poses, 0, w, mx, my, mh, cloud[j])
        resampled[j] = neff < neff_fraction * N
        if resampled[j]:
            for i in range(N):
                uniforms[i] = rng.random()
            ancestors_from_weights(w, uniforms, True, cdf, ancestors, False)
            for i in range(N):
                src = ancestors[i]
                picked[i, 0], picked[i, 1], picked[i, 2] = poses[0, src, 0], poses[0, src, 1], poses[0, src, 2]
            for n in range(N):
                poses[0, n, 0], poses[0, n, 1], poses[0, n, 2] = picked[n, 0], picked[n, 1], picked[n, 2]
                logw[0, n] = -math.log(N)
