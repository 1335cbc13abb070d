"""Figures of the study, drawn with matplotlib and seaborn from worlds and tidy frames.

Every function returns a :class:`matplotlib.figure.Figure` and changes no global style.  The
functions take plain data (a :class:`~fastslam_lite.model.world.World`, the tidy per-step table of
:func:`~fastslam_lite.experiment.run_configuration`, the headline table of
:func:`~fastslam_lite.analysis.metrics.headline` with the ``normalised`` column of
:func:`~fastslam_lite.analysis.inference.normalise`); they never run a filter.

==========================  ==================================================================
:func:`environments_figure`  thesis figures 1 and 2: paths, landmarks, the sensor's 5 m half-disc
:func:`error_over_time`      thesis figure 3: position error per variant, lap boundaries marked
:func:`map_figure`           true landmarks, the best particle's kept landmarks, pruned landmarks
:func:`figure4`              thesis figure 4: normalised last-lap error per miss rate, log axis
:func:`forest_plot`          ratio to ``original`` with its interval per method and miss rate
:func:`sensitivity_figure`   normalised error and map size against each method parameter
:func:`miss_model_figure`    normalised error per miss model and miss rate
:func:`scenario_boxes`       the dynamic study: a method's value against ``original`` per scenario
                             and association mode
:func:`save_figure`          PNG and SVG, each written atomically
==========================  ==================================================================

Outside a Jupyter kernel the non-interactive Agg backend is selected at import (unless
``MPLBACKEND`` says otherwise), so that the functions work on machines without a display.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import matplotlib
import matplotlib.ticker

if "ipykernel" not in sys.modules and not os.environ.get("MPLBACKEND"):
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.patches import Wedge  # noqa: E402

from fastslam_lite.files import atomic_target  # noqa: E402
from fastslam_lite.model.sensor import SensorParams  # noqa: E402

#: One colour per variant, the same in every figure.
VARIANT_COLOURS = {
    "original-nomiss": "#7f7f7f",
    "original": "#1f77b4",
    "counter": "#d62728",
    "ellipse": "#2ca02c",
    "ellipse-inflate-only": "#98df8a",
    "ellipse-prune-only": "#17becf",
    "existence": "#ff7f0e",
    "weigh": "#8c564b",
    "existence+weigh": "#e377c2",
}
#: The variants of the thesis's figure 4, in its order.
FIGURE4_VARIANTS = ("original-nomiss", "counter", "ellipse")


def _colour(variant):
    return VARIANT_COLOURS.get(variant, "#9467bd")


def start_pose(world):
    """The vehicle's start pose: on the first waypoint, heading to the second, (3,) [x, y, phi]."""
    (x0, y0), (x1, y1) = world.waypoints[0], world.waypoints[1]
    return np.array([x0, y0, math.atan2(y1 - y0, x1 - x0)])


def draw_world(ax, world, sensor: SensorParams = SensorParams(), pose=None, title=None):
    """Draw a world on ``ax``: the closed path, the landmarks and the sensor's field of view.

    The field of view (range ``sensor.max_range``, half-angle ``sensor.fov_half_angle``) is drawn to
    scale at ``pose`` (default: the start pose); the axes have equal aspect.
    """
    pose = start_pose(world) if pose is None else np.asarray(pose, float)
    loop = np.vstack([world.waypoints, world.waypoints[:1]])
    ax.plot(loop[:, 0], loop[:, 1], "-", color="0.35", lw=1.0, label="path")
    ax.plot(world.landmarks[:, 0], world.landmarks[:, 1], "k+", ms=5, mew=1.0, label="landmarks")
    half = math.degrees(sensor.fov_half_angle)
    heading = math.degrees(pose[2])
    ax.add_patch(Wedge(pose[:2], sensor.max_range, heading - half, heading + half,
                       facecolor="tab:orange", alpha=0.35, edgecolor="tab:orange",
                       label=f"sensor ({sensor.max_range:g} m)"))
    ax.plot(*pose[:2], marker=(3, 0, heading - 90.0), color="tab:orange", ms=9, ls="none")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title is not None:
        ax.set_title(title)
    return ax


