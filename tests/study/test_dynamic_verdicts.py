"""The dynamic study's table helpers against plain per-row computations on a synthetic headline."""

import itertools

import numpy as np
import pandas as pd
import pytest

from fastslam_lite.study import dynamic_verdicts

SCENARIOS = ["static", "vanish", "clutter"]
REFS = ["true-map", "unchanged", "dead-reckoning"]


def _headline(seed=0, proposals=("fastslam1", "fastslam2")):
    rng = np.random.default_rng(seed)
    rows = []
    for proposal, scenario, env, s in itertools.product(proposals, SCENARIOS, "123", range(3)):
        for variant, association in [("original", "known"), ("original", "unknown"), ("counter", "known"),
                                     ("counter", "unknown")] + [(r, "known") for r in REFS]:
            rows.append({"proposal": proposal, "scenario": scenario, "environment": env, "seed": s,
                         "variant": variant, "association": association,
                         "last_lap_error": rng.uniform(0.2, 3.0), "association_accuracy": rng.uniform(0.5, 1.0)})
    # Shuffled, so that nothing relies on the order the runs come in.
    return pd.DataFrame(rows).sample(frac=1.0, random_state=seed).reset_index(drop=True)


def _mean(frame, **keys):
    mask = np.ones(len(frame), dtype=bool)
    for k, v in keys.items():
        mask &= frame[k].to_numpy() == v
    return frame.loc[mask, "last_lap_error"].mean()


def test_run_labels_name_references_alone_and_methods_with_their_association():
    head = _headline()
    labels = dynamic_verdicts.run_labels(head)
    for (variant, association), label in zip(head[["variant", "association"]].itertuples(index=False), labels):
        assert label == (variant if variant in REFS else f"{variant}/{association}")


def test_references_table_is_the_per_scenario_mean_of_each_run():
    head = dynamic_verdicts.split_proposals(_headline())["fastslam1"]
    order = ["clutter", "static"]  # a subset, in an order of its own
    table = dynamic_verdicts.references_table(head, order)
    assert list(table["scenario"]) == order
    t = table.set_index("scenario")
    assert list(t.columns) == ["true-map", "unchanged", "original/known", "original/unknown", "dead-reckoning",
                               "change costs (original/known ÷ unchanged)"]
    for scenario in order:
        for run in REFS:
            assert t.at[scenario, run] == pytest.approx(_mean(head, scenario=scenario, variant=run))
        for association in ("known", "unknown"):
            assert t.at[scenario, f"original/{association}"] == pytest.approx(
                _mean(head, scenario=scenario, variant="original", association=association))
        assert t.at[scenario, "change costs (original/known ÷ unchanged)"] == pytest.approx(
            t.at[scenario, "original/known"] / t.at[scenario, "unchanged"])


def test_filters_table_sets_each_proposal_beside_dead_reckoning():
    full = _headline()
    table = dynamic_verdicts.filters_table(dynamic_verdicts.split_proposals(full), SCENARIOS)
    assert list(table.columns) == ["scenario", "proposal", "dead-reckoning", "original/known", "original/unknown",
                                   "accuracy original/unknown"]
    assert list(zip(table["scenario"], table["proposal"])) == list(itertools.product(SCENARIOS,
                                                                                     ["fastslam1", "fastslam2"]))
    for row in table.itertuples(index=False):
        scenario, proposal = row[0], row[1]
        assert row[2] == pytest.approx(_mean(full, proposal=proposal, scenario=scenario, variant="dead-reckoning"))
        assert row[3] == pytest.approx(_mean(full, proposal=proposal, scenario=scenario, variant="original",
                                             association="known"))
        unknown = full[(full["proposal"] == proposal) & (full["scenario"] == scenario)
                       & (full["variant"] == "original") & (full["association"] == "unknown")]
        assert row[4] == pytest.approx(unknown["last_lap_error"].mean())
        assert row[5] == pytest.approx(unknown["association_accuracy"].mean())


def test_a_fastslam1_set_without_the_proposal_column_is_one_proposal():
    head = _headline(proposals=("fastslam1",)).drop(columns="proposal")
    split = dynamic_verdicts.split_proposals(head)
    assert list(split) == ["fastslam1"] and split["fastslam1"] is head
    table = dynamic_verdicts.filters_table(split, SCENARIOS)
    assert set(table["proposal"]) == {"fastslam1"} and len(table) == len(SCENARIOS)


def test_verdict_changes_marks_exactly_the_rows_whose_verdict_differs():
    keys = dict(metric=["m"] * 3, scenario=["static", "vanish", "clutter"], association=["known"] * 3,
                method=["counter"] * 3)
    first = pd.DataFrame({**keys, "ratio": [1.0, 0.9, 1.2], "verdict": ["equivalent", "helps", "hurts"]})
    second = pd.DataFrame({**keys, "ratio": [1.01, 1.0, 1.3], "verdict": ["equivalent", "inconclusive", "hurts"]})
    out = dynamic_verdicts.verdict_changes(first, second).set_index("scenario")
    assert out["changed"].to_dict() == {"static": False, "vanish": True, "clutter": False}
    assert out["ratio_fastslam2"].to_dict() == {"static": 1.01, "vanish": 1.0, "clutter": 1.3}
    assert out["verdict_fastslam1"].to_dict() == {"static": "equivalent", "vanish": "helps", "clutter": "hurts"}
