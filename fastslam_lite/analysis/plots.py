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

#: The Okabe-Ito palette (Okabe & Ito 2008): eight colours told apart under every common colour-vision
#: deficiency; every figure's colours come from here or are greys.
OKABE_ITO = {"black": "#000000", "orange": "#E69F00", "sky blue": "#56B4E9", "bluish green": "#009E73",
             "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00", "reddish purple": "#CC79A7"}

#: One colour and one marker per variant, the same in every figure (a colour never carries a
#: distinction alone: the marker, or the line style, tells the same).
VARIANT_STYLES = {
    "original": (OKABE_ITO["blue"], "o"),
    "counter": (OKABE_ITO["vermillion"], "s"),
    "ellipse": (OKABE_ITO["bluish green"], "^"),
    "existence": (OKABE_ITO["reddish purple"], "D"),
    "original-nomiss": (OKABE_ITO["orange"], "v"),
    "ellipse-inflate-only": (OKABE_ITO["sky blue"], "P"),
    "ellipse-prune-only": (OKABE_ITO["yellow"], "X"),
    # The miss term's variants (dynamic study; the two above are the sensitivity page's only).
    "weigh": (OKABE_ITO["orange"], "h"),
    "existence+weigh": (OKABE_ITO["sky blue"], "*"),
}
#: Variants a study adds later get one of these, by a stable hash of the name.
SPARE_STYLES = ((OKABE_ITO["black"], "p"), (OKABE_ITO["blue"], "<"), (OKABE_ITO["bluish green"], ">"),
                (OKABE_ITO["vermillion"], "8"))
#: The runs for context are greys, each with its own line style.
REFERENCE_STYLES = {"unchanged": ("#4d4d4d", (0, (6, 2, 1, 2))), "true-map": ("#808080", ":"),
                    "dead-reckoning": ("#a6a6a6", (0, (8, 3)))}
#: Known association solid, unknown dashed (lines); unknown hatched (boxes).
ASSOCIATION_LINES = {"known": "-", "unknown": "--"}
ASSOCIATION_HATCH = {"known": None, "unknown": "////"}
#: A marker per verdict (analysis.verdicts): filled for a decided row, open for inconclusive.
VERDICT_MARKERS = {"helps": ("v", True), "hurts": ("^", True), "equivalent": ("D", True), "inconclusive": ("o", False)}
#: The variants of the thesis's figure 4, in its order.
FIGURE4_VARIANTS = ("original-nomiss", "counter", "ellipse")
#: The final-map figures' true or reference path (grey), true landmarks' marker size and the rings
#: of pruned landmarks (colour, line width).
MAP_PATH, MAP_LANDMARK_SIZE, MAP_RING = "0.6", 6, (OKABE_ITO["sky blue"], 1.2)
#: Font sizes: figures are drawn about 10 inches wide, so at 1,024 px text stays at 9 px or more.
TITLE_SIZE, LABEL_SIZE = 12, 10


def variant_style(variant):
    """``(colour, marker)`` of a variant in every figure: :data:`VARIANT_STYLES`, a reference's grey,
    or a spare style by a stable hash of the name."""
    if variant in VARIANT_STYLES:
        return VARIANT_STYLES[variant]
    if variant in REFERENCE_STYLES:
        return REFERENCE_STYLES[variant][0], "."
    import zlib

    return SPARE_STYLES[zlib.crc32(variant.encode()) % len(SPARE_STYLES)]


def _colour(variant):
    return variant_style(variant)[0]


def _marker(variant):
    return variant_style(variant)[1]


def _title(fig, text):
    """Every figure's own title, so that a PNG reads on its own."""
    fig.suptitle(text, fontsize=TITLE_SIZE)


def _grid_title(fig, text):
    """:func:`_title` for a figure laid out by :func:`_grid`: in its top margin."""
    fig.suptitle(text, fontsize=TITLE_SIZE, y=1.0 - 0.12 / fig.get_figheight(), va="top")


def _grid_legend(fig, handles, ncols):
    """The one legend of a figure laid out by :func:`_grid`, in up to ``ncols`` columns at the
    bottom of its bottom margin."""
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncols=min(len(handles), ncols),
               frameon=False, fontsize=9)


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
                       facecolor=OKABE_ITO["orange"], alpha=0.35, edgecolor=OKABE_ITO["orange"],
                       label=f"sensor ({sensor.max_range:g} m)"))
    ax.plot(*pose[:2], marker=(3, 0, heading - 90.0), color=OKABE_ITO["orange"], ms=9, ls="none")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title is not None:
        ax.set_title(title)
    return ax


