"""Calibration of a recording against its ground truth: the noise a filter should assume.

For a recording with truth (MRCLAM: Vicon poses of the robot and the landmarks):

* **measurement noise** - residuals ``z - h(x_truth(t), m_truth)`` of range and bearing of every
  detection of a known landmark; a detection is an outlier when either residual lies more than
  ``outlier_cut`` robust standard deviations (``1.4826 MAD``) from the median (misread barcodes,
  Vicon glitches); bias and standard deviation are those of the inliers;
* **command lag** - the shift of the commands that minimises the mean squared turn-rate residual
  over short windows (``lag_window``, a grid search), on top of the recording's ``command_lag``;
* **command noise** - the commanded ``(v, w)`` averaged over windows of ``command_window`` seconds,
  shifted by that lag, against the Vicon track's mean velocities over the same windows (same
  median/MAD cut), and the same for a list of window lengths (the noise is not white);
* **field of view** - quantiles of the inliers' measured bearings and ranges;
* **detection probability** - for every camera image and every landmark inside the field of view
  from the Vicon pose: detected or not, binned by (range, bearing), with Clopper-Pearson intervals.

An *image* is a scan of the recording: the measurement rows sharing one time.  Images in which the
camera read no barcode are not in the files, so the per-image rate is ``Pd`` conditional on the
image having been logged - exactly the rate a filter that updates at the logged scans faces, but
above the camera's own rate.  The per-second rate (was the landmark reported at least once in a
second during which it sat in the field of view at the second's middle) does not depend on which
images were logged.  Landmarks hidden behind another robot are *not* excluded (the recording holds
one robot's truth): occlusion is part of the miss rate a filter meets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from fastslam_lite.errors import DatasetError
from fastslam_lite.model.angles import wrap_angle

#: Scale of the median absolute deviation to a Gaussian standard deviation.
MAD_TO_SIGMA = 1.482602218505602


@dataclass(frozen=True)
class CalibrationSettings:
    """How :func:`calibrate` measures.

    Attributes
    ----------
    command_window : float
        Length (s) of the windows over which commands and Vicon velocities are compared; the
        reported sigma_v, sigma_w are those of window averages (a filter with a different step
        scales them, see docs/real-data.md).
    lag_window : float
        Window length (s) of the lag search: short, so that the search sees the turn rate's steps
        sharply (the best lag grows with the window, the response not being a pure delay).
    outlier_cut : float
        Residuals further than this many robust standard deviations from the median are outliers.
    max_lag : float
        The lag search covers shifts in ``[-max_lag, max_lag]`` (s) on top of the recording's lag.
    lag_step : float
        Grid step of the lag search (s).
    max_truth_gap : float
        Windows containing a Vicon gap longer than this (s) are not used.
    fov_quantile : float
        The field of view spans the ``fov_quantile`` to ``1 - fov_quantile`` quantiles of the
        inliers' bearings and ranges.
    range_step : float
        Width of the detection table's range bins (m); the outer bins end at the field of view.
    bearing_bins : int
        Number of equal bearing bins across the field of view.
    confidence : float
        Level of the detection probability's intervals.
    noise_windows : tuple of float
        Window lengths (s) of the table of command noise against the window (``Calibration.
        command_noise_by_window``): it shows how far the noise is from white.
    """

    command_window: float = 0.5
    lag_window: float = 0.1
    outlier_cut: float = 5.0
    max_lag: float = 0.5
    lag_step: float = 0.005
    max_truth_gap: float = 0.1
    fov_quantile: float = 0.005
    range_step: float = 1.0
    bearing_bins: int = 3
    confidence: float = 0.95
    noise_windows: tuple = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0)

    def __post_init__(self):
        for name in ("command_window", "lag_window", "outlier_cut", "max_lag", "lag_step", "max_truth_gap", "range_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise DatasetError(f"{name}: must be a positive finite number, got {v!r}")
        if not (0 <= self.fov_quantile < 0.5):
            raise DatasetError(f"fov_quantile: must be in [0, 0.5), got {self.fov_quantile!r}")
        if not (isinstance(self.bearing_bins, int) and self.bearing_bins >= 1):
            raise DatasetError(f"bearing_bins: must be an integer >= 1, got {self.bearing_bins!r}")
        if not (0 < self.confidence < 1):
            raise DatasetError(f"confidence: must be in (0, 1), got {self.confidence!r}")
        if not all(isinstance(v, (int, float)) and v > 0 for v in self.noise_windows):
            raise DatasetError(f"noise_windows: must be positive numbers, got {self.noise_windows!r}")


@dataclass(frozen=True)
class NoiseEstimate:
    """Bias and standard deviation of one residual, after the outlier cut.

    Attributes
    ----------
    bias, sigma : float
        Mean and standard deviation (ddof = 1) of the inliers (units of the residual).
    n : int
        Residuals measured.
    n_inliers : int
        Residuals kept.
    """

    bias: float
    sigma: float
    n: int
    n_inliers: int


@dataclass(frozen=True)
class FieldOfView:
    """A sector: bearings in ``[bearing_min, bearing_max]`` (rad), ranges in ``[range_min, range_max]`` (m)."""

    bearing_min: float
    bearing_max: float
    range_min: float
    range_max: float

    def contains(self, range_, bearing):
        """Elementwise: is ``(range_, bearing)`` inside the sector (bounds included)?"""
        return ((range_ >= self.range_min) & (range_ <= self.range_max)
                & (bearing >= self.bearing_min) & (bearing <= self.bearing_max))


@dataclass(frozen=True)
class DetectionTable:
    """Detection probability by (range, bearing) bin; 0 outside the table (the field of view).

    Attributes
    ----------
    bin_edges_range : (R + 1,) ndarray
        Increasing range edges (m); the first and last are the field of view's range limits.
    bin_edges_bearing : (B + 1,) ndarray
        Increasing bearing edges (rad); the outer ones are the field of view's bearing limits.
    pd : (R, B) ndarray
        Detection probability of each bin; a bin without trials holds 0 (nothing is known there, so
        a filter takes no negative information from it).
    """

    bin_edges_range: np.ndarray
    bin_edges_bearing: np.ndarray
    pd: np.ndarray

    def __post_init__(self):
        r, b, p = (np.array(a, dtype=float) for a in (self.bin_edges_range, self.bin_edges_bearing, self.pd))
        if r.ndim != 1 or b.ndim != 1 or len(r) < 2 or len(b) < 2 or np.any(np.diff(r) <= 0) or np.any(np.diff(b) <= 0):
            raise DatasetError("bin_edges_range, bin_edges_bearing: need >= 2 strictly increasing edges each")
        if p.shape != (len(r) - 1, len(b) - 1) or np.any(~(p >= 0) | ~(p <= 1)):
            raise DatasetError(f"pd: expected shape {(len(r) - 1, len(b) - 1)} with values in [0, 1], got {p.shape}")
        for name, a in (("bin_edges_range", r), ("bin_edges_bearing", b), ("pd", p)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def __call__(self, range_, bearing):
        """Pd of detections at ``range_`` (m) and ``bearing`` (rad), any broadcastable shapes."""
        range_, bearing = np.broadcast_arrays(np.asarray(range_, dtype=float), np.asarray(bearing, dtype=float))
        i, inside_r = _bin_index(self.bin_edges_range, range_)
        k, inside_b = _bin_index(self.bin_edges_bearing, bearing)
        return np.where(inside_r & inside_b, self.pd[i, k], 0.0)


@dataclass(frozen=True)
class Calibration:
    """Everything :func:`calibrate` measured on one recording.

    Attributes
    ----------
    name : str
        The recording's name.
    range_noise, bearing_noise : NoiseEstimate
        Measurement residuals (m, rad).
    speed_noise, turn_rate_noise : NoiseEstimate
        Command minus Vicon velocity over ``settings.command_window`` (m/s, rad/s), at ``lag``.
    lag : float
        Command lag (s) that best aligns the turn rate: the recording's ``command_lag`` plus the
        best shift found.
    lag_speed : float
        The same for the speed (reported, not applied: speed changes are rare and small).
    fov : FieldOfView
    detection : DetectionTable
        Per-image Pd by (range, bearing).
    detection_table : pandas.DataFrame
        Tidy per-image table: ``range_lo, range_hi, bearing_lo, bearing_hi, trials, detections, pd,
        ci_low, ci_high``.
    detection_by_range : pandas.DataFrame
        The same pooled over bearing: ``range_lo, range_hi, trials, detections, pd, ci_low, ci_high``.
    detection_per_second : pandas.DataFrame
        Per-second rate by range bin, same columns as ``detection_by_range``.
    residuals_by_range : pandas.DataFrame
        Inlier measurement residuals by range bin: ``range_lo, range_hi, n, bias_range,
        sigma_range, bias_bearing, sigma_bearing``.
    command_noise_by_window : pandas.DataFrame
        Command noise at ``lag`` for each of ``settings.noise_windows``: ``window, n, bias_v,
        sigma_v, bias_w, sigma_w``; for white noise ``sigma * sqrt(window)`` would be constant.
    detections_outside : int
        Detections of known landmarks that the truth puts outside the field of view (not trials).
    settings : CalibrationSettings
    """

    name: str
    range_noise: NoiseEstimate
    bearing_noise: NoiseEstimate
    speed_noise: NoiseEstimate
    turn_rate_noise: NoiseEstimate
    lag: float
    lag_speed: float
    fov: FieldOfView
    detection: DetectionTable
    detection_table: pd.DataFrame = field(repr=False)
    detection_by_range: pd.DataFrame = field(repr=False)
    detection_per_second: pd.DataFrame = field(repr=False)
    residuals_by_range: pd.DataFrame = field(repr=False)
    command_noise_by_window: pd.DataFrame = field(repr=False)
    detections_outside: int
    settings: CalibrationSettings

    def summary(self) -> dict:
        """The headline numbers as a flat dict (one row of the docs' table)."""
        image = self.detection_by_range
        second = self.detection_per_second
        return {
            "recording": self.name,
            "detections": self.range_noise.n, "inliers": self.range_noise.n_inliers,
            "bias_range": self.range_noise.bias, "sigma_range": self.range_noise.sigma,
            "bias_bearing": self.bearing_noise.bias, "sigma_bearing": self.bearing_noise.sigma,
            "windows": self.speed_noise.n,
            "bias_v": self.speed_noise.bias, "sigma_v": self.speed_noise.sigma,
            "bias_w": self.turn_rate_noise.bias, "sigma_w": self.turn_rate_noise.sigma,
            "lag": self.lag, "lag_speed": self.lag_speed,
            "bearing_min": self.fov.bearing_min, "bearing_max": self.fov.bearing_max,
            "range_min": self.fov.range_min, "range_max": self.fov.range_max,
            "pd_image": image.detections.sum() / max(image.trials.sum(), 1),
            "pd_second": second.detections.sum() / max(second.trials.sum(), 1),
        }


# --- residuals ------------------------------------------------------------------------------------


def robust_noise(residuals, cut: float, inliers=None) -> tuple[NoiseEstimate, np.ndarray]:
    """Bias and sigma of ``residuals`` (n,) after a median/MAD outlier cut.

    A residual is an inlier when ``|r - median(r)| <= cut * 1.4826 * MAD(r)`` (and ``inliers``, if
    given, is True for it).  Returns the estimate and the inlier mask (n,).
    """
    r = np.asarray(residuals, dtype=float)
    keep = _mad_inliers(r, cut) if inliers is None else np.asarray(inliers, dtype=bool)
    kept = r[keep]
    if kept.size < 2:
        raise DatasetError(f"residuals: {kept.size} inliers of {r.size}; at least 2 are needed")
    return NoiseEstimate(float(kept.mean()), float(kept.std(ddof=1)), int(r.size), int(kept.size)), keep


def _mad_inliers(r, cut):
    if r.size == 0:
        return np.zeros(0, dtype=bool)
    med = np.median(r)
    scale = MAD_TO_SIGMA * np.median(np.abs(r - med))
    return np.abs(r - med) <= cut * scale


def predicted_measurements(recording, times, landmark_index=None):
    """Range and bearing of landmarks from the true pose at ``times``.

    Parameters
    ----------
    recording : Recording
        With truth and landmarks.
    times : (n,) ndarray
        Seconds since ``t0``.
    landmark_index : (n,) int ndarray, optional
        One landmark per time; default all landmarks at every time.

    Returns
    -------
    range_, bearing : (n,) or (n, L) ndarrays
        ``sqrt(q)`` and ``wrap(atan2(dy, dx) - phi)``.
    """
    _require_truth(recording)
    pose = recording.truth_at(times)
    if landmark_index is None:
        d = recording.landmarks[None, :, :] - pose[:, None, :2]
        phi = pose[:, 2:3]
    else:
        d = recording.landmarks[landmark_index] - pose[:, :2]
        phi = pose[:, 2]
    return np.hypot(d[..., 0], d[..., 1]), wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - phi)


