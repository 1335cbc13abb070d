"""One recording run: FastSLAM on a real robot's drive, every (variant, association, seed), one tidy table.

A configuration (:class:`~fastslam_lite.experiment.real_config.RealConfig`) names a recording (MRCLAM
data set 6's robots or Victoria Park, :mod:`fastslam_lite.model.datasets`) and the runs on it.
:func:`run_recording` loads the drive, sets up its models
(:func:`setup`: the motion model and its noise, the sensor's noise and field of view, the
detection probability), runs every variant on every seed with common random numbers (the seed's
prediction noise is shared by its variants, as in the simulated runner) on the compiled filter with
the recording's own motion model, adds the references (localisation with the true map, dead
reckoning) and returns one row per (variant, association, seed, scan) with the columns of
:data:`REAL_SCHEMA`.

Where the models come from:

* **MRCLAM** (Vicon truth): the unicycle driven by the logged velocity commands (held from
  ``t + command_lag``); the command noise, the range and bearing noise, the field of view (a sector:
  the cameras are not symmetric) and the detection probability are measured per robot against
  Vicon (:func:`fastslam_lite.model.datasets.calibration.calibrate`), the noise multiplied by
  ``motion_noise`` and ``sensor_noise``.
* **Victoria Park** (GPS only): the published Ackermann model of the laser's pose; no truth to
  calibrate against, so the noise is stated (:data:`VP_MOTION_SIGMA`, :data:`VP_SENSOR_SIGMA`), as
  the published FastSLAM set-ups state theirs; the laser's field of view is the front half-disc
  between the loader's 5 and 70 m.  The pose is the laser's, and so is the measurement frame: no
  sensor offset enters the measurement model.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd

from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment.config import gate_likelihood
from fastslam_lite.experiment.draws import seed_streams
from fastslam_lite.experiment.real_config import (
    MRCLAM_FALSE_ALARM,
    MRCLAM_NOISE_WINDOW,
    REAL_SCHEMA,
    REAL_VARIANTS,
    REAL_WEIGHED,
    TRUE_MAP_SIGMA,
    VP_DETECTION_PROBABILITY,
    VP_FALSE_ALARM,
    VP_MAP_LIMIT,
    VP_MOTION_SIGMA,
    VP_NOISE_WINDOW,
    VP_SENSOR_SIGMA,
    RealConfig,
    check_real_configurations,
)
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.datasets.calibration import Calibration, calibrate
from fastslam_lite.model.datasets.motion import AckermannParams, dead_reckoning
from fastslam_lite.model.datasets.mrclam import load_mrclam
from fastslam_lite.model.datasets.recording import Recording
from fastslam_lite.model.datasets.victoria_park import MAX_RANGE, MIN_RANGE, load_victoria_park
from fastslam_lite.model.detection import DetectionModel
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.slam.filter import BatchInput, FilterParams, RecordedMotion, SensorSector, run_batch
from fastslam_lite.slam.policies import Counter, Ellipse, Existence, Original


# --------------------------------------------------------------------------- the recording and its models


@lru_cache(maxsize=8)
def _load(recording: str, folder: str, command_lag: float, start: float, duration):
    if recording == "victoria-park":
        rec = load_victoria_park(folder)
        return rec if duration is None else truncate(rec, duration)
    robot = int(recording.split("-")[1])
    rec = load_mrclam(folder, robot, command_lag=command_lag)
    if start == 0.0 and duration is None:
        return rec
    t0 = rec.t0 + start
    return load_mrclam(folder, robot, command_lag=command_lag, start=t0,
                       end=None if duration is None else t0 + duration)


def load_recording(config: RealConfig) -> Recording:
    """The configuration's drive (cached per process: the variants and references share it)."""
    check_real_configurations([config])
    return _load(config.recording, str(config.folder), float(config.command_lag), float(config.start),
                 None if config.duration is None else float(config.duration))


