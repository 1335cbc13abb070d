"""Run tables of the real-data study (:mod:`fastslam_lite.experiment.real`) in, metrics and figures out.

* :func:`load_real_set` - a run set's files with their metadata (final maps, models), refusing
  mixed parameters or code versions unless allowed;
* :func:`run_metrics` - one row per run: position RMSE over the run against the reference (Vicon or
  GPS), mean error, map RMSE against the Vicon landmarks as estimated and after a rigid alignment,
  final GOSPA, landmarks mapped, true landmarks pruned, prunes;
* :func:`per_minute` - each run's position RMSE per minute of the drive;
* :func:`headline_for_inference` - the metrics in the columns :mod:`fastslam_lite.analysis.inference`
  reads (a recording is a cluster, its seeds the runs);
* figures: :func:`error_over_time` (:func:`error_figure` for several robots), :func:`map_figure`,
  :func:`detection_figure`.

Position error is taken at the scans (the filter estimates there); over a long gap between camera
images the error grows unseen until the next scan, which is where it is then measured.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from fastslam_lite.analysis import plots
from fastslam_lite.experiment import records
from fastslam_lite.model.datasets.gps import rigid_fit

#: The runs' key columns.
RUN_COLUMNS = ("environment", "variant", "association", "seed")


class RealSetError(ValueError):
    """A real-data run set that cannot be analysed as it is."""


@dataclass
class RealSet:
    """The files of a real-data run set: ``tables`` (one tidy table per recording) and ``meta``
    (their metadata: config, ``final_maps``, ``models``, ``landmarks``)."""

    directory: Path
    tables: dict
    meta: dict

    @property
    def frame(self) -> pd.DataFrame:
        return pd.concat(self.tables.values(), ignore_index=True)


def load_real_set(directory, allow_mixed: bool = False) -> RealSet:
    """Read every run file of a set; refuse unreadable files and, unless ``allow_mixed``, files of
    different settings (the configuration without its recording) or code versions."""
    directory = Path(directory)
    paths = sorted(directory.glob("*.parquet"))
    if not paths:
        raise RealSetError(f"{directory}: no run files; run `fastslam-lite sweep --study real` first")
    tables, meta, bad = {}, {}, []
    for p in paths:
        try:
            df, m = records.read_run(p)
        except Exception as e:  # noqa: BLE001 - every unreadable file is named
            bad.append(f"{p.name} ({type(e).__name__}: {e})")
            continue
        key = (m.get("config") or {}).get("recording", p.stem)
        tables[key], meta[key] = df, m
    if bad:
        raise RealSetError(f"{directory}: cannot read {'; '.join(bad)}")
    signatures = {json.dumps({**{k: v for k, v in m["config"].items() if k != "recording"},
                              "code_hash": m.get("code_hash")}, sort_keys=True) for m in meta.values()}
    if len(signatures) > 1 and not allow_mixed:
        raise RealSetError(f"{directory}: the run files were made with different parameters or code versions; "
                           "rerun the sweep or allow mixed files")
    return RealSet(directory, tables, meta)


def _rms(x):
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


def map_errors(entries: dict, landmarks) -> dict:
    """A final map's errors against the true landmarks ``(L, 2)``.

    ``entries`` holds ``x, y, id`` (id the true landmark of each entry, -1 for none).  Returns
    ``map_rmse`` (entries of true landmarks against their truth), ``map_rmse_aligned`` (the same
    after the least-squares rigid motion of those entries onto their truths: the map's shape, without
    the frame offset a drifting pose leaves in it; NaN with fewer than 3), ``landmarks_mapped``
    (distinct true landmarks held), ``entries`` and ``spurious`` (entries of no true landmark).
    """
    xy = np.column_stack([entries["x"], entries["y"]]) if len(entries["x"]) else np.zeros((0, 2))
    ids = np.asarray(entries["id"], dtype=int)
    true = ids >= 0
    out = {"entries": int(len(ids)), "spurious": int((~true).sum()), "landmarks_mapped": int(len(set(ids[true])))}
    if landmarks is None or not true.any():
        return {**out, "map_rmse": math.nan, "map_rmse_aligned": math.nan}
    landmarks = np.asarray(landmarks, dtype=float)
    est, ref = xy[true], landmarks[ids[true]]
    out["map_rmse"] = _rms(np.hypot(*(est - ref).T))
    if true.sum() >= 3:
        theta, shift = rigid_fit(est, ref)
        c, s = math.cos(theta), math.sin(theta)
        moved = est @ np.array([[c, s], [-s, c]]) + shift
        out["map_rmse_aligned"] = _rms(np.hypot(*(moved - ref).T))
    else:
        out["map_rmse_aligned"] = math.nan
    return out


def run_metrics(real: RealSet) -> pd.DataFrame:
    """One row per run (recording, variant, association, seed).

    Columns: ``position_rmse`` (RMS over the scans with a reference of the highest-weight
    particle's position error), ``position_mean`` (its mean: Victoria Park's metric against GPS),
    ``heading_rmse``, ``final_error``; for the filter runs the final best map's errors
    (:func:`map_errors`), ``gospa`` (the last evaluated), ``pruned`` (prunes summed over particles
    and scans), ``pruned_true`` (true landmarks pruned at least once in some particle) and
    ``pruned_true_final`` (true landmarks once mapped, then absent from the final best map).
    """
    rows = []
    for key, df in real.tables.items():
        meta = real.meta[key]
        landmarks = meta.get("landmarks")
        maps = {(m["variant"], m["association"], m["seed"]): m for m in meta.get("final_maps", [])}
        for (variant, mode, seed), run in df.groupby(["variant", "association", "seed"], sort=False):
            row = {"environment": key, "variant": variant, "association": mode, "seed": int(seed),
                   "position_rmse": _rms(run["position_error"]),
                   "position_mean": float(np.nanmean(run["position_error"])),
                   "heading_rmse": _rms(run["heading_error"]),
                   "final_error": float(run["position_error"].dropna().iloc[-1]) if run["position_error"].notna().any()
                   else math.nan,
                   "reference_scans": int(run["position_error"].notna().sum()),
                   "pruned": int(run["pruned"].sum())}
            fm = maps.get((variant, mode, int(seed)))
            if fm is not None:
                row.update(map_errors(fm, landmarks))
                gospa = run["gospa"].dropna()
                row["gospa"] = float(gospa.iloc[-1]) if len(gospa) else math.nan
                pruned = np.asarray(fm["pruned"])
                row["pruned_true"] = int((pruned > 0).sum())
                held = set(i for i in fm["id"] if i >= 0)
                row["pruned_true_final"] = int(sum(1 for i in np.flatnonzero(pruned > 0) if i not in held))
                row["map_size"] = float(run["map_size"].iloc[-1])
            rows.append(row)
    return pd.DataFrame(rows)


def per_minute(df: pd.DataFrame) -> pd.DataFrame:
    """Each run's position RMSE per minute of the drive: ``environment, variant, association,
    seed, minute, rmse, scans``."""
    minute = (df["time"] // 60).astype(int)
    g = df.assign(minute=minute, sq=df["position_error"] ** 2).groupby(
        ["environment", "variant", "association", "seed", "minute"], sort=False)
    out = g.agg(msq=("sq", "mean"), scans=("sq", "count")).reset_index()
    out["rmse"] = np.sqrt(out.pop("msq"))
    return out


def headline_for_inference(metrics: pd.DataFrame, value: str, association: str) -> pd.DataFrame:
    """The runs of one association mode (and ``original``'s of the same mode) in the columns of
    :func:`fastslam_lite.analysis.inference.cluster_table`: a recording is a cluster (``environment``),
    ``landmarks`` and ``miss_rate`` are constants."""
    part = metrics[(metrics["association"] == association)].copy()
    part["landmarks"], part["miss_rate"] = 0, 0.0
    part = part[np.isfinite(part[value]) & (part[value] > 0)]
    return part[["environment", "landmarks", "miss_rate", "seed", "variant", value]]


# --------------------------------------------------------------------------- figures
#
# Drawn as every other figure of the package (:mod:`fastslam_lite.analysis.plots`): a method's
# colour and marker, unknown association dashed, the references grey, one legend and a title per
# figure.


def _finish_errors(fig, runs, title):
    """An error figure's one legend (:func:`fastslam_lite.analysis.plots.run_legend` and the scan
    ticks) and its title."""
    from matplotlib.lines import Line2D

    handles = plots.run_legend(runs) + [Line2D([], [], color="0.6", marker="|", ms=8, ls="none",
                                               label="scan with a detection")]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 5), frameon=False, fontsize=9)
    fig.suptitle(title, fontsize=plots.TITLE_SIZE)


def _draw_errors(ax, df, seed, runs):
    """Each run's position error over the drive on ``ax``, and the scans with a detection at 0."""
    run0 = df[df["seed"] == seed]
    for variant, mode in runs:
        r = run0[(run0["variant"] == variant) & (run0["association"] == mode)]
        if r.empty:
            continue
        colour, ls = plots.run_style(variant, mode)
        ax.plot(r["time"], r["position_error"], lw=1.0, color=colour, ls=ls)
    seen = run0[(run0["observed"] > 0)].drop_duplicates("step")["time"]
    ax.plot(seen, np.zeros(len(seen)), "|", color="0.6", ms=4)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")


