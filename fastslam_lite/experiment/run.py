"""One configuration run: every (seed, variant, association) as rows of the batched filter, then one
tidy table.

:func:`run_configuration` simulates the truth once, draws each seed's world
(:mod:`fastslam_lite.experiment.draws`), runs the filter rows in batches (per association mode, and
per seed when the world changes) on an engine (the compiled filter, or the numpy oracle in the
tests), adds the runs for context (:mod:`fastslam_lite.experiment.baselines`) and returns one row
per (variant, association, seed, observation step) with the columns of
:data:`fastslam_lite.experiment.records.SCHEMA`.  Variants of one seed share everything random
(common random numbers): that is what makes the paired comparisons of the analysis meaningful.
"""

from __future__ import annotations

import dataclasses
import time
from functools import lru_cache

import numpy as np
import pandas as pd

from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment.baselines import dead_reckoning, localise
from fastslam_lite.experiment.config import ExperimentConfig, check_memory, load_world, policy_for
from fastslam_lite.experiment.draws import SeedData, _visibility, seed_data, seed_streams
from fastslam_lite.experiment.records import DECLARED_COLUMNS, SCHEMA
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.scenarios import WORLD_CHANGES
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.model.vehicle import VehicleParams
from fastslam_lite.slam.filter import BatchInput, FilterParams, concatenate_results, run_batch


