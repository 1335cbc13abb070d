"""The measured numbers of ``docs/real-data.md``, recomputed from the data:

    python -m fastslam_lite.model.datasets.report [DATASETS_ROOT]

(the root holds ``mrclam/`` and ``victoria-park/``; default :func:`default_folder`'s).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pandas as pd

from fastslam_lite.model.datasets import DATASETS_ENV, default_folder
from fastslam_lite.model.datasets.calibration import (
    CalibrationSettings,
    calibrate,
    command_residuals,
    command_windows,
    truth_velocities,
)
from fastslam_lite.model.datasets.gps import GpsRule, check_gps
from fastslam_lite.model.datasets.motion import dead_reckoning, dead_reckoning_from
from fastslam_lite.model.datasets.mrclam import load_mrclam, robots_of
from fastslam_lite.model.datasets.tables import read_log
from fastslam_lite.model.datasets.victoria_park import MAX_RANGE, MIN_RANGE, load_victoria_park, travelled


def mrclam_calibrations(folder, robots=None, settings: CalibrationSettings = CalibrationSettings()) -> dict:
    """``{robot: Calibration}`` for the robots of an MRCLAM folder (default all), default loader rules."""
    robots = robots_of(folder) if robots is None else robots
    return {robot: calibrate(load_mrclam(folder, robot), settings) for robot in robots}


def mrclam_table(calibrations: dict) -> pd.DataFrame:
    """One row of :meth:`Calibration.summary` per robot, plus the inlier share."""
    rows = [{"robot": robot, **cal.summary()} for robot, cal in calibrations.items()]
    return pd.DataFrame(rows).drop(columns="recording")


def pd_by_range(calibrations: dict) -> pd.DataFrame:
    """Per-image and per-second Pd by range bin, one row per (robot, bin)."""
    frames = []
    for robot, cal in calibrations.items():
        image, second = cal.detection_by_range, cal.detection_per_second
        frames.append(pd.DataFrame({"robot": robot, "range_lo": image.range_lo, "range_hi": image.range_hi,
                                    "trials": image.trials, "pd_image": image.pd, "ci_low": image.ci_low,
                                    "ci_high": image.ci_high, "seconds": second.trials, "pd_second": second.pd}))
    return pd.concat(frames, ignore_index=True)


def dead_reckoning_drift(recording, window: float, settings: CalibrationSettings = CalibrationSettings()) -> dict:
    """End-point error of dead reckoning over windows started on the truth, and the first-order
    budget of tests/model/test_datasets_real.py: ``sqrt(mean (T dv)^2 + mean v^2 mean (T^2 dw)^2)``."""
    starts = command_windows(recording, window, settings)
    residual = command_residuals(recording, starts, window)
    v, _ = truth_velocities(recording, starts, window)
    end = dead_reckoning_from(recording, starts, window, recording.truth_at(starts))
    error = np.hypot(*(end[:, :2] - recording.truth_at(starts + window)[:, :2]).T)
    budget = np.sqrt(np.mean((window * residual.v_residual) ** 2)
                     + np.mean(v ** 2) * np.mean((window ** 2 * residual.w_residual) ** 2))
    return {"windows": len(starts), "median_m": float(np.median(error)), "rms_m": float(np.sqrt(np.mean(error ** 2))),
            "budget_rms_m": float(budget)}


def mrclam_log_facts(folder, robots=None) -> pd.DataFrame:
    """Per robot: the span, the odometry's repeats and gaps, and what the rules drop."""
    robots = robots_of(folder) if robots is None else robots
    rows = []
    for robot in robots:
        odometry = read_log(folder, f"Robot{robot}_Odometry", 3)[:, 0]
        vicon = read_log(folder, f"Robot{robot}_Groundtruth", 4)[:, 0]
        images = read_log(folder, f"Robot{robot}_Measurement", 4)[:, 0]
        gaps = np.diff(odometry)
        kept = load_mrclam(folder, robot)
        every = load_mrclam(folder, robot, other_robots="clutter", unknown_barcodes="clutter")
        robots_only = load_mrclam(folder, robot, other_robots="clutter")
        rows.append({
            "robot": robot, "t0": kept.t0, "duration_s": kept.duration,
            "ends_s": f"odo {odometry[-1] - kept.t0:.0f} / meas {images[-1] - kept.t0:.0f} / vicon {vicon[-1] - kept.t0:.0f}",
            "odometry_rows": len(odometry), "repeated_times": int((gaps == 0).sum()),
            "gaps_over_0.1s": int((gaps > 0.1).sum()), "longest_gap_s": float(gaps.max()),
            "images": kept.n_scans, "empty_images_after_drop": int((np.diff(kept.scan_start) == 0).sum()),
            "landmark_detections": len(kept.z),
            "robot_detections": int((robots_only.landmark == -1).sum()),
            "unknown_barcode_detections": int((every.landmark == -1).sum() - (robots_only.landmark == -1).sum()),
            "longest_image_gap_s": float(np.diff(kept.scan_time).max()),
        })
    return pd.DataFrame(rows)


