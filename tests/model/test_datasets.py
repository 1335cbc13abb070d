"""Real-data layer without the real data: loaders on small files written here, the motion models
against hand-worked arcs and the README's equations, calibration on synthetic drives with known noise."""

import lzma
import math

import numpy as np
import pytest
from scipy import integrate, stats

from fastslam_lite.errors import ConfigError, DatasetError
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.datasets import DATASETS_ENV, default_folder
from fastslam_lite.model.datasets.calibration import (
    CalibrationSettings, DetectionTable, calibrate, proportion_interval, robust_noise)
from fastslam_lite.model.datasets.gps import GpsRule, check_gps, rigid_fit
from fastslam_lite.model.datasets.motion import (
    ackermann, between, compose, dead_reckoning, dead_reckoning_from, segment_poses, unicycle)
from fastslam_lite.model.datasets.mrclam import load_mrclam
from fastslam_lite.model.datasets.recording import Recording
from fastslam_lite.model.datasets.victoria_park import load_victoria_park

# --- small MRCLAM files ----------------------------------------------------------------------------

# Subjects 1-2 robots (barcodes 5, 14), 6-8 landmarks (barcodes 63, 81, 7); barcode 99 is nobody.
BARCODES = [(1, 5), (2, 14), (6, 63), (7, 81), (8, 7)]
LANDMARKS = [(6, 1.0, 2.0, 0.001, 0.001), (7, -3.0, 0.5, 0.001, 0.001), (8, 4.0, -1.0, 0.001, 0.001)]
# time, v, w; 100.5 is logged twice (the second row is the one held); 101.2 -> 103.0 is a gap.
ODOMETRY = [(100.0, 0.1, 0.0), (100.5, 0.2, 0.3), (100.5, 0.25, -0.3), (101.2, 0.1, 0.1),
            (103.0, 0.0, 0.0), (104.0, 0.1, 0.0)]
# time, barcode, range, bearing: images at 100.2 (landmark + robot), 100.5 (nobody only),
# 101.7 (two landmarks), 103.5 (one landmark, bearing past pi), 104.1 (after Vicon ends).
MEASUREMENTS = [(100.2, 63, 2.0, 0.1), (100.2, 14, 3.0, -0.2), (100.5, 99, 1.5, 0.0),
                (101.7, 81, 4.0, 0.3), (101.7, 7, 3.5, -0.4), (103.5, 63, 2.5, 3.5),
                (104.1, 7, 1.0, 0.0)]


def vicon_rows():
    """Vicon every 0.1 s from 99.9 to 103.8 s, heading turning at 0.5 rad/s through +-pi."""
    t = np.round(np.arange(99.9, 103.85, 0.1), 3)
    heading = wrap_angle(2.9 + 0.5 * (t - 99.9))
    return [(ti, 0.1 * (ti - 99.9), 0.5, h) for ti, h in zip(t, heading)]


def write_table(folder, stem, rows, compress):
    text = "# UTIAS-style header\n# Time [s] ...\n" + "".join(
        " \t ".join(repr(float(v)) if isinstance(v, float) else str(v) for v in row) + "\n" for row in rows)
    if compress:
        (folder / f"{stem}.dat.xz").write_bytes(lzma.compress(text.encode()))
    else:
        (folder / f"{stem}.dat").write_text(text)


def write_mrclam(folder, compress=False, **override):
    folder.mkdir(parents=True, exist_ok=True)
    tables = {"Barcodes": BARCODES, "Landmark_Groundtruth": LANDMARKS, "Robot1_Odometry": ODOMETRY,
              "Robot1_Measurement": MEASUREMENTS, "Robot1_Groundtruth": vicon_rows()}
    tables.update(override)
    for stem, rows in tables.items():
        write_table(folder, stem, rows, compress)
    return folder


@pytest.fixture(params=[False, True], ids=["dat", "dat.xz"])
def mrclam_folder(tmp_path, request):
    return write_mrclam(tmp_path / "MRCLAM_Dataset7", compress=request.param)


