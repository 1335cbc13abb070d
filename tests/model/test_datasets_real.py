"""The real data sets (read from ``default_folder``; skipped when absent): the loaders end to end,
dead reckoning against Vicon, calibration against raw residuals and counts, Victoria Park's GPS check.

Each data set is loaded once per module.
"""

import math

import numpy as np
import pytest
from scipy import stats

from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.datasets import default_folder
from fastslam_lite.model.datasets.calibration import calibrate, command_residuals, command_windows, truth_velocities
from fastslam_lite.model.datasets.gps import GpsRule
from fastslam_lite.model.datasets.motion import dead_reckoning, dead_reckoning_from
from fastslam_lite.model.datasets.mrclam import load_mrclam
from fastslam_lite.model.datasets.victoria_park import load_victoria_park, travelled

ROBOTS = [1, 2, 3, 4, 5]
WINDOW = 10.0  # s, the dead-reckoning windows


def _present(folder, stem):
    return (folder / f"{stem}.dat").is_file() or (folder / f"{stem}.dat.xz").is_file()


@pytest.fixture(scope="module")
def mrclam():
    folder = default_folder("mrclam6")
    if not _present(folder, "Barcodes"):
        pytest.skip(f"MRCLAM data set 6 not found at {folder}")
    out = {}
    for robot in ROBOTS:
        rec = load_mrclam(folder, robot)
        out[robot] = (rec, calibrate(rec))
    return out


@pytest.fixture(scope="module")
def victoria():
    folder = default_folder("victoria-park")
    if not _present(folder, "inputs"):
        pytest.skip(f"Victoria Park data set not found at {folder}")
    return load_victoria_park(folder)


@pytest.mark.parametrize("robot", ROBOTS)
def test_dead_reckoning_follows_vicon_within_command_noise(mrclam, robot):
    """Over 10 s windows started on the Vicon pose, the end-point error of dead reckoning must stay
    within the first-order budget of the command error measured over the same windows:

        e^2 ~ (T dv)^2 + (v T^2 dw)^2

    with dv, dw the window's mean command errors (raw RMS, bias included, no outlier cut) and v the
    RMS speed.  The lateral term is twice its value for a constant turn-rate error (v T^2 dw / 2),
    to allow for errors made early in a window.  The RMS over windows must not exceed the budget's
    RMS by more than three standard errors (1 / sqrt(2 n)).
    """
    rec, cal = mrclam[robot]
    starts = command_windows(rec, WINDOW, cal.settings)
    residual = command_residuals(rec, starts, WINDOW)
    v, _ = truth_velocities(rec, starts, WINDOW)
    budget = math.sqrt(np.mean((WINDOW * residual.v_residual) ** 2)
                       + np.mean(v ** 2) * np.mean((WINDOW ** 2 * residual.w_residual) ** 2))
    end = dead_reckoning_from(rec, starts, WINDOW, rec.truth_at(starts))
    error = np.hypot(*(end[:, :2] - rec.truth_at(starts + WINDOW)[:, :2]).T)
    n = len(starts)
    assert n > 50
    assert math.sqrt(np.mean(error ** 2)) <= budget * (1 + 3 / math.sqrt(2 * n))


def _raw_residuals(rec):
    """Range and bearing residuals of known-landmark detections, computed here from the recording."""
    known = rec.landmark >= 0
    scan = np.repeat(np.arange(rec.n_scans), np.diff(rec.scan_start))[known]
    pose = rec.truth_at(rec.scan_time[scan])
    d = rec.landmarks[rec.landmark[known]] - pose[:, :2]
    dr = rec.z[known, 0] - np.hypot(d[:, 0], d[:, 1])
    db = wrap_angle(rec.z[known, 1] - (np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2]))
    return dr, db


@pytest.mark.parametrize("robot", ROBOTS)
def test_measurement_noise_within_bounds_of_raw_residuals(mrclam, robot):
    rec, cal = mrclam[robot]
    dr, db = _raw_residuals(rec)

    def within(x, k=5.0):  # the documented rule: k robust sigmas (1.4826 MAD) from the median
        return np.abs(x - np.median(x)) <= k * 1.4826 * np.median(np.abs(x - np.median(x)))

    inliers = within(dr) & within(db)
    n = int(inliers.sum())
    assert cal.range_noise.n == len(dr) and cal.range_noise.n_inliers == n
    assert n >= 0.9 * len(dr)
    for estimate, raw in ((cal.range_noise, dr[inliers]), (cal.bearing_noise, db[inliers])):
        s = raw.std(ddof=1)
        low = s * math.sqrt((n - 1) / stats.chi2.ppf(0.995, n - 1))
        high = s * math.sqrt((n - 1) / stats.chi2.ppf(0.005, n - 1))
        assert low <= estimate.sigma <= high
        assert abs(estimate.bias - raw.mean()) <= 3 * s / math.sqrt(n)
    # The README's orders of magnitude (range 0.12-0.20 m, bearing 0.01-0.03 rad, measured differently).
    assert 0.05 < cal.range_noise.sigma < 0.3 and 0.003 < cal.bearing_noise.sigma < 0.05