def environments_figure(worlds, titles=None, ncols=3, sensor: SensorParams = SensorParams(), panel_size=3.3,
                        title=None):
    """A grid of worlds, one panel each (thesis figure 1: the six environments; figure 2: densities).

    Parameters
    ----------
    worlds : sequence of World
    titles : sequence of str, optional
        Panel titles; default ``world.name`` with its landmark count.
    ncols : int
        Panels per row.
    title : str, optional
        The figure's title; default names the worlds' count.
    """
    worlds = list(worlds)
    if not worlds:
        raise ValueError("worlds: at least one world is needed")
    titles = list(titles) if titles is not None else [f"{w.name} ({w.n_landmarks} landmarks)" for w in worlds]
    ncols = min(ncols, len(worlds))
    nrows = math.ceil(len(worlds) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size * ncols, panel_size * nrows), squeeze=False,
                             layout="constrained")
    for ax, world, panel_title in zip(axes.flat, worlds, titles):
        draw_world(ax, world, sensor=sensor, title=panel_title)
    for ax in list(axes.flat)[len(worlds):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), frameon=False)
    _title(fig, title or f"{len(worlds)} worlds: path, landmarks and the sensor's field of view")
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


def run_style(variant, association):
    """Colour and line style of a run in every figure: the variant's colour (references grey),
    unknown association dashed."""
    if variant in REFERENCE_STYLES:
        return REFERENCE_STYLES[variant]
    return _colour(variant), ASSOCIATION_LINES.get(association, "-")


def error_over_time(df, seed=None, runs=None, value="position_error", reference="original"):
    """Thesis figure 3: each run's position error over time for one seed, and its difference to ``reference``.

    One column per association mode of the filter runs (known, unknown), two rows sharing the time
    axis: on top the error of every run of that mode (colour and legend marker per method; known
    association solid, unknown dashed) with the references for context in greys, below each method's
    error minus ``reference``'s with the same association (where the curves on top overlap, as
    before a method first prunes, the difference is 0).  Lap boundaries dashed.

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
    reference : str
        The variant the lower row subtracts (no lower row when it is not among the runs).
    """
    seed = int(df["seed"].iloc[0]) if seed is None else seed
    runs = runs_of(df) if runs is None else list(runs)
    run = df[df["seed"] == seed]
    if run.empty:
        raise ValueError(f"seed: no rows for seed {seed}; available: {sorted(pd.unique(df['seed']))}")
    context, modes = split_runs(runs)
    has_reference = any(v == reference for v, _ in runs)
    handles = run_legend(runs)
    rows = math.ceil(len(handles) / 6)
    margins = {**GRID_MARGINS, "left": 0.8, "bottom": 0.55 + 0.22 * rows, "across": 0.3, "down": 0.2}
    width = (9.0 if len(modes) == 1 else 10.0) - margins["left"] - margins["right"]
    fig, axes = _grid(2 if has_reference else 1, len(modes), (width - (len(modes) - 1) * margins["across"]) / len(modes),
                      (3.2, 2.1) if has_reference else (3.2,), margins, sharex=True, sharey="row")
    label = {"position_error": "position error (m)"}.get(value, value)

    def series(variant, association):
        r = run[(run["variant"] == variant) & (run["association"] == association)]
        return r["time"].to_numpy(dtype=float), r[value].to_numpy(dtype=float)

    for k, mode in enumerate(modes):
        ax = axes[0, k]
        mine = [(v, a) for v, a in runs if a == mode and v not in REFERENCE_STYLES]
        for variant, association in mine + context:
            colour, ls = run_style(variant, association)
            t, y = series(variant, association)
            ax.plot(t, y, lw=1.1, color=colour, ls=ls, label=variant if variant not in REFERENCE_STYLES else
                    f"{variant} (reference)")
        ax.set_ylim(bottom=0)
        if len(modes) > 1:
            ax.set_title(f"{mode} association", fontsize=LABEL_SIZE)
        ax.set_ylabel(label if k == 0 else "")
        if has_reference:
            diff_ax = axes[1, k]
            t0, base = series(reference, mode)
            for variant, association in mine:
                if variant == reference:
                    continue
                colour, ls = run_style(variant, association)
                t, y = series(variant, association)
                if len(y) == len(base):
                    diff_ax.plot(t, y - base, lw=1.1, color=colour, ls=ls)
            diff_ax.axhline(0.0, color=_colour(reference), lw=1.0)
            diff_ax.set_ylabel(f"minus {reference}'s (m)" if k == 0 else "")
        for a in axes[:, k]:
            for t in lap_boundaries(run):
                a.axvline(t, color="0.3", ls="--", lw=0.8)
        axes[-1, k].set_xlabel("time (s)")
        top = ax.get_ylim()[1]
        starts = np.concatenate([[run["time"].min()], lap_boundaries(run)])
        for lap, t in enumerate(starts, start=1):
            ax.text(t, top, f" lap {lap}", va="top", ha="left", fontsize=9, color="0.3")
    _grid_legend(fig, handles, 6)
    env, lm, p = run["environment"].iloc[0], int(run["landmarks"].iloc[0]), float(run["miss_rate"].iloc[0])
    scenario = run["scenario"].iloc[0] if "scenario" in run.columns else None
    where = f"environment {env}, {lm} landmarks" + (f", {scenario}" if scenario and scenario != "static" else "")
    where += f", miss rate {p:g}" if p > 0 else ""
    _grid_title(fig, f"Position error over time, {where}, seed {seed}")
    return fig