def truncate(recording: Recording, duration: float) -> Recording:
    """The first ``duration`` seconds of a recording: its segments up to the last boundary at or
    before ``duration`` and the scans, detections and references within them."""
    bounds = recording.segment_time
    T = int(np.searchsorted(bounds, duration + 1e-9, side="right")) - 1
    if T < 1:
        raise ConfigError(f"duration: {duration} s holds no control step of {recording.name}")
    end = bounds[T]
    J = int(np.searchsorted(recording.scan_after, T, side="right"))
    D = int(recording.scan_start[J])
    fields = dict(controls=recording.controls[:T], control_dt=recording.control_dt[:T],
                  scan_time=recording.scan_time[:J], scan_after=recording.scan_after[:J],
                  scan_start=recording.scan_start[:J + 1], z=recording.z[:D], landmark=recording.landmark[:D])
    if recording.diameter is not None:
        fields["diameter"] = recording.diameter[:D]
    if recording.gps_time is not None:
        keep = recording.gps_time <= end
        fields.update(gps_time=recording.gps_time[keep], gps_xy=recording.gps_xy[keep],
                      gps_valid=recording.gps_valid[keep])
    return dataclasses.replace(recording, **fields)


def merge_segments(controls, control_dt, scan_after):
    """Consecutive control steps with equal commands and no scan between them, as one step.

    Returns ``(controls (T', 2), control_dt (T',), scan_after (J,))``: the sums of the merged
    durations, and each scan after the same commands as before.  For the unicycle this is the same
    arc; white control noise over the merged step has the distribution of the steps' together.
    """
    T = len(control_dt)
    start = np.ones(T, dtype=bool)
    start[1:] = np.any(controls[1:] != controls[:-1], axis=1)
    cut = scan_after[scan_after < T]
    start[cut] = True
    group = np.cumsum(start) - 1
    merged_dt = np.bincount(group, weights=control_dt)
    n = len(merged_dt)
    after = np.where(scan_after < T, group[np.minimum(scan_after, T - 1)], n)
    return controls[start], merged_dt, after.astype(np.int64)


@dataclass(frozen=True)
class RealModels:
    """The models one recording is filtered with (:func:`setup`).

    Attributes
    ----------
    recording : Recording
    motion : RecordedMotion
        The motion model, its noise and the control steps' durations (merged, see
        :func:`merge_segments`).
    controls : (T, 2) ndarray
        The control steps' commands.
    obs_step : (J,) int ndarray
        Control steps before each scan.
    sensor : SensorParams
        Range limit and noise (``fov_half_angle`` covers the sector).
    sector : SensorSector
        The field of view the expected set tests.
    detection_probability : float
        Pd of the existence policy.
    detection : DetectionModel
        ``Pd(x, m)`` of the weight's miss term: MRCLAM's table fitted against Vicon (per image, by
        range and bearing; 0 in a bin without trials), Victoria Park's constant ``detection_probability``.
    false_alarm : float
    calibration : Calibration or None
        MRCLAM's calibration against Vicon.
    """

    recording: Recording
    motion: RecordedMotion
    controls: np.ndarray
    obs_step: np.ndarray
    sensor: SensorParams
    sector: SensorSector
    detection_probability: float
    detection: DetectionModel
    false_alarm: float
    calibration: Calibration | None


@lru_cache(maxsize=8)
def _calibration(recording: str, folder: str, command_lag: float) -> Calibration:
    """MRCLAM's calibration of the whole drive (a slice is filtered with the whole drive's noise)."""
    return calibrate(_load(recording, folder, command_lag, 0.0, None))