def test_mrclam_round_trip(mrclam_folder):
    rec = load_mrclam(mrclam_folder, 1, command_lag=0.0)
    # Span: latest start (the first image, 100.2) to earliest end (Vicon, 103.8).
    assert rec.name == "MRCLAM7 robot 1" and rec.motion_model == "unicycle"
    assert rec.t0 == pytest.approx(100.2) and rec.duration == pytest.approx(3.6, abs=1e-9)
    np.testing.assert_allclose(rec.scan_time, [0.0, 0.3, 1.5, 3.3], atol=1e-9)
    np.testing.assert_array_equal(rec.landmark_ids, [6, 7, 8])
    np.testing.assert_allclose(rec.landmarks, [[1.0, 2.0], [-3.0, 0.5], [4.0, -1.0]])
    # Known landmarks only (default rules drop the robot and the nobody); the 100.5 image is empty.
    np.testing.assert_array_equal(np.diff(rec.scan_start), [1, 0, 2, 1])
    np.testing.assert_array_equal(rec.landmark, [0, 1, 2, 0])
    np.testing.assert_allclose(rec.z[:, 0], [2.0, 4.0, 3.5, 2.5])
    np.testing.assert_allclose(rec.z[:, 1], [0.1, 0.3, -0.4, 3.5 - 2 * math.pi])
    # The start pose is Vicon's at 100.2 (x = 0.03, heading 2.9 + 0.15).
    np.testing.assert_allclose(rec.start_pose, [0.03, 0.5, 3.05], atol=1e-9)


def test_mrclam_rules_for_robots_and_unknown_barcodes(mrclam_folder):
    both = load_mrclam(mrclam_folder, 1, other_robots="clutter", unknown_barcodes="clutter", command_lag=0.0)
    np.testing.assert_array_equal(np.diff(both.scan_start), [2, 1, 2, 1])
    np.testing.assert_array_equal(both.landmark, [0, -1, -1, 1, 2, 0])
    robots = load_mrclam(mrclam_folder, 1, other_robots="clutter", command_lag=0.0)
    np.testing.assert_array_equal(robots.landmark, [0, -1, 1, 2, 0])
    np.testing.assert_allclose(robots.z[1], [3.0, -0.2])
    nobody = load_mrclam(mrclam_folder, 1, unknown_barcodes="clutter", command_lag=0.0)
    np.testing.assert_array_equal(np.diff(nobody.scan_start), [1, 1, 2, 1])
    np.testing.assert_allclose(nobody.z[1], [1.5, 0.0])


def held_command(t_abs, lag):
    """The command in force at absolute time t: the last odometry row logged at or before t - lag."""
    rows = [r for r in ODOMETRY if r[0] + lag <= t_abs + 1e-9]
    return rows[-1][1:]


@pytest.mark.parametrize("lag", [0.0, 0.15])
def test_mrclam_segments_tile_time_and_hold_commands(mrclam_folder, lag):
    rec = load_mrclam(mrclam_folder, 1, command_lag=lag)
    assert np.all(rec.control_dt > 0)
    assert rec.segment_time[-1] == pytest.approx(103.8 - rec.t0, abs=1e-9)
    # Every scan is exactly a boundary, and scan_after counts the segments before it.
    np.testing.assert_array_equal(rec.segment_time[rec.scan_after], rec.scan_time)
    assert np.all(np.diff(rec.scan_after) > 0)
    # Command boundaries inside the span (shifted by the lag) are boundaries too.
    for t_cmd in (100.5, 101.2, 103.0):
        assert np.min(np.abs(rec.segment_time - (t_cmd + lag - rec.t0))) < 1e-9
    # Zero-order hold, the later of two rows with one timestamp, held through the gap.
    middle = rec.segment_time[:-1] + rec.control_dt / 2
    expected = np.array([held_command(rec.t0 + m, lag) for m in middle])
    np.testing.assert_allclose(rec.controls, expected)
    assert rec.command_lag == lag


def test_mrclam_csr_matches_file_rows(mrclam_folder):
    rec = load_mrclam(mrclam_folder, 1, other_robots="clutter", unknown_barcodes="clutter", command_lag=0.0)
    rows = [r for r in MEASUREMENTS if r[0] <= 103.8 + 1e-9]
    times = sorted({r[0] for r in rows})
    assert rec.n_scans == len(times)
    for j, t in enumerate(times):
        z, _ = rec.scan(j)
        expected = [(r[2], wrap_angle(r[3])) for r in rows if r[0] == t]
        np.testing.assert_allclose(z, np.array(expected).reshape(-1, 2))
        assert rec.scan_time[j] == pytest.approx(t - rec.t0, abs=1e-9)
    np.testing.assert_array_equal(rec.scan_of_detection, np.repeat(np.arange(rec.n_scans), np.diff(rec.scan_start)))