def error_over_time(df: pd.DataFrame, seed: int, runs, title: str = ""):
    """Position error over the drive of each ``(variant, association)`` run of one seed, against
    the scans' reference (Vicon or GPS); ticks at the bottom mark the scans with a detection.  A
    figure with one legend, titled ``title`` or by the recording."""
    fig, ax = plt.subplots(figsize=(10, 4.2), layout="constrained")
    _draw_errors(ax, df, seed, runs)
    recording = df["environment"].iloc[0] if len(df) else ""
    _finish_errors(fig, runs, title or f"Position error over the drive, {recording}, seed {seed}")
    return fig


def error_figure(tables: dict, seed: int, runs, panel_height: float = 2.6):
    """:func:`error_over_time` of several recordings (``tables``: recording -> tidy table), a panel
    each, stacked on one time axis per panel, with one legend and a title."""
    keys = list(tables)
    if not keys:
        raise ValueError("tables: at least one recording is needed")
    fig, axes = plt.subplots(len(keys), 1, figsize=(10, panel_height * len(keys) + 0.9), layout="constrained",
                             squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        _draw_errors(ax, tables[key], seed, runs)
        ax.set_title(key, fontsize=plots.LABEL_SIZE)
    _finish_errors(fig, runs, f"Position error over each robot's drive, seed {seed}")
    return fig


def map_figure(df: pd.DataFrame, meta: dict, seed: int, runs, panel_size: float = 4.5):
    """One panel per run: the reference path (grey), the estimated path, the true landmarks (+),
    the best particle's final map (the method's marker) and the true landmarks pruned at least once
    (rings, larger for more prunes); its title counts the kept and pruned landmarks.  One legend
    and a title for the figure (:func:`fastslam_lite.analysis.plots.map_legend`)."""
    maps = {(m["variant"], m["association"], m["seed"]): m for m in meta.get("final_maps", [])}
    landmarks = np.asarray(meta["landmarks"]) if meta.get("landmarks") is not None else None
    ncols = min(len(runs), 4)
    nrows = math.ceil(len(runs) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size * ncols, panel_size * nrows * 0.75 + 0.8),
                             squeeze=False, layout="constrained")
    any_pruned = False
    for ax, (variant, mode) in zip(axes.flat, runs):
        run = df[(df["seed"] == seed) & (df["variant"] == variant) & (df["association"] == mode)]
        fm = maps.get((variant, mode, seed))
        colour, ls = plots.run_style(variant, mode)
        ax.plot(run["x_true"], run["y_true"], "-", color=plots.MAP_PATH, lw=0.8)
        ax.plot(run["x_est"], run["y_est"], color=colour, ls=ls, lw=0.7)
        if landmarks is not None:
            ax.plot(landmarks[:, 0], landmarks[:, 1], "k+", ms=plots.MAP_LANDMARK_SIZE)
        counts = ""
        if fm is not None:
            ax.plot(fm["x"], fm["y"], plots.variant_style(variant)[1], ms=3.5, color=colour, ls="none")
            counts = f": kept {len(fm['x'])}"
            pruned = np.asarray(fm["pruned"])
            if landmarks is not None and (pruned > 0).any():
                any_pruned = True
                k = np.flatnonzero(pruned > 0)
                ax.scatter(landmarks[k, 0], landmarks[k, 1], s=25 + 100 * pruned[k] / pruned.max(),
                           facecolors="none", edgecolors=plots.MAP_RING[0], lw=plots.MAP_RING[1])
                counts += f", pruned {len(k)}"
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{plots.run_label(variant, mode, runs)}, seed {seed}{counts}", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    for ax in list(axes.flat)[len(runs):]:
        ax.axis("off")
    handles = plots.map_legend("reference path", any_pruned)
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), frameon=False, fontsize=9)
    recording = df["environment"].iloc[0] if len(df) else ""
    fig.suptitle(f"Final maps of the best particle, {recording}, seed {seed}", fontsize=plots.TITLE_SIZE)
    return fig


