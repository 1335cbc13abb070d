"""Control segments: a log of held commands cut at the scan times so that scans fall on boundaries.

A command log is a list of ``(time, command)`` rows; each command holds until the next row
(zero-order hold, which is what a robot does when no new command arrives: a gap in the log is a
longer hold, not a stop).  Rows that repeat a timestamp lasted no time: the last one of them is the
one held.  The boundaries of the segments are the union of the command times and the scan times
inside the drive, plus its two ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam_lite.errors import DatasetError

#: Times are rounded to this (s) before they are merged, so that a command and a scan logged at one
#: instant (both files carry milliseconds) give one boundary, not a segment of 1e-13 s.
TIME_RESOLUTION = 1e-6


@dataclass(frozen=True)
class Segments:
    """The segments of one drive and where its scans fall.

    Attributes
    ----------
    controls : (T, 2) ndarray
        The command held in each segment.
    control_dt : (T,) ndarray
        Segment durations (s), all > 0, summing to the drive's length.
    scan_after : (J,) int ndarray
        Segments completed at each scan.
    scan_time : (J,) ndarray
        Scan times (s since the start) recomputed as ``cumsum(control_dt)[scan_after - 1]`` so that
        each equals its boundary exactly (it moves by at most ``TIME_RESOLUTION``).
    repeated : int
        Command rows dropped because a later row had the same timestamp.
    """

    controls: np.ndarray
    control_dt: np.ndarray
    scan_after: np.ndarray
    scan_time: np.ndarray
    repeated: int


def held_commands(command_time, commands):
    """Drop command rows whose timestamp the next row repeats (the later row is the one held).

    Parameters
    ----------
    command_time : (N,) ndarray
        Non-decreasing times (s).
    commands : (N, m) ndarray

    Returns
    -------
    time : (N',) ndarray
        Strictly increasing.
    commands : (N', m) ndarray
    """
    keep = np.r_[command_time[1:] != command_time[:-1], True]
    return command_time[keep], commands[keep]


def tile_segments(command_time, commands, scan_time, duration) -> Segments:
    """Cut a held-command log into segments that tile ``[0, duration]`` with a boundary at every scan.

    Parameters
    ----------
    command_time : (N,) ndarray
        Times of the command rows (s since the start), non-decreasing, ``command_time[0] <= 0`` so
        that a command holds from the start.
    commands : (N, 2) ndarray
    scan_time : (J,) ndarray
        Strictly increasing, inside ``[0, duration]``.
    duration : float
        Length of the drive (s), > 0.

    Returns
    -------
    Segments
    """
    if not duration > 0:
        raise DatasetError(f"duration: the drive must last > 0 s, got {duration!r}")
    n_rows = len(command_time)
    command_time, commands = held_commands(np.round(command_time / TIME_RESOLUTION) * TIME_RESOLUTION,
                                           np.asarray(commands, dtype=float))
    if command_time[0] > 0:
        raise DatasetError(f"command_time: the first command ({command_time[0]!r} s) comes after the start")
    scans = np.round(np.asarray(scan_time, dtype=float) / TIME_RESOLUTION) * TIME_RESOLUTION
    end = round(duration / TIME_RESOLUTION) * TIME_RESOLUTION
    if scans.size and (scans[0] < 0 or scans[-1] > end):
        raise DatasetError(f"scan_time: scans must lie in [0, {duration}] s, got [{scans[0]}, {scans[-1]}]")
    inside = command_time[(command_time > 0) & (command_time < end)]
    boundaries = np.unique(np.concatenate([[0.0], inside, scans, [end]]))
    held = np.searchsorted(command_time, boundaries[:-1], side="right") - 1
    control_dt = np.diff(boundaries)
    scan_after = np.searchsorted(boundaries, scans)
    exact = np.concatenate([[0.0], np.cumsum(control_dt)])
    return Segments(controls=commands[held], control_dt=control_dt, scan_after=scan_after,
                    scan_time=exact[scan_after], repeated=n_rows - len(command_time))