def split_runs(runs):
    """``(context, modes)`` of ``(variant, association)`` runs: the references among them, and the
    association modes of the filter runs in order of appearance (``["known"]`` when there are none)."""
    context = [(v, a) for v, a in runs if v in REFERENCE_STYLES]
    modes = list(dict.fromkeys(a for v, a in runs if v not in REFERENCE_STYLES)) or ["known"]
    return context, modes


def run_legend(runs):
    """Handles of a figure's one legend of runs: each method's colour and marker, each association
    mode's line style (when the runs hold several), each reference in its grey (:func:`split_runs`)."""
    from matplotlib.lines import Line2D

    context, modes = split_runs(runs)
    handles = [Line2D([], [], color=_colour(v), marker=_marker(v), lw=1.5, label=v)
               for v in dict.fromkeys(v for v, _ in runs if v not in REFERENCE_STYLES)]
    if len(modes) > 1:
        handles += [Line2D([], [], color="0.3", ls=ASSOCIATION_LINES.get(m, "-"), label=f"{m} association")
                    for m in modes]
    return handles + [Line2D([], [], color=REFERENCE_STYLES[v][0], ls=REFERENCE_STYLES[v][1], label=v)
                      for v, _ in context]


def map_legend(path_label, pruned):
    """Handles of a final-map figure's one legend: the path (``path_label``), the estimated path, the
    true landmarks, the kept entries and, when ``pruned``, the rings of the pruned landmarks; drawn
    with :data:`MAP_PATH`, :data:`MAP_LANDMARK_SIZE` and :data:`MAP_RING`."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=MAP_PATH, lw=0.8, label=path_label),
               Line2D([], [], color="0.2", lw=0.8, label="estimated path (the run's colour)"),
               Line2D([], [], color="k", marker="+", ms=MAP_LANDMARK_SIZE, ls="none", label="true landmarks"),
               Line2D([], [], color="0.2", marker="o", ms=3.5, ls="none", label="kept by the best particle")]
    if pruned:
        handles.append(Line2D([], [], marker="o", ms=8, mfc="none", mec=MAP_RING[0], mew=MAP_RING[1], ls="none",
                              label="pruned at least once (larger: more prunes)"))
    return handles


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
    landmarks included) and the true positions of landmarks pruned at least once in the run (rings,
    larger for more prunes); its title counts the kept and pruned landmarks.  ``runs``:
    ``(variant, association)`` pairs, default every filter run of the configuration
    (``config.runs``).  One legend for the figure, and a fixed layout in inches (:func:`_grid`):
    a legend per panel placed at its emptiest corner, and then the constrained layout, cost a
    dynamic configuration's 12 panels 1.5 s and 0.5 s of drawing.
    """
    seed = config.first_seed if seed is None else seed
    runs = list(config.runs) if runs is None else list(runs)
    ncols = min(len(runs), 2)
    nrows = math.ceil(len(runs) / ncols)
    # Panels shaped like the world (its landmarks and path, 3 m around), so that equal axes fill them.
    points = np.vstack([world.landmarks, world.waypoints])
    span = points.max(axis=0) - points.min(axis=0) + 6.0
    fig, axes = _grid(nrows, ncols, panel_size, panel_size * float(np.clip(span[1] / span[0], 0.4, 1.6)))
    any_pruned = False
    for ax, (variant, association) in zip(axes.flat, runs):
        run = df[(df["seed"] == seed) & (df["variant"] == variant) & (df["association"] == association)]
        fm = final_map(result, config, seed, variant, association)
        ax.plot(run["x_true"], run["y_true"], "-", color=MAP_PATH, lw=0.8)
        ax.plot(run["x_est"], run["y_est"], color=_colour(variant), ls=ASSOCIATION_LINES.get(association, "-"), lw=0.8)
        ax.plot(world.landmarks[:, 0], world.landmarks[:, 1], "k+", ms=MAP_LANDMARK_SIZE)
        ax.plot(fm["x_est"], fm["y_est"], _marker(variant), color=_colour(variant), ms=3.5, ls="none")
        # Rings at the true positions, so only true landmarks (ids above are false detections).
        pr = fm[(fm["pruned"] > 0) & (fm["landmark"] < world.n_landmarks)]
        if len(pr):
            any_pruned = True
            size = 20 + 80 * pr["pruned"] / pr["pruned"].max()
            ax.scatter(world.landmarks[pr["landmark"], 0], world.landmarks[pr["landmark"], 1], s=size,
                       facecolors="none", edgecolors=MAP_RING[0], lw=MAP_RING[1])
        ax.set_aspect("equal", adjustable="datalim")
        counts = f"kept {int(fm['kept'].sum())}" + (f", pruned {len(pr)}" if len(pr) else "")
        ax.set_title(f"{run_label(variant, association, runs)}, seed {seed}: {counts}", fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    for ax in list(axes.flat)[len(runs):]:
        ax.set_visible(False)
    _grid_legend(fig, map_legend("true path", any_pruned), 3)
    _grid_title(fig, f"Final maps of the best particle, environment {config.label}, {world.n_landmarks} landmarks, "
                f"seed {seed}")
    return fig


#: Margins of :func:`_grid`, in inches: left (y label and ticks), right, top (the figure's title),
#: bottom (x label, ticks and a two-line legend), and the gaps between panels (ticks and labels
#: across, the next panel's title down).
GRID_MARGINS = {"left": 0.8, "right": 0.2, "top": 0.6, "bottom": 1.15, "across": 0.75, "down": 0.85}


def _grid(nrows, ncols, panel_width, panel_heights, margins=GRID_MARGINS, **subplots):
    """A figure of ``nrows x ncols`` panels ``panel_width`` inches wide and ``panel_heights`` high
    (one height, or one per row), laid out once with fixed ``margins`` in inches (keys of
    :data:`GRID_MARGINS`; no layout engine to run at every draw); ``(fig, axes)``, axes
    ``(nrows, ncols)``.  ``subplots``: passed to :func:`matplotlib.pyplot.subplots` (``sharex``, ...)."""
    m = margins
    heights = np.broadcast_to(np.asarray(panel_heights, dtype=float), (nrows,))
    width = ncols * panel_width + m["left"] + m["right"] + (ncols - 1) * m["across"]
    height = heights.sum() + m["top"] + m["bottom"] + (nrows - 1) * m["down"]
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, height), squeeze=False, height_ratios=heights, **subplots)
    # Matplotlib's gaps are fractions of the mean panel size.
    fig.subplots_adjust(left=m["left"] / width, right=1.0 - m["right"] / width, bottom=m["bottom"] / height,
                        top=1.0 - m["top"] / height, wspace=m["across"] / panel_width,
                        hspace=m["down"] / heights.mean())
    return fig, axes


