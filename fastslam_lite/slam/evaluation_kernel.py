"""Evaluation-only kernels: the map of the best particle against the true map (GOSPA and its parts,
spurious and missing entries), run on the snapshots the filter kernel takes (:mod:`fastslam_lite.slam.evaluation`).

Kept apart from :mod:`fastslam_lite.slam.kernel`: nothing here is called by the filter, and nothing here
calls it (numba caches each function against its own file only)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def assignment_cost(cost):
    """Minimum total cost of assigning every row of ``cost`` (r, s), r <= s, to a distinct column,
    and the column of each row: the Hungarian method with potentials (shortest augmenting paths,
    O(r^2 s)); for the small blocks of :func:`map_quality`."""
    n, m = cost.shape
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=np.int64)     # p[j]: row (1-based) assigned to column j, 0 none
    way = np.zeros(m + 1, dtype=np.int64)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=np.bool_)
        while True:
            used[j0] = True
            i0, delta, j1 = p[j0], np.inf, 0
            for j in range(1, m + 1):
                if not used[j]:
                    cur = cost[i0 - 1, j - 1] - u[i0] - v[j]
                    if cur < minv[j]:
                        minv[j], way[j] = cur, j0
                    if minv[j] < delta:
                        delta, j1 = minv[j], j
            for j in range(m + 1):
                if used[j]:
                    u[p[j]] += delta
                    v[j] -= delta
                else:
                    minv[j] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while True:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
            if j0 == 0:
                break
    col = np.full(n, -1, dtype=np.int64)
    total = 0.0
    for j in range(1, m + 1):
        if p[j] > 0:
            col[p[j] - 1] = j - 1
            total += cost[p[j] - 1, j - 1]
    return total, col


@njit(cache=True)
def _root(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit(cache=True)
def gospa_parts(points, truth, order, cutoff):
    """GOSPA's parts for estimated ``points`` (K, 2) against ``truth`` (M, 2), alpha = 2, order 2:
    ``(sum of d^2 over the assigned pairs, false, missed)`` (:func:`fastslam_lite.analysis.metrics.gospa`).

    Only pairs closer than c can lower the cost below leaving both unassigned, so the problem splits
    into the connected components of the "closer than c" graph: a lone pair is assigned at once, a
    larger component by :func:`assignment_cost` on ``min(d, c)^2``.  ``order`` sorts the true
    landmarks by x, so that each point meets only those within c in x.
    """
    K, T = points.shape[0], truth.shape[0]
    xs = np.empty(T)
    for t in range(T):
        xs[t] = truth[order[t], 0]
    # Edges (point, landmark, distance) closer than c.
    cap = 4 * K + 4
    e_i = np.empty(cap, dtype=np.int64)
    e_j = np.empty(cap, dtype=np.int64)
    e_d = np.empty(cap)
    n_edges = 0
    deg_i = np.zeros(K, dtype=np.int64)
    deg_j = np.zeros(T, dtype=np.int64)
    for i in range(K):
        t = _first_at_least(xs, points[i, 0] - cutoff)
        while t < T and xs[t] < points[i, 0] + cutoff:
            j = order[t]
            ex, ey = points[i, 0] - truth[j, 0], points[i, 1] - truth[j, 1]
            d = math.sqrt(ex * ex + ey * ey)
            if d < cutoff:
                if n_edges == cap:
                    cap *= 2
                    e_i, e_j, e_d = _grown_int(e_i, cap), _grown_int(e_j, cap), _grown_float(e_d, cap)
                e_i[n_edges], e_j[n_edges], e_d[n_edges] = i, j, d
                deg_i[i] += 1
                deg_j[j] += 1
                n_edges += 1
            t += 1
    loc, pairs = 0.0, 0
    parent = np.arange(K + T)
    crowded = False
    for e in range(n_edges):
        if deg_i[e_i[e]] == 1 and deg_j[e_j[e]] == 1:  # a lone pair
            loc += e_d[e] * e_d[e]
            pairs += 1
        else:
            crowded = True
            ri, rj = _root(parent, e_i[e]), _root(parent, K + e_j[e])
            if ri != rj:
                parent[ri] = rj
    if crowded:
        root = np.full(K + T, -1, dtype=np.int64)
        for e in range(n_edges):
            if not (deg_i[e_i[e]] == 1 and deg_j[e_j[e]] == 1):
                root[e_i[e]] = _root(parent, e_i[e])
                root[K + e_j[e]] = _root(parent, K + e_j[e])
        # Each node's place among its component's points (rows) or landmarks (columns), in order.
        place = np.zeros(K + T, dtype=np.int64)
        n_rows = np.zeros(K + T, dtype=np.int64)
        n_cols = np.zeros(K + T, dtype=np.int64)
        for i in range(K):
            if root[i] >= 0:
                place[i] = n_rows[root[i]]
                n_rows[root[i]] += 1
        for j in range(T):
            if root[K + j] >= 0:
                place[K + j] = n_cols[root[K + j]]
                n_cols[root[K + j]] += 1
        for r in range(K + T):
            if root[r] != r:
                continue
            rows, cols = n_rows[r], n_cols[r]
            dist = np.full((rows, cols), cutoff)
            for e in range(n_edges):
                if root[e_i[e]] == r:
                    dist[place[e_i[e]], place[K + e_j[e]]] = e_d[e]
            cost = dist * dist if rows <= cols else (dist * dist).T.copy()
            _, col = assignment_cost(cost)
            for a in range(cost.shape[0]):
                d = dist[a, col[a]] if rows <= cols else dist[col[a], a]
                if d < cutoff:
                    loc += d * d
                    pairs += 1
    return loc, K - pairs, T - pairs


@njit(cache=True)
def _first_at_least(xs, value):
    """The first index of sorted ``xs`` whose value is not below ``value`` (``searchsorted``, left)."""
    lo, hi = 0, xs.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if xs[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _grown_int(a, size):
    out = np.empty(size, dtype=np.int64)
    for k in range(a.shape[0]):
        out[k] = a[k]
    return out


@njit(cache=True)
def _grown_float(a, size):
    out = np.empty(size)
    for k in range(a.shape[0]):
        out[k] = a[k]
    return out


@njit(cache=True)
def map_quality(snapshot_means, snapshot_exists, snapshot_origin, change_of, alive, present, n_present, present_order,
                has_truth, cutoff, spurious, missing, parts):
    """Map quality of the best particle's map in each snapshot, for evaluation only.

    ``spurious``: entries created by a false detection (origin -1), entries of a landmark that no
    longer exists, plus duplicates (an entry of a landmark that the map holds already); ``missing``:
    existing landmarks without an entry.  ``parts``: :func:`gospa_parts` of the map against the
    existing landmarks (NaN without truth).

    Parameters
    ----------
    snapshot_means, snapshot_exists, snapshot_origin : (S, V, M, 2), (S, V, M), (S, V, M)
        The best particle's map of each row in each snapshot; origin the true id of each entry's
        landmark (-1 for a false detection).
    change_of : (S,) int
        Which state of the world each snapshot belongs to.
    alive : (C, n_true) bool
        Which true landmarks exist in each state.
    present, n_present, present_order : (C, n_true, 2), (C,), (C, n_true)
        The existing landmarks' positions (the first ``n_present``) and their order by x.
    spurious, missing : (S, V) written
    parts : (S, V, 3) written
    """
    S, V, M = snapshot_exists.shape
    n_true = alive.shape[1]
    points = np.empty((M, 2))
    seen_ids = np.zeros(max(n_true, 1), dtype=np.int64)
    for i in range(S):
        c = change_of[i]
        n_alive = 0
        for t in range(n_true):
            n_alive += alive[c, t]
        for v in range(V):
            seen_ids[:] = 0
            spur = 0
            n_entries = 0
            for m in range(M):
                if not snapshot_exists[i, v, m]:
                    continue
                points[n_entries, 0], points[n_entries, 1] = snapshot_means[i, v, m, 0], snapshot_means[i, v, m, 1]
                n_entries += 1
                o = snapshot_origin[i, v, m]
                if o < 0 or seen_ids[o] or not alive[c, o]:
                    spur += 1
                else:
                    seen_ids[o] = 1
            spurious[i, v] = spur
            found = 0
            for t in range(n_true):
                found += seen_ids[t]
            missing[i, v] = n_alive - found
            if has_truth:
                k = n_present[c]
                parts[i, v, 0], parts[i, v, 1], parts[i, v, 2] = gospa_parts(
                    points[:n_entries], present[c, :k], present_order[c, :k], cutoff)
            else:
                parts[i, v, 0], parts[i, v, 1], parts[i, v, 2] = np.nan, np.nan, np.nan