def measurement_residuals(recording) -> pd.DataFrame:
    """Residuals of every detection of a known landmark against the truth.

    Returns
    -------
    pandas.DataFrame
        One row per detection: ``scan, time, landmark, landmark_id, range, bearing, range_pred,
        bearing_pred, range_residual, bearing_residual`` (residual = measured - predicted,
        bearing wrapped).
    """
    _require_truth(recording)
    scan = recording.scan_of_detection
    known = recording.landmark >= 0
    scan, lm, z = scan[known], recording.landmark[known], recording.z[known]
    time = recording.scan_time[scan]
    r_pred, b_pred = predicted_measurements(recording, time, lm)
    return pd.DataFrame({
        "scan": scan, "time": time, "landmark": lm, "landmark_id": recording.landmark_ids[lm],
        "range": z[:, 0], "bearing": z[:, 1], "range_pred": r_pred, "bearing_pred": b_pred,
        "range_residual": z[:, 0] - r_pred, "bearing_residual": wrap_angle(z[:, 1] - b_pred),
    })


def measurement_noise(residuals: pd.DataFrame, cut: float):
    """Range and bearing noise with a joint cut: an outlier in either is dropped from both.

    Returns ``(range NoiseEstimate, bearing NoiseEstimate, inlier mask (n,))``.
    """
    keep = _mad_inliers(residuals.range_residual.to_numpy(), cut) & \
        _mad_inliers(residuals.bearing_residual.to_numpy(), cut)
    rng, _ = robust_noise(residuals.range_residual, cut, keep)
    brg, _ = robust_noise(residuals.bearing_residual, cut, keep)
    return rng, brg, keep