def environments_figure(worlds, titles=None, ncols=3, sensor: SensorParams = SensorParams(), panel_size=4.0):
    """A grid of worlds, one panel each (thesis figure 1: the six environments; figure 2: densities).

    Parameters
    ----------
    worlds : sequence of World
    titles : sequence of str, optional
        Panel titles; default ``world.name`` with its landmark count.
    ncols : int
        Panels per row.
    """
    worlds = list(worlds)
    if not worlds:
        raise ValueError("worlds: at least one world is needed")
    titles = list(titles) if titles is not None else [f"{w.name} ({w.n_landmarks} landmarks)" for w in worlds]
    ncols = min(ncols, len(worlds))
    nrows = math.ceil(len(worlds) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size * ncols, panel_size * nrows), squeeze=False,
                             layout="constrained")
    for ax, world, title in zip(axes.flat, worlds, titles):
        draw_world(ax, world, sensor=sensor, title=title)
    for ax in list(axes.flat)[len(worlds):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), frameon=False)
    return fig


def environment_table(worlds, laps: int = 3):
    """The table beside figures 1 and 2: per world its loop, lap lengths and landmarks in view.

    Columns: ``environment`` (the world's name), ``landmarks``, ``loop_length_m`` (waypoint
    polygon), ``lap_length_m`` (mean true-path length of a lap), ``lap_length_spread`` (max/min - 1
    over the laps), ``mean_in_view`` (landmarks in view per observation step, from
    :func:`fastslam_lite.model.environments.visibility_stats`) and ``min_separation_m``.
    """
    from fastslam_lite.model.environments import visibility_stats

    rows = []
    for w in worlds:
        s = visibility_stats(w, laps=laps)
        lengths = np.asarray(s["lap_lengths"], float)
        rows.append({
            "environment": w.name,
            "landmarks": w.n_landmarks,
            "loop_length_m": w.loop_length,
            "lap_length_m": float(lengths.mean()),
            "lap_length_spread": float(lengths.max() / lengths.min() - 1.0),
            "mean_in_view": float(s["mean_in_view"]),
            "min_separation_m": float(s["min_separation"]),
        })
    return pd.DataFrame(rows)


def lap_boundaries(df):
    """Times (s) at which a new lap starts in a tidy run table (first observation of laps 2, 3, ...)."""
    first = df.groupby("lap", sort=True)["time"].min()
    return first.iloc[1:].to_numpy()


def runs_of(df) -> list:
    """The ``(variant, association)`` runs of a tidy table, in order of appearance."""
    return list(dict.fromkeys(zip(df["variant"], df["association"])))


def run_label(variant: str, association: str, runs) -> str:
    """How a run is named in a legend: its variant, with its association when ``runs`` hold several."""
    several = len({a for _, a in runs if a in ("known", "unknown")}) > 1
    return f"{variant} ({association})" if several and association in ("known", "unknown") else variant


def error_over_time(df, seed=None, runs=None, value="position_error", ax=None):
    """Thesis figure 3: each run's position error over time for one seed, lap boundaries dashed.

    Parameters
    ----------
    df : pandas.DataFrame
        Tidy per-step table of one configuration.
    seed : int, optional
        Seed to draw; default the first seed in ``df``.
    runs : sequence of (variant, association), optional
        Runs to draw, in order; default all in ``df`` in order of appearance (:func:`runs_of`).
    value : str
        Column to draw (``position_error`` or ``heading_error``, ...).
    """
    seed = int(df["seed"].iloc[0]) if seed is None else seed
    runs = runs_of(df) if runs is None else list(runs)
    run = df[df["seed"] == seed]
    if run.empty:
        raise ValueError(f"seed: no rows for seed {seed}; available: {sorted(pd.unique(df['seed']))}")
    if ax is None:
        fig, ax = plt.subplots(figsize=(10, 4), layout="constrained")
    else:
        fig = ax.figure
    for variant, association in runs:
        r = run[(run["variant"] == variant) & (run["association"] == association)]
        ax.plot(r["time"], r[value], lw=1.0, color=_colour(variant), label=run_label(variant, association, runs))
    for t in lap_boundaries(run):
        ax.axvline(t, color="0.3", ls="--", lw=0.8)
    top = ax.get_ylim()[1]
    starts = np.concatenate([[run["time"].min()], lap_boundaries(run)])
    for lap, t in enumerate(starts, start=1):
        ax.text(t, top, f" lap {lap}", va="top", ha="left", fontsize=8, color="0.3")
    env, lm, p = run["environment"].iloc[0], int(run["landmarks"].iloc[0]), float(run["miss_rate"].iloc[0])
    ax.set_title(f"environment {env}, {lm} landmarks, p = {p:g}, seed {seed}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel({"position_error": "position error (m)"}.get(value, value))
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)
    return fig