#: Candidate tick values of the ratio axes (log scale); those inside the limits are used.
RATIO_TICKS = (0.25, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 1.0, 1.01, 1.02, 1.05, 1.1, 1.2, 1.3, 1.5, 2.0, 3.0,
               4.0)


def _ratio_axis(ax, low, high, axis="y"):
    """A log-scale ratio axis from ``low`` to ``high`` with plain-number ticks (1.05, not 10^0.02)."""
    (ax.set_yscale if axis == "y" else ax.set_xscale)("log")
    (ax.set_ylim if axis == "y" else ax.set_xlim)(low, high)
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_locator(matplotlib.ticker.FixedLocator(ratio_ticks(low, high)))
    target.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    target.set_minor_locator(matplotlib.ticker.NullLocator())


def ratio_ticks(low, high, most=9):
    """The :data:`RATIO_TICKS` inside [low, high], thinned outward from 1 so that neighbours are at
    least log(high / low) / ``most`` apart on the log axis (their labels cannot overlap)."""
    inside = [t for t in RATIO_TICKS if low <= t <= high]
    gap = math.log(high / low) / most
    kept = [1.0] if 1.0 in inside else inside[:1]
    for side in ([t for t in inside if t > kept[0]], [t for t in reversed(inside) if t < kept[0]]):
        last = kept[0]
        for t in side:
            if abs(math.log(t / last)) >= gap:
                kept.append(t)
                last = t
    return sorted(kept)