# --- commands -------------------------------------------------------------------------------------


def command_windows(recording, window: float, settings: CalibrationSettings = CalibrationSettings()) -> np.ndarray:
    """Start times (n,) of the non-overlapping comparison windows of length ``window`` (s).

    Windows start ``max_lag`` after the start and end ``max_lag`` before the end (so a shifted
    command window stays inside the drive) and must not contain a Vicon gap over ``max_truth_gap``.
    """
    _require_truth(recording)
    tau, margin = window, settings.max_lag
    starts = np.arange(margin, recording.duration - margin - tau, tau)
    t = recording.truth_time
    big = np.concatenate([[0], np.cumsum(np.diff(t) > settings.max_truth_gap)])
    # Gap k (between samples k and k + 1) overlaps [s, s + tau] iff t[k] < s + tau and t[k + 1] > s.
    first = np.searchsorted(t, starts, side="right") - 1
    last = np.searchsorted(t, starts + tau, side="left")
    return starts[big[last] - big[first] == 0]


def truth_velocities(recording, starts, window: float):
    """Mean speed and turn rate of the truth over ``[s, s + window]`` for each start ``s`` (n,).

    The heading change comes from the unwrapped track; the distance from the truth's signed
    odometer ``d(t)``, the sum over consecutive samples of the step projected on its middle heading,
    ``(p_k+1 - p_k) . (cos, sin)((phi_k + phi_k+1) / 2)`` (projection, not length, so that Vicon's
    position noise does not add distance; reversing counts negative)::

        v = (d(s + window) - d(s)) / window,    w = (phi(s + window) - phi(s)) / window

    Returns
    -------
    v, w : (n,) ndarrays
        m/s and rad/s.
    """
    t, pose = recording.truth_time, recording.truth_pose
    heading = np.unwrap(pose[:, 2])
    mid = 0.5 * (heading[1:] + heading[:-1])
    step = np.diff(pose[:, 0]) * np.cos(mid) + np.diff(pose[:, 1]) * np.sin(mid)
    odometer = np.concatenate([[0.0], np.cumsum(step)])
    ends = starts + window
    v = (np.interp(ends, t, odometer) - np.interp(starts, t, odometer)) / window
    w = (np.interp(ends, t, heading) - np.interp(starts, t, heading)) / window
    return v, w


