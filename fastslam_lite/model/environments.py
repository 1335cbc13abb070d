"""The study's six generated environments: closed waypoint loops and landmark layouts.

Every environment is a smooth closed *design curve*, scaled uniformly to a perimeter of
``LAP_LENGTH`` = 120 m, centred on its bounding box, driven counter-clockwise and sampled at 24
equally spaced waypoints (5 m apart).  Waypoint 0 is the point whose outward normal points straight
down (-y); where the bottom is a straight it is the straight's left end, so the vehicle starts along
it.

======  ==================  ======================================================  ===========
name    shape               design curve, then scaled uniformly to 120 m            extent (m)
======  ==================  ======================================================  ===========
``1``   circle              radius 120 / (2 pi) = 19.1 m                            38.2 x 38.2
``2``   stadium             two semicircles of radius 12 m, two 22.3 m straights    46.2 x 24.0
``3``   rounded triangle    equilateral, side 19.1 m, corner radius 10 m            39.0 x 36.5
``4``   rounded square      side 14.3 m, corner radius 10 m                         34.3 x 34.3
``5``   peanut (concave)    polar r(theta) = 1 + 0.33 cos(2 theta), scale 17.3:     46.0 x 25.1
                            two lobes (radius of curvature 11.6 m), two dents
                            (12.0 m)
``6``   egg                 circles of radius 15 m and 11 m, centres 19 m apart,    44.6 x 29.7
                            and their two outer tangents
======  ==================  ======================================================  ===========

Shapes 1-4 and 6 are the boundary of the convex hull of a few discs, whose support function is
``h(u) = max_i (c_i . u + r_i)``; its boundary point in outward direction ``u`` is ``c_i* + r_i* u``
for the maximising disc ``i*``, which gives the arcs, and the tangent segments join consecutive
arcs.  No design curve bends tighter than a 10 m radius; the true path does reach the vehicle's
8 m turning radius (30 deg steering, 4 m wheelbase) for a moment where the steering-rate limit
makes it enter a corner of shapes 3, 4 and 6 late.

The *true path* is :func:`fastslam_lite.model.vehicle.simulate_truth` of the waypoints (three laps,
default :class:`~fastslam_lite.model.vehicle.VehicleParams`).  The properties below are stated on it and
checked by ``tests/test_environments.py``:

* **Lap length.**  Every lap of every environment is 118-120 m long (equal within 2 %; lap 1 is
  about 1 m shorter because it starts on waypoint 0 instead of 1 m before it).
* **Separation.**  For two positions ``p_i, p_j`` of the same lap ``k`` at arc lengths ``s_i, s_j``
  from the lap's start, the along-path distance is cyclic, ``min(|s_i - s_j|, L_k - |s_i - s_j|)``
  with ``L_k`` the lap's length.  Whenever it exceeds ``SEPARATION_WINDOW`` = 30 m, the positions
  are at least ``SEPARATION`` = 18 m apart: different stretches of the loop keep 18 m apart.  With
  a 5 m sensor range and landmarks at most 4 m from the path, a landmark cannot be seen from a
  stretch other than its own.
* **One pass per lap.**  At the observation poses (every ``SensorParams().every`` control steps),
  every landmark is in view (:func:`fastslam_lite.model.sensor.in_view`) during exactly one contiguous run
  of observation steps in every lap, of at least ``MIN_STEPS_PER_PASS`` = 3 steps.

Landmarks are placed relative to lap 2 of the true path, the steady state of the controller: for
``n`` landmarks, the arc-length interval ``[6 m, L_2 - 1 m]`` is cut into ``n`` equal slots and
landmark ``i`` gets an arc length drawn uniformly in slot ``i``, a side drawn uniformly from left
and right, and a perpendicular offset drawn uniformly from ``LANDMARK_OFFSETS`` = (1 m, 4 m).  The
interval leaves out the stretch around waypoint 0 where a lap ends and the next begins, because
there a single pass would be split between two laps.  A candidate that breaks a property (its
distance to the whole three-lap true path outside 1-4 m, not exactly one run per lap, a run shorter
than three steps, or closer than ``MIN_LANDMARK_SPACING`` = 1 m to an already placed landmark) is
redrawn in the same slot.  All draws come from ``numpy.random.default_rng(1000 * int(environment)
+ landmarks)``, so a layout is fixed by (environment, density) and the denser layouts are drawn
independently of the sparser ones.

Mean landmarks in view: a landmark at offset ``d`` is in view along ``sqrt(25 - d^2)`` metres of
path, 4.2 m on average for ``d ~ U(1, 4)``, so ``n`` landmarks on a 119 m lap give about
``n * 4.2 / 119``: 0.9, 1.8 and 2.6 for 25, 50 and 75 landmarks (the thesis: roughly 1, 2 and 3).
:func:`visibility_stats` measures it.
"""