def final_map(result, config, seed, variant, association=None):
    """Final map of one run: what its highest-weight particle holds, and what was pruned.

    Parameters
    ----------
    result : fastslam_lite.slam.filter.BatchResult
        From ``run_configuration(config, return_result=True)``; its rows are seed-major,
        ``b = seed_index * len(config.runs) + run_index`` (the references have no map).
    config : ExperimentConfig
    seed : int
    variant : str
    association : str, optional
        ``known`` or ``unknown``; default the configuration's first mode.

    Returns
    -------
    pandas.DataFrame
        One row per landmark id: ``kept`` (in the best particle's final map), ``x_est``, ``y_est``
        (its mean there, NaN when not kept) and ``pruned`` (prunes of that landmark in the run,
        summed over particles).
    """
    seeds, runs = list(config.seed_list), list(config.runs)
    association = config.associations[0] if association is None else association
    if seed not in seeds:
        raise ValueError(f"seed: {seed!r} is not in the configuration's seeds {seeds}")
    if (variant, association) not in runs:
        raise ValueError(f"variant: {variant!r} with {association} association is not in the configuration's "
                         f"runs {runs}")
    b = seeds.index(seed) * len(runs) + runs.index((variant, association))
    best = int(result.best[b])
    kept = np.asarray(result.final.exists[b, best], dtype=bool)
    means = np.where(kept[:, None], result.final.means[b, best], np.nan)
    pruned = np.asarray(result.pruned_ids[b], dtype=np.int64)
    # Unknown association's maps have more slots than landmark ids; a slot's row then counts the
    # prunes of the landmark with that id (the entries were pruned by their origin's id).
    pruned = np.concatenate([pruned, np.zeros(max(len(kept) - len(pruned), 0), dtype=np.int64)])[:len(kept)]
    return pd.DataFrame({
        "landmark": np.arange(len(kept)),
        "kept": kept,
        "x_est": means[:, 0],
        "y_est": means[:, 1],
        "pruned": pruned,
    })


def map_figure(world, df, result, config, seed=None, runs=None, panel_size=5.0):
    """True landmarks and paths beside each run's final map, one panel per run.

    Each panel shows the true path (grey), the estimated path of the run (the variant's colour),
    the true landmarks (black +), the best particle's kept landmark means (dots, false detections'
    landmarks included) and the true positions of landmarks pruned at least once in the run (red
    rings, larger for more prunes).  ``runs``: ``(variant, association)`` pairs, default every
    filter run of the configuration (``config.runs``).
    """
    seed = config.first_seed if seed is None else seed
    runs = list(config.runs) if runs is None else list(runs)
    ncols = min(len(runs), 2)
    nrows = math.ceil(len(runs) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size * ncols, panel_size * nrows), squeeze=False,
                             layout="constrained")
    for ax, (variant, association) in zip(axes.flat, runs):
        run = df[(df["seed"] == seed) & (df["variant"] == variant) & (df["association"] == association)]
        fm = final_map(result, config, seed, variant, association)
        ax.plot(run["x_true"], run["y_true"], "-", color="0.6", lw=0.8, label="true path")
        ax.plot(run["x_est"], run["y_est"], "-", color=_colour(variant), lw=0.8, label="estimated path")
        ax.plot(world.landmarks[:, 0], world.landmarks[:, 1], "k+", ms=6, label="true landmarks")
        ax.plot(fm["x_est"], fm["y_est"], "o", color=_colour(variant), ms=3.5, ls="none",
                label=f"kept by best particle ({int(fm['kept'].sum())})")
        # Rings at the true positions, so only true landmarks (ids above are false detections).
        pr = fm[(fm["pruned"] > 0) & (fm["landmark"] < world.n_landmarks)]
        if len(pr):
            size = 20 + 80 * pr["pruned"] / pr["pruned"].max()
            ax.scatter(world.landmarks[pr["landmark"], 0], world.landmarks[pr["landmark"], 1], s=size,
                       facecolors="none", edgecolors="red", lw=0.8, label=f"pruned at least once ({len(pr)})")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{run_label(variant, association, runs)}, seed {seed}")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="best", fontsize=7, frameon=False)
    for ax in list(axes.flat)[len(runs):]:
        ax.set_visible(False)
    return fig


