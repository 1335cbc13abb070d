"""The costly evaluation records every k steps: the filter's own records unchanged, the evaluation
records those of every step where evaluated (each k-th step and each lap's last), NaN between."""

import numpy as np
import pandas as pd
import pytest

from fastslam_lite.analysis.metrics import headline
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.slam.filter import evaluation_steps

EVALUATION = ["spurious", "missing", "gospa", "gospa_localisation", "gospa_false", "gospa_missed", "nees"]


def test_evaluation_steps_are_every_kth_and_each_laps_last():
    lap = np.array([1, 1, 1, 1, 1, 2, 2, 2, 3, 3, 3, 3])
    got = evaluation_steps(lap, 3)
    evaluated = np.flatnonzero(got >= 0)
    assert evaluated.tolist() == [2, 4, 5, 7, 8, 11]          # 3rd, 6th, 9th, 12th and the laps' last
    assert got[evaluated].tolist() == list(range(6))
    assert (evaluation_steps(lap, 1) == np.arange(12)).all()


@pytest.mark.parametrize("association", ["known", "unknown"])
def test_every_kth_step_gives_the_same_numbers_where_evaluated(association):
    base = dict(environment="3", landmarks=25, miss_rate=0.5, seeds=2, particles=20, association=association,
                variants=("original", "counter"), clutter_rate=0.3)
    every = run_configuration(ExperimentConfig(**base))
    sparse = run_configuration(ExperimentConfig(**base, evaluate_every=5))
    kept = [c for c in every.columns if c not in EVALUATION + ["evaluate_every"]]
    pd.testing.assert_frame_equal(sparse[kept], every[kept], check_exact=True)   # the filter is untouched
    at = sparse["nees"].notna() | sparse["gospa"].notna()
    last = sparse.groupby(["variant", "seed", "lap"])["step"].transform("max") == sparse["step"]
    assert at[last].all() and (~at).sum() > 0.7 * len(sparse)
    for name in EVALUATION:
        a, b = every[name].to_numpy(dtype=float)[at.to_numpy()], sparse[name].to_numpy(dtype=float)[at.to_numpy()]
        assert np.array_equal(a, b, equal_nan=True), name
        assert sparse.loc[~at, name].isna().all(), name
    # The final map's counts, which the headline reads, are the same.
    cols = ["spurious", "missing"]
    assert np.array_equal(headline(sparse)[cols].to_numpy(), headline(every)[cols].to_numpy())