#: A colour and a marker per recording of the detection figure, in the recordings' order.
RECORDING_STYLES = tuple(zip((plots.OKABE_ITO[c] for c in ("blue", "vermillion", "bluish green", "reddish purple",
                                                              "orange", "sky blue", "black")), "os^DvPX"))


def detection_figure(models_by_recording: dict):
    """Fitted per-image detection probability against range, one line per robot, pooled over the
    bearing bins (the documented table of each run file's ``models.detection_table``)."""
    fig, ax = plt.subplots(figsize=(7, 3.6), layout="constrained")
    for i, (key, models) in enumerate(models_by_recording.items()):
        table = models.get("detection_table")
        if table is None:
            continue
        edges = np.asarray(table["bin_edges_range"])
        centre = 0.5 * (edges[1:] + edges[:-1])
        pd_, trials = np.asarray(table["pd"]), np.asarray(table["trials"])
        pooled = (pd_ * trials).sum(axis=1) / np.maximum(trials.sum(axis=1), 1)
        colour, marker = RECORDING_STYLES[i % len(RECORDING_STYLES)]
        ax.plot(centre, pooled, "-", marker=marker, color=colour, label=key)
    ax.set_xlabel("range (m)")
    ax.set_ylabel("Pd per image")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    fig.suptitle("Detection probability in the field of view, pooled over bearing", fontsize=plots.TITLE_SIZE)
    return fig


