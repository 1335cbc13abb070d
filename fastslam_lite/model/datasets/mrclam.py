"""UTIAS MRCLAM (Leung, Halpern, Barfoot & Liu, IJRR 30(8), 2011): one robot's drive as a
:class:`~fastslam_lite.model.datasets.recording.Recording`.

Every data set folder (1-9) holds the same tables, as ``.dat`` or ``.dat.xz``:

=============================  ==========================================================
``Barcodes``                   subject, barcode (subjects 1-5 robots, 6-20 landmarks)
``Landmark_Groundtruth``       subject, x, y, x std, y std (Vicon)
``Robot<n>_Groundtruth``       time, x, y, heading (Vicon, ~100 Hz)
``Robot<n>_Odometry``          time, v, w: the logged velocity *commands*
``Robot<n>_Measurement``       time, barcode, range, bearing; one time = one camera image
=============================  ==========================================================

The measurement files' second column is the *barcode* (their header says subject).  The drive
spans the latest start to the earliest end of the robot's odometry (shifted by the command lag),
measurements and Vicon.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fastslam_lite.errors import DatasetError
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.datasets.recording import Recording
from fastslam_lite.model.datasets.segments import tile_segments
from fastslam_lite.model.datasets.tables import find_table, first_of_each_time, read_log, read_table

#: Subjects up to this number are robots, the rest landmarks (the data set's convention).
LAST_ROBOT_SUBJECT = 5

#: What to do with a detection that is not a known landmark: drop it, or keep it as clutter (-1).
RULES = ("drop", "clutter")

#: The turn-rate command leads the turning Vicon measures by this (s): the median over the five
#: robots of data set 6 of the lag that best aligns w (``calibrate`` of ``command_lag=0``
#: recordings gives 0.165, 0.17, 0.165, 0.205, 0.185 s; docs/real-data.md).
DEFAULT_COMMAND_LAG = 0.17


def barcode_subjects(folder) -> dict[int, int]:
    """The data set's barcode -> subject map (``Barcodes`` table), ``{barcode: subject}``."""
    table = read_table(folder, "Barcodes", 2).astype(np.int64)
    if len(np.unique(table[:, 1])) != len(table):
        raise DatasetError(f"{find_table(folder, 'Barcodes')}: a barcode is listed twice")
    return {int(b): int(s) for s, b in table}


def robots_of(folder) -> list[int]:
    """The robot numbers (subjects 1-5) that ``Barcodes`` lists."""
    return sorted(s for s in barcode_subjects(folder).values() if s <= LAST_ROBOT_SUBJECT)


