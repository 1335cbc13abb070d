"""Tests of fastslam_lite.analysis.metrics.headline against plain per-run computations."""

import numpy as np
import pandas as pd
import pytest

from fastslam_lite.analysis.metrics import RUN_KEYS, headline
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration


@pytest.fixture(scope="module")
def runs():
    """Two seeds of the four thesis variants with unknown association beside known (16 runs), misses
    from lap 2 on, so that runs prune and the association records are not trivial."""
    config = ExperimentConfig(environment="5", landmarks=25, miss_rate=0.5, seeds=2, particles=20,
                              association="both")
    return run_configuration(config)


def _interleaved(df, rng):
    """The same rows with the runs interleaved at random, each run's rows still in their order."""
    slots = rng.permutation(len(df))
    order = np.empty(len(df), dtype=int)
    for rows in df.groupby(RUN_KEYS, sort=False).indices.values():
        order[np.sort(slots[rows])] = rows
    return df.iloc[order].reset_index(drop=True)


def test_headline_does_not_depend_on_how_the_runs_rows_are_interleaved(runs):
    """Counts exactly, means to rounding (pandas' grouped sums may differ in the last bit)."""
    h = headline(runs).set_index(RUN_KEYS)
    mixed = _interleaved(runs, np.random.default_rng(4))
    assert not mixed["variant"].equals(runs["variant"])
    other = headline(mixed).set_index(RUN_KEYS).loc[h.index]
    pd.testing.assert_frame_equal(other, h, check_exact=False, rtol=1e-12, atol=0.0)


def test_headline_matches_a_plain_computation_per_run(runs):
    """Each run picked out by a mask on its keys, its metrics computed with numpy."""
    mixed = _interleaved(runs, np.random.default_rng(5))
    h = headline(mixed)
    assert len(h) == 16 and h["pruned"].sum() > 0
    # One row per run, in the order in which the runs first appear.
    assert h[RUN_KEYS].equals(mixed[RUN_KEYS].drop_duplicates().reset_index(drop=True))
    for row in h.itertuples(index=False):
        run = mixed[np.logical_and.reduce([mixed[k] == getattr(row, k) for k in RUN_KEYS])]
        last = run[run["lap"] == run["lap"].max()]
        assert row.last_lap_error == pytest.approx(np.mean(last["position_error"]), rel=1e-12)
        assert row.last_lap_rmse == pytest.approx(np.sqrt(np.mean(last["position_error"] ** 2)), rel=1e-12)
        assert row.run_error == pytest.approx(np.mean(run["position_error"]), rel=1e-12)
        assert row.map_size == run["map_size"].iloc[-1]
        assert row.pruned == run["pruned"].sum() and row.updates == run["updates"].sum()
        for lap in (1, 2, 3):
            assert getattr(row, f"pruned_lap{lap}") == run.loc[run["lap"] == lap, "pruned"].sum()
        lap1 = run[run["lap"] == 1]
        in_view = (lap1["observed"] - lap1["clutter"] + lap1["dropped"]).sum()
        assert row.steps_in_view_per_pass == pytest.approx(in_view / row.landmarks, rel=1e-12)
        assert row.association_accuracy == pytest.approx(
            run["associations_correct"].sum() / run["associations"].sum(), rel=1e-12)
        assert row.last_lap_nees == pytest.approx(np.nanmedian(last["nees"]), rel=1e-12, nan_ok=True)
        pruned = run["pruned"].to_numpy() > 0
        if pruned.any():
            assert row.first_prune_time == run["time"].to_numpy()[np.argmax(pruned)]
        else:
            assert np.isnan(row.first_prune_time)


def test_headline_reads_only_the_columns_it_declares(runs):
    """A run set is read with HEADLINE_COLUMNS only: the headline of those columns is the whole one."""
    from fastslam_lite.analysis.metrics import HEADLINE_COLUMNS

    assert set(HEADLINE_COLUMNS) <= set(runs.columns) and len(HEADLINE_COLUMNS) < len(runs.columns)
    pd.testing.assert_frame_equal(headline(runs[list(HEADLINE_COLUMNS)]), headline(runs), check_exact=True)