def setup(config: RealConfig) -> RealModels:
    """The recording and the models of a configuration (module docstring: where they come from)."""
    rec = load_recording(config)
    controls, dt, after = rec.controls, rec.control_dt, rec.scan_after
    if config.is_victoria_park:
        geometry = AckermannParams()
        motion_sigma = tuple(config.motion_noise * s for s in VP_MOTION_SIGMA)
        motion = RecordedMotion("ackermann", dt, motion_sigma, VP_NOISE_WINDOW, geometry.wheelbase,
                                geometry.encoder_offset, geometry.laser_ahead, geometry.laser_side)
        sigma_r, sigma_b = (config.sensor_noise * s for s in VP_SENSOR_SIGMA)
        sensor = SensorParams(max_range=MAX_RANGE, fov_half_angle=math.pi / 2, sigma_range=sigma_r,
                              sigma_bearing=sigma_b)
        sector = SensorSector(-math.pi / 2, math.pi / 2, MIN_RANGE)
        pd_ = VP_DETECTION_PROBABILITY if config.detection_probability is None else config.detection_probability
        return RealModels(rec, motion, controls, after, sensor, sector, float(pd_), DetectionModel("constant", float(pd_)),
                          VP_FALSE_ALARM, None)
    cal = _calibration(config.recording, str(config.folder), float(config.command_lag))
    if config.merge_commands:
        controls, dt, after = merge_segments(controls, dt, after)
    motion = RecordedMotion("unicycle", dt, (config.motion_noise * cal.speed_noise.sigma,
                                             config.motion_noise * cal.turn_rate_noise.sigma), MRCLAM_NOISE_WINDOW)
    fov = cal.fov
    sensor = SensorParams(max_range=fov.range_max, fov_half_angle=max(abs(fov.bearing_min), abs(fov.bearing_max)),
                          sigma_range=config.sensor_noise * cal.range_noise.sigma,
                          sigma_bearing=config.sensor_noise * cal.bearing_noise.sigma)
    sector = SensorSector(fov.bearing_min, fov.bearing_max, fov.range_min)
    summary = cal.summary()
    pd_ = summary["pd_image"] if config.detection_probability is None else config.detection_probability
    table = cal.detection
    detection = DetectionModel("table", range_edges=tuple(table.bin_edges_range), bearing_edges=tuple(table.bin_edges_bearing),
                               table=table.pd)
    return RealModels(rec, motion, controls, after, sensor, sector, float(pd_), detection, MRCLAM_FALSE_ALARM, cal)


def policy_of(variant: str, config: RealConfig, models: RealModels):
    """The negative-information policy of a variant (existence from the detection model's Pd)."""
    if variant == "original":
        return Original()
    if variant == "counter":
        return Counter(config.counter_threshold)
    if variant == "ellipse":
        return Ellipse(config.ellipse_factor, config.ellipse_threshold)
    if variant in ("existence", "existence+weigh"):
        return Existence.from_sensor(models.detection_probability, models.false_alarm)
    if variant == "weigh":
        return Original()
    raise ConfigError(f"variants: unknown {variant!r}; allowed: {', '.join(REAL_VARIANTS)}")


# --------------------------------------------------------------------------- the filter's input


def detections_by_id(recording: Recording):
    """The scans' detections as the filter's ids: ``z (J, I, 2)``, ``detected (J, I)``, ``n_true``.

    With landmark truth (MRCLAM) id l is landmark l (``n_true = L``; a scan holds a landmark at most
    once); without it (Victoria Park) id k is the k-th detection of its scan (``n_true = 0``), which
    unknown association never reads as an identity.
    """
    J, L = recording.n_scans, len(recording.landmark_ids)
    scan = recording.scan_of_detection
    if L:
        if np.any(recording.landmark < 0):
            raise ConfigError(f"{recording.name}: detections of no landmark are not filtered (load with 'drop')")
        ids, I = recording.landmark, L
    else:
        ids = np.arange(len(scan)) - recording.scan_start[scan]
        I = int(max(np.diff(recording.scan_start).max(initial=0), 1))
    z = np.zeros((J, I, 2))
    detected = np.zeros((J, I), dtype=bool)
    if np.any(detected[scan, ids]):
        raise ConfigError(f"{recording.name}: a scan holds a landmark twice")
    z[scan, ids] = recording.z
    detected[scan, ids] = True
    return z, detected, L


