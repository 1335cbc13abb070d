"""The generated environments keep the protocol's promises, checked on the true path.

Every figure is recomputed here from the trajectory and :func:`in_view` with methods of its own
(segment distances, a k-d tree, index ranges) rather than read from :func:`visibility_stats`; where
the two meet, the test also checks that they agree.  Run with ``-s`` to see the measured figures.
"""

import hashlib
import subprocess
import sys
from functools import lru_cache

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fastslam_lite.model import environments
from fastslam_lite.model.environments import DENSITIES, ENVIRONMENTS, make_world, visibility_stats, write_environments
from fastslam_lite.model.sensor import SensorParams, in_view
from fastslam_lite.model.vehicle import simulate_truth
from fastslam_lite.model.world import World

# The protocol's figures, written out so that a change of the module's constants fails here.
LAPS = 3
WINDOW = 30.0
SEPARATION = 18.0
LAYOUTS = [(e, n) for e in ENVIRONMENTS for n in DENSITIES]


@lru_cache(maxsize=None)
def truth(environment):
    return simulate_truth(make_world(environment, DENSITIES[0]), laps=LAPS)


def lap_lengths(traj):
    """Per-lap true-path length: the lengths of the steps that end in that lap."""
    step = np.linalg.norm(np.diff(traj.poses[:, :2], axis=0), axis=1)
    return [float(step[traj.lap[1:] == k].sum()) for k in range(1, LAPS + 1)]


@lru_cache(maxsize=None)
def visible_runs(environment, n):
    """Which landmark is in view at which observation step, and where, per lap.

    Returns the (K, M) in-view matrix of the observation poses ``poses[every::every]`` and, per
    landmark and lap, the sorted indices of the observation steps with it in view.
    """
    world = make_world(environment, n)
    traj = simulate_truth(world, laps=LAPS)
    every = SensorParams().every
    obs, obs_lap = traj.poses[every::every], traj.lap[every::every]
    vis = in_view(obs[:, None, :], world.landmarks[None, :, :], SensorParams())
    return vis, tuple(
        tuple(np.flatnonzero(vis[:, m] & (obs_lap == k)) for k in range(1, LAPS + 1))
        for m in range(world.n_landmarks)
    )


def segments_cross(p1, p2, q1, q2):
    """Whether closed segments p1p2 and q1q2 share a point (orientation test, collinear overlap too)."""
    def orient(a, b, c):
        v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        return 0 if abs(v) < 1e-12 else (1 if v > 0 else -1)

    def on_segment(a, b, c):
        return min(a[0], b[0]) - 1e-12 <= c[0] <= max(a[0], b[0]) + 1e-12 and \
            min(a[1], b[1]) - 1e-12 <= c[1] <= max(a[1], b[1]) + 1e-12

    o1, o2, o3, o4 = orient(p1, p2, q1), orient(p1, p2, q2), orient(q1, q2, p1), orient(q1, q2, p2)
    if o1 != o2 and o3 != o4:
        return True
    return any(o == 0 and on_segment(a, b, c) for o, a, b, c in
               ((o1, p1, p2, q1), (o2, p1, p2, q2), (o3, q1, q2, p1), (o4, q1, q2, p2)))


def self_intersections(wp):
    """Pairs of non-adjacent edges of the closed polygon that touch or cross."""
    w = len(wp)
    edges = [(wp[i], wp[(i + 1) % w]) for i in range(w)]
    return [(i, j) for i in range(w) for j in range(i + 2, w)
            if not (i == 0 and j == w - 1) and segments_cross(*edges[i], *edges[j])]