from __future__ import annotations

import math
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from fastslam_lite.model.sensor import SensorParams, in_view
from fastslam_lite.model.vehicle import VehicleParams, simulate_truth
from fastslam_lite.model.world import World

ENVIRONMENTS = ("1", "2", "3", "4", "5", "6")
DENSITIES = (25, 50, 75)

#: Perimeter of every design curve (m).
LAP_LENGTH = 120.0
#: Positions of one lap farther apart than this along the path (m) ...
SEPARATION_WINDOW = 30.0
#: ... are at least this far apart (m).
SEPARATION = 18.0
#: Range of a landmark's distance from the true path (m).
LANDMARK_OFFSETS = (1.0, 4.0)
#: Fewest observation steps of one pass over a landmark.
MIN_STEPS_PER_PASS = 3
#: Smallest distance between two landmarks of a layout (m).
MIN_LANDMARK_SPACING = 1.0

_WAYPOINTS_PER_LOOP = 24
_LAPS = 3
# Arc length kept free of landmarks after and before the lap seam (m): a landmark is seen from up
# to 5 m before its foot point, and lap 1 starts 1 m later along the loop than laps 2 and 3.
_SEAM_MARGINS = (6.0, 1.0)
_MAX_DRAWS_PER_SLOT = 200


def _hull_of_discs(centres, radii, directions):
    """Boundary points of the convex hull of discs, one per outward normal direction.

    Parameters
    ----------
    centres : (D, 2) array_like
    radii : (D,) array_like
    directions : (K,) ndarray
        Outward normal angles (rad), increasing, so the points run counter-clockwise.

    Returns
    -------
    (K, 2) ndarray
        ``c_i* + r_i* u`` with ``u = (cos a, sin a)`` and ``i* = argmax_i (c_i . u + r_i)``.
    """
    c = np.asarray(centres, dtype=float)
    r = np.asarray(radii, dtype=float)
    u = np.stack([np.cos(directions), np.sin(directions)], axis=1)
    best = np.argmax(u @ c.T + r, axis=1)
    return c[best] + r[best, None] * u


def _design_curve(environment):
    """Dense counter-clockwise samples of an environment's design curve (unscaled), (4000, 2).

    Sample ``j`` has outward normal (polar angle for the peanut) ``-90 deg + (j - 1/2) * 0.09 deg``.
    """
    # Starting half a step before -90 deg makes a flat bottom the first segment, not the closing one.
    samples = 4000
    a = -0.5 * math.pi + (np.arange(samples) - 0.5) * (2.0 * math.pi / samples)
    r = 10.0  # corner radius of the triangle and the square
    if environment == "1":
        return _hull_of_discs([(0.0, 0.0)], [LAP_LENGTH / (2.0 * math.pi)], a)
    if environment == "2":
        straight = (LAP_LENGTH - 2.0 * math.pi * 12.0) / 2.0
        return _hull_of_discs([(0.0, 0.0), (straight, 0.0)], [12.0, 12.0], a)
    if environment == "3":
        # Rounding a convex polygon with radius r adds 2 pi r to its perimeter.
        side = (LAP_LENGTH - 2.0 * math.pi * r) / 3.0
        return _hull_of_discs([(0.0, 0.0), (side, 0.0), (side / 2.0, side * math.sqrt(3.0) / 2.0)],
                              [r] * 3, a)
    if environment == "4":
        side = (LAP_LENGTH - 2.0 * math.pi * r) / 4.0
        return _hull_of_discs([(0.0, 0.0), (side, 0.0), (side, side), (0.0, side)], [r] * 4, a)
    if environment == "5":
        rho = 1.0 + 0.33 * np.cos(2.0 * a)
        return np.stack([rho * np.cos(a), rho * np.sin(a)], axis=1)
    return _hull_of_discs([(0.0, 0.0), (19.0, 0.0)], [15.0, 11.0], a)


