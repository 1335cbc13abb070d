"""Evaluation-only records of a run, computed after the filter from what it recorded: the best map's
GOSPA, spurious and missing entries against the true map of each step, and the particle cloud's NEES.

The filter never reads any of this.  The kernel records, per step and row, the weighted covariance of
the particle poses and (at the evaluated steps) a snapshot of the best particle's map; this module
turns those into the records of :data:`EVALUATION_FIELDS`, with the compiled
:func:`fastslam_lite.slam.evaluation_kernel.map_quality` for the maps and numpy's LAPACK for the 3x3
solves.  The numpy oracle calls the same functions, so the two filters are compared on the filter alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.slam import evaluation_kernel

#: GOSPA's cut-off c (m): an estimate farther than this from every true landmark is a false one.
GOSPA_CUTOFF = 1.0
#: The records made here.
EVALUATION_FIELDS = ("spurious", "missing", "gospa", "gospa_localisation", "gospa_false", "gospa_missed", "nees")


@dataclass(frozen=True)
class TrueMaps:
    """The true map in each state of the world: a run's truth changes rarely (at a lap), so each step
    points to one of C states.

    Attributes
    ----------
    state_of : (J,) int64
        The state at each observation step.
    truth : (C, n_true, 2)
        Every true landmark's position (also where a vanished one was).
    alive : (C, n_true) bool
        Which exist.
    present, n_present, present_order : (C, n_true, 2), (C,), (C, n_true)
        The existing ones' positions (the first ``n_present``) and their order by x.
    """

    state_of: np.ndarray
    truth: np.ndarray
    alive: np.ndarray
    present: np.ndarray
    n_present: np.ndarray
    present_order: np.ndarray

    @classmethod
    def of(cls, truth_steps, present_steps) -> "TrueMaps":
        """From the truth per step, ``(J, n_true, 2)`` positions and ``(J, n_true)`` existence."""
        truth_steps = np.asarray(truth_steps, dtype=float)
        present_steps = np.asarray(present_steps, dtype=bool)
        J, n_true = present_steps.shape
        changes = np.ones(J, dtype=bool)
        changes[1:] = (np.any(truth_steps[1:] != truth_steps[:-1], axis=(1, 2))
                       | np.any(present_steps[1:] != present_steps[:-1], axis=1))
        starts = np.flatnonzero(changes)
        state_of = np.cumsum(changes) - 1
        truth, alive = truth_steps[starts].copy(), present_steps[starts].copy()
        C = len(starts)
        present = np.zeros((C, n_true, 2))
        order = np.zeros((C, n_true), dtype=np.int64)
        n_present = alive.sum(axis=1).astype(np.int64)
        for c in range(C):  # the states: one, or two in a world that changes after lap 1
            existing = truth[c][alive[c]]
            present[c, :len(existing)] = existing
            order[c, :len(existing)] = np.argsort(existing[:, 0], kind="stable")
        return cls(state_of.astype(np.int64), truth, alive, present, n_present, order)


def evaluate_maps(snapshot_means, snapshot_exists, snapshot_origin, snapshot_state, maps: TrueMaps,
                  has_truth: bool) -> dict:
    """GOSPA (c = :data:`GOSPA_CUTOFF`, order 2, alpha = 2) with its parts, and the spurious and
    missing entries, of each snapshot's best maps; (S, V) arrays by record name."""
    S, V = snapshot_exists.shape[:2]
    spurious, missing, parts = np.zeros((S, V)), np.zeros((S, V)), np.zeros((S, V, 3))
    evaluation_kernel.map_quality(snapshot_means, snapshot_exists, snapshot_origin,
                                  np.ascontiguousarray(snapshot_state, dtype=np.int64), maps.alive, maps.present,
                                  maps.n_present, maps.present_order, has_truth, GOSPA_CUTOFF, spurious, missing, parts)
    gospa = np.sqrt(parts[..., 0] + GOSPA_CUTOFF ** 2 / 2.0 * (parts[..., 1] + parts[..., 2]))
    return {"spurious": spurious, "missing": missing, "gospa_localisation": parts[..., 0],
            "gospa_false": parts[..., 1], "gospa_missed": parts[..., 2], "gospa": gospa}


def cloud_covariance(poses, w, mean):
    """The weighted covariance of the particle poses about ``mean``, row-major: ``sum_n w_n d_n d_n^T``,
    ``d_n = (x_n - x, y_n - y, wrap(phi_n - phi))``; (B, N, 3), (B, N), (B, 3) -> (B, 9)."""
    d = poses - mean[:, None, :]
    d[..., 2] = wrap_angle(d[..., 2])
    return np.einsum("bn,bni,bnj->bij", w, d, d).reshape(len(w), 9)


def nees(cloud, mean, truth_poses):
    """NEES of the weighted particle cloud's pose: ``e^T P^-1 e``, ``e = (x_mean - x, y_mean - y,
    wrap(phi_mean - phi))``, ``P`` the weighted covariance of the particle poses about their mean.

    NaN where the cloud has collapsed to a numerically singular covariance (too few distinct
    particles: the smallest eigenvalue below 1e-12 of the largest).  ``cloud`` (..., 9) row-major,
    ``mean`` (..., 3), ``truth_poses`` broadcastable to (..., 3) -> (...).
    """
    P = np.asarray(cloud, dtype=float).reshape(*np.shape(cloud)[:-1], 3, 3)
    e = np.asarray(mean, dtype=float) - truth_poses
    e[..., 2] = wrap_angle(e[..., 2])
    out = np.full(P.shape[:-2], np.nan)
    eig = np.linalg.eigvalsh(P)
    ok = eig[..., 0] > 1e-12 * np.maximum(eig[..., -1], np.finfo(float).tiny)  # numerically rank 3
    if ok.any():
        out[ok] = np.einsum("bi,bi->b", e[ok], np.linalg.solve(P[ok], e[ok][..., None])[..., 0])
    return out