@pytest.mark.parametrize("robot", ROBOTS)
def test_detection_probability_within_bounds_of_raw_counts(mrclam, robot):
    rec, cal = mrclam[robot]
    pose = rec.truth_at(rec.scan_time)
    d = rec.landmarks[None, :, :] - pose[:, None, :2]
    r = np.hypot(d[..., 0], d[..., 1])
    b = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - pose[:, None, 2])
    inside = cal.fov.contains(r, b)
    seen = np.zeros(r.shape, dtype=bool)
    for j in range(rec.n_scans):
        z, lm = rec.scan(j)
        seen[j, lm[lm >= 0]] = True
    k, n = int((inside & seen).sum()), int(inside.sum())
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    by_range = cal.detection_by_range
    assert by_range.trials.sum() == n
    assert ci.low <= by_range.detections.sum() / by_range.trials.sum() <= ci.high
    # Pd falls with range: the nearest well-sampled bin beats the farthest beyond doubt.
    sampled = by_range[by_range.trials >= 100]
    assert sampled.ci_low.iloc[0] > sampled.ci_high.iloc[-1]
    # The table's cells carry the per-bin estimates.
    grid = cal.detection_table
    np.testing.assert_allclose(cal.detection.pd.ravel(), grid.pd.fillna(0.0).to_numpy())
    assert np.all((grid.ci_low <= grid.pd) & (grid.pd <= grid.ci_high) | grid.trials.eq(0))


def test_fields_of_view_and_spans(mrclam):
    fov = {robot: cal.fov for robot, (_, cal) in mrclam.items()}
    # Robot 4's camera sees one side only; the others about +-0.5 rad.
    assert fov[4].bearing_min > -0.3
    assert all(fov[r].bearing_min < -0.45 and fov[r].bearing_max > 0.4 for r in (1, 2, 3, 5))
    # Robot 1's Vicon ends early, so its drive is the shortest by more than a minute.
    duration = {robot: rec.duration for robot, (rec, _) in mrclam.items()}
    assert duration[1] < min(duration[r] for r in (2, 3, 4, 5)) - 60


def test_mrclam_rules_on_the_real_files(mrclam):
    folder = default_folder("mrclam6")
    dropped = mrclam[3][0]
    both = load_mrclam(folder, 3, other_robots="clutter", unknown_barcodes="clutter")
    robots = load_mrclam(folder, 3, other_robots="clutter")
    assert np.all(dropped.landmark >= 0)
    assert (both.landmark == -1).sum() > (robots.landmark == -1).sum() > 0
    np.testing.assert_array_equal(both.scan_time, dropped.scan_time)
    assert len(dropped.z) == (both.landmark >= 0).sum()


def test_victoria_park_end_to_end(victoria):
    rec = victoria
    for name in ("controls", "control_dt", "scan_time", "z", "diameter", "gps_time", "gps_xy"):
        assert np.all(np.isfinite(getattr(rec, name))), name
    assert rec.n_scans > 7000 and len(rec.z) > 40_000
    assert np.all((rec.z[:, 0] >= 5.0) & (rec.z[:, 0] <= 70.0))
    assert np.all(np.abs(rec.z[:, 1]) <= math.pi / 2)
    assert np.all(rec.landmark == -1)
    np.testing.assert_array_equal(rec.segment_time[rec.scan_after], rec.scan_time)
    assert np.all(np.isfinite(dead_reckoning(rec)))


def test_victoria_park_gps_validity_excludes_the_jumps(victoria):
    rec = victoria
    t, xy, valid = rec.gps_time, rec.gps_xy, rec.gps_valid
    step = np.hypot(*np.diff(xy, axis=0).T)
    excess = step - np.diff(travelled(rec, t))  # GPS displacement beyond the car's own travel
    # A jump: a fix more than 10 m further from both its neighbours than the car moved.
    jump = np.flatnonzero((excess[:-1] > 10.0) & (excess[1:] > 10.0)) + 1
    assert jump.size > 0 and not valid[jump].any()
    # Consecutive valid fixes 0.2 s apart never move more than the car plus twice the tolerance.
    pair = valid[:-1] & valid[1:] & (np.diff(t) < 0.3)
    assert np.all(excess[pair] <= 2 * GpsRule().tolerance)
    assert excess.max() > 100.0  # the raw track does jump by that much
    assert 0.95 < valid.mean() < 1.0


def test_victoria_park_start_heading_fits_the_first_metres(victoria):
    rec = victoria
    early = rec.gps_valid & (travelled(rec, rec.gps_time) <= 40.0)

    def misfit(heading):
        start = rec.start_pose.copy()
        start[2] = heading
        moved = type(rec)(**{**{f: getattr(rec, f) for f in rec.__dataclass_fields__}, "start_pose": start})
        diff = rec.gps_xy[early] - dead_reckoning(moved, rec.gps_time[early])[:, :2]
        return np.median(np.hypot(*(diff - np.median(diff, axis=0)).T))

    best = misfit(rec.start_pose[2])
    assert best < 1.0
    assert misfit(rec.start_pose[2] + 0.1) > best and misfit(rec.start_pose[2] - 0.1) > best