def figure4(normalised, variants=FIGURE4_VARIANTS, value="normalised", panel_size=3.4, whis=1.5, pad=0.15,
            rng=0, title="Thesis figure 4: last-lap error of each run against original's in the same run"):
    """Thesis figure 4, readable: per miss rate, boxplots of the normalised last-lap error on a log axis.

    The boxes are drawn from the log ratios l = log(value) (quartiles and whiskers at ``whis``
    times the interquartile range of l, so a ratio r and 1/r are equally far from 1) and the
    axis is log-scaled, so "5 % worse" and "5 % better" look alike. The axis is zoomed to the
    whiskers of all boxes (widened by ``pad`` in log units, always including 1); the points beyond
    the whiskers are drawn as dots, and those beyond the zoomed axis as a triangle at its edge,
    their count and extreme value written under the box's name (never over the data), so a few
    blow-ups (ratios up to 3.5) no longer squash the boxes into a line.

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
        names = []
        for i, (v, b) in enumerate(zip(order, stats_)):
            f = b["fliers"]
            inside = f[(f >= low) & (f <= high)]
            ax.plot(i + gen.uniform(-0.12, 0.12, size=inside.size), inside, _marker(v), ms=2.5, color=_colour(v),
                    alpha=0.6, ls="none")
            name = v
            for edge, beyond, marker in ((high, f[f > high], "^"), (low, f[f < low], "v")):
                if beyond.size:
                    ax.plot(i, edge, marker=marker, color=_colour(v), ms=7, clip_on=False, ls="none")
                    name += (f"\n{beyond.size} ▲ up to {beyond.max():.2f}" if edge == high
                             else f"\n{beyond.size} ▼ down to {beyond.min():.2f}")
            names.append(name)
        ax.axhline(1.0, color="0.3", ls="--", lw=0.8)
        n = int(data[(data["miss_rate"] == p)].groupby("variant")[value].size().max())
        ax.set_xticks(range(len(order)), names, fontsize=9)
        ax.set_title(f"miss rate p = {p:g} ({n} runs per box)", fontsize=LABEL_SIZE)
        _ratio_axis(ax, low, high)
        ax.set_ylabel("last-lap error / original's (log scale)" if ax is axes.flat[0] else "")
    _title(fig, title)
    return fig


def _interval_columns(value):
    """The interval columns of an estimate: ``ratio`` -> ``ratio_low``, ``ratio_high`` (the verdict
    rule's); ``gm_ratio`` -> ``gm_ci_low``, ``gm_ci_high``."""
    if value == "ratio":
        return "ratio_low", "ratio_high"
    stem = value[: -len("_ratio")] if value.endswith("_ratio") else value
    return f"{stem}_ci_low", f"{stem}_ci_high"


def _check_forest(table, value, needed):
    low_col, high_col = _interval_columns(value)
    missing = [c for c in ("method", *needed, value, low_col, high_col) if c not in table.columns]
    if missing:
        raise ValueError(f"table lacks column(s) {missing}")
    if table.empty:
        raise ValueError("table: no rows to draw")
    positive = table[[value, low_col, high_col]].to_numpy(dtype=float)
    if not np.all(np.isfinite(positive) & (positive > 0)):
        raise ValueError(f"{value}: ratios and interval bounds must be finite and > 0")
    return low_col, high_col


def _forest_row(ax, y, row, value, low_col, high_col, ls="-"):
    """One row of a forest plot: the interval as a bar, the estimate as its verdict's marker."""
    colour = _colour(row["method"])
    ax.plot([row[low_col], row[high_col]], [y, y], color=colour, lw=2, ls=ls, solid_capstyle="butt")
    marker, filled = VERDICT_MARKERS.get(row.get("verdict"), ("o", True))
    ax.plot(row[value], y, marker, ms=7, mec=colour, mfc=colour if filled else "white", mew=1.5, ls="none")


def _forest_axis(ax, table, value, low_col, high_col, margin, label):
    ends = np.concatenate([table[[low_col, high_col]].to_numpy(dtype=float).ravel(), [1.0]])
    span = max(np.log(ends.max()), -np.log(ends.min()), np.log1p(margin)) + 0.02
    _ratio_axis(ax, math.exp(-span), math.exp(span), axis="x")
    if margin > 0:
        ax.axvspan(1 / (1 + margin), 1 + margin, color="0.88", zorder=0)
    ax.axvline(1.0, color="0.3", ls="--", lw=0.8)
    ax.set_xlabel(label)
    ax.grid(axis="x", color="0.92", lw=0.6)


def _forest_legend(fig, methods, table, margin, interval, extra=()):
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color=_colour(m), lw=2, label=m) for m in methods]
    verdicts = [v for v in VERDICT_MARKERS if "verdict" in table.columns and v in set(table["verdict"])]
    handles += [Line2D([], [], marker=VERDICT_MARKERS[v][0], ls="none", mec="0.2", ms=7,
                       mfc="0.2" if VERDICT_MARKERS[v][1] else "white", label=v) for v in verdicts]
    handles += list(extra)
    if margin > 0:
        handles.append(Patch(color="0.88", label=f"±{100 * margin:g} % (equivalence margin)"))
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 5), frameon=False, fontsize=9,
               title=interval, title_fontsize=9)


def forest_plot(table, value="ratio", group="miss_rate", panel_width=8.0, margin=0.05,
                interval="bars: the verdict's interval (t-interval at the Holm-matched level)",
                xlabel="last-lap error, method / original (log scale)",
                title="Each pruning rule against original: ratio, interval and verdict"):
    """At a glance: each method's ratio to the reference with its interval and verdict, per group and overall.

    One row per row of ``table`` (method x group), grouped by method: a bar from the interval's low
    to its high end (``ratio_low``, ``ratio_high`` for ``value='ratio'``, the verdict rule's; else
    ``X_ci_low``, ``X_ci_high`` for ``X_ratio``) and the estimate as its verdict's marker
    (:data:`VERDICT_MARKERS`; a plain dot without a ``verdict`` column), on a log axis with the
    no-change line at 1 and the equivalence band 1 / (1 + margin) .. 1 + margin shaded.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`fastslam_lite.analysis.inference.cluster_table` (or ``paired_table``) rows with ``method``,
        ``group`` (NaN: all groups together), ``value`` and its interval columns.
    value : str
        Column of the point estimate.
    group : str
        Column labelling the rows within a method.
    margin : float
        Half-width of the shaded equivalence band (0: none).
    interval : str
        What the bars are, for the legend.
    """
    low_col, high_col = _check_forest(table, value, [group])
    methods = list(dict.fromkeys(table["method"]))
    labels, ypos, y = [], [], 0.0
    fig, ax = plt.subplots(figsize=(panel_width, 0.42 * (len(table) + len(methods)) + 2.0), layout="constrained")
    for method in methods:
        part = table[table["method"] == method]
        part = pd.concat([part[part[group].notna()].sort_values(group), part[part[group].isna()]])
        for _, row in part.iterrows():
            _forest_row(ax, y, row, value, low_col, high_col)
            tag = f"all {group.replace('_', ' ')}s" if pd.isna(row[group]) else f"{group.replace('_', ' ')} {row[group]:g}"
            labels.append(f"{method}, {tag}")
            ypos.append(y)
            y += 1
        y += 0.6  # a gap between methods
    _forest_axis(ax, table, value, low_col, high_col, margin, xlabel)
    ax.set_yticks(ypos, labels, fontsize=LABEL_SIZE)
    ax.invert_yaxis()
    _forest_legend(fig, methods, table, margin, interval)
    _title(fig, title)
    return fig