# --------------------------------------------------------------------------- the study's tables


def references_table(metrics: pd.DataFrame) -> pd.DataFrame:
    """Per recording, the bounds beside ``original``: position RMSE (m) of the true-map
    localisation (mean over seeds) and dead reckoning, and ``original``'s per association mode:
    mean, standard deviation, min and max over seeds and the share of its runs below dead
    reckoning's RMSE (the issue's numbers: true-map <= 0.35 m; original/known below dead reckoning
    on average and in at least 95 % of the runs)."""
    rows = []
    for key, part in metrics.groupby("environment", sort=True):
        dr = part.loc[part["variant"] == "dead-reckoning", "position_rmse"]
        tm = part.loc[part["variant"] == "true-map", "position_rmse"]
        dr_value = float(dr.mean()) if len(dr) else math.nan
        row = {"recording": key, "true_map": float(tm.mean()) if len(tm) else math.nan,
               "true_map_max": float(tm.max()) if len(tm) else math.nan, "dead_reckoning": dr_value}
        for mode in ("known", "unknown"):
            o = part.loc[(part["variant"] == "original") & (part["association"] == mode), "position_rmse"]
            if len(o):
                row.update({f"original_{mode}": float(o.mean()), f"original_{mode}_sd": float(o.std(ddof=1)),
                            f"original_{mode}_min": float(o.min()), f"original_{mode}_max": float(o.max()),
                            f"original_{mode}_below_dr": float((o < dr_value).mean())})
        rows.append(row)
    return pd.DataFrame(rows)


def variant_table(metrics: pd.DataFrame, columns=("position_rmse", "map_rmse", "map_rmse_aligned",
                                                   "landmarks_mapped", "pruned_true", "map_size")) -> pd.DataFrame:
    """Per (recording, association, variant): the mean over seeds of each metric, and the position
    RMSE's standard deviation over seeds."""
    cols = [c for c in columns if c in metrics]
    g = metrics.groupby(["environment", "association", "variant"], sort=True)
    out = g[cols].mean()
    out["position_rmse_sd"] = g["position_rmse"].std(ddof=1)
    out["seeds"] = g.size()
    return out.reset_index()


