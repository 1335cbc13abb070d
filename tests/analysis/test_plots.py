"""Tests of the figures that carry numbers: figure 4's zoomed log axis, the forest plots, the
reflowed boxes of the dynamic study, the marked defaults; and the rules every figure keeps (a
title, the colour-blind-safe palette, text that stays readable at 1,024 px)."""

import itertools
import math

import matplotlib.colors
import numpy as np
import pandas as pd
import pytest

from fastslam_lite.analysis import plots


def _normalised(rng, blowups=(), n_config=5, seeds=5):
    rows = []
    for c, p, s in itertools.product(range(n_config), (0.1, 0.5), range(seeds)):
        for v, eff in (("original-nomiss", 0.98), ("counter", 1.02), ("ellipse", 1.04)):
            rows.append(("5", 25 + c, p, s, v, eff * float(np.exp(rng.normal(0, 0.02)))))
    df = pd.DataFrame(rows, columns=["environment", "landmarks", "miss_rate", "seed", "variant", "normalised"])
    for i, (variant, ratio) in enumerate(blowups):
        idx = df.index[(df.variant == variant) & (df.miss_rate == 0.5)][i]
        df.loc[idx, "normalised"] = ratio
    return df


def _texts(fig):
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def test_figure4_zooms_to_the_boxes_and_marks_the_blowups():
    df = _normalised(np.random.default_rng(0), blowups=[("ellipse", 3.5), ("ellipse", 2.9), ("counter", 0.3)])
    fig = plots.figure4(df)
    ax = fig.axes[-1]  # p = 0.5
    low, high = ax.get_ylim()
    assert ax.get_yscale() == "log"
    # The whiskers of ratios within a few % of 1 need far less than the blow-ups' range.
    assert 1.0 < high < 1.5 and 0.7 < low < 1.0
    # The runs beyond the axis are counted under the box's name, never written over the data.
    names = [t.get_text() for t in ax.get_xticklabels()]
    assert "ellipse\n2 ▲ up to 3.50" in names and "counter\n1 ▼ down to 0.30" in names
    assert not ax.texts
    # The box medians are the medians of the data (independent: numpy on the raw ratios; an odd count,
    # so the median of the logs is the log of the median).
    part = df[df.miss_rate == 0.5]
    medians = [line.get_ydata()[0] for line in ax.lines  # the box-wide horizontal lines (caps are half as wide)
               if len(line.get_xdata()) == 2 and np.ptp(line.get_xdata()) == pytest.approx(0.6)
               and np.ptp(line.get_ydata()) == 0]
    expected = [np.median(part.loc[part.variant == v, "normalised"]) for v in plots.FIGURE4_VARIANTS]
    np.testing.assert_allclose(medians, expected, rtol=1e-12)
    first = fig.axes[0]
    assert [t.get_text() for t in first.get_xticklabels()] == list(plots.FIGURE4_VARIANTS)  # p = 0.1: none beyond


def test_figure4_axis_is_symmetric_in_log_ratio():
    rows = [("5", 25, 0.25, s, "counter", r) for s, r in enumerate((0.8, 0.9, 1.0, 1 / 0.9, 1 / 0.8))]
    df = pd.DataFrame(rows, columns=["environment", "landmarks", "miss_rate", "seed", "variant", "normalised"])
    low, high = plots.figure4(df, variants=("counter",), pad=0.1).axes[0].get_ylim()
    assert math.log(low) == pytest.approx(math.log(0.8) - 0.1) and math.log(high) == pytest.approx(-math.log(0.8) + 0.1)


def test_figure4_refuses_non_positive_ratios():
    df = _normalised(np.random.default_rng(1))
    df.loc[0, "normalised"] = 0.0
    with pytest.raises(ValueError, match="normalised"):
        plots.figure4(df)


def _forest_table():
    rows = []
    for m, base in (("counter", 1.02), ("ellipse", 1.04)):
        for p in (0.1, 0.25, 0.5, np.nan):
            g = base * (1 + (0 if np.isnan(p) else p) / 10)
            rows.append({"method": m, "miss_rate": p, "ratio": g, "ratio_low": g / 1.02, "ratio_high": g * 1.03,
                         "verdict": "hurts" if g / 1.02 > 1 else "inconclusive"})
    return pd.DataFrame(rows)