def victoria_park_numbers(folder, rule: GpsRule = GpsRule()) -> dict:
    """Counts of the Victoria Park recording and of its GPS check."""
    rec = load_victoria_park(folder, gps_rule=rule)
    t, xy, valid = rec.gps_time, rec.gps_xy, rec.gps_valid
    check = check_gps(t, xy, dead_reckoning(rec, t)[:, :2], rule)
    gap_before = np.r_[True, np.diff(t) > 1.0]
    step = np.hypot(*np.diff(xy, axis=0).T)
    excess = step - np.diff(travelled(rec, t))
    moving = np.flatnonzero(rec.controls[:, 0] > 0.1)
    at_rest = t < rec.segment_time[moving[0]] if moving.size else np.zeros(len(t), bool)
    scan_gap = np.diff(rec.scan_time)
    trees = read_log(folder, "measurements", 4)
    in_span = trees[(trees[:, 0] >= rec.t0) & (trees[:, 0] <= rec.t0 + rec.duration)]
    return {
        "tree_rows_in_span": len(in_span), "below_min_range": int((in_span[:, 1] < MIN_RANGE).sum()),
        "above_max_range": int((in_span[:, 1] > MAX_RANGE).sum()),
        "duration_s": rec.duration, "segments": len(rec.control_dt), "scans": rec.n_scans,
        "detections": len(rec.z), "median_scan_period_s": float(np.median(scan_gap)),
        "scan_intervals_over_0.3s": int((scan_gap > 0.3).sum()),
        "start_heading_rad": float(rec.start_pose[2]),
        "gps_fixes": len(t), "gps_valid": int(valid.sum()), "gps_invalid": int((~valid).sum()),
        "invalid_first_after_gap": int((~valid & gap_before).sum()),
        "invalid_unchecked": int((~valid & (check.neighbours < rule.min_fixes)).sum()),
        "gps_gaps_over_1s": int((np.diff(t) > 1.0).sum()), "longest_gps_gap_s": float(np.diff(t).max()),
        "invalid_over_10m": int((~valid & (check.residual > 10.0)).sum()),
        "invalid_runs": int(np.sum(np.diff(np.r_[0, (~valid).astype(int)]) == 1)),
        "longest_invalid_run_fixes": int(max((len(r) for r in np.split(~valid, np.flatnonzero(np.diff(valid)) + 1)
                                              if r.size and r[0]), default=0)),
        "largest_excluded_residual_m": float(check.residual[~valid].max()) if (~valid).any() else 0.0,
        "median_valid_residual_m": float(np.median(check.residual[valid])),
        "p99_valid_residual_m": float(np.quantile(check.residual[valid], 0.99)),
        "raw_max_step_excess_m": float(excess.max()),
        "valid_max_step_excess_m": float(excess[valid[:-1] & valid[1:]].max()),
        "gps_at_rest_xy": xy[at_rest].mean(axis=0).round(2).tolist() if at_rest.any() else None,
    }


def _markdown(frame: pd.DataFrame, digits: int = 3) -> str:
    cols = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in frame.itertuples(index=False):
        cells = [str(int(v)) if isinstance(v, (float, np.floating)) and float(v).is_integer() and abs(v) >= 1
                 else f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv:
        os.environ[DATASETS_ENV] = argv[0]
    print("## MRCLAM 6: the logs\n")
    facts = mrclam_log_facts(default_folder("mrclam6")).set_index("robot").T
    facts.columns = [f"robot {r}" for r in facts.columns]
    print(_markdown(facts.reset_index().rename(columns={"index": "quantity"}), 3))
    print()
    calibrations = mrclam_calibrations(default_folder("mrclam6"))
    table = mrclam_table(calibrations)
    print("## MRCLAM 6: calibration per robot\n")
    wide = table.set_index("robot").T
    wide.columns = [f"robot {r}" for r in wide.columns]
    print(_markdown(wide.reset_index().rename(columns={"index": "quantity"}), 4))
    print("\n## MRCLAM 6: command noise by window\n")
    noise = pd.concat([cal.command_noise_by_window.assign(robot=r) for r, cal in calibrations.items()])
    print(_markdown(noise[["robot", "window", "n", "bias_v", "sigma_v", "bias_w", "sigma_w"]], 4))
    print("\n## MRCLAM 6: detection probability by range\n")
    print(_markdown(pd_by_range(calibrations), 3))
    print("\n## MRCLAM 6: residuals by range\n")
    print(_markdown(pd.concat([cal.residuals_by_range.assign(robot=r) for r, cal in calibrations.items()]), 4))
    print("\n## MRCLAM 6: dead reckoning from the Vicon pose\n")
    drift = pd.DataFrame([{"robot": r, "window_s": w, **dead_reckoning_drift(load_mrclam(default_folder("mrclam6"), r), w)}
                          for r in calibrations for w in (10.0, 60.0)])
    print(_markdown(drift, 3))
    print("\n## Victoria Park\n")
    for key, value in victoria_park_numbers(default_folder("victoria-park")).items():
        print(f"- {key}: {value:.4g}" if isinstance(value, float) else f"- {key}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