def load_mrclam(folder, robot: int, other_robots: str = "drop", unknown_barcodes: str = "drop",
                command_lag: float = DEFAULT_COMMAND_LAG, start: float | None = None,
                end: float | None = None) -> Recording:
    """Load robot ``robot`` of the MRCLAM data set in ``folder``.

    Parameters
    ----------
    folder : str or Path
        A data set folder, e.g. ``.../MRCLAM_Dataset6``.
    robot : int
        Robot number, one of the robots in ``Barcodes`` (1-5).
    other_robots : {"drop", "clutter"}
        Detections of another robot's barcode: dropped, or kept with ``landmark = -1``.
    unknown_barcodes : {"drop", "clutter"}
        Detections of a barcode that belongs to no subject (a misread): dropped or kept as -1.
    command_lag : float
        Delay (s) between a logged command and the motion it causes: the command logged at ``t``
        is held from ``t + command_lag``.  The default is the lag measured on data set 6.
    start, end : float, optional
        Absolute times (the files' clock, Unix seconds) to cut the drive to; they are clipped to the
        span the robot's three logs share.

    Returns
    -------
    Recording
        ``motion_model="unicycle"``, controls ``(v, w)``; scans are the camera images in the span
        (an image whose every detection was dropped stays as an empty scan); truth is the robot's
        Vicon track (its samples bracketing the span) and the landmarks' Vicon positions.

    Notes
    -----
    Odometry rows that repeat a timestamp are superseded by the last of them; a gap in the odometry
    holds the last command (zero-order hold) - Vicon shows the robot keeps moving through the gaps.
    A repeated Vicon timestamp keeps its first sample.

    Raises
    ------
    DatasetError
        A missing file (named with its folder), a wrong column count, time that decreases in a log,
        a robot ``Barcodes`` does not list, a rule other than "drop"/"clutter", or an empty span.
    """
    for name, rule in (("other_robots", other_robots), ("unknown_barcodes", unknown_barcodes)):
        if rule not in RULES:
            raise DatasetError(f"{name}: expected one of {RULES}, got {rule!r}")
    if not (isinstance(command_lag, (int, float)) and np.isfinite(command_lag)):
        raise DatasetError(f"command_lag: must be a finite number of seconds, got {command_lag!r}")
    subject_of = barcode_subjects(folder)
    robots = sorted(s for s in subject_of.values() if s <= LAST_ROBOT_SUBJECT)
    if isinstance(robot, bool) or robot not in robots:
        raise DatasetError(f"robot: expected one of {robots} (the robots in Barcodes), got {robot!r}")
    landmark_ids, landmarks = _landmark_truth(folder, subject_of)

    odometry = read_log(folder, f"Robot{robot}_Odometry", 3)
    vicon = read_log(folder, f"Robot{robot}_Groundtruth", 4)
    # A repeated Vicon timestamp carries no new time: keep its first sample.
    vicon = first_of_each_time(vicon)
    images = read_log(folder, f"Robot{robot}_Measurement", 4)

    command_time = odometry[:, 0] + command_lag
    t0 = max(command_time[0], images[0, 0], vicon[0, 0])
    t_end = min(command_time[-1], images[-1, 0], vicon[-1, 0])
    if start is not None:
        t0 = max(t0, float(start))
    if end is not None:
        t_end = min(t_end, float(end))
    if not t_end > t0:
        raise DatasetError(f"start, end: robot {robot}'s odometry, measurements and Vicon share no time "
                           f"in [{t0}, {t_end}]")

    rows = images[(images[:, 0] >= t0) & (images[:, 0] <= t_end)]
    landmark = _classify(rows[:, 1].astype(np.int64), subject_of, landmark_ids)
    keep = (landmark >= 0) | ((landmark == _ROBOT) & (other_robots == "clutter")) | \
           ((landmark == _UNKNOWN) & (unknown_barcodes == "clutter"))
    image_time, image_of_row = np.unique(rows[:, 0] - t0, return_inverse=True)
    scan_start = np.concatenate([[0], np.cumsum(np.bincount(image_of_row[keep], minlength=len(image_time)))])

    # Odometry times relative to the start; the last command before t0 is the one held at t0.
    first = np.searchsorted(command_time, t0, side="right") - 1
    segments = tile_segments(command_time[first:] - t0, odometry[first:, 1:], image_time, t_end - t0)

    # Vicon samples bracketing the span, so the truth can be interpolated anywhere in it.
    lo = max(np.searchsorted(vicon[:, 0], t0, side="right") - 1, 0)
    hi = min(np.searchsorted(vicon[:, 0], t_end, side="left"), len(vicon) - 1)
    truth = vicon[lo:hi + 1]
    truth_time = truth[:, 0] - t0
    truth_pose = np.column_stack([truth[:, 1:3], wrap_angle(truth[:, 3])])
    heading = np.unwrap(truth_pose[:, 2])
    start_pose = np.array([np.interp(0.0, truth_time, truth_pose[:, 0]),
                           np.interp(0.0, truth_time, truth_pose[:, 1]),
                           wrap_angle(np.interp(0.0, truth_time, heading))])
    return Recording(
        name=f"{_dataset_name(folder)} robot {robot}", motion_model="unicycle", t0=float(t0),
        start_pose=start_pose, controls=segments.controls, control_dt=segments.control_dt,
        scan_time=segments.scan_time, scan_after=segments.scan_after, scan_start=scan_start,
        z=np.column_stack([rows[keep, 2], wrap_angle(rows[keep, 3])]),
        landmark=np.where(landmark[keep] >= 0, landmark[keep], -1),
        landmark_ids=landmark_ids, landmarks=landmarks, truth_time=truth_time, truth_pose=truth_pose,
        command_lag=float(command_lag),
    )


# Codes of _classify for detections that are not landmarks.
_ROBOT, _UNKNOWN = -2, -3


def _classify(barcodes, subject_of, landmark_ids):
    """Per detection: the index into ``landmark_ids``, ``_ROBOT`` or ``_UNKNOWN`` (barcode of no subject)."""
    known = np.array(sorted(subject_of), dtype=np.int64)
    subjects = np.array([subject_of[b] for b in known], dtype=np.int64)
    pos = np.clip(np.searchsorted(known, barcodes), 0, len(known) - 1)
    found = known[pos] == barcodes
    subject = np.where(found, subjects[pos], -1)
    index = np.searchsorted(landmark_ids, subject)
    is_landmark = found & (subject > LAST_ROBOT_SUBJECT)
    return np.where(is_landmark, index, np.where(found, _ROBOT, _UNKNOWN))


def _landmark_truth(folder, subject_of):
    """Landmark subjects (L,) and their Vicon positions (L, 2), for the landmarks in ``Barcodes``."""
    table = read_table(folder, "Landmark_Groundtruth", 5)
    ids = np.array(sorted(s for s in subject_of.values() if s > LAST_ROBOT_SUBJECT), dtype=np.int64)
    subjects = table[:, 0].astype(np.int64)
    missing = np.setdiff1d(ids, subjects)
    if missing.size:
        raise DatasetError(f"{find_table(folder, 'Landmark_Groundtruth')}: no position for landmark "
                           f"subject(s) {missing.tolist()} listed in Barcodes")
    order = np.searchsorted(subjects, ids, sorter=np.argsort(subjects))
    return ids, table[np.argsort(subjects)[order], 1:3]


def _dataset_name(folder):
    match = re.search(r"(\d+)$", Path(folder).resolve().name)
    return f"MRCLAM{match.group(1)}" if match else Path(folder).name