def test_forest_plot_draws_every_estimate_with_its_interval_and_verdict():
    table = _forest_table()
    fig = plots.forest_plot(table)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels[:4] == ["counter, miss rate 0.1", "counter, miss rate 0.25", "counter, miss rate 0.5",
                          "counter, all miss rates"]
    assert len(labels) == len(table)
    for verdict, (marker, _) in plots.VERDICT_MARKERS.items():
        points = sorted(float(line.get_xdata()[0]) for line in ax.lines
                        if line.get_marker() == marker and len(line.get_xdata()) == 1)
        np.testing.assert_allclose(points, sorted(table.loc[table.verdict == verdict, "ratio"]), rtol=1e-12)
    bars = sorted(tuple(line.get_xdata()) for line in ax.lines if len(line.get_xdata()) == 2
                  and line.get_ydata()[0] == line.get_ydata()[1] and line.get_linewidth() == 2)
    np.testing.assert_allclose(bars, sorted(zip(table["ratio_low"], table["ratio_high"])), rtol=1e-12)
    low, high = ax.get_xlim()
    assert ax.get_xscale() == "log" and low < table["ratio_low"].min() and high > table["ratio_high"].max()
    assert low * high == pytest.approx(1.0)  # centred on "no change"
    assert fig.get_suptitle()


def test_forest_plot_refuses_incomplete_tables():
    with pytest.raises(ValueError, match="ratio_high"):
        plots.forest_plot(_forest_table().drop(columns="ratio_high"))
    with pytest.raises(ValueError, match="no rows"):
        plots.forest_plot(_forest_table().iloc[:0])


def _helps_rows():
    rows = []
    for metric in ("last_lap_error", "last_lap_gospa"):
        for sc in ("static", "clutter"):
            for a in ("known", "unknown"):
                for m, r in (("counter", 0.5 if sc == "clutter" else 1.0), ("ellipse", 0.97), ("weigh", 1.2)):
                    rows.append({"metric": metric, "scenario": sc, "association": a, "method": m, "ratio": r,
                                 "ratio_low": r / 1.01, "ratio_high": r * 1.01,
                                 "verdict": verdicts_of(r)})
    return pd.DataFrame(rows)


def verdicts_of(r):
    from fastslam_lite.analysis.verdicts import classify

    return classify(r / 1.01, r * 1.01)


def test_the_dynamic_answer_has_every_row_pose_beside_map():
    table = _helps_rows()
    fig = plots.verdict_forest(table)
    pose, gospa = fig.axes[:2]
    labels = [t.get_text() for t in pose.get_yticklabels()]
    assert len(labels) == len(table) // 2 and labels[0] == "static · known · counter"
    assert "clutter · unknown · weigh" in labels  # a variant added later flows in
    for ax, metric in ((pose, "last_lap_error"), (gospa, "last_lap_gospa")):
        points = [float(line.get_xdata()[0]) for line in ax.lines if len(line.get_xdata()) == 1]
        np.testing.assert_allclose(sorted(points), sorted(table.loc[table.metric == metric, "ratio"]), rtol=1e-12)
    dashed = [line for line in gospa.lines if len(line.get_xdata()) == 2 and line.get_linestyle() == "--"]
    assert len(dashed) == len(table) // 4 + 1  # the unknown-association bars, and the no-change line


def test_scenario_boxes_reflow_and_leave_out_what_never_happens():
    rng = np.random.default_rng(0)
    rows = []
    for sc in ("static", "vanish", "relocate", "clutter", "dropout"):
        for a in ("known", "unknown"):
            for m in ("counter", "ellipse", "existence"):
                for k in range(8):
                    value = 0.0 if (a == "known" or sc == "static") else (-300 if sc == "clutter" else 1) * rng.uniform()
                    rows.append({"scenario": sc, "association": a, "method": m, "missing": value})
    fig = plots.scenario_boxes(pd.DataFrame(rows), value="missing", ylabel="missing − original", log=False)
    drawn = [ax for ax in fig.axes if ax.axison]
    titles = [ax.get_title() for ax in drawn]
    assert titles == [f"{sc} (known: 0 in every run)" for sc in ("vanish", "relocate", "clutter", "dropout")]
    width, _ = fig.get_size_inches()
    assert width <= 10.5  # 1,024 px wide at about 100 px per inch
    low, high = drawn[0].get_ylim()
    assert high - low < 10  # vanish keeps its own axis, not clutter's -300


