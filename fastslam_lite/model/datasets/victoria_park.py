"""Victoria Park (Guivant & Nebot, IEEE T-RA 17(3), 2001): the ACFR car's drive as a
:class:`~fastslam_lite.model.datasets.recording.Recording`.

=====================  =================================================================
``inputs``             time, encoder speed V [m/s], steering G [rad] (40 Hz)
``measurements``       time, range [m], bearing [rad, 0..pi in the laser frame], diameter [m]
``gps``                time, x, y [m] (the data set's frame, with gaps and jumps)
=====================  =================================================================

Rows of ``measurements`` with one time are one laser scan's trees.  The pose is the laser's
(:func:`~fastslam_lite.model.datasets.motion.ackermann`); association is unknown, so every detection
is ``landmark = -1``.  The data set's frame has the laser at the origin at the start; the start
heading is not given, and is fitted here to the first metres of GPS.
"""

from __future__ import annotations

import math

import numpy as np

from fastslam_lite.errors import DatasetError
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.datasets.gps import GpsRule, check_gps, rigid_fit
from fastslam_lite.model.datasets.motion import AckermannParams, dead_reckoning
from fastslam_lite.model.datasets.recording import Recording
from fastslam_lite.model.datasets.segments import tile_segments
from fastslam_lite.model.datasets.tables import first_of_each_time, read_log

#: Usable ranges (m): published FastSLAM-family set-ups use 5-70 m (the trees' extraction is
#: unreliable closer than a few metres; beyond 70 m the laser returns few points per trunk).
MIN_RANGE, MAX_RANGE = 5.0, 70.0


def load_victoria_park(folder, max_range: float = MAX_RANGE, min_range: float = MIN_RANGE,
                       params: AckermannParams = AckermannParams(), gps_rule: GpsRule = GpsRule()) -> Recording:
    """Load the Victoria Park drive.

    Parameters
    ----------
    folder : str or Path
        The folder with ``inputs``, ``measurements`` and ``gps`` (``.dat`` or ``.dat.xz``).
    max_range, min_range : float
        Detections outside ``[min_range, max_range]`` (m) are dropped (a scan left empty is kept).
    params : AckermannParams
        Geometry for the dead reckoning that the GPS check and the start heading use.
    gps_rule : GpsRule
        Which fixes are marked valid (:func:`~fastslam_lite.model.datasets.gps.check_gps`) and how
        much travel the start heading is fitted on.

    Returns
    -------
    Recording
        ``motion_model="ackermann"``, controls ``(V, G)``; the drive spans the later start to the
        earlier end of ``inputs`` and ``measurements``; ``start_pose = (0, 0, phi0)`` with ``phi0``
        the rotation of the least-squares rigid fit (rotation + translation) of the dead-reckoned
        path to the valid GPS fixes over the first ``gps_rule.heading_distance`` metres travelled;
        GPS fixes inside the span, with ``gps_valid`` from the check.

    Raises
    ------
    DatasetError
        A missing file, a wrong column count, time that decreases, a bad range window, an empty
        span, or too few valid fixes to fit the start heading.
    """
    for name, value in (("min_range", min_range), ("max_range", max_range)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise DatasetError(f"{name}: must be a non-negative finite number of metres, got {value!r}")
    if not max_range > min_range:
        raise DatasetError(f"max_range: must exceed min_range = {min_range}, got {max_range!r}")
    inputs = read_log(folder, "inputs", 3)
    trees = read_log(folder, "measurements", 4)
    gps = read_log(folder, "gps", 3)

    t0 = max(inputs[0, 0], trees[0, 0])
    t_end = min(inputs[-1, 0], trees[-1, 0])
    if not t_end > t0:
        raise DatasetError(f"{folder}: inputs and measurements share no time")
    rows = trees[(trees[:, 0] >= t0) & (trees[:, 0] <= t_end)]
    scan_time, scan_of_row = np.unique(rows[:, 0] - t0, return_inverse=True)
    keep = (rows[:, 1] >= min_range) & (rows[:, 1] <= max_range)
    scan_start = np.concatenate([[0], np.cumsum(np.bincount(scan_of_row[keep], minlength=len(scan_time)))])

    first = np.searchsorted(inputs[:, 0], t0, side="right") - 1
    segments = tile_segments(inputs[first:, 0] - t0, inputs[first:, 1:], scan_time, t_end - t0)
    fixes = gps[(gps[:, 0] >= t0) & (gps[:, 0] <= t_end)]
    fixes = first_of_each_time(fixes)

    fields = dict(
        name="Victoria Park", motion_model="ackermann", t0=float(t0),
        controls=segments.controls, control_dt=segments.control_dt, scan_time=segments.scan_time,
        scan_after=segments.scan_after, scan_start=scan_start,
        z=np.column_stack([rows[keep, 1], wrap_angle(rows[keep, 2] - np.pi / 2)]),
        landmark=np.full(int(keep.sum()), -1), landmark_ids=np.zeros(0, dtype=np.int64),
        diameter=rows[keep, 3], gps_time=fixes[:, 0] - t0, gps_xy=fixes[:, 1:3],
    )
    # The check compares shapes only (each fit has its own rotation and translation), so the dead
    # reckoning from heading 0 serves it and the heading fit alike.
    provisional = Recording(start_pose=np.zeros(3), gps_valid=np.ones(len(fixes), dtype=bool), **fields)
    reference = dead_reckoning(provisional, provisional.gps_time, params)[:, :2]
    check = check_gps(provisional.gps_time, provisional.gps_xy, reference, gps_rule)
    heading = _start_heading(provisional, reference, check.valid, params, gps_rule.heading_distance)
    return Recording(start_pose=np.array([0.0, 0.0, heading]), gps_valid=check.valid, **fields)


def travelled(recording, times, params: AckermannParams = AckermannParams()) -> np.ndarray:
    """Distance (m) the rear axle's centre has covered by ``times`` (n,): ``integral |Vc| dt``."""
    vc = np.abs(params.axle_speed(recording.controls[:, 0], recording.controls[:, 1]))
    odometer = np.concatenate([[0.0], np.cumsum(vc * recording.control_dt)])
    return np.interp(times, recording.segment_time, odometer)


def _start_heading(recording, reference, valid, params, distance):
    """Rotation of the rigid fit of the heading-0 dead reckoning to the valid fixes of the first
    ``distance`` metres travelled (rad)."""
    early = valid & (travelled(recording, recording.gps_time, params) <= distance)
    spread = np.ptp(reference[early], axis=0).max() if early.any() else 0.0
    if early.sum() < 2 or spread < distance / 4:
        raise DatasetError(f"gps: {int(early.sum())} valid fixes in the first {distance} m travelled; "
                           "too few to fit the start heading")
    theta, _ = rigid_fit(reference[early], recording.gps_xy[early])
    return float(wrap_angle(theta))