def test_mrclam_start_end_cut_the_span(mrclam_folder):
    rec = load_mrclam(mrclam_folder, 1, command_lag=0.0, start=100.4, end=102.0)
    assert rec.t0 == pytest.approx(100.4) and rec.duration == pytest.approx(1.6, abs=1e-9)
    np.testing.assert_allclose(rec.scan_time, [0.1, 1.3], atol=1e-9)
    assert rec.truth_time[0] <= 0 and rec.truth_time[-1] >= rec.duration - 1e-9


def test_truth_interpolates_heading_on_the_circle(mrclam_folder):
    rec = load_mrclam(mrclam_folder, 1, command_lag=0.0)
    # Vicon heading crosses pi between 100.3 (3.10) and 100.4 (3.15 wrapped): half-way is 3.125.
    t_abs = 100.35
    got = rec.truth_at([t_abs - rec.t0])[0]
    assert wrap_angle(got[2] - 3.125) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(DatasetError, match="times"):
        rec.truth_at([rec.truth_time[-1] + 1.0])


def test_mrclam_errors_name_file_or_parameter(tmp_path):
    folder = write_mrclam(tmp_path / "ds")
    with pytest.raises(DatasetError, match="robot: expected one of \\[1, 2\\]"):
        load_mrclam(folder, 3)
    with pytest.raises(DatasetError, match="other_robots"):
        load_mrclam(folder, 1, other_robots="keep")
    with pytest.raises(DatasetError, match="unknown_barcodes"):
        load_mrclam(folder, 1, unknown_barcodes=None)
    with pytest.raises(DatasetError, match="Robot2_Odometry.dat or Robot2_Odometry.dat.xz: no such file"):
        load_mrclam(folder, 2)
    assert issubclass(DatasetError, ConfigError)

    bad = write_mrclam(tmp_path / "cols", Robot1_Measurement=[r[:3] for r in MEASUREMENTS])
    with pytest.raises(DatasetError, match="Robot1_Measurement.dat: expected 4 columns, found 3"):
        load_mrclam(bad, 1)
    ragged = write_mrclam(tmp_path / "ragged", Robot1_Odometry=ODOMETRY[:2] + [(101.0, 0.1)] + ODOMETRY[3:])
    with pytest.raises(DatasetError, match="Robot1_Odometry.dat: data row 3"):
        load_mrclam(ragged, 1)
    text = write_mrclam(tmp_path / "text", Robot1_Odometry=ODOMETRY[:1] + [(100.5, "fast", 0.0)] + ODOMETRY[2:])
    with pytest.raises(DatasetError, match="'fast' is not a finite number"):
        load_mrclam(text, 1)
    backwards = write_mrclam(tmp_path / "order", Robot1_Odometry=[ODOMETRY[0], ODOMETRY[3], ODOMETRY[1]])
    with pytest.raises(DatasetError, match="Robot1_Odometry.dat: time decreases at data row 3"):
        load_mrclam(backwards, 1)
    no_position = write_mrclam(tmp_path / "lm", Landmark_Groundtruth=LANDMARKS[:2])
    with pytest.raises(DatasetError, match="no position for landmark subject\\(s\\) \\[8\\]"):
        load_mrclam(no_position, 1)
    with pytest.raises(DatasetError, match="is not a folder"):
        load_mrclam(tmp_path / "nowhere", 1)
    with pytest.raises(DatasetError, match="share no time"):
        load_mrclam(folder, 1, start=103.9)


def test_default_folder(monkeypatch, tmp_path):
    monkeypatch.delenv(DATASETS_ENV, raising=False)
    import fastslam_lite
    from pathlib import Path
    repository = Path(fastslam_lite.__file__).resolve().parents[1]
    assert default_folder("mrclam6") == repository.parent / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6"
    monkeypatch.setenv(DATASETS_ENV, str(tmp_path))
    assert default_folder("victoria-park") == tmp_path / "victoria-park"
    with pytest.raises(DatasetError, match="name"):
        default_folder("kitti")


