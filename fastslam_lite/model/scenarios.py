"""Changing worlds: what happens to the landmarks between lap 1 and lap 2 (the dynamic study).

A scenario names the one cause of negative information a configuration studies:

===========  ===============================================================  =================
scenario     what changes                                                     severity (default)
===========  ===============================================================  =================
static       nothing (the thesis's world)                                     none
vanish       a fraction q of the landmarks is removed for good after lap 1     q = 0.3
relocate     a fraction q is moved after lap 1 to a new place on the loop      q = 0.3
clutter      lambda false detections per scan, all laps                       lambda = 0.5
dropout      the sensor detects a landmark in view with Pd < 1, all laps      Pd = 0.8
===========  ===============================================================  =================

``clutter`` and ``dropout`` are the sensor's ``clutter_rate`` and ``detection_probability``
(:mod:`fastslam_lite.experiment`); this module draws the world changes of ``vanish`` and
``relocate``.  Their draws come from the seed's ``change`` stream only, so lap 1 is the same world
in every scenario of a seed, and the landmarks changed at a lower q are among those changed at a
higher one (one permutation, its first ``round(q M)`` entries).

A relocated landmark's new place is drawn like the layout (:mod:`fastslam_lite.model.environments`): an
arc length uniform along lap 2 of the true path (the seam margins left out), a side, an offset
uniform in 1-4 m; it is kept when it is 1-4 m from the whole true path, at least
``RELOCATION_DISTANCE`` = 10 m from the old place and ``MIN_LANDMARK_SPACING`` from every other
landmark (at its place after the change), and in view in exactly one contiguous run of at least
``MIN_STEPS_PER_PASS`` observation steps in every lap after the change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fastslam_lite.model.environments import (
    _SEAM_MARGINS,
    LANDMARK_OFFSETS,
    MIN_LANDMARK_SPACING,
    MIN_STEPS_PER_PASS,
    _runs_per_lap,
)
from fastslam_lite.model.sensor import SensorParams, in_view

SCENARIOS = ("static", "vanish", "relocate", "clutter", "dropout")
#: Each scenario's severity when none is given: q, q, lambda, Pd (static has none).
DEFAULT_SEVERITY = {"static": None, "vanish": 0.3, "relocate": 0.3, "clutter": 0.5, "dropout": 0.8}
#: The scenarios whose landmarks change after lap 1.
WORLD_CHANGES = ("vanish", "relocate")
RELOCATION_DISTANCE = 10.0
MAX_DRAWS = 2000


@dataclass(frozen=True)
class WorldChange:
    """The landmarks of one seed before and after lap 1.

    Attributes
    ----------
    before, after : (M, 2) ndarray
        Landmark positions in lap 1 and in laps 2+ (a vanished landmark keeps its old position).
    present : (M,) bool ndarray
        Whether each landmark exists after lap 1 (False: vanished).
    changed : (K,) int ndarray
        The ids that vanish or move, in draw order.
    """

    before: np.ndarray
    after: np.ndarray
    present: np.ndarray
    changed: np.ndarray

    @classmethod
    def none(cls, landmarks) -> "WorldChange":
        landmarks = np.asarray(landmarks, dtype=float)
        return cls(landmarks, landmarks, np.ones(len(landmarks), dtype=bool), np.zeros(0, dtype=np.int64))

    def positions(self, obs_lap) -> np.ndarray:
        """Landmark positions at each observation step, (J, M, 2): ``before`` in lap 1, then ``after``."""
        lap1 = np.asarray(obs_lap)[:, None, None] < 2
        return np.where(lap1, self.before[None], self.after[None])

    def exists(self, obs_lap) -> np.ndarray:
        """Which landmarks exist at each observation step, (J, M) bool."""
        lap1 = np.asarray(obs_lap)[:, None] < 2
        return lap1 | self.present[None, :]


def n_changed(fraction: float, n_landmarks: int) -> int:
    """``round(q M)``, half away from zero: how many landmarks a fraction q changes."""
    return int(math.floor(fraction * n_landmarks + 0.5))


def draw_world_change(rng: np.random.Generator, scenario: str, fraction: float, landmarks, truth,
                      obs_poses, obs_lap, sensor: SensorParams = SensorParams()) -> WorldChange:
    """Draw the change of ``vanish`` or ``relocate`` (any other scenario: no change).

    Parameters
    ----------
    rng : numpy.random.Generator
        The seed's ``change`` stream.  It first draws one permutation of the M ids (whatever q is),
        then, for ``relocate``, the new places of the first ``round(q M)`` of them in that order.
    scenario : str
    fraction : float
        q in [0, 1].
    landmarks : (M, 2) ndarray
    truth : Trajectory
        The true path (:func:`fastslam_lite.model.vehicle.simulate_truth`, all laps).
    obs_poses, obs_lap : (J, 3), (J,) ndarrays
        Observation poses and their laps (the one-pass rule is checked on laps 2+).

    Raises
    ------
    RuntimeError
        If a landmark finds no valid new place in ``MAX_DRAWS`` draws (a loop too short for the rule).
    """
    landmarks = np.asarray(landmarks, dtype=float)
    M = len(landmarks)
    order = rng.permutation(M)
    if scenario not in WORLD_CHANGES:
        return WorldChange.none(landmarks)
    changed = np.sort(order[:n_changed(fraction, M)]) if scenario == "vanish" else order[:n_changed(fraction, M)]
    if scenario == "vanish":
        present = np.ones(M, dtype=bool)
        present[changed] = False
        return WorldChange(landmarks, landmarks, present, changed.astype(np.int64))
    after = landmarks.copy()
    laps = int(np.max(obs_lap))
    ref, s, left = _reference_lap(truth.poses, truth.lap)
    from scipy.spatial import cKDTree  # scipy.spatial takes 0.3 s to import: only when drawing

    path = cKDTree(truth.poses[:, :2])
    for m in changed:
        for _ in range(MAX_DRAWS):
            at = rng.uniform(_SEAM_MARGINS[0], s[-1] - _SEAM_MARGINS[1])
            side = rng.choice((-1.0, 1.0))
            offset = rng.uniform(*LANDMARK_OFFSETS)
            i = int(np.searchsorted(s, at))
            cand = ref[i] + side * offset * left[i]
            if np.hypot(*(cand - landmarks[m])) < RELOCATION_DISTANCE:
                continue
            if not LANDMARK_OFFSETS[0] <= path.query(cand)[0] <= LANDMARK_OFFSETS[1]:
                continue
            others = np.delete(after, m, axis=0)
            if len(others) and np.min(np.hypot(*(others - cand).T)) < MIN_LANDMARK_SPACING:
                continue
            runs, steps = _runs_per_lap(in_view(obs_poses, cand, sensor)[:, None], obs_lap, laps)
            if np.all(runs[:, 1:] == 1) and np.all(steps[:, 1:] >= MIN_STEPS_PER_PASS):
                after[m] = cand
                break
        else:
            raise RuntimeError(f"relocate: no valid new place for landmark {m} after {MAX_DRAWS} draws")
    return WorldChange(landmarks, after, np.ones(M, dtype=bool), changed.astype(np.int64))


def _reference_lap(truth_poses, lap):
    """Lap 2 of the true path as the layout uses it: positions (P, 2), arc lengths (P,), left normals."""
    ref = truth_poses[lap == 2, :2] if np.any(lap == 2) else truth_poses[:, :2]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
    tangent = np.gradient(ref, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return ref, s, np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