def verdict_forest(table, metrics=(("last_lap_error", "pose: last-lap error / original's"),
                                   ("last_lap_gospa", "map: last-lap GOSPA / original's")),
                   rows=("scenario", "association", "method"), margin=0.05, scenarios=None,
                   interval="bars: the verdict's interval (t-interval at the Holm-matched level)",
                   title="When does negative information help? Every method against original, pose beside map"):
    """The dynamic study's answer in one figure: one row per (scenario, association, method), a panel per metric.

    ``table`` is :func:`fastslam_lite.study.dynamic_verdicts.helps_table` (columns ``metric``, the
    ``rows`` columns, ``ratio``, ``ratio_low``, ``ratio_high``, ``verdict``).  Each panel draws every
    row's interval (known association solid, unknown dashed; colour per method) and its estimate as
    the verdict's marker, on its own log axis centred on 1 with the ±``margin`` band shaded; rows are
    grouped by scenario (in ``scenarios`` order, default the table's).
    """
    low_col, high_col = _check_forest(table, "ratio", list(rows) + ["metric"])
    scenario_col, assoc_col, method_col = rows
    scenarios = list(dict.fromkeys(table[scenario_col])) if scenarios is None else list(scenarios)
    first = table[table["metric"] == metrics[0][0]]
    order = []
    for sc in scenarios:
        for _, r in first[first[scenario_col] == sc].iterrows():
            order.append((sc, r[assoc_col], r[method_col]))
    n_gaps = len(scenarios) - 1
    height = 0.24 * (len(order) + 0.8 * n_gaps) + 2.4
    fig, axes = plt.subplots(1, len(metrics), figsize=(10, height), sharey=True, squeeze=False, layout="constrained")
    positions, y, last = {}, 0.0, None
    for key in order:
        if last is not None and key[0] != last:
            y += 0.8
        positions[key] = y
        y += 1
        last = key[0]
    for ax, (metric, label) in zip(axes.flat, metrics):
        part = table[table["metric"] == metric]
        for _, r in part.iterrows():
            key = (r[scenario_col], r[assoc_col], r[method_col])
            if key in positions:
                _forest_row(ax, positions[key], r, "ratio", low_col, high_col,
                            ls=ASSOCIATION_LINES.get(r[assoc_col], "-"))
        _forest_axis(ax, part, "ratio", low_col, high_col, margin, f"{label} (log scale)")
        ax.set_title(label.split(":")[0], fontsize=LABEL_SIZE)
    ticks = [positions[k] for k in order]
    axes[0, 0].set_yticks(ticks, [f"{sc} · {a} · {m}" for sc, a, m in order], fontsize=8)
    axes[0, 0].invert_yaxis()
    from matplotlib.lines import Line2D

    extra = [Line2D([], [], color="0.3", lw=2, ls=ASSOCIATION_LINES[a], label=f"{a} association")
             for a in ASSOCIATION_LINES if a in set(table[assoc_col])]
    _forest_legend(fig, list(dict.fromkeys(table[method_col])), table, margin, interval, extra)
    _title(fig, title)
    return fig


#: The sensitivity figure's panels: parameter, axis label (words, not code names), log x axis.
SENSITIVITY_PANELS = (("counter_threshold", "counter: prune when seen / missed < threshold", True),
                      ("ellipse_threshold", "ellipse: prune when P₀₀·P₁₁ > threshold (m⁴)", True),
                      ("ellipse_factor", "ellipse: covariance inflation factor per miss", True))


def _defaults(params):
    from fastslam_lite.experiment.config import ExperimentConfig

    config = ExperimentConfig()
    return {p: getattr(config, p) for p in params}