def run_configuration(config: ExperimentConfig, vehicle: VehicleParams = VehicleParams(),
                      return_result: bool = False, policies=None, engine=run_batch):
    """Run every (seed, variant) of a configuration as one batch; return the tidy per-step table.

    Parameters
    ----------
    config : ExperimentConfig
    vehicle : VehicleParams
        Vehicle and odometry noise (also the filter's prediction noise).
    return_result : bool
        Also return the :class:`~fastslam_lite.slam.filter.BatchResult` (final particle sets, prune
        counts per landmark); its rows are seed-major: ``b = seed_index * n_variants + variant_index``.
    policies : sequence of (label, policy, inject_misses), optional
        Run these variants instead of ``config.variants`` (e.g. a grid of thresholds in one batch,
        :mod:`fastslam_lite.study.sensitivity`); ``label`` goes into the ``variant`` column.
    engine : callable
        The filter: :func:`fastslam_lite.slam.filter.run_batch` (compiled), or anything with its
        signature, such as the numpy oracle :func:`fastslam_lite.slam.oracle.run_batch`.

    Returns
    -------
    pandas.DataFrame
        One row per (variant, seed, observation step); columns in ``SCHEMA``.  ``df.attrs`` holds
        ``config`` (the configuration as a dict) and ``seconds`` (wall time of the filter).
    (DataFrame, BatchResult) if ``return_result``.

    Notes
    -----
    The filter's landmark ids are the M true landmarks ``0 .. M-1`` and C false-detection ids
    ``M .. M+C-1``, C the most false detections of any seed of the batch (known association: a
    false detection is a landmark of its own).  A seed's k-th false detection is id ``M + k``,
    detected only at its scan, by every variant row of the seed; the ids a seed does not use are
    never detected.  So ``z`` is (J, G, M + C, 2) and ``detected`` (J, B, M + C), and a true
    landmark in view is detected when the sensor detects it (Pd) and, for the variants with
    injected misses, the miss model does not drop it.
    """
    if policies is None:
        policies = [(v, *policy_for(v, config)) for v in config.variants]
    labels = [label for label, _, _ in policies]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"variants: labels must be distinct, got {labels}")
    modes = config.associations
    # One row per (association mode, variant), association-major as ``config.runs``.
    rows = [(label, policy, inject, mode) for mode in modes for label, policy, inject in policies]
    world = load_world(config)
    sensor = SensorParams(every=config.sensor_every)
    fparams = FilterParams(n_particles=config.particles, resampler=config.resampler,
                           gate_probability=config.gate_probability, gate_drift=float(config.gate_drift),
                           detection=config.detection(), miss_floor=float(config.miss_floor),
                           proposal=config.proposal, confirm_hits=config.hits_to_confirm,
                           confirm_window=config.confirm_window)
    truth, obs_step, visible, z_true = _visibility(world, config.laps, vehicle, sensor)
    obs_lap = truth.lap[obs_step]
    M, S, V = world.n_landmarks, config.seeds, len(rows)

    data = [seed_data(config, seed, world, truth, obs_step, visible, z_true, vehicle, sensor) for seed in config.seed_list]
    C = max(len(d.clutter.scan) for d in data)
    check_memory(config, M, len(policies), n_false=C)
    detected = [_detected(d, rows, M, C) for d in data]   # per seed, (J, V, M + C)

    # Batches: a changing world has a truth per seed, so each seed is a batch of its own; and the
    # association modes run apart, because unknown association's maps need room for duplicates that
    # known association's copies would carry for nothing.  Rows are independent given their
    # group's streams, so the numbers do not depend on the batching.
    seed_chunks = [list(range(S))] if config.scenario not in WORLD_CHANGES else [[s] for s in range(S)]
    mode_chunks = [[v for v, row in enumerate(rows) if row[3] == mode] for mode in modes]
    results, order, seconds = [], [], 0.0
    for seeds in seed_chunks:
        for subset in mode_chunks:
            chunk = [data[s] for s in seeds]
            inp, motion_rngs, resample_rngs = _batch_input(chunk, [rows[v] for v in subset],
                                                           [detected[s][:, subset] for s in seeds], truth,
                                                           obs_step, obs_lap, M, C, config)
            tic = time.perf_counter()
            # A static world's truth is one array (what the numpy oracle of the tests takes too).
            truth_kw = ({"truth_landmarks": world.landmarks} if not len(chunk[0].change.changed) else
                        {"truth_landmarks": chunk[0].change.positions(obs_lap),
                         "truth_present": chunk[0].change.exists(obs_lap)})
            if config.evaluate_every != 1:  # the numpy oracle evaluates every step and takes no such option
                truth_kw["evaluate_every"] = config.evaluate_every
            results.append(engine(inp, motion_rngs, resample_rngs, vehicle, sensor, fparams, **truth_kw))
            seconds += time.perf_counter() - tic
            order.extend(s * V + v for s in seeds for v in subset)
    result = results[0] if len(results) == 1 else concatenate_results(results, np.argsort(order))

    detected = np.concatenate(detected, axis=1)
    clutter_counts = np.stack([d.clutter.counts for d in data], axis=1)
    visible_rows = np.stack([d.visible for d in data], axis=1)
    df = _tidy(config, [(label, mode) for label, _, _, mode in rows], truth, obs_step, obs_lap, result,
               visible_rows, detected, clutter_counts, vehicle)
    if config.references:
        df = pd.concat([df, *_reference_runs(config, df, data, truth, obs_step, obs_lap, vehicle, sensor, engine)],
                       ignore_index=True)
    df.attrs["config"] = config.to_dict()
    df.attrs["seconds"] = seconds
    return (df, result) if return_result else df


