"""The real-data study's figures keep the rules of every other figure: the variants' colours and
markers of :mod:`fastslam_lite.analysis.plots` (references grey, unknown association dashed), one
legend and a title per figure, axes in metres; and they draw the runs' own numbers."""

import matplotlib.colors
import matplotlib.lines
import numpy as np
import pandas as pd
import pytest

from fastslam_lite.analysis import plots, real

RUNS = [("dead-reckoning", "none"), ("true-map", "known"), ("original", "known"), ("counter", "known"),
        ("original", "unknown")]


def _table(recording, rng, steps=40):
    """A tidy table of one recording: every run of :data:`RUNS` for seed 0."""
    rows = []
    for variant, association in RUNS:
        for k in range(steps):
            x, y = np.cos(k / 6), np.sin(k / 6)
            rows.append({"environment": recording, "variant": variant, "association": association, "seed": 0,
                         "step": k, "time": 0.2 * k, "observed": k % 3, "position_error": float(rng.uniform(0, 2)),
                         "x_true": x, "y_true": y, "x_est": x + rng.normal(0, 0.1), "y_est": y + rng.normal(0, 0.1)})
    return pd.DataFrame(rows)


def _meta():
    landmarks = np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 0.5]])
    maps = [{"variant": "original", "association": "known", "seed": 0, "x": [0.1, 1.0, -1.0], "y": [0.0, 1.1, 0.4],
             "pruned": [0, 0, 0]},
            {"variant": "counter", "association": "known", "seed": 0, "x": [0.1, 1.0], "y": [0.0, 1.1],
             "pruned": [0, 0, 3]}]
    return {"landmarks": landmarks, "final_maps": maps}


def _assert_house_style(fig):
    """Every drawn colour Okabe-Ito or a grey, a figure title, one legend for the figure."""
    allowed = {matplotlib.colors.to_hex(c) for c in plots.OKABE_ITO.values()}
    for ax in fig.axes:
        colours = [line.get_color() for line in ax.get_lines()]
        colours += [tuple(c) for coll in ax.collections for c in coll.get_edgecolor()]
        for colour in colours:
            r, g, b = matplotlib.colors.to_rgb(colour)
            assert matplotlib.colors.to_hex(colour) in allowed or r == g == b, colour
        assert ax.get_legend() is None or len(fig.axes) == 1
    assert fig.get_suptitle()


def test_the_error_figure_draws_each_run_in_its_style_with_one_legend():
    rng = np.random.default_rng(0)
    tables = {"mrclam-1": _table("mrclam-1", rng), "mrclam-2": _table("mrclam-2", rng)}
    fig = real.error_figure(tables, 0, RUNS)
    _assert_house_style(fig)
    assert len(fig.legends) == 1 and [ax.get_title() for ax in fig.axes] == list(tables)
    for ax, (key, df) in zip(fig.axes, tables.items()):
        lines = ax.get_lines()[:len(RUNS)]
        for line, (variant, association) in zip(lines, RUNS):
            run = df[(df["variant"] == variant) & (df["association"] == association)]
            assert np.array_equal(line.get_ydata(), run["position_error"].to_numpy())
            colour, ls = plots.run_style(variant, association)
            expected = matplotlib.lines.Line2D([], [], color=colour, ls=ls)
            assert (line.get_color(), line.get_linestyle()) == (expected.get_color(), expected.get_linestyle())
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"original", "counter", "unknown association", "dead-reckoning", "true-map"} <= set(labels)
    plots.plt.close(fig)


def test_the_one_recording_error_figure_is_titled_by_its_recording():
    fig = real.error_over_time(_table("mrclam-3", np.random.default_rng(1)), 0, RUNS)
    _assert_house_style(fig)
    assert "mrclam-3" in fig.get_suptitle() and len(fig.legends) == 1
    plots.plt.close(fig)


def test_the_map_figure_counts_each_final_map_and_rings_the_pruned():
    df, meta = _table("mrclam-1", np.random.default_rng(2)), _meta()
    runs = [("original", "known"), ("counter", "known")]
    fig = real.map_figure(df, meta, 0, runs)
    _assert_house_style(fig)
    panels = fig.axes[:2]
    assert [ax.get_title() for ax in panels] == ["original, seed 0: kept 3", "counter, seed 0: kept 2, pruned 1"]
    assert all(ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)" for ax in panels)
    rings = panels[1].collections[0].get_offsets()
    assert np.array_equal(np.asarray(rings), meta["landmarks"][[2]])  # the landmark pruned 3 times
    assert not panels[0].collections
    assert len(fig.legends) == 1 and "Final maps" in fig.get_suptitle()
    plots.plt.close(fig)


def test_the_detection_figure_gives_each_robot_a_colour_and_a_marker():
    table = {"bin_edges_range": [0.0, 2.0, 4.0], "pd": [[0.5, 0.3], [0.2, 0.2]], "trials": [[10, 30], [5, 5]]}
    fig = real.detection_figure({f"mrclam-{i}": {"detection_table": table} for i in range(1, 6)})
    _assert_house_style(fig)
    lines = fig.axes[0].get_lines()
    styles = {(line.get_color(), line.get_marker()) for line in lines}
    assert len(lines) == 5 and len(styles) == 5 and len({m for _, m in styles}) == 5
    # Pooled over the bearing bins, weighted by their trials (worked by hand).
    np.testing.assert_allclose(lines[0].get_ydata(), [(0.5 * 10 + 0.3 * 30) / 40, 0.2])
    plots.plt.close(fig)


def test_an_error_figure_of_no_recording_is_refused():
    with pytest.raises(ValueError, match="tables"):
        real.error_figure({}, 0, RUNS)
