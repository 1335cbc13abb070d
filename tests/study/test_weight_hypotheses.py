"""The miss term's hypotheses are decided by the data: synthetic headline rows with a known effect."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from fastslam_lite.analysis.inference import holm
from fastslam_lite.study import weight_hypotheses as wh


def _head(effects, layouts=8, seeds=3, rng=0):
    """Headline rows for every check's scenario and association: each layout's reference value
    is random, the method's is the reference times ``exp(effects[metric] + small noise)`` for ratio
    metrics or plus ``effects[metric] + noise`` for differences."""
    gen = np.random.default_rng(rng)
    rows = []
    combos = {(c.scenario, c.association) for c in wh.CHECKS}
    variants = {v for c in wh.CHECKS for v in (c.method, c.reference)}
    for scenario, association in sorted(combos):
        for g in range(layouts):
            base = {"last_lap_error": gen.uniform(0.5, 2.0), "last_lap_gospa": gen.uniform(3, 8),
                    "spurious": gen.uniform(5, 20), "association_accuracy": gen.uniform(0.7, 0.9)}
            for seed in range(seeds):
                for variant in sorted(variants):
                    row = {"scenario": scenario, "association": association, "environment": str(g + 1),
                           "landmarks": 25, "seed": seed, "variant": variant}
                    for metric, value in base.items():
                        effect = 0.0 if variant in ("original", "existence") else effects.get(metric, 0.0)
                        noise = gen.normal(0, 0.01)
                        kind = "difference" if metric in ("spurious", "association_accuracy") else "ratio"
                        row[metric] = value * math.exp(effect + noise) if kind == "ratio" else value + effect + noise
                    rows.append(row)
    return pd.DataFrame(rows)


def test_a_clear_effect_in_every_predicted_direction_makes_every_hypothesis_hold():
    head = _head({"last_lap_error": -0.3, "last_lap_gospa": -0.3, "spurious": -2.0, "association_accuracy": 0.05})
    checks = wh.checks_table(head)
    assert len(checks) == len(wh.CHECKS)
    assert (checks["outcome"] == "as predicted").all()
    table = wh.hypotheses_table(checks)
    assert list(table["hypothesis"]) == ["H2", "H3", "H4"]
    assert (table["held"] == "held").all()
    # A ratio's estimate is the geometric mean of the layouts' ratios: close to exp(-0.3).
    ratio = checks[checks["kind"] == "ratio"]
    assert np.allclose(ratio["estimate"], math.exp(-0.3), rtol=0.02)


def test_the_opposite_effect_contradicts_and_no_effect_is_not_shown():
    worse = wh.checks_table(_head({"last_lap_error": 0.3, "last_lap_gospa": 0.3, "spurious": 2.0,
                                   "association_accuracy": -0.05}))
    assert (worse["outcome"] == "opposite").all()
    assert (wh.hypotheses_table(worse)["held"] == "contradicted").all()
    none = wh.checks_table(_head({}))
    assert (none["outcome"] == "not shown").all()
    assert (wh.hypotheses_table(none)["held"] == "did not hold").all()


def test_a_significant_effect_inside_the_margin_is_not_shown_and_a_mixed_hypothesis_is_partly():
    # 2 % better pose everywhere (significant with this little noise, but inside +-5 %: equivalent),
    # a much cleaner map in clutter: H3 partly (its GOSPA check), H4 not (pose only).
    head = _head({"last_lap_error": -0.02, "last_lap_gospa": -0.3})
    checks = wh.checks_table(head)
    pose = checks[checks["metric"] == "last_lap_error"]
    assert (pose["holm_p"] < 0.05).all() and (pose["verdict"] == "equivalent").all()
    assert (pose["outcome"] == "not shown").all()
    held = wh.hypotheses_table(checks).set_index("hypothesis")["held"]
    assert held["H3"] == "partly" and held["H4"] == "did not hold"


def test_p_values_are_the_t_test_of_the_layout_means_and_holm_over_the_checks():
    head = _head({"last_lap_error": -0.1, "spurious": -1.0}, rng=3)
    checks = wh.checks_table(head)
    # Recompute one ratio check and one difference check independently.
    for metric, reference_variant, scenario in (("last_lap_error", "original", "vanish"),
                                                ("spurious", "original", "static")):
        sub = head[(head["scenario"] == scenario)]
        means = sub.groupby(["environment", "variant"])[metric].mean().unstack()
        if metric == "spurious":
            d = means["weigh"] - means[reference_variant]
        else:
            d = np.log(means["weigh"] / means[reference_variant])
        p = stats.ttest_1samp(d, 0.0).pvalue
        row = checks[(checks["metric"] == metric) & (checks["scenario"] == scenario)].iloc[0]
        assert row["p"] == pytest.approx(p, rel=1e-12)
        assert row["n"] == 8
    assert np.allclose(checks["holm_p"], holm(checks["p"].to_numpy()))
    assert (checks["holm_p"] >= checks["p"]).all()
    # The interval matches the corrected test: it excludes the neutral value exactly when p Holm < 0.05.
    neutral = np.where(checks["kind"] == "ratio", 1.0, 0.0)
    excludes = (checks["ci_low"] > neutral) | (checks["ci_high"] < neutral)
    assert (excludes == (checks["holm_p"] < 0.05)).all()
    assert (checks["ci_level"] >= 0.95).all()


def test_missing_scenarios_or_methods_leave_their_checks_out():
    head = _head({"last_lap_error": -0.3})
    only = head[head["scenario"] == "static"]
    checks = wh.checks_table(only)
    assert set(checks["hypothesis"]) == {"H2"}
    no_weigh = head[head["variant"] != "weigh"]
    assert set(wh.checks_table(no_weigh)["hypothesis"]) == {"H3"}


def test_h1_holds_only_when_each_interval_lies_inside_the_margin():
    gen = np.random.default_rng(1)
    close = gen.normal(0.0, 0.01, 30)
    wide = gen.normal(0.0, 0.2, 30)  # centred on 1 but too uncertain to call small
    shifted = gen.normal(0.1, 0.01, 30)
    table = wh.h1_verdicts({"close": close, "wide": wide, "shifted": shifted}).set_index("method")
    assert table.loc["close", "held"] == "held" and table.loc["close", "verdict"] == "equivalent"
    assert table.loc["wide", "held"] == "not shown" and table.loc["wide", "ratio_low"] < 1 / 1.05
    assert table.loc["shifted", "held"] == "did not hold" and table.loc["shifted", "verdict"] == "hurts"
    assert table.loc["shifted", "ratio"] == pytest.approx(math.exp(np.mean(shifted)))


def test_the_uses_table_groups_each_use_of_negative_information_by_its_verdict():
    rows = []
    verdicts = {("last_lap_error", "counter"): "hurts", ("last_lap_error", "ellipse"): "no difference",
                ("last_lap_error", "existence"): "hurts", ("last_lap_error", "weigh"): "helps",
                ("last_lap_gospa", "counter"): "helps", ("last_lap_gospa", "ellipse"): "helps",
                ("last_lap_gospa", "existence"): "helps", ("last_lap_gospa", "existence+weigh"): "helps"}
    for (metric, method), verdict in verdicts.items():
        rows.append({"metric": metric, "scenario": "clutter", "association": "unknown", "method": method,
                     "verdict": verdict})
    table = wh.uses_table(pd.DataFrame(rows)).set_index("quantity")
    assert table.loc["pose", "edit the map"] == "hurts (counter, existence); no difference (ellipse)"
    assert table.loc["pose", "weigh the particles"] == "helps"
    assert table.loc["pose", "both"] == ""  # not in the table
    assert table.loc["map", "edit the map"] == "helps (counter, ellipse, existence)"
    assert table.loc["map", "weigh the particles"] == "" and table.loc["map", "both"] == "helps"
    assert set(table["scenario"]) == {"clutter"} and set(table["association"]) == {"unknown"}


def test_a_frame_without_any_checked_scenario_gives_empty_tables_with_their_columns():
    head = _head({})
    head = head[head["scenario"] == "dropout"] if (head["scenario"] == "dropout").any() else head.iloc[:0]
    checks = wh.checks_table(head)
    assert checks.empty and {"outcome", "verdict", "holm_p"} <= set(checks.columns)
    table = wh.hypotheses_table(checks)
    assert table.empty and "held" in table.columns