#: Candidate tick values of the ratio axes (log scale); those inside the limits are used.
RATIO_TICKS = (0.25, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.3, 1.5, 2.0, 3.0, 4.0)


def _ratio_axis(ax, low, high, axis="y"):
    """A log-scale ratio axis from ``low`` to ``high`` with plain-number ticks (1.05, not 10^0.02)."""
    (ax.set_yscale if axis == "y" else ax.set_xscale)("log")
    (ax.set_ylim if axis == "y" else ax.set_xlim)(low, high)
    target = ax.yaxis if axis == "y" else ax.xaxis
    ticks = [t for t in RATIO_TICKS if low <= t <= high]
    target.set_major_locator(matplotlib.ticker.FixedLocator(ticks))
    target.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    target.set_minor_locator(matplotlib.ticker.NullLocator())


def figure4(normalised, variants=FIGURE4_VARIANTS, value="normalised", panel_size=4.0, whis=1.5, pad=0.15,
            rng=0):
    """Thesis figure 4, readable: per miss rate, boxplots of the normalised last-lap error on a log axis.

    The boxes are drawn from the log ratios l = log(value) (quartiles and whiskers at ``whis``
    times the interquartile range of l, so a ratio r and 1/r are equally far from 1) and the
    axis is log-scaled, so "5 % worse" and "5 % better" look alike. The axis is zoomed to the
    whiskers of all boxes (widened by ``pad`` in log units, always including 1); the points beyond
    the whiskers are drawn as dots, and those beyond the zoomed axis as a triangle at its edge
    with their count and extreme value, so a few blow-ups (ratios up to 3.5) no longer squash
    the boxes into a line.

    Parameters
    ----------
    normalised : pandas.DataFrame
        Headline table with the column ``value`` (> 0; :func:`fastslam_lite.analysis.inference.normalise`), one
        row per (environment, landmarks, miss_rate, seed, variant).
    variants : sequence of str
        Boxes per panel, in order.
    whis : float
        Whisker length in interquartile ranges of the log ratio.
    pad : float
        Margin beyond the whiskers, in units of log ratio.
    rng : numpy.random.Generator or int
        Seed of the horizontal jitter of the outlier dots.
    """
    from matplotlib import cbook

    data = normalised[normalised["variant"].isin(variants)]
    if data.empty:
        raise ValueError(f"variants: none of {list(variants)} is in the table")
    values = data[value].to_numpy(dtype=float)
    if not np.all(np.isfinite(values) & (values > 0)):
        raise ValueError(f"{value}: every ratio must be finite and > 0 for a log axis")
    gen = np.random.default_rng(rng)
    rates = sorted(pd.unique(data["miss_rate"]))
    boxes = {}
    for p in rates:
        part = data[data["miss_rate"] == p]
        for v in variants:
            logs = np.log(part.loc[part["variant"] == v, value].to_numpy(dtype=float))
            if logs.size:
                boxes[p, v] = cbook.boxplot_stats(logs, whis=whis)[0]
    low = math.exp(min(0.0, min(b["whislo"] for b in boxes.values())) - pad)
    high = math.exp(max(0.0, max(b["whishi"] for b in boxes.values())) + pad)
    fig, axes = plt.subplots(1, len(rates), figsize=(panel_size * len(rates), panel_size), squeeze=False,
                             sharey=True, layout="constrained")
    for ax, p in zip(axes.flat, rates):
        order = [v for v in variants if (p, v) in boxes]
        stats_ = []
        for v in order:
            b = dict(boxes[p, v])
            for k in ("mean", "med", "q1", "q3", "whislo", "whishi", "cilo", "cihi"):
                b[k] = math.exp(b[k])
            b["fliers"] = np.exp(b["fliers"])
            b["label"] = v
            stats_.append(b)
        art = ax.bxp(stats_, positions=range(len(order)), widths=0.6, patch_artist=True, showfliers=False,
                     medianprops={"color": "black", "lw": 1.2})
        for patch, v in zip(art["boxes"], order):
            patch.set_facecolor(_colour(v))
            patch.set_alpha(0.75)
        for i, (v, b) in enumerate(zip(order, stats_)):
            f = b["fliers"]
            inside = f[(f >= low) & (f <= high)]
            ax.plot(i + gen.uniform(-0.12, 0.12, size=inside.size), inside, ".", ms=3, color=_colour(v), alpha=0.6)
            for edge, beyond, marker, va in ((high, f[f > high], "^", "top"), (low, f[f < low], "v", "bottom")):
                if beyond.size:
                    extreme = beyond.max() if edge == high else beyond.min()
                    ax.plot(i, edge, marker=marker, color=_colour(v), ms=7, clip_on=False, ls="none")
                    # Centred under (over) the marker in two short lines, so that neighbouring boxes'
                    # labels never run into each other.
                    ax.annotate(f"{beyond.size} beyond\nup to {extreme:.2f}" if edge == high
                                else f"{beyond.size} beyond\ndown to {extreme:.2f}",
                                (i, edge), xytext=(0, -8 if va == "top" else 8), textcoords="offset points",
                                ha="center", va=va, fontsize=7, color="0.2")
        ax.axhline(1.0, color="0.3", ls="--", lw=0.8)
        n = int(data[(data["miss_rate"] == p)].groupby("variant")[value].size().max())
        ax.set_xticks(range(len(order)), order)
        ax.set_title(f"p = {p:g} (n = {n} runs per box)")
        _ratio_axis(ax, low, high)
        ax.set_ylabel("last-lap error / original's (log scale)")
    return fig