def minimal_recording(**override):
    fields = dict(name="r", motion_model="unicycle", t0=0.0, start_pose=np.zeros(3),
                  controls=np.ones((2, 2)), control_dt=np.array([0.5, 0.5]), scan_time=np.array([0.5]),
                  scan_after=np.array([1]), scan_start=np.array([0, 1]), z=np.array([[1.0, 0.2]]),
                  landmark=np.array([0]), landmark_ids=np.array([6]), landmarks=np.array([[1.0, 1.0]]))
    fields.update(override)
    return Recording(**fields)


@pytest.mark.parametrize("override, message", [
    (dict(controls=np.array([[1.0, np.nan], [1.0, 1.0]])), "controls: holds NaN"),
    (dict(control_dt=np.array([0.5, 0.0])), "control_dt: segment 1"),
    (dict(controls=np.ones((3, 2))), "controls, control_dt: lengths differ"),
    (dict(scan_time=np.array([0.4])), "scan_time: scan 0"),
    (dict(scan_start=np.array([0, 2])), "scan_start"),
    (dict(landmark=np.array([1])), "landmark: indices"),
    (dict(z=np.array([[1.0, 4.0]])), "bearings must be wrapped"),
    (dict(motion_model="bicycle"), "motion_model"),
    (dict(truth_time=np.array([0.0, 0.5]), truth_pose=np.zeros((2, 3))), "truth_time: must cover"),
    (dict(scan_after=np.array([1.5])), "scan_after: must hold integers"),
])
def test_recording_validation(override, message):
    minimal_recording()  # the base is valid
    with pytest.raises(DatasetError, match=message):
        minimal_recording(**override)


def test_recording_arrays_are_read_only():
    rec = minimal_recording()
    with pytest.raises(ValueError):
        rec.controls[0, 0] = 5.0


# --- Victoria Park files ------------------------------------------------------------------------------


def test_victoria_park_small_files(tmp_path):
    # 40 Hz straight drive at 2 m/s along heading 0.3; GPS on the laser's path, one 30 m jump.
    t = np.round(np.arange(0.0, 20.0 + 1e-9, 0.025), 3)
    inputs = [(ti, 2.0 if ti >= 1.0 else 0.0, 0.0) for ti in t]
    phi0 = 0.3
    gps_t = np.round(np.arange(0.1, 19.9, 0.2), 3)
    d = 2.0 * np.clip(gps_t - 1.0, 0, None)
    gps_xy = np.column_stack([d * math.cos(phi0), d * math.sin(phi0)]) + [-1.0, 0.5]
    gps_xy[60] += [30.0, 0.0]
    gps = [(ti, x, y) for ti, (x, y) in zip(gps_t, gps_xy)]
    # Scans at 0.2 s: a tree at (20, 3) and (40, -6) in the laser frame, bearing 0..pi (+pi/2).
    trees = []
    for ts in np.round(np.arange(0.05, 19.9, 0.2), 3):
        for r, b, dia in ((4.0, 0.1, 0.3), (20.0, 0.2, 0.5), (75.0, -0.3, 0.4)):
            trees.append((ts, r, b + math.pi / 2, dia))
    for compress in (False, True):
        folder = tmp_path / f"vp{int(compress)}"
        folder.mkdir()
        write_table(folder, "inputs", inputs, compress)
        write_table(folder, "measurements", trees, compress)
        write_table(folder, "gps", gps, compress)
        rec = load_victoria_park(folder)
        assert rec.motion_model == "ackermann" and rec.t0 == pytest.approx(0.05)
        # 4 m and 75 m are outside the default 5-70 m; each scan keeps its 20 m tree.
        np.testing.assert_allclose(rec.z, np.tile([20.0, 0.2], (rec.n_scans, 1)), atol=1e-12)
        np.testing.assert_allclose(rec.diameter, 0.5)
        assert np.all(rec.landmark == -1) and rec.landmarks is None and len(rec.landmark_ids) == 0
        # The jump is the one invalid fix; the start heading is the path's direction.
        jump_time = gps_t[60] - rec.t0
        np.testing.assert_array_equal(np.flatnonzero(~rec.gps_valid), np.flatnonzero(np.isclose(rec.gps_time, jump_time)))
        assert rec.start_pose[2] == pytest.approx(phi0, abs=1e-6)
        np.testing.assert_array_equal(rec.start_pose[:2], [0.0, 0.0])
    wide = load_victoria_park(folder, min_range=1.0, max_range=80.0)
    assert len(wide.z) == 3 * wide.n_scans
    with pytest.raises(DatasetError, match="max_range"):
        load_victoria_park(folder, min_range=10.0, max_range=5.0)
    with pytest.raises(DatasetError, match="inputs.dat or inputs.dat.xz: no such file"):
        load_victoria_park(tmp_path)


