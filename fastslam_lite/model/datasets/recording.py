"""Recording: one robot's drive in the time-ordered form a particle filter consumes.

A drive is a sequence of *control segments* (a command held for a duration) and *scans* (a set of
range-bearing detections taken at one instant).  Segments are split at the scan times, so every
scan falls on a segment boundary and a filter alternates exactly::

    for j in range(J):
        predict through segments scan_after[j - 1] .. scan_after[j] - 1   (scan_after[-1] := 0)
        update with detections scan_start[j] .. scan_start[j + 1] - 1
    predict through the remaining segments

All times inside a recording are seconds since ``t0`` (the absolute start, on the data set's clock),
so that differences keep full double precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam_lite.errors import DatasetError
from fastslam_lite.model.angles import wrap_angle

#: The motion models a recording can declare (:mod:`fastslam_lite.model.datasets.motion`).
MOTION_MODELS = ("unicycle", "ackermann")

#: How far a scan time may sit from its segment boundary (s): the loaders make them equal; this is
#: the rounding of a cumulative sum of ~10^5 durations.
BOUNDARY_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Recording:
    """One robot's drive: control segments, scans with their detections and the reference.

    Times are seconds since ``t0``; angles are radians; lengths are metres.  Shapes use
    T control segments, J scans, D detections, L known landmarks, K truth samples and G GPS fixes.

    Attributes
    ----------
    name : str
        E.g. ``"MRCLAM6 robot 3"`` or ``"Victoria Park"``.
    motion_model : str
        ``"unicycle"`` (controls are ``(v [m/s], w [rad/s])``) or ``"ackermann"`` (controls are
        ``(encoder speed V [m/s], steering angle G [rad])``).
    t0 : float
        Absolute start time (s, the data set's clock: Unix time for MRCLAM).
    start_pose : (3,) ndarray
        ``(x, y, phi)`` at ``t0``: the Vicon pose for MRCLAM, the laser's pose for Victoria Park.
    controls : (T, 2) ndarray
        The command held during each segment (units per ``motion_model``).
    control_dt : (T,) ndarray
        Duration of each segment (s), all > 0; the segments tile ``[0, duration]``.
    scan_time : (J,) ndarray
        Scan times (s since ``t0``), strictly increasing, each on a segment boundary.
    scan_after : (J,) int ndarray
        Segments completed when scan j is taken: ``scan_time[j] == segment_time[scan_after[j]]``;
        strictly increasing, in ``[0, T]``.
    scan_start : (J + 1,) int ndarray
        CSR offsets: scan j holds detections ``scan_start[j]:scan_start[j + 1]``; an empty scan (an
        image whose detections were all dropped) is kept, because the sensor looked and saw nothing.
    z : (D, 2) ndarray
        ``(range [m], bearing [rad])`` in the vehicle frame, bearing wrapped to [-pi, pi).
    landmark : (D,) int ndarray
        Index into ``landmark_ids`` of the detected landmark, or -1 for a detection of no known
        landmark (clutter; for unknown association every detection is -1).
    landmark_ids : (L,) int ndarray
        The data set's identifiers of the known landmarks (MRCLAM subject numbers); empty when
        there is no landmark truth.
    landmarks : (L, 2) ndarray or None
        Landmark truth ``(x, y)`` (MRCLAM: Vicon), or None.
    truth_time : (K,) ndarray or None
        Times of the ground-truth poses (s since ``t0``), strictly increasing; they bracket
        ``[0, duration]`` so that :meth:`truth_at` covers the whole drive.
    truth_pose : (K, 3) ndarray or None
        Ground-truth poses ``(x, y, phi)`` (MRCLAM: Vicon).
    diameter : (D,) ndarray or None
        Trunk diameter of each detection (m, Victoria Park).
    gps_time : (G,) ndarray or None
        GPS fix times (s since ``t0``), strictly increasing, inside ``[0, duration]``.
    gps_xy : (G, 2) ndarray or None
        GPS positions (m, the data set's frame).
    gps_valid : (G,) bool ndarray or None
        Fixes fit to compare an estimate with (the loader's rule excludes gaps' first fixes and jumps).
    command_lag : float
        The shift already applied to the logged commands (s): the command logged at time t is held
        from t + command_lag.  :func:`~fastslam_lite.model.datasets.calibration.calibrate` reports
        the lag that best aligns the commands with the truth on top of it.
    """

    name: str
    motion_model: str
    t0: float
    start_pose: np.ndarray
    controls: np.ndarray
    control_dt: np.ndarray
    scan_time: np.ndarray
    scan_after: np.ndarray
    scan_start: np.ndarray
    z: np.ndarray
    landmark: np.ndarray
    landmark_ids: np.ndarray
    landmarks: np.ndarray | None = None
    truth_time: np.ndarray | None = None
    truth_pose: np.ndarray | None = None
    diameter: np.ndarray | None = None
    gps_time: np.ndarray | None = None
    gps_xy: np.ndarray | None = None
    gps_valid: np.ndarray | None = None
    command_lag: float = 0.0

    def __post_init__(self):
        if self.motion_model not in MOTION_MODELS:
            raise DatasetError(f"motion_model: expected one of {MOTION_MODELS}, got {self.motion_model!r}")
        if not np.isfinite(self.t0) or not np.isfinite(self.command_lag):
            raise DatasetError(f"t0, command_lag: must be finite, got {self.t0!r}, {self.command_lag!r}")
        # Own read-only copies: a frozen recording whose arrays could change under it would not be.
        fields = {
            "start_pose": (float, (3,)),
            "controls": (float, (None, 2)),
            "control_dt": (float, (None,)),
            "scan_time": (float, (None,)),
            "scan_after": (np.int64, (None,)),
            "scan_start": (np.int64, (None,)),
            "z": (float, (None, 2)),
            "landmark": (np.int64, (None,)),
            "landmark_ids": (np.int64, (None,)),
            "landmarks": (float, (None, 2)),
            "truth_time": (float, (None,)),
            "truth_pose": (float, (None, 3)),
            "diameter": (float, (None,)),
            "gps_time": (float, (None,)),
            "gps_xy": (float, (None, 2)),
            "gps_valid": (bool, (None,)),
        }
        for name, (dtype, shape) in fields.items():
            value = getattr(self, name)
            if value is None:
                continue
            array = _own_array(name, value, dtype, shape)
            object.__setattr__(self, name, array)
        self._check_segments_and_scans()
        self._check_detections()
        self._check_references()

    # --- validation -------------------------------------------------------------------------------

    def _check_segments_and_scans(self):
        T, J = len(self.control_dt), len(self.scan_time)
        _same_length("controls", self.controls, "control_dt", self.control_dt)
        if T == 0:
            raise DatasetError("control_dt: a recording needs at least one control segment")
        if np.any(self.control_dt <= 0):
            k = int(np.flatnonzero(self.control_dt <= 0)[0])
            raise DatasetError(f"control_dt: segment {k} lasts {self.control_dt[k]!r} s; every segment must be > 0")
        _same_length("scan_time", self.scan_time, "scan_after", self.scan_after)
        if len(self.scan_start) != J + 1:
            raise DatasetError(f"scan_start: expected J + 1 = {J + 1} offsets, got {len(self.scan_start)}")
        if J:
            _strictly_increasing("scan_time", self.scan_time)
            _strictly_increasing("scan_after", self.scan_after)
            if self.scan_after[0] < 0 or self.scan_after[-1] > T:
                raise DatasetError(f"scan_after: must lie in [0, T = {T}], got "
                                   f"[{self.scan_after[0]}, {self.scan_after[-1]}]")
            off = np.abs(self.segment_time[self.scan_after] - self.scan_time)
            if off.max() > BOUNDARY_TOLERANCE:
                j = int(np.argmax(off))
                raise DatasetError(f"scan_time: scan {j} at {self.scan_time[j]!r} s is not on the boundary "
                                   f"after segment {self.scan_after[j] - 1} ({self.segment_time[self.scan_after[j]]!r} s)")

    def _check_detections(self):
        D, L = len(self.z), len(self.landmark_ids)
        if self.scan_start[0] != 0 or self.scan_start[-1] != D or np.any(np.diff(self.scan_start) < 0):
            raise DatasetError(f"scan_start: must start at 0, never decrease and end at D = {D}")
        _same_length("z", self.z, "landmark", self.landmark)
        if D and (self.landmark.min() < -1 or self.landmark.max() >= L):
            raise DatasetError(f"landmark: indices must lie in [-1, L = {L}), got "
                               f"[{self.landmark.min()}, {self.landmark.max()}]")
        if np.any(self.z[:, 0] < 0):
            raise DatasetError("z: ranges must be >= 0")
        if np.any(self.z[:, 1] < -np.pi) or np.any(self.z[:, 1] >= np.pi):
            raise DatasetError("z: bearings must be wrapped to [-pi, pi)")
        if len(np.unique(self.landmark_ids)) != L:
            raise DatasetError("landmark_ids: identifiers must be unique")
        if self.landmarks is not None:
            _same_length("landmark_ids", self.landmark_ids, "landmarks", self.landmarks)
        if self.diameter is not None:
            _same_length("z", self.z, "diameter", self.diameter)

    def _check_references(self):
        if (self.truth_time is None) != (self.truth_pose is None):
            raise DatasetError("truth_time, truth_pose: give both or neither")
        if self.truth_time is not None:
            _same_length("truth_time", self.truth_time, "truth_pose", self.truth_pose)
            _strictly_increasing("truth_time", self.truth_time)
            if self.truth_time[0] > 0 or self.truth_time[-1] < self.duration - BOUNDARY_TOLERANCE:
                raise DatasetError(f"truth_time: must cover [0, duration = {self.duration}] s, covers "
                                   f"[{self.truth_time[0]}, {self.truth_time[-1]}]")
        gps = (self.gps_time, self.gps_xy, self.gps_valid)
        if any(g is None for g in gps) and not all(g is None for g in gps):
            raise DatasetError("gps_time, gps_xy, gps_valid: give all three or none")
        if self.gps_time is not None:
            _same_length("gps_time", self.gps_time, "gps_xy", self.gps_xy)
            _same_length("gps_time", self.gps_time, "gps_valid", self.gps_valid)
            if len(self.gps_time):
                _strictly_increasing("gps_time", self.gps_time)
                if self.gps_time[0] < -BOUNDARY_TOLERANCE or self.gps_time[-1] > self.duration + BOUNDARY_TOLERANCE:
                    raise DatasetError(f"gps_time: fixes must lie in [0, duration = {self.duration}] s")

    # --- derived quantities -----------------------------------------------------------------------

    @property
    def segment_time(self) -> np.ndarray:
        """Segment boundaries (T + 1,) (s since ``t0``): ``[0, cumsum(control_dt)]``."""
        return np.concatenate([[0.0], np.cumsum(self.control_dt)])

    @property
    def duration(self) -> float:
        """Length of the drive (s): the sum of the segment durations."""
        return float(np.sum(self.control_dt))

    @property
    def n_scans(self) -> int:
        return len(self.scan_time)

    @property
    def scan_of_detection(self) -> np.ndarray:
        """The scan index of each detection, (D,) int."""
        return np.repeat(np.arange(self.n_scans), np.diff(self.scan_start))

    def scan(self, j: int):
        """Detections of scan ``j``: ``(z (n, 2), landmark (n,))``."""
        s = slice(self.scan_start[j], self.scan_start[j + 1])
        return self.z[s], self.landmark[s]

    def truth_at(self, times) -> np.ndarray:
        """Ground-truth pose interpolated at ``times``.

        Position is interpolated linearly; heading linearly on the unwrapped track, i.e. along the
        shorter arc between consecutive samples (which are 10 ms apart for Vicon).

        Parameters
        ----------
        times : (n,) array_like
            Seconds since ``t0``, inside ``[truth_time[0], truth_time[-1]]`` (give or take
            ``BOUNDARY_TOLERANCE``, the rounding between the truth's clock and the segments').

        Returns
        -------
        (n, 3) ndarray
            ``(x, y, phi)``, heading wrapped to [-pi, pi).

        Raises
        ------
        DatasetError
            Without truth, or for a time outside the truth's span.
        """
        if self.truth_time is None:
            raise DatasetError(f"{self.name}: the recording has no ground truth")
        times = np.atleast_1d(np.asarray(times, dtype=float))
        lo, hi = self.truth_time[0] - BOUNDARY_TOLERANCE, self.truth_time[-1] + BOUNDARY_TOLERANCE
        if times.size and (np.nanmin(times) < lo or np.nanmax(times) > hi or np.isnan(times).any()):
            raise DatasetError(f"times: the truth covers [{lo}, {hi}] s, asked for "
                               f"[{np.nanmin(times)}, {np.nanmax(times)}]")
        heading = np.unwrap(self.truth_pose[:, 2])
        return np.stack([
            np.interp(times, self.truth_time, self.truth_pose[:, 0]),
            np.interp(times, self.truth_time, self.truth_pose[:, 1]),
            wrap_angle(np.interp(times, self.truth_time, heading)),
        ], axis=-1)


def _own_array(name, value, dtype, shape):
    """A read-only copy of ``value`` as ``dtype``, checked against ``shape`` (None = any) and for NaN."""
    try:
        array = np.array(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{name}: cannot be read as an array of {np.dtype(dtype).name} ({e})") from None
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise DatasetError(f"{name}: expected shape {want}, got {array.shape}")
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise DatasetError(f"{name}: holds NaN or infinite values")
    if dtype is np.int64 and not np.array_equal(array, np.asarray(value)):
        raise DatasetError(f"{name}: must hold integers")
    array.setflags(write=False)
    return array


def _same_length(name_a, a, name_b, b):
    if len(a) != len(b):
        raise DatasetError(f"{name_a}, {name_b}: lengths differ ({len(a)} and {len(b)})")


def _strictly_increasing(name, values):
    bad = np.flatnonzero(np.diff(values) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise DatasetError(f"{name}: must increase strictly; element {k} ({values[k]!r}) follows {values[k - 1]!r}")