def forest_plot(table, value="gm_ratio", median="median_ratio", group="miss_rate", panel_width=6.0,
                margin=0.05, interval="95 % interval"):
    """At a glance: each method's ratio to the reference with its interval, per miss rate and overall.

    One row per row of ``table`` (method x group), grouped by method: a filled marker at
    ``value`` with a horizontal bar from ``value_ci_low`` to ``value_ci_high`` (for ``gm_ratio``:
    ``gm_ci_low``, ``gm_ci_high``), an open marker at ``median`` if that column exists, on a log
    axis with the no-change line at 1 and the equivalence band 1 / (1 + margin) .. 1 + margin shaded.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`fastslam_lite.analysis.inference.cluster_table` (or ``paired_table``) rows with ``method``,
        ``group`` (NaN: all groups together), ``value`` and its interval columns.
    value, median : str
        Columns of the point estimate (with interval) and of the second, open marker.
    group : str
        Column labelling the rows within a method.
    margin : float
        Half-width of the shaded equivalence band (0: none).
    interval : str
        What the bars are, for the legend (e.g. "95 % cluster-bootstrap interval").
    """
    stem = value[: -len("_ratio")] if value.endswith("_ratio") else value
    low_col, high_col = f"{stem}_ci_low", f"{stem}_ci_high"
    missing = [c for c in ("method", group, value, low_col, high_col) if c not in table.columns]
    if missing:
        raise ValueError(f"table lacks column(s) {missing}")
    if table.empty:
        raise ValueError("table: no rows to draw")
    positive = table[[value, low_col, high_col]].to_numpy(dtype=float)
    if not np.all(np.isfinite(positive) & (positive > 0)):
        raise ValueError(f"{value}: ratios and interval bounds must be finite and > 0")
    methods = list(dict.fromkeys(table["method"]))
    labels, ypos, y = [], [], 0.0
    fig, ax = plt.subplots(figsize=(panel_width, 0.45 * (len(table) + len(methods)) + 1.0), layout="constrained")
    for method in methods:
        part = table[table["method"] == method]
        part = pd.concat([part[part[group].notna()].sort_values(group), part[part[group].isna()]])
        colour = _colour(method)
        for k, (_, row) in enumerate(part.iterrows()):
            ax.plot([row[low_col], row[high_col]], [y, y], "-", color=colour, lw=2)
            ax.plot(row[value], y, "o", color=colour, ms=7,
                    label=f"{method}: {value.replace('_', ' ')}, {interval}" if k == 0 else None)
            if median in table.columns and np.isfinite(row[median]):
                ax.plot(row[median], y, "D", mfc="white", mec=colour, ms=6)
            tag = "all miss rates" if pd.isna(row[group]) else f"{group.replace('_', ' ')} {row[group]:g}"
            labels.append(f"{method}, {tag}")
            ypos.append(y)
            y += 1
        y += 0.6  # a gap between methods
    ends = np.concatenate([table[[low_col, high_col]].to_numpy(dtype=float).ravel(), [1.0]])
    if median in table.columns:
        ends = np.concatenate([ends, table[median].dropna().to_numpy(dtype=float)])
    span = max(np.log(ends.max()), -np.log(ends.min()), np.log1p(margin)) + 0.02
    _ratio_axis(ax, math.exp(-span), math.exp(span), axis="x")
    if margin > 0:
        ax.axvspan(1 / (1 + margin), 1 + margin, color="0.9", zorder=0, label=f"±{100 * margin:g} %")
    ax.axvline(1.0, color="0.3", ls="--", lw=0.8)
    if median in table.columns:
        ax.plot([], [], "D", mfc="white", mec="0.3", ms=6, ls="none", label=median.replace("_", " "))
    ax.set_yticks(ypos, labels)
    ax.invert_yaxis()
    ax.set_xlabel("last-lap error, method / original (log scale)")
    fig.legend(loc="outside lower center", ncols=2, frameon=False, fontsize=8)
    return fig