def test_rigid_fit_and_gps_check_find_a_constant_offset_stretch():
    rng = np.random.default_rng(11)
    t = np.arange(0, 60, 0.2)
    path = np.column_stack([3.0 * t, 10 * np.sin(t / 8)])
    theta, shift = 0.4, np.array([5.0, -2.0])
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    gps = path @ rot.T + shift + rng.normal(0, 0.2, path.shape)
    got_theta, got_shift = rigid_fit(path, gps)
    assert got_theta == pytest.approx(theta, abs=0.01) and np.allclose(got_shift, shift, atol=0.1)
    bad = (t > 30) & (t < 33)  # 3 s of fixes 6 m off: consistent with each other, not with the path
    gps[bad] += [6.0, 0.0]
    gps[100] += [0.0, 80.0]
    check = check_gps(t, gps, path, GpsRule(window=10.0, tolerance=2.0))
    expected = bad.copy()
    expected[100] = True
    np.testing.assert_array_equal(~check.valid, expected)


# --- motion models ---------------------------------------------------------------------------------


def test_unicycle_hand_worked_arc_and_straight_limit():
    # Heading north at (1, 2), v = 1, w = 0.5 for pi s: a quarter circle of radius 2 about (-1, 2).
    out = unicycle(np.array([1.0, 2.0, math.pi / 2]), np.array([1.0, 0.5]), math.pi)
    np.testing.assert_allclose(out, [-1.0, 4.0, -math.pi], atol=1e-12)
    straight = unicycle(np.array([1.0, 2.0, 0.3]), np.array([2.0, 0.0]), 1.5)
    np.testing.assert_allclose(straight, [1.0 + 3 * math.cos(0.3), 2.0 + 3 * math.sin(0.3), 0.3], atol=1e-15)
    tiny = unicycle(np.array([1.0, 2.0, 0.3]), np.array([2.0, 1e-9]), 1.5)
    np.testing.assert_allclose(tiny, straight, atol=1e-8)


def test_unicycle_matches_division_form_and_broadcasts():
    rng = np.random.default_rng(5)
    poses = rng.uniform(-3, 3, (4, 5, 3))
    controls = np.stack([rng.uniform(-1, 1, (4, 5)), rng.uniform(-2, 2, (4, 5))], axis=-1)
    dt = rng.uniform(0.1, 2.0, (4, 5))
    out = unicycle(poses, controls, dt)
    v, w, phi = controls[..., 0], controls[..., 1], poses[..., 2]
    x = poses[..., 0] + v / w * (np.sin(phi + w * dt) - np.sin(phi))
    y = poses[..., 1] + v / w * (np.cos(phi) - np.cos(phi + w * dt))
    np.testing.assert_allclose(out[..., 0], x, atol=1e-12)
    np.testing.assert_allclose(out[..., 1], y, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(out[..., 2] - phi - w * dt), 0, atol=1e-12)


def readme_rates(pose, V, G):
    """The README's continuous model: Vc = V / (1 - tan(G) H / L) and the laser's velocities."""
    L, H, a, b = 2.83, 0.76, 3.78, 0.50
    vc = V / (1 - math.tan(G) * H / L)
    x, y, phi = pose
    return np.array([vc * math.cos(phi) - vc / L * math.tan(G) * (a * math.sin(phi) + b * math.cos(phi)),
                     vc * math.sin(phi) + vc / L * math.tan(G) * (a * math.cos(phi) - b * math.sin(phi)),
                     vc * math.tan(G) / L])


