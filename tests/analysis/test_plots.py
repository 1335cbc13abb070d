"""Tests of the figures that carry numbers: figure 4's zoomed log axis and the forest plot."""

import itertools
import math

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
    texts = _texts(fig)
    assert "2 beyond\nup to 3.50" in texts and "1 beyond\ndown to 0.30" in texts
    # The box medians are the medians of the data (independent: numpy on the raw ratios; an odd count,
    # so the median of the logs is the log of the median).
    part = df[df.miss_rate == 0.5]
    medians = [line.get_ydata()[0] for line in ax.lines  # the box-wide horizontal lines (caps are half as wide)
               if len(line.get_xdata()) == 2 and np.ptp(line.get_xdata()) == pytest.approx(0.6)
               and np.ptp(line.get_ydata()) == 0]
    expected = [np.median(part.loc[part.variant == v, "normalised"]) for v in plots.FIGURE4_VARIANTS]
    np.testing.assert_allclose(medians, expected, rtol=1e-12)
    first = fig.axes[0]
    assert not [t for t in first.texts if "beyond" in t.get_text()]  # p = 0.1 has no blow-ups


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
            rows.append({"method": m, "miss_rate": p, "gm_ratio": g, "gm_ci_low": g / 1.02, "gm_ci_high": g * 1.03,
                         "median_ratio": g * 0.99})
    return pd.DataFrame(rows)


def test_forest_plot_draws_every_estimate_with_its_interval():
    table = _forest_table()
    fig = plots.forest_plot(table)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels[:4] == ["counter, miss rate 0.1", "counter, miss rate 0.25", "counter, miss rate 0.5",
                          "counter, all miss rates"]
    assert len(labels) == len(table)
    points = sorted(float(line.get_xdata()[0]) for line in ax.lines if line.get_marker() == "o" and len(line.get_xdata()))
    np.testing.assert_allclose(points, sorted(table["gm_ratio"]), rtol=1e-12)
    bars = sorted(tuple(line.get_xdata()) for line in ax.lines if line.get_linestyle() == "-" and len(line.get_xdata()) == 2)
    np.testing.assert_allclose(bars, sorted(zip(table["gm_ci_low"], table["gm_ci_high"])), rtol=1e-12)
    low, high = ax.get_xlim()
    assert ax.get_xscale() == "log" and low < table["gm_ci_low"].min() and high > table["gm_ci_high"].max()
    assert low * high == pytest.approx(1.0)  # centred on "no change"


def test_forest_plot_refuses_incomplete_tables():
    with pytest.raises(ValueError, match="gm_ci_high"):
        plots.forest_plot(_forest_table().drop(columns="gm_ci_high"))
    with pytest.raises(ValueError, match="no rows"):
        plots.forest_plot(_forest_table().iloc[:0])