def gps_reference(recording: Recording, times, max_gap: float = 1.0):
    """Victoria Park's reference at ``times`` (n,): GPS interpolated linearly between the two
    consecutive *valid* fixes around each time when they lie no more than ``max_gap`` seconds apart;
    NaN elsewhere (in a gap, or next to an invalid fix, which the loader's rule excluded).

    Returns ``(n, 2)`` positions (m).
    """
    t, xy = recording.gps_time[recording.gps_valid], recording.gps_xy[recording.gps_valid]
    times = np.asarray(times, dtype=float)
    k = np.searchsorted(t, times, side="right") - 1
    ok = (k >= 0) & (k < len(t) - 1)
    k = np.clip(k, 0, max(len(t) - 2, 0))
    # A valid pair is consecutive in the raw fixes too: no invalid fix between them.
    raw = np.searchsorted(recording.gps_time, t)
    ok &= (raw[k + 1] - raw[k] == 1) & (t[k + 1] - t[k] <= max_gap)
    frac = np.where(ok, (times - t[k]) / np.where(ok, t[k + 1] - t[k], 1.0), 0.0)
    out = xy[k] + frac[:, None] * (xy[k + 1] - xy[k])
    out[~ok] = np.nan
    return out


def _streams(seed: int):
    """The seed's motion and resampling streams (those of the simulated studies' seeds) and the
    true-map reference's two (children of its ``reference`` stream)."""
    st = seed_streams(seed)
    ref_motion, ref_resample = st["reference"].spawn(2)
    return st["motion"], st["resample"], ref_motion, ref_resample


def run_recording(config: RealConfig, return_result: bool = False, models: RealModels | None = None):
    """Run every (variant, association, seed) of a configuration and its references.

    The rows of one seed (every variant and association mode) share its prediction noise (one
    Generator per seed) and each row's resampling Generator is seeded alike: common random numbers.
    Each association mode is a batch of its own (unknown association's maps grow).

    Returns
    -------
    pandas.DataFrame
        Columns :data:`REAL_SCHEMA`.  ``df.attrs``: ``config``, ``seconds`` (the filter's wall
        time), ``final_maps`` (per row: the best particle's final map and the prunes of each true
        landmark), ``landmarks`` (the Vicon landmarks, or None) and ``models`` (the noise, field of view, Pd and MRCLAM's fitted detection table).
    (DataFrame, dict of BatchResult by association) if ``return_result``.
    """
    models = setup(config) if models is None else models
    rec = models.recording
    z, detected, L = detections_by_id(rec)
    J = rec.n_scans
    if J == 0:
        raise ConfigError(f"duration: the slice of {rec.name} holds no scan")
    S = config.seeds
    # Writable copies (np.array), not read-only broadcast views: numba compiles the kernel once per
    # input type, and a read-only array is another type than the warm-up's.
    odometry = np.array(np.broadcast_to(models.controls, (S,) + models.controls.shape))
    truth = rec.truth_at(rec.scan_time) if rec.truth_time is not None else None
    frames, finals, results, seconds = [], [], {}, 0.0
    for mode in config.associations:
        policies = [policy_of(v, config, models) for v in config.variants]
        V = len(policies)
        p0 = 1.0 if mode == "known" else gate_likelihood(models.sensor, config.gate_probability)
        streams = [_streams(s) for s in config.seed_list]
        inp = BatchInput(
            start_pose=rec.start_pose, odometry=odometry, group=np.repeat(np.arange(S), V),
            obs_step=models.obs_step, obs_lap=np.ones(J, dtype=np.int64),
            z=np.array(np.broadcast_to(z[:, None], (J, S) + z.shape[1:])),
            detected=np.array(np.broadcast_to(detected[:, None], (J, S * V, detected.shape[1]))),
            policies=tuple(p for _ in range(S) for p in policies), n_true=L,
            new_landmark_likelihood=p0, unknown_association=np.full(S * V, mode == "unknown"),
            truth_poses=truth, miss_likelihood=np.array([v in REAL_WEIGHED for _ in range(S) for v in config.variants]),
            presence=float(config.presence))
        fparams = FilterParams(n_particles=config.particles, resampler=config.resampler, resample_from_lap=1,
                               gate_probability=config.gate_probability, gate_drift=config.gate_drift_factor,
                               detection=models.detection,
                               miss_floor=float(config.miss_floor), proposal=config.proposal,
                               confirm_hits=config.hits_to_confirm, confirm_window=int(config.confirm_window))
        tic = time.perf_counter()
        result = run_batch(inp, [np.random.default_rng(st[0]) for st in streams],
                           [np.random.default_rng(st[1]) for st in streams for _ in range(V)],
                           sensor=models.sensor, params=fparams,
                           truth_landmarks=rec.landmarks if L else None, evaluate_every=config.evaluate_every,
                           motion=models.motion, sector=models.sector,
                           map_limit=VP_MAP_LIMIT if config.is_victoria_park else None)
        seconds += time.perf_counter() - tic
        results[mode] = result
        labels = [(v, mode, s) for s in config.seed_list for v in config.variants]
        frames.append(_tidy(config, rec, truth, result.records, labels, detected))
        finals.extend(_final_maps(result, labels, L))
    for ref in config.references:
        if ref == "true-map":
            tic = time.perf_counter()
            est = _true_map(config, models, z, detected, truth)
            seconds += time.perf_counter() - tic
            labels = [("true-map", "known", s) for s in config.seed_list]
        else:
            poses = dead_reckoning(rec)
            est = {name: np.repeat(poses[:, i:i + 1], S, axis=1)
                   for i, name in enumerate(("x_est", "y_est", "heading_est"))}
            est.update({name.replace("est", "mean"): est[name] for name in list(est)})
            labels = [("dead-reckoning", "none", s) for s in config.seed_list]
        frames.append(_tidy(config, rec, truth, est, labels, detected, reference=True))
    df = pd.concat(frames, ignore_index=True)
    df.attrs["config"] = config.to_dict()
    df.attrs["seconds"] = seconds
    df.attrs["final_maps"] = finals
    df.attrs["models"] = describe_models(models)
    df.attrs["landmarks"] = None if rec.landmarks is None else rec.landmarks.tolist()
    return (df, results) if return_result else df