def _reference_runs(config, df, data, truth, obs_step, obs_lap, vehicle, sensor, engine):
    """The tidy tables of the configuration's ``references`` (the rows after the variants' ``df``).

    ``unchanged``: ``original`` with known association in the world without the scenario (the
    same seeds, so the same odometry, noise and filter draws): in a static world the variants' own
    ``original``/known rows when the configuration runs them, else a run of its own
    (:func:`_unchanged`, remembered for the other scenarios of the layout).  ``true-map``:
    :func:`~fastslam_lite.experiment.baselines.localise` with the current true map and the detections of
    the ``original`` variant.  ``dead-reckoning``: :func:`~fastslam_lite.experiment.baselines.dead_reckoning`.
    The references have no map: their map and association columns are NaN (counts 0).
    """
    frames = []
    M = data[0].visible.shape[1]
    for ref in config.references:
        if ref == "unchanged":
            static = dataclasses.replace(config, scenario="static", severity=None, association="known",
                                         variants=("original",), references=())
            if static == dataclasses.replace(config, association="known", variants=("original",), references=()) \
                    and "original" in config.variants and "known" in config.associations:
                own = df[(df["variant"] == "original") & (df["association"] == "known")]
                frames.append(own.assign(variant="unchanged").reset_index(drop=True))
            else:
                frames.append(_unchanged(static, vehicle, engine).assign(scenario=config.scenario))
            continue
        odo = np.stack([d.odometry for d in data])
        if ref == "dead-reckoning":
            poses = dead_reckoning(truth.poses[0], odo, obs_step, vehicle)
            est = {"x_est": poses[..., 0], "y_est": poses[..., 1], "heading_est": poses[..., 2]}
            est.update({"x_mean": poses[..., 0], "y_mean": poses[..., 1], "heading_mean": poses[..., 2]})
            detected = np.zeros((len(obs_step), len(data), M), dtype=bool)
        else:
            detected = np.stack([d.detections(inject=True) for d in data], axis=1)
            landmarks = np.stack([d.change.positions(obs_lap) for d in data], axis=1)
            rngs = [np.random.default_rng(seed_streams(d.seed)["reference"]) for d in data]
            est = localise(truth.poses[0], odo, obs_step, np.stack([d.z for d in data], axis=1), detected,
                           landmarks, truth.poses[obs_step], rngs, config.particles, vehicle, sensor)
        frames.append(_pose_table(config, ref, data, truth, obs_step, obs_lap, est, detected, vehicle))
    return frames


@lru_cache(maxsize=4)
def _unchanged_table(static, vehicle, engine):
    df = run_configuration(static, vehicle, engine=engine)
    df["variant"] = "unchanged"
    return df


def _unchanged(static, vehicle, engine):
    """The ``unchanged`` reference: ``original``/known in the static world ``static``, the same for
    every scenario of a layout, so a worker that runs several of them computes it once (a copy)."""
    return _unchanged_table(static, vehicle, engine).copy()


def _pose_table(config, label, data, truth, obs_step, obs_lap, est, detected, vehicle):
    """A reference's tidy table: the pose columns from ``est`` ((J, S) arrays), no map."""
    J, S = len(obs_step), len(data)
    true = truth.poses[obs_step]
    n = J * S
    cols = {
        "environment": np.full(n, config.label, dtype=object),
        "landmarks": np.full(n, data[0].visible.shape[1]),
        "miss_rate": np.full(n, float(config.miss_rate)),
        "seed": np.repeat([d.seed for d in data], J),
        "variant": np.full(n, label, dtype=object),
        # True-map localisation knows each detection's landmark; dead reckoning uses no detection.
        "association": np.full(n, "none" if label == "dead-reckoning" else "known", dtype=object),
        "step": np.tile(obs_step, S),
        "time": np.tile(obs_step * vehicle.dt, S),
        "lap": np.tile(obs_lap, S),
        "x_true": np.tile(true[:, 0], S), "y_true": np.tile(true[:, 1], S), "heading_true": np.tile(true[:, 2], S),
    }
    for name in ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean"):
        cols[name] = est[name].T.ravel()
    cols["position_error"] = np.hypot(cols["x_est"] - cols["x_true"], cols["y_est"] - cols["y_true"])
    cols["heading_error"] = wrap_angle(cols["heading_est"] - cols["heading_true"])
    cols["position_error_mean"] = np.hypot(cols["x_mean"] - cols["x_true"], cols["y_mean"] - cols["y_true"])
    nan = np.full(n, np.nan)
    zero = np.zeros(n, dtype=np.int64)
    visible = np.stack([d.visible for d in data], axis=1)
    detected_true = detected.sum(axis=2).T.ravel()
    for name in ("map_size", "map_rmse", "expected", "missed", "associations", "associations_correct", "map_overflow",
                 "spurious", "missing", "gospa", "gospa_localisation", "gospa_false", "gospa_missed"):
        cols[name] = nan
    for name in ("pruned", "pruned_streak", "updates", "checks"):
        cols[name] = zero
    cols["observed"] = detected_true
    cols["dropped"] = (visible & ~detected).sum(axis=2).T.ravel() if label != "dead-reckoning" else zero
    cols["clutter"] = zero
    cols["neff"] = est["neff"].T.ravel() if "neff" in est else nan
    cols["resampled"] = est["resampled"].T.ravel() if "resampled" in est else np.zeros(n, dtype=bool)
    cols["nees"] = est["nees"].T.ravel() if "nees" in est else nan
    cols["scenario"] = np.full(n, config.scenario, dtype=object)
    for name in DECLARED_COLUMNS:
        cols[name] = np.full(n, getattr(config, name))
    return pd.DataFrame(cols)[list(SCHEMA)]


