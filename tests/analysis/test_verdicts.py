"""The one verdict rule: intervals that invert the Holm-corrected t-test, the ±5 % margin, and no
printed interval that contradicts its verdict in any committed table.

The rule's numbers are checked against scipy's t distribution and intervals computed here from the
definitions (not from the module's code), and against invariants over random families; the
committed tables under reports/ are scanned as they are.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as st

from fastslam_lite.analysis import verdicts
from fastslam_lite.analysis.inference import holm

REPOSITORY = Path(__file__).resolve().parents[2]


def _family(rng, m, n=12):
    """m rows of n log ratios each, effects from clearly better to clearly worse."""
    effects = rng.normal(0.0, 0.05, size=m)
    samples = [rng.normal(e, rng.uniform(0.01, 0.1), size=n) for e in effects]
    table = pd.DataFrame([verdicts.log_ratio_summary(s) for s in samples])
    return table, samples


def test_holm_factors_give_holms_adjusted_p():
    rng = np.random.default_rng(0)
    for m in (1, 2, 5, 30):
        p = rng.uniform(0, 0.2, size=m) ** 2
        p[rng.integers(0, m)] = np.nan if m > 2 else p[0]
        adjusted, factor = verdicts.holm_multipliers(p)
        np.testing.assert_allclose(adjusted, holm(p), equal_nan=True)
        ok = np.isfinite(p)
        np.testing.assert_allclose(factor[ok] * p[ok], adjusted[ok], rtol=1e-12)
        assert np.all(factor[ok] >= 1) and np.all(factor[ok] <= ok.sum() + 1e-12)


def test_a_single_row_gets_scipys_95_percent_t_interval():
    sample = np.random.default_rng(1).normal(0.03, 0.05, size=12)
    row = verdicts.decide(pd.DataFrame([verdicts.log_ratio_summary(sample)])).iloc[0]
    low, high = st.t.interval(0.95, sample.size - 1, loc=sample.mean(), scale=st.sem(sample))
    np.testing.assert_allclose([row.ratio_low, row.ratio_high], np.exp([low, high]), rtol=1e-12)
    assert row.ci_level == pytest.approx(0.95) and row.holm_p == pytest.approx(st.ttest_1samp(sample, 0).pvalue)


def test_the_first_ranked_row_gets_bonferronis_level():
    rng = np.random.default_rng(2)
    samples = [rng.normal(0.1, 0.05, size=10), rng.normal(0.0, 0.05, size=10), rng.normal(0.02, 0.05, size=10)]
    table = verdicts.decide(pd.DataFrame([verdicts.log_ratio_summary(s) for s in samples]))
    first = int(np.argmin(table["log_t_p"]))
    s = samples[first]
    low, high = st.t.interval(1 - 0.05 / 3, s.size - 1, loc=s.mean(), scale=st.sem(s))
    np.testing.assert_allclose([table.ratio_low[first], table.ratio_high[first]], np.exp([low, high]), rtol=1e-10)


@pytest.mark.parametrize("seed", range(20))
def test_interval_excludes_one_exactly_when_holm_rejects(seed):
    table, _ = _family(np.random.default_rng(100 + seed), m=int(np.random.default_rng(seed).integers(1, 40)))
    out = verdicts.decide(table)
    excludes = (out["ratio_low"] > 1) | (out["ratio_high"] < 1)
    np.testing.assert_array_equal(excludes.to_numpy(), (out["holm_p"] < 0.05).to_numpy())
    inside = (out["ratio_low"] > 1 / 1.05) & (out["ratio_high"] < 1.05)
    np.testing.assert_array_equal(inside.to_numpy(), (out["equivalence_p"] < 0.05).to_numpy())
    assert verdicts.contradictions(out).empty
    assert np.all((out["ci_level"] >= 0.95 - 1e-12) & (out["ci_level"] < 1))


def test_verdicts_read_the_interval_with_the_margin():
    cases = {(0.997, 0.999): "equivalent", (0.94, 0.99): "helps", (0.90, 0.94): "helps", (1.01, 1.06): "hurts",
             (0.97, 1.03): "equivalent", (0.96, 1.06): "inconclusive", (1 / 1.05, 1.0): "inconclusive"}
    for (low, high), verdict in cases.items():
        assert verdicts.classify(low, high) == verdict, (low, high)


def test_identical_units_decide_by_their_one_ratio():
    table = pd.DataFrame([verdicts.log_ratio_summary(np.zeros(12)), verdicts.log_ratio_summary(np.full(12, 0.2)),
                          verdicts.log_ratio_summary(np.random.default_rng(3).normal(0.01, 0.2, size=12))])
    out = verdicts.decide(table)
    assert list(out["verdict"][:2]) == ["equivalent", "hurts"]
    assert np.isnan(out["p_verdict"][0]) and out["ratio_low"][1] == out["ratio_high"][1] == pytest.approx(np.exp(0.2))
    # The rows without a t-test are not counted in the third row's Holm family.
    assert out["holm_p"][2] == pytest.approx(out["log_t_p"][2])


def test_families_are_corrected_apart():
    rng = np.random.default_rng(4)
    table, _ = _family(rng, m=6)
    table["metric"] = ["a"] * 3 + ["b"] * 3
    out = verdicts.decide(table, family="metric")
    for name in ("a", "b"):
        part = out["metric"] == name
        np.testing.assert_allclose(out.loc[part, "holm_p"], holm(out.loc[part, "log_t_p"]))


def test_contradictions_are_found():
    table, _ = _family(np.random.default_rng(5), m=4)
    out = verdicts.decide(table)
    bad = out.copy()
    bad.loc[0, "verdict"] = "equivalent" if out.loc[0, "verdict"] != "equivalent" else "hurts"
    assert list(verdicts.contradictions(bad).index) == [0]


def test_verdict_phrase_states_interval_level_and_p():
    table, _ = _family(np.random.default_rng(6), m=3)
    row = verdicts.decide(table).iloc[0]
    text = verdicts.verdict_phrase(row)
    assert text.startswith(f"{row.verdict}: ratio {row.ratio:.3f} [{row.ratio_low:.3f}, {row.ratio_high:.3f}]")
    assert verdicts.format_level(row.ci_level) in text
    assert verdicts.format_level(0.95) == "95 %" and verdicts.format_level(1 - 0.05 / 30) == "99.8 %"
    assert verdicts.format_level(0.9999) == "99.99 %"


# --------------------------------------------------------------------------- the committed tables

#: Every committed table that carries verdicts, and its CSV.
VERDICT_TABLES = sorted(p for p in (REPOSITORY / "reports").glob("*/tables/*.csv")
                        if {"verdict", "ratio_low", "ratio_high"} <= set(pd.read_csv(p, nrows=0).columns))


def test_the_committed_verdict_tables_are_there():
    names = {p.relative_to(REPOSITORY / "reports").as_posix() for p in VERDICT_TABLES}
    assert {"thesis/tables/table1.csv", "thesis/tables/table1_by_miss_rate_layouts.csv",
            "dynamic/tables/when_it_helps.csv"} <= names, (
        "the committed tables under reports/ predate the verdict rule: regenerate them with `make reproduce` and "
        "`make reproduce-dynamic`")


@pytest.mark.parametrize("path", VERDICT_TABLES, ids=lambda p: p.relative_to(REPOSITORY / "reports").as_posix())
def test_no_committed_interval_contradicts_its_verdict(path):
    table = pd.read_csv(path)
    assert set(table["verdict"]) <= set(verdicts.VERDICTS)
    assert verdicts.contradictions(table).empty
    # The Markdown beside the CSV prints the same intervals and verdicts, and reads the same within
    # its 3 decimals.
    md = path.with_suffix(".md").read_text().splitlines()
    header = [h.strip() for h in md[0].strip("|").split("|")]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in md[2:]]
    assert len(rows) == len(table)
    for row, (_, r) in zip(rows, table.iterrows()):
        cell = dict(zip(header, row))
        assert cell["verdict"] == r["verdict"]
        assert cell["ratio [CI]"] == f"{r.ratio:.3f} [{r.ratio_low:.3f}, {r.ratio_high:.3f}]"


PHRASE = re.compile(r"(helps|hurts|equivalent|inconclusive): ratio (\d\.\d{3}) \[(\d\.\d{3}), (\d\.\d{3})\]")


def test_no_committed_phrase_contradicts_its_verdict():
    """The phrases of the dynamic study's answer table and of the thesis's claims read as their verdicts."""
    found = 0
    for path in (REPOSITORY / "reports").glob("*/tables/*.md"):
        for verdict, _, low, high in PHRASE.findall(path.read_text()):
            found += 1
            low, high = float(low), float(high)
            # Within the 3 printed decimals of the interval's ends.
            readings = {verdicts.classify(lo, hi) for lo in (low - 5e-4, low + 5e-4) for hi in (high - 5e-4, high + 5e-4)}
            assert verdict in readings, (path.name, verdict, low, high)
    assert found >= 60, f"{found} verdict phrases in the committed tables; regenerate them (make reproduce-all)"