@lru_cache(maxsize=None)
def _waypoints(environment):
    """The environment's waypoint loop, (24, 2), read-only.

    The design curve is scaled to ``LAP_LENGTH`` and centred on its bounding box, then sampled at
    equal arc-length steps by linear interpolation between its dense samples.
    """
    curve = _design_curve(environment)
    closed = np.vstack([curve, curve[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    scale = LAP_LENGTH / s[-1]
    closed = (closed - 0.5 * (curve.min(axis=0) + curve.max(axis=0))) * scale
    s = s * scale
    t = np.arange(_WAYPOINTS_PER_LOOP) * (LAP_LENGTH / _WAYPOINTS_PER_LOOP)
    wp = np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)
    wp.setflags(write=False)
    return wp


def _check_environment(environment):
    if environment not in ENVIRONMENTS:
        raise ValueError(f"environment: unknown {environment!r}; allowed: {', '.join(ENVIRONMENTS)}")


def _check_density(landmarks):
    if landmarks not in DENSITIES:
        raise ValueError(f"landmarks: unknown {landmarks!r}; allowed: {', '.join(map(str, DENSITIES))}")


def _runs_per_lap(visible, obs_lap, laps):
    """Contiguous runs of visibility and their lengths, per landmark and lap.

    Parameters
    ----------
    visible : (K, M) bool ndarray
        Landmark ``m`` in view from observation pose ``k``.
    obs_lap : (K,) int ndarray
        1-based lap of each observation pose.
    laps : int

    Returns
    -------
    runs : (M, laps) int ndarray
        Number of maximal runs of consecutive observation steps with the landmark in view.
    steps : (M, laps) int ndarray
        Number of observation steps with the landmark in view.
    """
    runs = np.zeros((visible.shape[1], laps), dtype=int)
    steps = np.zeros_like(runs)
    for k in range(laps):
        v = visible[obs_lap == k + 1]
        # A run starts where the landmark is in view and was not at the previous step of the lap.
        runs[:, k] = v[0].astype(int) + np.sum(v[1:] & ~v[:-1], axis=0)
        steps[:, k] = v.sum(axis=0)
    return runs, steps


def _min_separation(positions, lap, laps, window):
    """Smallest distance between two positions of one lap more than ``window`` apart along it.

    Parameters
    ----------
    positions : (T + 1, 2) ndarray
        True positions at every control step.
    lap : (T + 1,) int ndarray
    laps : int
    window : float
        Along-path distance (m); pairs closer along the lap than this are the same stretch.

    Returns
    -------
    float
        ``min ||p_i - p_j||`` over pairs of one lap with cyclic along-path distance above
        ``window``, or ``inf`` if there is none; every second control step is used (0.15 m apart
        at the default speed).
    """
    best = math.inf
    for k in range(1, laps + 1):
        p = positions[lap == k][::2]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        # Blocks of rows keep the memory linear in the lap length for long user maps.
        for start in range(0, len(p), 512):
            along = np.abs(s[start:start + 512, None] - s[None, :])
            far = np.minimum(along, s[-1] - along) > window
            if np.any(far):
                d = np.linalg.norm(p[start:start + 512, None, :] - p[None, :, :], axis=2)
                best = min(best, float(d[far].min()))
    return best


def _place_landmarks(environment, n):
    """Draw the ``n`` landmarks of an environment, (n, 2); see the module docstring for the rules."""
    sensor, vehicle = SensorParams(), VehicleParams()
    road = World(_waypoints(environment), np.zeros((0, 2)), name=environment)
    truth = simulate_truth(road, laps=_LAPS, params=vehicle)
    from scipy.spatial import cKDTree  # scipy.spatial takes 0.3 s to import: only when placing

    positions = cKDTree(truth.poses[:, :2])
    obs = truth.poses[sensor.every::sensor.every]
    obs_lap = truth.lap[sensor.every::sensor.every]
    # Lap 2 is the reference: it starts and ends at the controller's steady waypoint-0 switch.
    ref = truth.poses[truth.lap == 2, :2]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
    tangent = np.gradient(ref, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    left = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    edges = np.linspace(_SEAM_MARGINS[0], s[-1] - _SEAM_MARGINS[1], n + 1)
    rng = np.random.default_rng(1000 * int(environment) + n)
    placed = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        for _ in range(_MAX_DRAWS_PER_SLOT):
            at = rng.uniform(lo, hi)
            side = rng.choice((-1.0, 1.0))
            offset = rng.uniform(*LANDMARK_OFFSETS)
            i = int(np.searchsorted(s, at))
            cand = ref[i] + side * offset * left[i]
            dist, _ = positions.query(cand)
            if not LANDMARK_OFFSETS[0] <= dist <= LANDMARK_OFFSETS[1]:
                continue
            if placed and np.min(np.linalg.norm(np.array(placed) - cand, axis=1)) < MIN_LANDMARK_SPACING:
                continue
            runs, steps = _runs_per_lap(in_view(obs, cand, sensor)[:, None], obs_lap, _LAPS)
            if np.all(runs == 1) and np.all(steps >= MIN_STEPS_PER_PASS):
                placed.append(cand)
                break
        else:
            raise RuntimeError(
                f"environment {environment}: no valid landmark position in slot [{lo:.1f}, {hi:.1f}] m "
                f"after {_MAX_DRAWS_PER_SLOT} draws; the loop's design breaks the one-pass property"
            )
    return np.array(placed)


@lru_cache(maxsize=None)
def _make_world(environment, landmarks):
    return World(_waypoints(environment), _place_landmarks(environment, landmarks), name=environment)


def make_world(environment: str, landmarks: int) -> World:
    """One of the study's 18 generated worlds.

    Parameters
    ----------
    environment : str
        One of ``ENVIRONMENTS`` (``"1"`` ... ``"6"``).
    landmarks : int
        One of ``DENSITIES`` (25, 50, 75): the exact number of landmarks.

    Returns
    -------
    World
        24 waypoints ``(24, 2)`` and ``landmarks`` landmarks ``(landmarks, 2)``, named after the
        environment (``World.name == environment``; the density is ``World.n_landmarks``).  The
        result is cached and deterministic: the same call returns the same object.

    Raises
    ------
    ValueError
        For an unknown environment or density, naming the parameter and the allowed values.
    """
    _check_environment(environment)
    _check_density(landmarks)
    return _make_world(environment, int(landmarks))


def visibility_stats(world: World, laps: int = _LAPS, sensor: SensorParams = SensorParams(),
                     vehicle: VehicleParams = VehicleParams()) -> dict:
    """Measured figures of a world's true path and landmark visibility.

    Works for any world, generated or loaded from a user's map.

    Parameters
    ----------
    world : World
    laps : int
        Laps of the true path.
    sensor, vehicle : SensorParams, VehicleParams

    Returns
    -------
    dict
        ``mean_in_view`` : float
            Mean number of landmarks in view per observation step (poses ``every::every``), over
            all laps.
        ``mean_in_view_per_lap`` : list of float, length ``laps``
        ``lap_lengths`` : list of float, length ``laps``
            True-path length of each lap (m): the summed control-step lengths.
        ``runs_per_lap`` : (M, laps) int ndarray
            Contiguous runs of observation steps with the landmark in view, per lap (1 for every
            landmark of a generated world).
        ``steps_per_lap`` : (M, laps) int ndarray
            Observation steps with the landmark in view, per lap.
        ``path_distance`` : (M,) ndarray
            Distance of each landmark from the nearest true position of any lap (m).
        ``min_separation`` : float
            Smallest distance between positions of one lap more than ``SEPARATION_WINDOW`` apart
            along it (m); ``inf`` if no pair is that far apart along the path.
    """
    truth = simulate_truth(world, laps=laps, params=vehicle)
    obs, obs_lap = truth.poses[sensor.every::sensor.every], truth.lap[sensor.every::sensor.every]
    visible = in_view(obs[:, None, :], world.landmarks[None, :, :], sensor)
    runs, steps = _runs_per_lap(visible, obs_lap, laps)
    positions = truth.poses[:, :2]
    step_length = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    counts = visible.sum(axis=1)
    from scipy.spatial import cKDTree

    distance = cKDTree(positions).query(world.landmarks)[0] if world.n_landmarks else np.zeros(0)
    return {
        "mean_in_view": float(counts.mean()),
        "mean_in_view_per_lap": [float(counts[obs_lap == k].mean()) for k in range(1, laps + 1)],
        "lap_lengths": [float(step_length[truth.lap[1:] == k].sum()) for k in range(1, laps + 1)],
        "runs_per_lap": runs,
        "steps_per_lap": steps,
        "path_distance": distance,
        "min_separation": _min_separation(positions, truth.lap, laps, SEPARATION_WINDOW),
    }


def write_environments(directory: str | os.PathLike) -> list[Path]:
    """Write all 18 layouts as ``kind,x,y`` maps, ``env{E}_{density}.csv``.

    Parameters
    ----------
    directory : str or path-like
        Created (with parents) if missing; existing files of the same name are replaced.

    Returns
    -------
    list of Path
        The written files, environments outer and densities inner, in ``ENVIRONMENTS`` and
        ``DENSITIES`` order.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for environment in ENVIRONMENTS:
        for density in DENSITIES:
            path = directory / f"env{environment}_{density}.csv"
            make_world(environment, density).to_csv(path)
            paths.append(path)
    return paths