def _true_map(config, models, z, detected, truth):
    """Localisation with the Vicon landmarks (:func:`fastslam_lite.slam.filter.run_batch` with a
    fixed initial map): the records of one ``original`` known-association row per seed."""
    rec = models.recording
    J, S = rec.n_scans, config.seeds
    L = len(rec.landmark_ids)
    streams = [_streams(s) for s in config.seed_list]
    inp = BatchInput(
        start_pose=rec.start_pose, odometry=np.array(np.broadcast_to(models.controls, (S,) + models.controls.shape)),
        group=np.arange(S), obs_step=models.obs_step, obs_lap=np.ones(J, dtype=np.int64),
        z=np.array(np.broadcast_to(z[:, None], (J, S) + z.shape[1:])),
        detected=np.array(np.broadcast_to(detected[:, None], (J, S, L))), policies=(Original(),) * S, n_true=L,
        truth_poses=truth)
    fparams = FilterParams(n_particles=config.particles, resampler=config.resampler, resample_from_lap=1,
                           neff_fraction=0.5)
    result = run_batch(inp, [np.random.default_rng(st[2]) for st in streams],
                       [np.random.default_rng(st[3]) for st in streams], sensor=models.sensor, params=fparams,
                       evaluate_every=config.evaluate_every, motion=models.motion, sector=models.sector,
                       initial_map=(rec.landmarks, TRUE_MAP_SIGMA))
    return result.records


def _final_maps(result, labels, n_true):
    """Per row: the best particle's final map ``x, y, id`` (id: the true landmark, -1 for none) and
    ``pruned`` (prunes of each true landmark over the run, summed over particles)."""
    final, out = result.final, []
    for b, (variant, mode, seed) in enumerate(labels):
        k = int(result.best[b])
        held = np.flatnonzero(final.exists[b, k])
        if mode == "unknown":
            ids = final.origin[b, k, held] if final.has_origin else np.full(len(held), -1)
        else:
            ids = np.where(held < n_true, held, -1)
        out.append({"variant": variant, "association": mode, "seed": int(seed),
                    "x": final.means[b, k, held, 0].tolist(), "y": final.means[b, k, held, 1].tolist(),
                    "id": [int(i) for i in ids], "pruned": result.pruned_ids[b, :n_true].tolist()})
    return out