def sensitivity_figure(grid, panel_size=3.3, seed=0, defaults=None,
                       title="Sensitivity: each method parameter moved alone (the thesis's defaults marked)"):
    """Median normalised last-lap error (95 % bootstrap band) and mean map size against each parameter.

    Each column is a parameter (:data:`SENSITIVITY_PANELS`), its default (``defaults``, else
    :class:`~fastslam_lite.experiment.config.ExperimentConfig`'s) marked by a dotted line and a
    filled star on both rows.

    Parameters
    ----------
    grid : pandas.DataFrame
        :func:`fastslam_lite.study.sensitivity.parameter_sweep` output (``parameter``, ``value``,
        ``normalised``, ``map_size``).
    seed : int
        Seed of seaborn's bootstrap, so that the band is the same on every run.
    defaults : mapping, optional
        Each parameter's default value.
    """
    import seaborn as sns

    defaults = _defaults([p for p, _, _ in SENSITIVITY_PANELS]) if defaults is None else dict(defaults)
    fig, axes = plt.subplots(2, len(SENSITIVITY_PANELS), figsize=(panel_size * len(SENSITIVITY_PANELS), 2 * panel_size),
                             squeeze=False, sharex="col", layout="constrained")
    for col, (param, label, log) in enumerate(SENSITIVITY_PANELS):
        part = grid[grid["parameter"] == param]
        top, bottom = axes[0, col], axes[1, col]
        method = "counter" if param.startswith("counter") else "ellipse"
        sns.lineplot(data=part, x="value", y="normalised", estimator="median", errorbar=("ci", 95), seed=seed,
                     marker=_marker(method), color=_colour(method), ax=top)
        top.axhline(1.0, color="0.3", ls="--", lw=0.8)
        top.set_ylabel("last-lap error / original's (median)" if col == 0 else "")
        sns.lineplot(data=part, x="value", y="map_size", estimator="mean", errorbar=None, marker=_marker(method),
                     color="0.35", ax=bottom)
        bottom.set_ylabel("final map size (landmarks per particle)" if col == 0 else "")
        bottom.set_xlabel(label, fontsize=9)
        if log:
            top.set_xscale("log")
        values = sorted(part["value"].unique())
        bottom.set_xticks(values, [f"{v:g}" for v in values])
        bottom.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        default = defaults.get(param)
        if default is not None:
            for ax, column, estimator in ((top, "normalised", "median"), (bottom, "map_size", "mean")):
                ax.axvline(default, color="0.4", ls=":", lw=1.0)
                at = part[np.isclose(part["value"], default)][column]
                if len(at):
                    y = float(at.median() if estimator == "median" else at.mean())
                    ax.plot(default, y, "*", ms=13, color=_colour(method), mec="black", mew=0.6, zorder=5)
            top.annotate(f"default {default:g}", (default, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(3, -3), textcoords="offset points", ha="left", va="top", fontsize=8, color="0.3")
        top.set_title(method, fontsize=LABEL_SIZE)
    _title(fig, title)
    return fig


def miss_model_figure(models, variants=FIGURE4_VARIANTS, panel_size=3.6,
                      title="Both miss models: last-lap error against original's, per miss rate"):
    """Per miss model, boxplots of the normalised last-lap error against the miss rate and variant.

    ``models`` is :func:`fastslam_lite.study.sensitivity.miss_model_comparison` output.
    """
    import seaborn as sns

    kinds = list(dict.fromkeys(models["miss_model"]))
    fig, axes = plt.subplots(1, len(kinds), figsize=(min(10, 1.35 * panel_size * len(kinds)), panel_size + 0.6),
                             squeeze=False, sharey=True, layout="constrained")
    data = models[models["variant"].isin(variants)]
    for ax, kind in zip(axes.flat, kinds):
        sns.boxplot(data=data[data["miss_model"] == kind], x="miss_rate", y="normalised", hue="variant",
                    hue_order=list(variants), palette={v: _colour(v) for v in variants}, fliersize=2,
                    linewidth=0.8, ax=ax, legend=ax is axes.flat[0])
        ax.axhline(1.0, color="0.3", ls="--", lw=0.8)
        ax.set_title(f"misses {kind}", fontsize=LABEL_SIZE)
        ax.set_xlabel("miss rate p")
        ax.set_ylabel("last-lap error / original's")
    legend = axes.flat[0].get_legend()
    if legend is not None:
        handles, labels = legend.legend_handles, [t.get_text() for t in legend.get_texts()]
        legend.remove()
        fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), frameon=False, fontsize=9)
    _title(fig, title)
    return fig


def _log_box_stats(values, whis=1.5):
    from matplotlib import cbook

    return cbook.boxplot_stats(np.log(values), whis=whis)[0]