SENSITIVITY_PANELS = (("counter_threshold", "counter: threshold on seen / missed", True),
                      ("ellipse_threshold", "ellipse: threshold on P00 P11 (m$^4$)", True),
                      ("ellipse_factor", "ellipse: inflation factor per miss", False))


def sensitivity_figure(grid, panel_size=3.6, seed=0):
    """Median normalised last-lap error (95 % bootstrap band) and mean map size against each parameter.

    Parameters
    ----------
    grid : pandas.DataFrame
        :func:`fastslam_lite.study.sensitivity.parameter_sweep` output (``parameter``, ``value``,
        ``normalised``, ``map_size``).
    seed : int
        Seed of seaborn's bootstrap, so that the band is the same on every run.
    """
    import seaborn as sns

    fig, axes = plt.subplots(2, len(SENSITIVITY_PANELS), figsize=(panel_size * len(SENSITIVITY_PANELS), 2 * panel_size),
                             squeeze=False, sharex="col", layout="constrained")
    for col, (param, label, log) in enumerate(SENSITIVITY_PANELS):
        part = grid[grid["parameter"] == param]
        top, bottom = axes[0, col], axes[1, col]
        sns.lineplot(data=part, x="value", y="normalised", estimator="median", errorbar=("ci", 95), seed=seed,
                     marker="o", color=_colour("counter" if param.startswith("counter") else "ellipse"), ax=top)
        top.axhline(1.0, color="0.3", ls="--", lw=0.8)
        top.set_ylabel("last-lap error / original's (median)")
        top.set_title(label, fontsize=10)
        sns.lineplot(data=part, x="value", y="map_size", estimator="mean", errorbar=None, marker="o",
                     color="0.35", ax=bottom)
        bottom.set_ylabel("final map size (landmarks per particle)")
        bottom.set_xlabel(param)
        if log:
            top.set_xscale("log")
        values = sorted(part["value"].unique())
        bottom.set_xticks(values, [f"{v:g}" for v in values])
        bottom.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    return fig


