"""Sensitivity batches: each grid value is the same run as the variant run on its own."""

import math

import numpy as np
import pandas as pd
import pytest

from fastslam_lite.analysis.metrics import headline
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.study.sensitivity import (
    WEIGHT_PAIRS,
    miss_model_comparison,
    parameter_sweep,
    policy_grid,
    proposal_comparison,
    proposal_verdict,
    weight_term_comparison,
    weight_term_verdict,
)


@pytest.fixture(scope="module")
def sweep():
    return parameter_sweep(environments=("2",), seeds=2, particles=15, counter_thresholds=(0.5, 2.0),
                           ellipse_thresholds=(0.01, 0.5), ellipse_factors=(1.5, 3.0))


def test_grid_labels_are_distinct_and_cover_the_ablations():
    grid = policy_grid()
    labels = [g[0] for g in grid]
    assert len(set(labels)) == len(labels)
    params = {g[3] for g in grid}
    assert params == {"reference", "counter_threshold", "ellipse_threshold", "ellipse_factor", "ablation"}
    inflate_only = next(g for g in grid if g[0] == "ellipse-inflate-only")[1]
    prune_only = next(g for g in grid if g[0] == "ellipse-prune-only")[1]
    assert inflate_only.threshold == math.inf and prune_only.inflate is False and prune_only.factor == 2.0


def test_grid_value_equals_the_same_variant_run_alone(sweep):
    # ellipse threshold 0.5 with factor 2 is the thesis's method 2: same numbers as the plain variant.
    alone = headline(run_configuration(ExperimentConfig(environment="2", seeds=2, particles=15,
                                                        variants=("original", "ellipse"))))
    grid = sweep[sweep["variant"] == "ellipse t=0.5"].sort_values("seed")
    ref = alone[alone["variant"] == "ellipse"].sort_values("seed")
    np.testing.assert_array_equal(grid["last_lap_error"].to_numpy(), ref["last_lap_error"].to_numpy())
    orig = alone[alone["variant"] == "original"].sort_values("seed")["last_lap_error"].to_numpy()
    np.testing.assert_allclose(grid["normalised"].to_numpy(), ref["last_lap_error"].to_numpy() / orig, rtol=1e-12)


def test_reference_normalises_to_one_and_workers_do_not_change_results(sweep):
    assert np.all(sweep.loc[sweep["variant"] == "original", "normalised"] == 1.0)
    two = parameter_sweep(environments=("2",), seeds=2, particles=15, counter_thresholds=(0.5, 2.0),
                          ellipse_thresholds=(0.01, 0.5), ellipse_factors=(1.5, 3.0), workers=2)
    pd.testing.assert_frame_equal(sweep, two)


def test_harsher_thresholds_prune_more(sweep):
    pruned = sweep.groupby("variant")["pruned"].sum()
    assert pruned["counter t=2"] >= pruned["counter t=0.5"]
    assert pruned["ellipse t=0.01"] >= pruned["ellipse t=0.5"]
    assert pruned["ellipse-inflate-only"] == 0


def test_miss_models_are_normalised_within_their_own_model():
    m = miss_model_comparison(environments=("1",), miss_rates=(0.5,), seeds=1, particles=10)
    assert set(m["miss_model"]) == {"per-pass", "per-observation"}
    assert np.all(m.loc[m["variant"] == "original", "normalised"] == 1.0)


def test_the_weight_term_comparison_pairs_each_weighed_run_with_its_twin():
    frame = weight_term_comparison(environments=("1", "3"), landmarks=25, miss_rates=(0.25,), seeds=2, particles=12)
    # The twins are the runs of the same configuration without the weighed variants.
    alone = headline(run_configuration(ExperimentConfig(environment="3", landmarks=25, miss_rate=0.25, seeds=2,
                                                        particles=12, variants=("original", "existence"))))
    for twin in ("original", "existence"):
        got = frame[(frame["environment"] == "3") & (frame["variant"] == twin)].sort_values("seed")
        want = alone[alone["variant"] == twin].sort_values("seed")
        np.testing.assert_array_equal(got["last_lap_error"].to_numpy(), want["last_lap_error"].to_numpy())
    keys = ["environment", "miss_rate", "seed"]
    for method, twin in WEIGHT_PAIRS:
        m = frame[frame["variant"] == method].merge(frame[frame["variant"] == twin], on=keys, suffixes=("", "_twin"))
        assert len(m) == 4 and (m["twin"] == twin).all()
        np.testing.assert_allclose(m["ratio"], m["last_lap_error"] / m["last_lap_error_twin"], rtol=1e-12)
    assert frame.loc[frame["variant"].isin(["original", "existence"]), "ratio"].isna().all()
    verdict = weight_term_verdict(frame)
    assert list(verdict["method"]) == ["weigh", "existence+weigh"] and (verdict["n"] == 2).all()
    for method, row in verdict.set_index("method").iterrows():
        sub = frame[frame["variant"] == method]
        per_env = np.log(sub["ratio"]).groupby(sub["environment"]).mean()
        assert row["ratio"] == pytest.approx(math.exp(per_env.mean()), rel=1e-12)
        assert row["ratio_low"] <= row["ratio"] <= row["ratio_high"]


def test_the_proposal_comparison_divides_by_the_same_proposals_original():
    frame = proposal_comparison(environments=("1", "3"), landmarks=25, miss_rates=(0.25,), seeds=2, particles=12)
    # Each proposal's runs are those of the configuration run on its own with that proposal.
    for proposal in ("fastslam1", "fastslam2"):
        alone = headline(run_configuration(ExperimentConfig(environment="3", landmarks=25, miss_rate=0.25, seeds=2,
                                                            particles=12, variants=("original", "counter", "ellipse"),
                                                            proposal=proposal, confirm_hits=1)))
        got = frame[(frame["environment"] == "3") & (frame["proposal"] == proposal)].sort_values(["variant", "seed"])
        want = alone.sort_values(["variant", "seed"])
        np.testing.assert_array_equal(got["last_lap_error"].to_numpy(), want["last_lap_error"].to_numpy())
    keys = ["environment", "miss_rate", "seed", "proposal"]
    base = frame[frame["variant"] == "original"]
    m = frame.merge(base, on=keys, suffixes=("", "_original"))
    np.testing.assert_allclose(m["ratio"], m["last_lap_error"] / m["last_lap_error_original"], rtol=1e-12)
    # The two proposals are different filters: their errors differ.
    one, two = (frame[frame["proposal"] == p].sort_values(["environment", "variant", "seed"]) for p in
                ("fastslam1", "fastslam2"))
    assert not np.array_equal(one["last_lap_error"].to_numpy(), two["last_lap_error"].to_numpy())
    verdict = proposal_verdict(frame)
    assert list(zip(verdict["proposal"], verdict["method"])) == [
        ("fastslam1", "counter"), ("fastslam1", "ellipse"), ("fastslam2", "counter"), ("fastslam2", "ellipse")]
    for _, row in verdict.iterrows():
        sub = frame[(frame["proposal"] == row["proposal"]) & (frame["variant"] == row["method"])]
        per_env = np.log(sub["ratio"]).groupby(sub["environment"]).mean()
        assert row["n"] == 2 and row["ratio"] == pytest.approx(math.exp(per_env.mean()), rel=1e-12)
        assert row["ratio_low"] <= row["ratio"] <= row["ratio_high"]