def scenario_boxes(frame, value="ratio", ylabel="method / original", log=True, scenarios=None, methods=None,
                   associations=("known", "unknown"), ncols=3, panel_size=3.1, whis=1.5, pad=0.08, title=None):
    """Boxplots of ``value`` per method and association, one panel per scenario, reflowed in ``ncols`` columns.

    ``frame`` has columns ``scenario``, ``association``, ``method`` and ``value`` (one row per run).
    Each panel has its own y axis, zoomed to the whiskers of its boxes (the runs beyond are counted
    under the box's name), so that one scenario's large effect does not flatten the others; on a log
    axis (``log``) the boxes are drawn from the log ratios.  Known association is a filled box,
    unknown a hatched one; a dashed line marks no change (1 on a log axis, else 0).  A (scenario,
    association) whose values are all 0 (a difference that never happens) is left out and named in
    the panel's title; a scenario with nothing left is not drawn.  The spare cell of the last row,
    if any, holds the legend.
    """
    from matplotlib.patches import Patch

    scenarios = list(dict.fromkeys(frame["scenario"])) if scenarios is None else list(scenarios)
    methods = list(dict.fromkeys(frame["method"])) if methods is None else list(methods)
    panels = []
    for scenario in scenarios:
        sub = frame[frame["scenario"] == scenario]
        keep = [a for a in associations if len(sub[sub["association"] == a]) and
                not (not log and np.all(sub.loc[sub["association"] == a, value].to_numpy(dtype=float) == 0))]
        dropped = [a for a in associations if a not in keep and len(sub[sub["association"] == a])]
        if keep:
            panels.append((scenario, keep, dropped))
    ncols = min(ncols, len(panels) + 1)
    nrows = math.ceil((len(panels) + 1) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(10, panel_size * nrows + 0.6), squeeze=False, layout="constrained")
    width = 0.8 / len(associations)
    for ax, (scenario, keep, dropped) in zip(axes.flat, panels):
        sub = frame[frame["scenario"] == scenario]
        stats_, colours, hatches, positions, names = [], [], [], [], []
        lows, highs = [], []
        for i, m in enumerate(methods):
            extra = []
            for j, a in enumerate(keep):
                v = sub.loc[(sub["method"] == m) & (sub["association"] == a), value].to_numpy(dtype=float)
                if not v.size:
                    continue
                if log:
                    b = dict(_log_box_stats(v, whis))
                    for k in ("mean", "med", "q1", "q3", "whislo", "whishi", "cilo", "cihi"):
                        b[k] = math.exp(b[k])
                    b["fliers"] = np.exp(b["fliers"])
                else:
                    from matplotlib import cbook

                    b = dict(cbook.boxplot_stats(v, whis=whis)[0])
                stats_.append(b)
                colours.append(_colour(m))
                hatches.append(ASSOCIATION_HATCH.get(a))
                positions.append(i + (j - (len(keep) - 1) / 2) * width)
                lows.append(b["whislo"])
                highs.append(b["whishi"])
            names.append(m)
        if not stats_:
            continue
        if log:
            lo = math.exp(min(0.0, math.log(min(lows))) - pad)
            hi = math.exp(max(0.0, math.log(max(highs))) + pad)
        else:
            span = max(max(highs), 0.0) - min(min(lows), 0.0)
            lo, hi = min(min(lows), 0.0) - 0.08 * span - 0.5, max(max(highs), 0.0) + 0.08 * span + 0.5
        art = ax.bxp(stats_, positions=positions, widths=width * 0.85, patch_artist=True, showfliers=False,
                     medianprops={"color": "black", "lw": 1.2})
        for patch, colour, hatch in zip(art["boxes"], colours, hatches):
            patch.set_facecolor(colour if hatch is None else "white")
            patch.set_edgecolor(colour if hatch is not None else "black")
            patch.set_hatch(hatch)
            patch.set_alpha(0.85)
        beyond = {}
        for b, pos in zip(stats_, positions):
            f = b["fliers"]
            inside = f[(f >= lo) & (f <= hi)]
            ax.plot(np.full(inside.size, pos), inside, ".", ms=2.5, color="0.35", ls="none")
            k = int(round(pos))
            beyond[k] = beyond.get(k, 0) + int(np.sum((f < lo) | (f > hi)))
        # Slanted and on one line, so that five method names fit a panel a third of the figure wide.
        ax.set_xticks(range(len(methods)), [n + (f" ({beyond[i]} off axis)" if beyond.get(i) else "")
                                            for i, n in enumerate(names)], fontsize=9, rotation=35, ha="right",
                      rotation_mode="anchor")
        if log:
            _ratio_axis(ax, lo, hi)
        else:
            ax.set_ylim(lo, hi)
        ax.axhline(1.0 if log else 0.0, color="0.4", ls="--", lw=0.8)
        note = f" ({' and '.join(dropped)}: 0 in every run)" if dropped else ""
        ax.set_title(f"{scenario}{note}", fontsize=LABEL_SIZE)
        ax.set_ylabel(ylabel + (" (log scale)" if log else ""), fontsize=9)
    spare = list(axes.flat)[len(panels):]
    for ax in spare:
        ax.axis("off")
    handles = [Patch(facecolor=_colour(m), edgecolor="black", label=m) for m in methods]
    handles += [Patch(facecolor="white" if ASSOCIATION_HATCH.get(a) else "0.6", edgecolor="0.3",
                      hatch=ASSOCIATION_HATCH.get(a), label=f"{a} association") for a in associations]
    spare[0].legend(handles=handles, loc="center", frameon=False, fontsize=10)
    _title(fig, title or f"{ylabel} per scenario, each run against original with the same association")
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