@pytest.mark.parametrize("V, G", [(3.0, 0.3), (2.0, -0.5), (4.0, 0.0), (1.5, 0.05)])
def test_ackermann_against_the_readme_equations(V, G):
    pose = np.array([2.0, -1.0, 0.7])
    # One published step is one Euler step of the README's equations.
    np.testing.assert_allclose(ackermann(pose, np.array([V, G]), 0.025), pose + 0.025 * readme_rates(pose, V, G), atol=1e-15)
    # The exact arc solves them: compare with a tight numerical integration over 2 s.
    sol = integrate.solve_ivp(lambda t, s: readme_rates(s, V, G), (0.0, 2.0), pose, rtol=1e-11, atol=1e-12)
    exact = ackermann(pose, np.array([V, G]), 2.0, exact=True)
    np.testing.assert_allclose(exact[:2], sol.y[:2, -1], atol=1e-8)
    assert wrap_angle(exact[2] - sol.y[2, -1]) == pytest.approx(0.0, abs=1e-8)
    # Euler steps converge to it at first order: 10x the steps, about a tenth of the error.
    errors = []
    for n in (40, 400):
        p = pose.copy()
        for _ in range(n):
            p = ackermann(p, np.array([V, G]), 2.0 / n)
        errors.append(np.hypot(*(p[:2] - exact[:2])))
    if G != 0:
        assert 7 < errors[0] / errors[1] < 13
    else:
        assert errors[1] < 1e-12


def test_compose_between_inverse():
    rng = np.random.default_rng(8)
    a, b = rng.uniform(-4, 4, (2, 10, 3))
    np.testing.assert_allclose(compose(a, between(a, b))[..., :2], b[..., :2], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(compose(a, between(a, b))[..., 2] - b[..., 2]), 0, atol=1e-12)


@pytest.mark.parametrize("model", ["unicycle", "ackermann"])
def test_dead_reckoning_equals_step_by_step(model):
    rng = np.random.default_rng(21)
    T = 300
    dt = rng.uniform(0.005, 0.05, T)
    if model == "unicycle":
        controls = np.column_stack([rng.uniform(0, 0.3, T), rng.uniform(-1, 1, T)])
    else:
        controls = np.column_stack([rng.uniform(0, 4, T), rng.uniform(-0.5, 0.5, T)])
    scan_after = np.sort(rng.choice(np.arange(1, T + 1), 40, replace=False))
    rec = Recording(name="s", motion_model=model, t0=0.0, start_pose=np.array([1.0, -2.0, 3.0]), controls=controls,
                    control_dt=dt, scan_time=np.concatenate([[0], np.cumsum(dt)])[scan_after],
                    scan_after=scan_after, scan_start=np.zeros(41, dtype=int), z=np.zeros((0, 2)),
                    landmark=np.zeros(0, dtype=int), landmark_ids=np.zeros(0, dtype=int))
    step = unicycle if model == "unicycle" else (lambda p, c, d: ackermann(p, c, d))
    poses = [rec.start_pose]
    for k in range(T):
        poses.append(step(poses[-1], controls[k], dt[k]))
    poses = np.array(poses)
    got = dead_reckoning(rec)
    np.testing.assert_allclose(got[:, :2], poses[scan_after, :2], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(got[:, 2] - poses[scan_after, 2]), 0, atol=1e-9)
    # Between boundaries: the boundary pose moved by the held command for the rest of the way.
    k = 123
    t = rec.segment_time[k] + 0.4 * dt[k]
    np.testing.assert_allclose(dead_reckoning(rec, [t])[0, :2], step(poses[k], controls[k], 0.4 * dt[k])[:2], atol=1e-9)
    # A window started from another pose is the same motion carried rigidly.
    starts = np.array([0.3, 1.1])
    end = dead_reckoning_from(rec, starts, 2.0, np.zeros((2, 3)))
    np.testing.assert_allclose(end, between(dead_reckoning(rec, starts), dead_reckoning(rec, starts + 2.0)), atol=1e-12)


# --- calibration on a synthetic drive with known noise -----------------------------------------------

SIGMA_RANGE, SIGMA_BEARING = 0.1, 0.02
SIGMA_V_STEP, SIGMA_W_STEP = 0.05, 0.3   # per 10 ms command step
LAG_STEPS = 17                           # commands lead the motion by 0.17 s
FOV = (-0.5, 0.45, 0.8, 6.0)             # bearing min, max, range min, max


def true_pd(r):
    return np.where(r < 3.0, 0.8, 0.4)