def _label_corners(text, renderer):
    """The four corners (display pixels) of a tick label's rotated text box: its box unrotated,
    turned by its rotation about the anchor point it is aligned to."""
    angle = math.radians(text.get_rotation())
    rotation = text.get_rotation()
    text.set_rotation(0)
    box = text.get_window_extent(renderer)
    text.set_rotation(rotation)
    w, h = box.width, box.height
    x0 = {"right": -w, "center": -w / 2, "left": 0.0}[text.get_ha()]
    y0 = {"top": -h, "center": -h / 2, "baseline": -h, "bottom": 0.0, "center_baseline": -h / 2}[text.get_va()]
    anchor = text.get_transform().transform(text.get_position())
    corners = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])
    turn = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    return anchor + corners @ turn.T


def _overlap(a, b):
    """Whether two convex quadrilaterals overlap (no separating axis among their edges' normals)."""
    for poly in (a, b):
        for k in range(4):
            edge = poly[(k + 1) % 4] - poly[k]
            normal = np.array([-edge[1], edge[0]])
            pa, pb = a @ normal, b @ normal
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def test_scenario_boxes_method_names_never_overlap():
    # The dynamic study's five methods, with off-axis counts under some names, in a panel a third of
    # the figure wide: no two tick labels may touch (each label's rotated box, computed here).
    rng = np.random.default_rng(1)
    methods = ("counter", "ellipse", "existence", "weigh", "existence+weigh")
    rows = [{"scenario": sc, "association": a, "method": m, "spurious": float(v)}
            for sc in ("static", "vanish", "dropout") for a in ("known", "unknown") for m in methods
            for v in np.concatenate([rng.integers(-2, 2, 30), [-40, 35]])]
    fig = plots.scenario_boxes(pd.DataFrame(rows), value="spurious", ylabel="spurious", log=False)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    drawn = [ax for ax in fig.axes if ax.axison]
    assert len(drawn) == 3 and any("off axis" in t.get_text() for t in drawn[0].get_xticklabels())
    for ax in drawn:
        boxes = [_label_corners(t, renderer) for t in ax.get_xticklabels() if t.get_text()]
        assert len(boxes) == len(methods)
        assert not any(_overlap(a, b) for a, b in zip(boxes, boxes[1:])), ax.get_title()
    plots.plt.close(fig)


def test_the_defaults_are_marked_in_the_sensitivity_figure():
    rows = []
    for param, values in (("counter_threshold", (0.5, 1.0, 2.0)), ("ellipse_threshold", (0.1, 0.5, 2.0)),
                          ("ellipse_factor", (1.5, 2.0, 3.0))):
        for v in values:
            for s in range(3):
                rows.append({"parameter": param, "value": v, "normalised": 1 + 0.01 * s * v, "map_size": 40 + v})
    fig = plots.sensitivity_figure(pd.DataFrame(rows))
    for ax, default in zip(fig.axes[:3], (1.0, 0.5, 2.0)):
        stars = [line for line in ax.lines if line.get_marker() == "*"]
        assert len(stars) == 1 and stars[0].get_xdata()[0] == default
        assert any(t.get_text() == f"default {default:g}" for t in ax.texts)
    assert all("_" not in ax.get_xlabel() for ax in fig.axes)  # words, not code names


def test_every_colour_is_okabe_ito_or_grey():
    for colour, _ in list(plots.VARIANT_STYLES.values()) + list(plots.SPARE_STYLES):
        assert colour in plots.OKABE_ITO.values()
    for colour, _ in plots.REFERENCE_STYLES.values():
        r, g, b = matplotlib.colors.to_rgb(colour)
        assert r == g == b
    markers = [m for _, m in plots.VARIANT_STYLES.values()]
    assert len(set(markers)) == len(markers)


@pytest.mark.parametrize("low, high", [(0.55, 1.8), (0.9, 1.1), (0.97, 1.03), (0.3, 4.0), (1 / 1.06, 1.06)])
def test_ratio_ticks_keep_one_and_never_crowd(low, high):
    ticks = plots.ratio_ticks(low, high)
    assert 1.0 in ticks and len(ticks) >= 3
    assert all(low <= t <= high for t in ticks)
    # Neighbours at least a ninth of the axis apart on the log scale: labels of 4 characters at 9 pt
    # in a panel 4 inches wide cannot touch.
    gaps = np.diff(np.log(ticks))
    assert np.all(gaps >= math.log(high / low) / 9 - 1e-12), ticks