def miss_model_figure(models, variants=FIGURE4_VARIANTS, panel_size=4.0):
    """Per miss model, boxplots of the normalised last-lap error against the miss rate and variant.

    ``models`` is :func:`fastslam_lite.study.sensitivity.miss_model_comparison` output.
    """
    import seaborn as sns

    kinds = list(dict.fromkeys(models["miss_model"]))
    fig, axes = plt.subplots(1, len(kinds), figsize=(1.3 * panel_size * len(kinds), panel_size), squeeze=False,
                             sharey=True, layout="constrained")
    data = models[models["variant"].isin(variants)]
    for ax, kind in zip(axes.flat, kinds):
        sns.boxplot(data=data[data["miss_model"] == kind], x="miss_rate", y="normalised", hue="variant",
                    hue_order=list(variants), palette={v: _colour(v) for v in variants}, fliersize=2,
                    linewidth=0.8, ax=ax)
        ax.axhline(1.0, color="0.3", ls="--", lw=0.8)
        ax.set_title(f"misses {kind}")
        ax.set_xlabel("miss rate p")
        ax.set_ylabel("last-lap error / original's")
    return fig


def scenario_boxes(frame, value="ratio", ylabel="method / original", log=True, scenarios=None,
                   methods=None, associations=("known", "unknown"), panel_size=2.6):
    """Boxplots of ``value`` per method, one panel per (association, scenario): rows the association
    modes, columns the scenarios.  ``frame`` has columns ``scenario``, ``association``, ``method``
    and ``value`` (one row per run), ``methods`` None: those of ``frame`` in their order; a dashed
    line marks no change (1 on a log axis, else 0)."""
    import seaborn as sns

    methods = list(dict.fromkeys(frame["method"])) if methods is None else list(methods)
    scenarios = list(dict.fromkeys(frame["scenario"])) if scenarios is None else list(scenarios)
    fig, axes = plt.subplots(len(associations), len(scenarios), figsize=(panel_size * len(scenarios),
                             panel_size * len(associations)), sharey=True, squeeze=False)
    for i, mode in enumerate(associations):
        for k, scenario in enumerate(scenarios):
            ax = axes[i, k]
            sub = frame[(frame["association"] == mode) & (frame["scenario"] == scenario)]
            sns.boxplot(data=sub, x="method", y=value, hue="method", order=list(methods), hue_order=list(methods),
                        palette=[_colour(m) for m in methods], ax=ax, fliersize=2, legend=False, log_scale=log)
            ax.axhline(1.0 if log else 0.0, color="0.4", ls="--", lw=0.8)
            ax.set_title(f"{scenario}, {mode}", fontsize=9)
            ax.set_xlabel("")
            ax.set_ylabel(ylabel if k == 0 else "")
            ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    return fig


def save_figure(fig, directory, name, formats=("png", "svg"), dpi=150):
    """Save ``fig`` as ``directory/name.png`` and ``.svg``, each to a temporary name and renamed.

    The SVG is written without a date and with a fixed id salt, so that the same figure gives the
    same file.  Returns the paths written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        path = directory / f"{name}.{fmt}"
        with atomic_target(path) as tmp:
            if fmt == "svg":
                with matplotlib.rc_context({"svg.hashsalt": "fastslam_lite"}):
                    fig.savefig(tmp, format="svg", metadata={"Date": None})
            elif fmt == "png":
                fig.savefig(tmp, format="png", dpi=dpi, metadata={"Software": None})
            else:
                fig.savefig(tmp, format=fmt, dpi=dpi)
        paths.append(path)
    return paths