@pytest.fixture(scope="module")
def synthetic():
    """A 10-minute drive at 100 Hz among 12 landmarks, with the noise and Pd above."""
    rng = np.random.default_rng(2024)
    dt, n = 0.01, 60_000
    # True controls: piecewise constant over random 0.5-2 s stretches, looping around the origin.
    change = np.cumsum(rng.integers(50, 200, n // 50))
    stretch = np.searchsorted(change, np.arange(n + LAG_STEPS), side="right")
    v_true = rng.uniform(0.05, 0.25, stretch.max() + 1)[stretch]
    w_true = rng.uniform(-0.2, 0.6, stretch.max() + 1)[stretch]
    truth_controls = np.column_stack([v_true, w_true])
    base = dict(name="synthetic", motion_model="unicycle", t0=1000.0, start_pose=np.array([0.0, -1.0, 0.0]),
                control_dt=np.full(n, dt), scan_time=np.zeros(0), scan_after=np.zeros(0, dtype=int),
                scan_start=np.zeros(1, dtype=int), z=np.zeros((0, 2)), landmark=np.zeros(0, dtype=int),
                landmark_ids=np.zeros(0, dtype=int))
    truth_rec = Recording(controls=truth_controls[:n], **base)
    truth_time = truth_rec.segment_time
    truth_pose = segment_poses(truth_rec)
    # Commands logged at t are the motion of t + lag, plus white noise per step.
    commands = truth_controls[LAG_STEPS:LAG_STEPS + n] + rng.normal(0, [SIGMA_V_STEP, SIGMA_W_STEP], (n, 2))

    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    radii = rng.uniform(1.5, 4.5, 12)
    landmarks = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
    # Images about every 0.3 s on the 10 ms grid.
    scan_after = np.cumsum(rng.integers(20, 41, 2000))
    scan_after = scan_after[scan_after < n]
    pose = truth_pose[scan_after]
    d = landmarks[None] - pose[:, None, :2]
    r = np.hypot(d[..., 0], d[..., 1])
    b = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - pose[:, None, 2])
    inside = (b >= FOV[0]) & (b <= FOV[1]) & (r >= FOV[2]) & (r <= FOV[3])
    detected = inside & (rng.random(r.shape) < true_pd(r))
    scan, lm = np.nonzero(detected)
    z = np.column_stack([r[scan, lm] + rng.normal(0, SIGMA_RANGE, scan.size),
                         b[scan, lm] + rng.normal(0, SIGMA_BEARING, scan.size)])
    # 2 % misreads far off in both residuals (the robust cut must drop them).
    bad = rng.random(scan.size) < 0.02
    z[bad, 0] += rng.uniform(1.0, 3.0, bad.sum())
    z[bad, 1] += rng.choice([-1, 1], bad.sum()) * rng.uniform(0.3, 0.6, bad.sum())
    z[:, 0] = np.abs(z[:, 0])
    z[:, 1] = wrap_angle(z[:, 1])
    rec = Recording(**{**base, "controls": commands, "scan_time": truth_time[scan_after], "scan_after": scan_after,
                       "scan_start": np.concatenate([[0], np.cumsum(np.bincount(scan, minlength=len(scan_after)))]),
                       "z": z, "landmark": lm, "landmark_ids": np.arange(6, 18), "landmarks": landmarks,
                       "truth_time": truth_time, "truth_pose": truth_pose})
    return rec, calibrate(rec), dict(trials=inside, detected=detected, r=r, bad=bad)


def sigma_within(estimate, sigma, n, k=4.0):
    # The sample standard deviation of n Gaussians has relative standard error ~ 1 / sqrt(2 (n - 1)).
    return abs(estimate / sigma - 1) <= k / math.sqrt(2 * (n - 1))


def test_calibration_recovers_measurement_noise(synthetic):
    rec, cal, truth = synthetic
    assert cal.range_noise.n == len(rec.z)
    assert cal.range_noise.n - cal.range_noise.n_inliers == truth["bad"].sum()
    n = cal.range_noise.n_inliers
    assert sigma_within(cal.range_noise.sigma, SIGMA_RANGE, n)
    assert sigma_within(cal.bearing_noise.sigma, SIGMA_BEARING, n)
    assert abs(cal.range_noise.bias) <= 4 * SIGMA_RANGE / math.sqrt(n)
    assert abs(cal.bearing_noise.bias) <= 4 * SIGMA_BEARING / math.sqrt(n)


def test_calibration_recovers_command_noise_and_lag(synthetic):
    rec, cal, _ = synthetic
    # Within one 10 ms command step: on the 5 ms grid, a half-step shift averages one draw less
    # fully into a window, which lowers the noise term of the squared residual a little.
    assert cal.lag == pytest.approx(LAG_STEPS * 0.01, abs=0.01)
    # A window of 50 steps averages 50 independent draws.
    steps = cal.settings.command_window / 0.01
    n = cal.speed_noise.n_inliers
    assert sigma_within(cal.speed_noise.sigma, SIGMA_V_STEP / math.sqrt(steps), n)
    assert sigma_within(cal.turn_rate_noise.sigma, SIGMA_W_STEP / math.sqrt(steps), n)
    # The noise is zero-mean: no bias beyond four standard errors.
    assert abs(cal.speed_noise.bias) <= 4 * cal.speed_noise.sigma / math.sqrt(n)
    assert abs(cal.turn_rate_noise.bias) <= 4 * cal.turn_rate_noise.sigma / math.sqrt(n)
    table = cal.command_noise_by_window
    for row in table.itertuples():
        assert sigma_within(row.sigma_w, SIGMA_W_STEP * math.sqrt(0.01 / row.window), row.n)


def test_calibration_field_of_view_and_detection_probability(synthetic):
    rec, cal, truth = synthetic
    # Quantiles of the detections lie near the true sector's edges.
    np.testing.assert_allclose([cal.fov.bearing_min, cal.fov.bearing_max], FOV[:2], atol=0.05)
    np.testing.assert_allclose([cal.fov.range_min, cal.fov.range_max], FOV[2:], atol=0.3)
    checked = 0
    for row in cal.detection_by_range.itertuples():
        p = 0.8 if row.range_hi <= 3.0 else 0.4 if row.range_lo >= 3.0 else None
        if p is None or row.trials < 30:
            continue
        checked += 1
        assert abs(row.pd - p) <= 4 * math.sqrt(p * (1 - p) / row.trials)
        assert row.ci_low <= row.pd <= row.ci_high
    assert checked >= 4
    assert cal.detection_by_range.trials.sum() == cal.detection_table.trials.sum()
    # The table's lookup: bins inside, zero outside the field of view.
    t = cal.detection
    assert t.pd.shape == (len(t.bin_edges_range) - 1, len(t.bin_edges_bearing) - 1)
    grid = cal.detection_table
    mid_r = (grid.range_lo + grid.range_hi).to_numpy() / 2
    mid_b = (grid.bearing_lo + grid.bearing_hi).to_numpy() / 2
    np.testing.assert_allclose(t(mid_r, mid_b), grid.pd.fillna(0).to_numpy())
    np.testing.assert_array_equal(t(np.array([0.1, 3.0, 9.0]), np.array([0.0, 1.2, 0.0])), 0.0)
    assert t(np.full((2, 3), 2.5), 0.0).shape == (2, 3)
    # Per second, a landmark is reported at least as often as per image.
    assert np.all(cal.detection_per_second.pd.to_numpy() >= cal.detection_by_range.pd.to_numpy() - 0.05)


def test_proportion_interval_is_clopper_pearson():
    k, n = np.array([0, 3, 50, 20]), np.array([10, 40, 50, 100])
    low, high = proportion_interval(k, n, 0.95)
    for i in range(len(k)):
        ci = stats.binomtest(int(k[i]), int(n[i])).proportion_ci(0.95, method="exact")
        assert low[i] == pytest.approx(ci.low, abs=1e-9) and high[i] == pytest.approx(ci.high, abs=1e-9)
    assert np.all(np.isnan(proportion_interval(np.array([0]), np.array([0]), 0.95)))


def test_robust_noise_cut():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(1.0, 0.5, 5000), [40.0, -30.0, 25.0]])
    est, keep = robust_noise(x, 5.0)
    assert est.n == 5003 and est.n_inliers == 5000 and not keep[-3:].any()
    assert sigma_within(est.sigma, 0.5, 5000) and abs(est.bias - 1.0) < 4 * 0.5 / math.sqrt(5000)


def test_detection_table_and_settings_validation():
    with pytest.raises(DatasetError, match="pd"):
        DetectionTable(np.array([1.0, 2.0]), np.array([-0.5, 0.5]), np.array([[1.2]]))
    with pytest.raises(DatasetError, match="command_window"):
        CalibrationSettings(command_window=0)
    with pytest.raises(DatasetError, match="needs the robot's truth"):
        calibrate(minimal_recording())
