"""The real-robot study's answer (fastslam_lite.analysis.real.study_answer and its reader's forms) on
synthetic run metrics whose effects are known: a method at twice original's error must hurt, one at
half must help, one with symmetric noise only must be called neither; MRCLAM's robots and Victoria
Park's seeds are the units of their own blocks, and every verdict is the studies' one rule."""

import numpy as np
import pandas as pd
import pytest

from fastslam_lite.analysis import real, verdicts

ROBOTS = [f"mrclam-{r}" for r in range(1, 6)]
SEEDS = range(10)
#: method -> the factor on original's error (None: 5 % up on even seeds, down on odd ones, so that its
#: geometric mean is exactly 1).
EFFECTS = {"counter": 2.0, "weigh": 0.5, "existence": None}


def _metrics(recordings, rng, associations=("known", "unknown")):
    rows = []
    for rec in recordings:
        level = rng.lognormal(0.0, 0.5)  # the recordings differ a lot: the clusters
        for mode in associations:
            for s in SEEDS:
                base = level * rng.lognormal(0.0, 0.3)
                rows.append({"environment": rec, "association": mode, "seed": s, "variant": "original",
                             "position_rmse": base, "position_mean": 0.8 * base, "map_rmse_aligned": 0.3 * base})
                for method, factor in EFFECTS.items():
                    x = base * (factor * rng.lognormal(0.0, 0.02) if factor is not None else np.exp(0.05 * (-1) ** s))
                    rows.append({"environment": rec, "association": mode, "seed": s, "variant": method,
                                 "position_rmse": x, "position_mean": 0.8 * x, "map_rmse_aligned": 0.3 * x})
        for s in SEEDS:  # the bound, which the answer must leave out
            rows.append({"environment": rec, "association": "none", "seed": s, "variant": "dead-reckoning",
                         "position_rmse": 50.0, "position_mean": 40.0, "map_rmse_aligned": np.nan})
    df = pd.DataFrame(rows)
    vp = df["environment"] == "victoria-park"
    df.loc[vp, ["position_rmse", "map_rmse_aligned"]] = np.nan  # no Vicon, no landmark truth
    return df


@pytest.fixture(scope="module")
def answer():
    rng = np.random.default_rng(7)
    metrics = pd.concat([_metrics(ROBOTS, rng), _metrics(["victoria-park"], rng, associations=("unknown",))],
                        ignore_index=True)
    return metrics, real.study_answer(metrics, list(EFFECTS), n_resamples=999)


def test_known_effects_get_their_verdicts_in_every_block(answer):
    _, a = answer
    expected = {"counter": {"hurts"}, "weigh": {"helps"}, "existence": {"equivalent", "inconclusive"}}
    blocks = {("MRCLAM-6", "known"), ("MRCLAM-6", "unknown"), ("Victoria Park", "unknown")}
    assert set(zip(a["recordings"], a["association"])) == blocks
    for _, row in a.iterrows():
        assert row["verdict"] in expected[row["method"]], row.to_dict()
        assert row["ratio_low"] <= row["ratio"] <= row["ratio_high"]
        assert row["gm_ci_low"] <= row["gm_ratio"] <= row["gm_ci_high"]  # the bootstrap, beside it
    assert verdicts.contradictions(a).empty
    assert set(a.loc[a["recordings"] == "MRCLAM-6", "metric"]) == {"position_rmse", "map_rmse_aligned"}
    assert set(a.loc[a["recordings"] == "Victoria Park", "metric"]) == {"position_mean"}


def test_victoria_park_is_a_comparison_over_its_seeds(answer):
    """With each seed its own unit, the point estimate is the geometric mean of the seeds' ratios."""
    metrics, a = answer
    vp = metrics[metrics["environment"] == "victoria-park"].set_index(["seed", "variant"])["position_mean"].unstack()
    for method in EFFECTS:
        row = a[(a["recordings"] == "Victoria Park") & (a["method"] == method)].iloc[0]
        assert row["ratio"] == pytest.approx(np.exp(np.mean(np.log(vp[method] / vp["original"]))), rel=1e-12)
        assert row["n"] == len(SEEDS)


def test_mrclam_robots_are_the_units(answer):
    """Two-stage pairing: per robot the ratio of seed means, their geometric mean over robots."""
    metrics, a = answer
    part = metrics[(metrics["environment"].isin(ROBOTS)) & (metrics["association"] == "known")]
    means = part.groupby(["environment", "variant"])["position_rmse"].mean().unstack()
    row = a[(a["recordings"] == "MRCLAM-6") & (a["association"] == "known") & (a["method"] == "counter")
            & (a["metric"] == "position_rmse")].iloc[0]
    assert row["n"] == len(ROBOTS)
    assert row["ratio"] == pytest.approx(np.exp(np.mean(np.log(means["counter"] / means["original"]))), rel=1e-12)


def test_the_wide_table_and_the_sentences_say_what_the_rows_say(answer):
    _, a = answer
    wide = real.answer_wide(a)
    assert len(wide) == len(a.drop_duplicates(["recordings", "association", "method"]))
    pose, gps, mapped = (real.ANSWER_METRICS[m][0] for m in ("position_rmse", "position_mean", "map_rmse_aligned"))
    for _, row in a.iterrows():
        cell = wide[(wide["recordings"] == row["recordings"]) & (wide["association"] == row["association"])
                    & (wide["method"] == row["method"])][real.ANSWER_METRICS[row["metric"]][0]].iloc[0]
        assert float(cell.split()[0]) == pytest.approx(row["ratio"], abs=5e-4)
        assert float(cell.split()[1].strip("[,")) == pytest.approx(row["ratio_low"], abs=5e-4)
        assert cell.endswith(row["verdict"])
    vp = wide[wide["recordings"] == "Victoria Park"]
    assert (vp[pose] == "").all() and (vp[mapped] == "").all() and (vp[gps] != "").all()
    sentences = real.answer_sentences(a)
    assert len(sentences) == 3
    for s in sentences:
        hurts = s.split("hurts: ")[1]
        assert hurts.startswith("`counter`") and "helps: `weigh`" in s and "`existence`" not in s


def test_an_empty_set_gives_an_empty_answer():
    assert real.study_answer(pd.DataFrame(columns=["environment", "association", "seed", "variant",
                                                   "position_rmse", "position_mean", "map_rmse_aligned"]),
                             list(EFFECTS)).empty