def answer_table(metrics: pd.DataFrame, methods, values=("position_rmse", "map_rmse_aligned"), n_resamples=9999,
                 alpha=0.05, rng=0, seeds_as_units=False) -> pd.DataFrame:
    """Which use of negative information helps on real robots: per association mode, metric and
    method, the geometric-mean ratio to ``original`` (same association, same seed: common random
    numbers), the robots (recordings) being the independent units
    (:func:`fastslam_lite.analysis.inference.cluster_table`), with the studies' one verdict rule
    (:mod:`fastslam_lite.analysis.verdicts`): the t-interval of the units' mean log ratio at the
    Holm-matched level (Holm over the methods of an association and metric), read against the ±5 %
    margin as *helps*, *hurts*, *equivalent* or *inconclusive*.  The two-stage cluster bootstrap
    (robots, then their seeds) is reported beside it (``gm_ci_low``, ``gm_ci_high``).

    ``seeds_as_units`` makes each (recording, seed) its own unit: the comparison on one recording
    (Victoria Park), a bootstrap over its seeds."""
    from fastslam_lite.analysis import inference

    rows = []
    for mode in sorted(set(metrics["association"]) - {"none"}):
        for value in values:
            part = headline_for_inference(metrics[metrics["variant"].isin(tuple(methods) + ("original",))], value, mode)
            present = [m for m in methods if m in set(part["variant"])]
            if not present or "original" not in set(part["variant"]):
                continue
            if seeds_as_units:
                part = part.assign(environment=part["environment"] + "/seed" + part["seed"].astype(str))
            table = inference.cluster_table(part, methods=present, value=value, cluster=("environment",),
                                            n_resamples=n_resamples, rng=rng, alpha=alpha)
            table.insert(0, "metric", value)
            table.insert(0, "association", mode)
            rows.append(table)
    if not rows:
        return pd.DataFrame()
    out = pd.concat(rows, ignore_index=True)
    return out


def study_answer(metrics: pd.DataFrame, methods, n_resamples=9999, rng=0) -> pd.DataFrame:
    """The study's answer, one block per data set (column ``recordings``): MRCLAM's robots as the
    units (:func:`answer_table` on the position RMSE against Vicon and the aligned map RMSE), and
    Victoria Park's seeds as the units (its mean position error against GPS: no landmark truth)."""
    blocks = []
    mrclam = metrics[metrics["environment"].str.startswith("mrclam")]
    if len(mrclam):
        blocks.append(("MRCLAM-6", answer_table(mrclam, methods, n_resamples=n_resamples, rng=rng)))
    vp = metrics[metrics["environment"] == "victoria-park"]
    if len(vp):
        blocks.append(("Victoria Park", answer_table(vp, methods, values=("position_mean",), n_resamples=n_resamples,
                                                     rng=rng, seeds_as_units=True)))
    parts = [table.assign(recordings=name) for name, table in blocks if len(table)]
    if not parts:
        return pd.DataFrame()
    out = pd.concat(parts, ignore_index=True)
    return out[["recordings"] + [c for c in out.columns if c != "recordings"]]


#: The answer's metrics: the wide table's column headings, and the words of :func:`answer_sentences`.
ANSWER_METRICS = {
    "position_rmse": ("pose: position RMSE ratio [interval] verdict", "The pose"),
    "position_mean": ("pose: mean error against GPS, ratio [interval] verdict", "The pose against GPS"),
    "map_rmse_aligned": ("map: aligned map RMSE ratio [interval] verdict", "The map"),
}


def answer_wide(answer: pd.DataFrame) -> pd.DataFrame:
    """:func:`study_answer` as the reader's table: per (recordings, association, method) one cell
    ``ratio [low, high] verdict`` per metric (the verdict rule's interval), blank where a data set
    lacks the metric."""
    cell = [f"{g:.3f} [{lo:.3f}, {hi:.3f}] {v}" for g, lo, hi, v in
            zip(answer["ratio"], answer["ratio_low"], answer["ratio_high"], answer["verdict"])]
    wide = answer.assign(cell=cell).pivot_table(index=["recordings", "association", "method"], columns="metric",
                                                values="cell", aggfunc="first", sort=False)
    present = [m for m in ANSWER_METRICS if m in wide.columns]
    wide = wide[present].fillna("")
    wide.columns = [ANSWER_METRICS[m][0] for m in present]
    return wide.reset_index()


def answer_sentences(answer: pd.DataFrame) -> list:
    """One sentence per data set and association mode of :func:`study_answer`: which methods help
    and which hurt the pose and the map (their geometric-mean ratios to ``original``)."""
    def names(rows, verdict):
        rows = rows[rows["verdict"] == verdict]
        return ", ".join(f"`{m}` ({g:.2f})" for m, g in zip(rows["method"], rows["ratio"])) or "none"

    out = []
    for (recordings, mode), part in answer.groupby(["recordings", "association"], sort=False):
        said = []
        for metric, (_, words) in ANSWER_METRICS.items():
            rows = part[part["metric"] == metric]
            if len(rows):
                said.append(f"{words} - helps: {names(rows, 'helps')}; hurts: {names(rows, 'hurts')}")
        out.append(f"{recordings}, {mode} association. " + ". ".join(said) + ".")
    return out