def _detected(d: SeedData, rows, M: int, C: int) -> np.ndarray:
    """(J, V, M + C) detections of one seed's rows: true landmarks in view that the sensor detects
    (and, for rows with injected misses, the miss model does not drop), then its false detections."""
    J = d.visible.shape[0]
    out = np.zeros((J, len(rows), M + C), dtype=bool)
    ids = M + np.arange(len(d.clutter.scan))
    for v, (_, _, inject, _) in enumerate(rows):
        out[:, v, :M] = d.detections(inject)
        out[d.clutter.scan, v, ids] = True
    return out


def _batch_input(chunk, rows, detected, truth, obs_step, obs_lap, M, C, config):
    """The filter's input for the seeds of ``chunk`` (one group each) and their streams;
    ``detected`` holds each seed's (J, len(rows), M + C) detections of these rows."""
    J, S = len(obs_step), len(chunk)
    z_ids = np.zeros((J, S, M + C, 2))
    for s, d in enumerate(chunk):
        z_ids[:, s, :M] = d.z
        z_ids[d.clutter.scan, s, M + np.arange(len(d.clutter.scan))] = d.clutter.z
    streams = [seed_streams(d.seed) for d in chunk]
    inp = BatchInput(
        start_pose=truth.poses[0],
        odometry=np.stack([d.odometry for d in chunk]),
        group=np.repeat(np.arange(S), len(rows)),
        obs_step=obs_step,
        obs_lap=obs_lap,
        z=z_ids,
        detected=np.concatenate(detected, axis=1),
        policies=tuple(policy for _ in chunk for _, policy, _, _ in rows),
        n_true=M,
        new_landmark_likelihood=np.array([config.p0_for(mode) for _ in chunk for _, _, _, mode in rows]),
        unknown_association=np.array([mode == "unknown" for _ in chunk for _, _, _, mode in rows]),
        truth_poses=truth.poses[obs_step],
        miss_likelihood=np.array([config.weighs(label) for _ in chunk for label, _, _, _ in rows]),
        presence=float(config.existence_probability),
    )
    motion = [np.random.default_rng(st["motion"]) for st in streams]
    resample = [np.random.default_rng(st["resample"]) for st in streams for _ in rows]
    return inp, motion, resample


def time_variants(config: ExperimentConfig, repeats: int = 3) -> pd.DataFrame:
    """Filter seconds of each variant run on its own (the batch hides per-variant cost).

    Returns one row per (variant, seed) with the median ``seconds`` over ``repeats`` runs and the
    run's ``updates`` and ``checks`` counts, to weigh the thesis's claim that pruning saves work.
    """
    rows = []
    for seed in config.seed_list:
        for v in config.variants:
            single = dataclasses.replace(config, seeds=1, first_seed=seed, variants=(v,))
            runs = [run_configuration(single) for _ in range(repeats)]
            rows.append({"variant": v, "seed": seed,
                         "seconds": float(np.median([r.attrs["seconds"] for r in runs])),
                         "updates": int(runs[0]["updates"].sum()), "checks": int(runs[0]["checks"].sum())})
    return pd.DataFrame(rows)