@pytest.mark.parametrize("title", [None, "Thesis figure 2: environment 5 at the three densities"])
def test_the_environments_figure_keeps_its_own_title_and_each_panel_its_own(title):
    # The figure's title is the one asked for (or the default naming the worlds), never a panel's.
    from fastslam_lite.model import environments

    worlds = [environments.make_world("5", d) for d in environments.DENSITIES]
    panel_titles = [f"environment 5, {d} landmarks" for d in environments.DENSITIES]
    fig = plots.environments_figure(worlds, titles=panel_titles, title=title)
    assert [ax.get_title() for ax in fig.axes] == panel_titles
    assert fig.get_suptitle() == (title or f"{len(worlds)} worlds: path, landmarks and the sensor's field of view")
    plots.plt.close(fig)


def test_the_map_figure_has_a_panel_per_run_whose_title_counts_its_final_map():
    # One panel per run with its kept and pruned counts in the title (taken from the final map
    # computed here), one legend for the whole figure and none per panel.
    from fastslam_lite.experiment.config import ExperimentConfig, load_world
    from fastslam_lite.experiment.run import run_configuration

    config = ExperimentConfig(environment="5", landmarks=25, seeds=1, laps=2, miss_rate=0.5,
                              variants=("original", "counter", "ellipse"))
    df, result = run_configuration(config, return_result=True)
    fig = plots.map_figure(load_world(config), df, result, config)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == len(config.runs) and len(fig.legends) == 1
    for ax, (variant, association) in zip(panels, config.runs):
        fm = plots.final_map(result, config, config.first_seed, variant, association)
        pruned = int(((fm["pruned"] > 0) & (fm["landmark"] < 25)).sum())
        assert ax.get_title().startswith(f"{variant}, seed 0: kept {int(fm['kept'].sum())}")
        assert ax.get_title().endswith(f", pruned {pruned}") == (pruned > 0) and ax.get_legend() is None
    assert any(", pruned" in ax.get_title() for ax in panels)
    _assert_laid_out(fig, panels)
    plots.plt.close(fig)


def _assert_laid_out(fig, panels):
    """A fixed layout: every panel with its title, ticks and labels, the legend and the figure's
    title lie inside the figure, and none of them overlaps another."""
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in panels] + [fig.legends[0].get_window_extent(renderer),
                                                             fig._suptitle.get_window_extent(renderer)]
    assert all(fig.bbox.containsx(b.x0) and fig.bbox.containsx(b.x1) and fig.bbox.containsy(b.y0)
               and fig.bbox.containsy(b.y1) for b in boxes)
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


@pytest.mark.parametrize("association", ["known", "both"])
def test_the_error_figure_has_a_column_per_association_and_one_legend(association):
    """Top row the error of every run, bottom row each method minus original's (its curves the
    differences of the top row's), one legend naming every method and reference; laid out once."""
    from fastslam_lite.experiment.config import ExperimentConfig
    from fastslam_lite.experiment.run import run_configuration

    config = ExperimentConfig(environment="5", landmarks=25, seeds=1, laps=2, miss_rate=0.5, particles=20,
                              association=association, variants=("original", "counter", "ellipse"),
                              references=("dead-reckoning",))
    df = run_configuration(config)
    fig = plots.error_over_time(df)
    modes = ["known"] if association == "known" else ["known", "unknown"]
    axes = np.array(fig.axes).reshape(2, len(modes))
    assert [t.get_text() for t in fig.legends[0].get_texts()][:3] == ["original", "counter", "ellipse"]
    assert "dead-reckoning" in [t.get_text() for t in fig.legends[0].get_texts()]
    for k, mode in enumerate(modes):
        top, bottom = axes[0, k].get_lines(), axes[1, k].get_lines()
        run = df[(df["association"] == mode)]
        base = run.loc[run["variant"] == "original", "position_error"].to_numpy()
        assert np.array_equal(top[0].get_ydata(), base)
        counter = run.loc[run["variant"] == "counter", "position_error"].to_numpy()
        assert np.array_equal(bottom[0].get_ydata(), counter - base)
    _assert_laid_out(fig, list(axes.flat))
    plots.plt.close(fig)