def describe_models(models: RealModels) -> dict:
    """The models as plain numbers for the run file's metadata (and the models page)."""
    out = {"motion_model": models.motion.model, "motion_sigma": list(models.motion.sigma),
           "noise_window": models.motion.noise_window, "sigma_range": models.sensor.sigma_range,
           "sigma_bearing": models.sensor.sigma_bearing, "max_range": models.sensor.max_range,
           "bearing_min": models.sector.bearing_min, "bearing_max": models.sector.bearing_max,
           "min_range": models.sector.min_range, "detection_probability": models.detection_probability,
           "false_alarm": models.false_alarm, "control_steps": int(len(models.motion.segment_dt)),
           "scans": int(models.recording.n_scans), "duration": models.recording.duration}
    if models.calibration is not None:
        out["detection_table"] = detection_table_arrays(models.calibration)
    return out


def detection_table_arrays(calibration: Calibration) -> dict:
    """The fitted per-image detection table in array form: ``bin_edges_range`` (R + 1,) m,
    ``bin_edges_bearing`` (B + 1,) rad, ``pd`` (R, B) and ``trials`` (R, B) (Pd 0 where there was no
    trial; 0 outside the edges, the field of view): what
    :class:`~fastslam_lite.model.datasets.calibration.DetectionTable` holds."""
    table = calibration.detection
    trials = calibration.detection_table["trials"].to_numpy().reshape(table.pd.shape)
    return {"bin_edges_range": table.bin_edges_range.tolist(), "bin_edges_bearing": table.bin_edges_bearing.tolist(),
            "pd": table.pd.tolist(), "trials": trials.astype(int).tolist()}


_MAP_RECORDS = ("map_size", "map_rmse", "spurious", "missing", "gospa", "gospa_localisation", "gospa_false",
                "gospa_missed")


def _tidy(config, rec, truth, records, labels, detected, reference=False):
    """One row per (row of ``labels``, scan): the records ``(J, B)`` and the reference pose."""
    J, B = rec.n_scans, len(labels)
    n = J * B
    rows = np.repeat(np.arange(B), J)   # row-major: each run's scans together
    steps = np.tile(np.arange(J), B)
    cols = {
        "environment": np.full(n, config.recording, dtype=object),
        "dataset": np.full(n, rec.name, dtype=object),
        "seed": np.array([labels[b][2] for b in range(B)])[rows],
        "variant": np.array([labels[b][0] for b in range(B)], dtype=object)[rows],
        "association": np.array([labels[b][1] for b in range(B)], dtype=object)[rows],
        "step": steps, "time": rec.scan_time[steps],
    }
    if truth is not None:
        ref = truth
    else:
        gps = gps_reference(rec, rec.scan_time)
        ref = np.column_stack([gps, np.full(J, np.nan)])
    cols["x_true"], cols["y_true"], cols["heading_true"] = ref[steps, 0], ref[steps, 1], ref[steps, 2]
    for name in ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean"):
        cols[name] = np.asarray(records[name]).T.ravel()
    cols["position_error"] = np.hypot(cols["x_est"] - cols["x_true"], cols["y_est"] - cols["y_true"])
    cols["heading_error"] = wrap_angle(cols["heading_est"] - cols["heading_true"])
    cols["position_error_mean"] = np.hypot(cols["x_mean"] - cols["x_true"], cols["y_mean"] - cols["y_true"])
    observed = detected.sum(axis=1)[steps]
    nan = np.full(n, np.nan)
    for name in ("map_size", "map_rmse", "expected", "missed", "neff", "spurious", "missing", "gospa",
                 "gospa_localisation", "gospa_false", "gospa_missed", "nees"):
        # A reference has no map (the true-map's is the truth itself).
        mapped = not (reference and name in _MAP_RECORDS)
        cols[name] = np.asarray(records[name], dtype=float).T.ravel() if mapped and name in records else nan
    for name in ("pruned", "updates", "associations", "associations_correct", "map_overflow"):
        cols[name] = (np.zeros(n, dtype=np.int64) if reference or name not in records
                      else np.asarray(records[name]).T.ravel().astype(np.int64))
    cols["observed"] = observed
    cols["resampled"] = (np.asarray(records["resampled"]).T.ravel() if "resampled" in records
                         else np.zeros(n, dtype=bool))
    cols["recording"] = cols["environment"]
    return pd.DataFrame(cols)[list(REAL_SCHEMA)]