def distance_to_polyline(points, path):
    """Exact distance from each point (M, 2) to the polyline through ``path`` (T, 2), shape (M,)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    t = np.einsum("mtk,tk->mt", points[:, None, :] - a[None], ab) / np.einsum("tk,tk->t", ab, ab)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - foot, axis=2).min(axis=1)


def test_lap_lengths_are_equal_within_two_percent_and_between_100_and_140_m():
    lengths = {e: lap_lengths(truth(e)) for e in ENVIRONMENTS}
    flat = [x for v in lengths.values() for x in v]
    report = "; ".join(f"env {e}: " + ", ".join(f"{x:.2f}" for x in v) for e, v in lengths.items())
    print("\ntrue-path lap lengths (m):", report)
    assert all(truth(e).lap.max() == LAPS for e in ENVIRONMENTS)
    assert max(flat) / min(flat) <= 1.02, report
    assert 100.0 <= min(flat) and max(flat) <= 140.0, report
    for e in ENVIRONMENTS:
        assert visibility_stats(make_world(e, DENSITIES[0]))["lap_lengths"] == pytest.approx(lengths[e])


def test_different_stretches_of_a_lap_keep_18_m_apart():
    assert (environments.SEPARATION_WINDOW, environments.SEPARATION) == (WINDOW, SEPARATION)
    found = {}
    for e in ENVIRONMENTS:
        traj = truth(e)
        closest = np.inf
        for k in range(1, LAPS + 1):
            p = traj.poses[traj.lap == k, :2]
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            pairs = cKDTree(p).query_pairs(SEPARATION, output_type="ndarray")
            along = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]])
            along = np.minimum(along, s[-1] - along)
            # Every pair closer than 18 m must belong to the same stretch.
            assert along.max() <= WINDOW, f"env {e}, lap {k}: {along.max():.1f} m apart along the path"
            i, j = np.triu_indices(len(p), k=1)
            cyc = np.abs(s[i] - s[j])
            keep = np.minimum(cyc, s[-1] - cyc) > WINDOW
            closest = min(closest, float(np.linalg.norm(p[i[keep]] - p[j[keep]], axis=1).min()))
        found[e] = closest
        stats = visibility_stats(make_world(e, DENSITIES[0]))
        assert stats["min_separation"] == pytest.approx(closest, abs=0.2)
    print("\nmin distance between stretches > 30 m apart along a lap (m):",
          ", ".join(f"env {e}: {d:.2f}" for e, d in found.items()))
    assert min(found.values()) >= SEPARATION, found


def test_the_intersection_check_detects_a_crossing():
    bow_tie = np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]])
    assert self_intersections(bow_tie) == [(0, 2)]
    assert self_intersections(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])) == []


@pytest.mark.parametrize("environment", ENVIRONMENTS)
def test_waypoint_loops_are_simple_drivable_polygons(environment):
    wp = make_world(environment, DENSITIES[0]).waypoints
    assert self_intersections(wp) == []
    spacing = np.linalg.norm(np.roll(wp, -1, axis=0) - wp, axis=1)
    assert 4.0 <= spacing.min() and spacing.max() <= 8.0, spacing
    # Counter-clockwise: positive shoelace area.
    assert np.sum(wp[:, 0] * np.roll(wp[:, 1], -1) - np.roll(wp[:, 0], -1) * wp[:, 1]) > 0
    for n in DENSITIES:
        assert np.array_equal(make_world(environment, n).waypoints, wp)


def test_the_six_shapes_differ_and_only_the_peanut_is_concave():
    def turn(wp):
        d = np.roll(wp, -1, axis=0) - wp
        e = np.roll(d, -1, axis=0)
        return d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]

    loops = {e: make_world(e, DENSITIES[0]).waypoints for e in ENVIRONMENTS}
    # Sorted pairwise distances do not change under rotation, translation or a shifted start.
    signature = {e: np.sort(np.linalg.norm(w[:, None] - w[None], axis=2)[np.triu_indices(len(w), 1)])
                 for e, w in loops.items()}
    for a in ENVIRONMENTS:
        for b in ENVIRONMENTS:
            if a < b:
                assert np.max(np.abs(signature[a] - signature[b])) > 1.0, (a, b)
    concave = {e for e, w in loops.items() if turn(w).min() < -1e-9}
    assert concave == {"5"}


@pytest.mark.parametrize("environment,n", LAYOUTS)
def test_every_landmark_is_seen_in_one_contiguous_pass_per_lap(environment, n):
    world = make_world(environment, n)
    assert world.n_landmarks == n and world.name == environment
    _, runs = visible_runs(environment, n)
    for m, per_lap in enumerate(runs):
        for k, idx in enumerate(per_lap, start=1):
            assert len(idx) >= 3, f"landmark {m} seen at only {len(idx)} observation steps of lap {k}"
            assert idx[-1] - idx[0] + 1 == len(idx), f"landmark {m}: more than one run in lap {k}: {idx}"
    stats = visibility_stats(world)
    assert np.all(stats["runs_per_lap"] == 1)
    assert np.array_equal(stats["steps_per_lap"], [[len(i) for i in per_lap] for per_lap in runs])


@pytest.mark.parametrize("environment,n", LAYOUTS)
def test_landmarks_lie_1_to_4_m_from_the_true_path(environment, n):
    world = make_world(environment, n)
    d = distance_to_polyline(world.landmarks, truth(environment).poses[:, :2])
    assert d.min() >= 1.0 - 1e-9 and d.max() <= 4.0, (d.min(), d.max())
    spacing = np.linalg.norm(world.landmarks[:, None] - world.landmarks[None], axis=2)
    np.fill_diagonal(spacing, np.inf)
    assert spacing.min() >= 1.0


def test_mean_landmarks_in_view_is_about_1_2_3():
    lines, failures = [], []
    for environment, n in LAYOUTS:
        vis, _ = visible_runs(environment, n)
        mean = float(vis.sum(axis=1).mean())
        target = n / 25
        lines.append(f"env {environment}, {n} landmarks: {mean:.2f} in view (target {target:.0f})")
        if abs(mean - target) > 0.3 * target:
            failures.append(lines[-1])
        assert visibility_stats(make_world(environment, n))["mean_in_view"] == pytest.approx(mean)
    print("\n" + "\n".join(lines))
    assert not failures, failures


def test_visibility_stats_reports_a_landmark_seen_twice_per_lap():
    # A landmark just past waypoint 0 is seen at the end of a lap and again at the start of the next.
    world = make_world("2", 25)
    wp = world.waypoints
    ahead = (wp[1] - wp[0]) / np.linalg.norm(wp[1] - wp[0])
    seam = wp[0] + 2.0 * ahead + 2.0 * np.array([-ahead[1], ahead[0]])
    stats = visibility_stats(World(wp, np.vstack([world.landmarks[:1], seam])))
    assert stats["runs_per_lap"][0].tolist() == [1, 1, 1]
    assert stats["runs_per_lap"][1].tolist() == [2, 2, 2]


def test_make_world_is_deterministic_and_independent_of_the_global_rng():
    def digest(world):
        return hashlib.sha256(world.waypoints.tobytes() + world.landmarks.tobytes()).hexdigest()

    for e, n in LAYOUTS:
        a, b = make_world(e, n), make_world(e, n)
        assert np.array_equal(a.waypoints, b.waypoints) and np.array_equal(a.landmarks, b.landmarks)
    # A fresh process with a different global RNG state must rebuild the same 18 layouts.
    script = (
        "import hashlib, random, numpy as np\n"
        "np.random.seed(12345); random.seed(54321)\n"
        "from fastslam_lite.model.environments import make_world, ENVIRONMENTS, DENSITIES\n"
        "for e in ENVIRONMENTS:\n"
        "    for n in DENSITIES:\n"
        "        w = make_world(e, n)\n"
        "        print(hashlib.sha256(w.waypoints.tobytes() + w.landmarks.tobytes()).hexdigest())\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert out.stdout.split() == [digest(make_world(e, n)) for e, n in LAYOUTS]


def test_write_environments_round_trips_through_csv(tmp_path):
    paths = write_environments(tmp_path / "environments")
    assert [p.name for p in paths] == [f"env{e}_{n}.csv" for e, n in LAYOUTS]
    for (e, n), path in zip(LAYOUTS, paths):
        assert path.read_text().splitlines()[0] == "kind,x,y"
        back = World.from_csv(path, name=e)
        world = make_world(e, n)
        assert back.name == world.name
        assert np.array_equal(back.waypoints, world.waypoints)
        assert np.array_equal(back.landmarks, world.landmarks)


@pytest.mark.parametrize("environment", ["7", "0", "", 5, "env5"])
def test_unknown_environment_is_refused(environment):
    with pytest.raises(ValueError, match=r"^environment: unknown .*; allowed: 1, 2, 3, 4, 5, 6$"):
        make_world(environment, 25)


@pytest.mark.parametrize("landmarks", [0, 24, 60, 100, "25"])
def test_unknown_density_is_refused(landmarks):
    with pytest.raises(ValueError, match=r"^landmarks: unknown .*; allowed: 25, 50, 75$"):
        make_world("1", landmarks)