def command_averages(recording, starts, window: float, shift=0.0):
    """Commands averaged over ``[s - shift, s - shift + window]``, exactly (they are piecewise constant).

    Parameters
    ----------
    starts : (n,) ndarray
    shift : float or (m, 1) ndarray
        Extra delay (s) of the commands: the motion at ``s`` follows the command of ``s - shift``.

    Returns
    -------
    (..., n, 2) ndarray
        Average ``controls`` over each window.
    """
    boundaries = recording.segment_time
    integral = np.concatenate([np.zeros((1, 2)), np.cumsum(recording.controls * recording.control_dt[:, None], axis=0)])
    lo = np.asarray(starts - shift, dtype=float)
    hi = lo + window
    out = np.stack([np.interp(hi, boundaries, integral[:, i]) - np.interp(lo, boundaries, integral[:, i])
                    for i in range(2)], axis=-1)
    return out / window


def best_lag(recording, settings: CalibrationSettings, column: int) -> float:
    """The extra shift (s) that minimises the mean squared residual of ``controls[:, column]`` over
    windows of ``settings.lag_window``: ``argmin_d mean_s (cmd(s - d) - truth(s))^2``.

    A grid search in two passes: steps of ``4 lag_step`` over ``[-max_lag, max_lag]``, then steps of
    ``lag_step`` within one coarse step of the best (the squared residual is smooth in the shift).
    """
    starts = command_windows(recording, settings.lag_window, settings)
    truth = truth_velocities(recording, starts, settings.lag_window)[column]

    def mse(shifts):
        cmd = command_averages(recording, starts, settings.lag_window, shifts[:, None])[..., column]
        return np.mean((cmd - truth) ** 2, axis=1)

    coarse = 4 * settings.lag_step
    n = int(settings.max_lag // coarse)
    shifts = np.arange(-n, n + 1) * coarse
    centre = shifts[np.argmin(mse(shifts))]
    fine = centre + np.arange(-4, 5) * settings.lag_step
    fine = fine[np.abs(fine) <= settings.max_lag + 1e-12]
    return round(float(fine[np.argmin(mse(fine))]), 9)


def command_noise_by_window(recording, shift: float, settings: CalibrationSettings) -> pd.DataFrame:
    """Speed and turn-rate noise (median/MAD cut) for each of ``settings.noise_windows``; windows
    too long for 10 comparisons in the drive are left out."""
    rows = []
    for window in settings.noise_windows:
        starts = command_windows(recording, window, settings)
        if starts.size < 10:
            continue
        res = command_residuals(recording, starts, window, shift)
        v, _ = robust_noise(res.v_residual, settings.outlier_cut)
        w, _ = robust_noise(res.w_residual, settings.outlier_cut)
        rows.append({"window": window, "n": v.n, "bias_v": v.bias, "sigma_v": v.sigma,
                     "bias_w": w.bias, "sigma_w": w.sigma})
    return pd.DataFrame(rows, columns=["window", "n", "bias_v", "sigma_v", "bias_w", "sigma_w"])


def command_residuals(recording, starts, window: float, shift: float = 0.0) -> pd.DataFrame:
    """Command minus truth velocity per window: ``start, v_cmd, w_cmd, v_true, w_true, v_residual, w_residual``."""
    v_true, w_true = truth_velocities(recording, starts, window)
    cmd = command_averages(recording, starts, window, shift)
    return pd.DataFrame({"start": starts, "v_cmd": cmd[:, 0], "w_cmd": cmd[:, 1], "v_true": v_true,
                         "w_true": w_true, "v_residual": cmd[:, 0] - v_true, "w_residual": cmd[:, 1] - w_true})


# --- field of view and detection probability -----------------------------------------------------


def field_of_view(residuals: pd.DataFrame, inliers, quantile: float) -> FieldOfView:
    """The sector spanned by the ``quantile`` .. ``1 - quantile`` quantiles of the inliers' ``(range, bearing)``."""
    r = residuals.range.to_numpy()[inliers]
    b = residuals.bearing.to_numpy()[inliers]
    if r.size == 0:
        raise DatasetError("residuals: no inlier detection to measure a field of view from")
    lo, hi = quantile, 1.0 - quantile
    return FieldOfView(float(np.quantile(b, lo)), float(np.quantile(b, hi)),
                       float(np.quantile(r, lo)), float(np.quantile(r, hi)))


def range_edges(fov: FieldOfView, step: float) -> np.ndarray:
    """Range bin edges (R + 1,): multiples of ``step`` inside the field of view, with its limits as the
    outer edges (a multiple closer than ``step / 2`` to a limit is dropped, so no bin is a sliver)."""
    inner = np.arange(math.floor(fov.range_min / step) + 1, math.ceil(fov.range_max / step)) * step
    inner = inner[(inner - fov.range_min >= step / 2) & (fov.range_max - inner >= step / 2)]
    return np.concatenate([[fov.range_min], inner, [fov.range_max]])


def proportion_interval(successes, trials, confidence: float):
    """Clopper-Pearson interval of a binomial proportion, vectorised; ``(nan, nan)`` for no trials.

    ``[Beta^-1(alpha/2; k, n - k + 1), Beta^-1(1 - alpha/2; k + 1, n - k)]`` with 0 (1) when k = 0 (n).
    """
    k, n = np.asarray(successes, dtype=float), np.asarray(trials, dtype=float)
    alpha = 1.0 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        low = np.where(k > 0, stats.beta.ppf(alpha / 2, k, n - k + 1), 0.0)
        high = np.where(k < n, stats.beta.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
    none = n == 0
    return np.where(none, np.nan, low), np.where(none, np.nan, high)


def detection_trials(recording, fov: FieldOfView):
    """Per (image, landmark): predicted ``range, bearing`` (J, L), ``in_fov`` and ``detected`` (J, L) bool.

    ``detected[j, l]`` is True when scan j holds a detection of landmark l.
    """
    r, b = predicted_measurements(recording, recording.scan_time)
    detected = np.zeros(r.shape, dtype=bool)
    known = recording.landmark >= 0
    detected[recording.scan_of_detection[known], recording.landmark[known]] = True
    return r, b, fov.contains(r, b), detected


def _binned(range_edges_, bearing_edges, r, b, success, confidence):
    """Trials and successes by bin: ``(trials (R, B), successes (R, B))`` for points inside the edges."""
    i, in_r = _bin_index(range_edges_, r)
    k, in_b = _bin_index(bearing_edges, b)
    inside = in_r & in_b
    R, B = len(range_edges_) - 1, len(bearing_edges) - 1
    flat = (i * B + k)[inside]
    trials = np.bincount(flat, minlength=R * B).reshape(R, B)
    hits = np.bincount(flat, weights=success[inside].astype(float), minlength=R * B).reshape(R, B)
    return trials, hits.astype(np.int64)


def _proportion_frame(columns: dict, trials, hits, confidence):
    low, high = proportion_interval(hits, trials, confidence)
    with np.errstate(invalid="ignore", divide="ignore"):
        estimate = np.where(trials > 0, hits / np.maximum(trials, 1), np.nan)
    return pd.DataFrame({**columns, "trials": trials.ravel(), "detections": hits.ravel(),
                         "pd": estimate.ravel(), "ci_low": low.ravel(), "ci_high": high.ravel()})


def detection_tables(recording, fov: FieldOfView, settings: CalibrationSettings = CalibrationSettings()):
    """Per-image detection probability by (range, bearing) and by range, and the per-second rate.

    Returns
    -------
    table : DetectionTable
    by_bin, by_range, per_second : pandas.DataFrame
        See :class:`Calibration`.
    outside : int
        Detections of known landmarks that the truth puts outside ``fov``.
    """
    r_edges = range_edges(fov, settings.range_step)
    b_edges = np.linspace(fov.bearing_min, fov.bearing_max, settings.bearing_bins + 1)
    r, b, in_fov, detected = detection_trials(recording, fov)
    trials, hits = _binned(r_edges, b_edges, r[in_fov], b[in_fov], detected[in_fov], settings.confidence)
    R, B = trials.shape
    lo_r, lo_b = np.meshgrid(r_edges[:-1], b_edges[:-1], indexing="ij")
    hi_r, hi_b = np.meshgrid(r_edges[1:], b_edges[1:], indexing="ij")
    by_bin = _proportion_frame({"range_lo": lo_r.ravel(), "range_hi": hi_r.ravel(),
                                "bearing_lo": lo_b.ravel(), "bearing_hi": hi_b.ravel()},
                               trials, hits, settings.confidence)
    ranges = {"range_lo": r_edges[:-1], "range_hi": r_edges[1:]}
    by_range = _proportion_frame(ranges, trials.sum(axis=1), hits.sum(axis=1), settings.confidence)
    pd_grid = np.where(trials > 0, hits / np.maximum(trials, 1), 0.0)
    table = DetectionTable(r_edges, b_edges, pd_grid)

    # Per second: in view at the second's middle, reported at least once during the second.
    seconds = np.arange(math.floor(recording.duration))
    r_s, b_s = predicted_measurements(recording, seconds + 0.5)
    seen = np.zeros(r_s.shape, dtype=bool)
    known = recording.landmark >= 0
    second_of = np.floor(recording.scan_time[recording.scan_of_detection[known]]).astype(np.int64)
    ok = second_of < len(seconds)
    seen[second_of[ok], recording.landmark[known][ok]] = True
    view = fov.contains(r_s, b_s)
    t_s, h_s = _binned(r_edges, b_edges[[0, -1]], r_s[view], b_s[view], seen[view], settings.confidence)
    per_second = _proportion_frame(ranges, t_s[:, 0], h_s[:, 0], settings.confidence)
    outside = int(np.sum(detected & ~in_fov))
    return table, by_bin, by_range, per_second, outside


def residual_table(residuals: pd.DataFrame, inliers, edges) -> pd.DataFrame:
    """Inlier residuals by measured-range bin: ``range_lo, range_hi, n, bias_range, sigma_range,
    bias_bearing, sigma_bearing``."""
    res = residuals[inliers]
    i, inside = _bin_index(edges, res.range.to_numpy())
    grouped = res[inside].groupby(i[inside])
    out = pd.DataFrame({"range_lo": edges[:-1], "range_hi": edges[1:]})
    out["n"] = grouped.size().reindex(range(len(out)), fill_value=0).to_numpy()
    for col, name in (("range_residual", "range"), ("bearing_residual", "bearing")):
        out[f"bias_{name}"] = grouped[col].mean().reindex(range(len(out))).to_numpy()
        out[f"sigma_{name}"] = grouped[col].std(ddof=1).reindex(range(len(out))).to_numpy()
    return out


# --- everything -----------------------------------------------------------------------------------


def calibrate(recording, settings: CalibrationSettings = CalibrationSettings()) -> Calibration:
    """Measure a recording's sensor noise, command noise and lag, field of view and detection
    probability against its truth (see the module's docstring for the definitions).

    Raises
    ------
    DatasetError
        If the recording has no truth or landmarks, or too little data for an estimate.
    """
    _require_truth(recording)
    residuals = measurement_residuals(recording)
    rng, brg, inliers = measurement_noise(residuals, settings.outlier_cut)
    starts = command_windows(recording, settings.command_window, settings)
    if starts.size < 10:
        raise DatasetError(f"{recording.name}: only {starts.size} command windows of "
                           f"{settings.command_window} s; the drive is too short to calibrate")
    shift_w = best_lag(recording, settings, column=1)
    shift_v = best_lag(recording, settings, column=0)
    commands = command_residuals(recording, starts, settings.command_window, shift_w)
    speed, _ = robust_noise(commands.v_residual, settings.outlier_cut)
    turn, _ = robust_noise(commands.w_residual, settings.outlier_cut)
    fov = field_of_view(residuals, inliers, settings.fov_quantile)
    table, by_bin, by_range, per_second, outside = detection_tables(recording, fov, settings)
    return Calibration(
        name=recording.name, range_noise=rng, bearing_noise=brg, speed_noise=speed, turn_rate_noise=turn,
        lag=round(recording.command_lag + shift_w, 9), lag_speed=round(recording.command_lag + shift_v, 9), fov=fov,
        detection=table, detection_table=by_bin, detection_by_range=by_range,
        detection_per_second=per_second,
        residuals_by_range=residual_table(residuals, inliers, table.bin_edges_range),
        command_noise_by_window=command_noise_by_window(recording, shift_w, settings),
        detections_outside=outside, settings=settings,
    )


def _bin_index(edges, x):
    """Bin of each ``x`` among ``edges`` (the last bin closed) and whether it lies inside at all."""
    i = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    return i, (x >= edges[0]) & (x <= edges[-1])


def _require_truth(recording):
    if recording.truth_time is None or recording.landmarks is None:
        raise DatasetError(f"{recording.name}: calibration needs the robot's truth and the landmarks' positions")