def _tidy(config, rows, truth, obs_step, obs_lap, result, visible, detected, clutter_counts, vehicle):
    """The per-step records as one table; ``rows`` the ``(variant, association)`` of each seed's
    filter rows, ``visible`` (J, S, M) covers the true landmarks only (per seed, whose world may
    change), ``detected`` (J, B, M + C) every id, ``clutter_counts`` (J, S) the false detections per
    seed."""
    rec = result.records
    J, B = rec["neff"].shape
    S, V = config.seeds, len(rows)
    true = truth.poses[obs_step]
    cols = {
        "environment": np.full(J * B, config.label, dtype=object),
        "landmarks": np.full(J * B, visible.shape[2]),
        "miss_rate": np.full(J * B, float(config.miss_rate)),
        "seed": np.tile(np.repeat(np.asarray(config.seed_list), V), J),
        "variant": np.tile(np.tile(np.asarray([v for v, _ in rows], dtype=object), S), J),
        "association": np.tile(np.tile(np.asarray([a for _, a in rows], dtype=object), S), J),
        "step": np.repeat(obs_step, B),
        "time": np.repeat(obs_step * vehicle.dt, B),
        "lap": np.repeat(obs_lap, B),
        "x_true": np.repeat(true[:, 0], B),
        "y_true": np.repeat(true[:, 1], B),
        "heading_true": np.repeat(true[:, 2], B),
    }
    for name in ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean"):
        cols[name] = rec[name].ravel()
    cols["position_error"] = np.hypot(cols["x_est"] - cols["x_true"], cols["y_est"] - cols["y_true"])
    cols["heading_error"] = wrap_angle(cols["heading_est"] - cols["heading_true"])
    cols["position_error_mean"] = np.hypot(cols["x_mean"] - cols["x_true"], cols["y_mean"] - cols["y_true"])
    cols["map_size"] = rec["map_size"].ravel()
    cols["map_rmse"] = rec["map_rmse"].ravel()
    for name in ("pruned", "pruned_streak", "observed", "updates", "checks"):
        cols[name] = rec[name].ravel().astype(np.int64)
    M = visible.shape[2]
    cols["dropped"] = (np.repeat(visible, V, axis=1) & ~detected[:, :, :M]).sum(axis=2).ravel()
    cols["clutter"] = np.repeat(clutter_counts, V, axis=1).ravel()
    cols["expected"] = rec["expected"].ravel()
    cols["missed"] = rec["missed"].ravel()
    cols["neff"] = rec["neff"].ravel()
    cols["resampled"] = rec["resampled"].ravel()
    for name in ("associations", "associations_correct", "map_overflow"):
        cols[name] = rec[name].ravel().astype(np.int64)
    for name in ("spurious", "missing", "gospa_false", "gospa_missed"):
        # Counts, but NaN at the steps not evaluated (evaluate_every > 1).
        cols[name] = rec[name].ravel().astype(np.int64) if config.evaluate_every == 1 else rec[name].ravel()
    for name in ("gospa", "gospa_localisation", "nees"):
        cols[name] = rec[name].ravel()
    cols["scenario"] = np.full(J * B, config.scenario, dtype=object)
    for name in DECLARED_COLUMNS:
        cols[name] = np.full(J * B, getattr(config, name))
    df = pd.DataFrame(cols)
    # (row, seed, step) order reads best, the rows as the configuration lists them.
    order = np.argsort(np.tile(np.tile(np.arange(V), S), J) * (S * J) + np.repeat(np.arange(J), B)
                       + np.tile(np.repeat(np.arange(S), V), J) * J, kind="stable")
    df = df.iloc[order].reset_index(drop=True)
    return df
