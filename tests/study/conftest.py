"""A tiny run set with its reports, swept once for every test of the sweep and its pages that only
reads it (2 configurations: environments 1 and 2, 25 landmarks, p = 0.5, 2 seeds, 6 particles, 2
laps; 2 workers)."""

import pytest

from fastslam_lite.study import runsets, sweep

NAME = "tiny"
GRID = {"environments": ["1", "2"], "landmarks": [25], "miss_rates": [0.5]}
SETTINGS = {"seeds": 2, "particles": 6, "overrides": {"laps": 2}}


@pytest.fixture(scope="session")
def tiny_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    plan = runsets.make_plan(name=NAME, root=root, **SETTINGS, grid=GRID)
    summary = sweep.run_sweep(plan, workers=2, progress=False, log=lambda *a: None)
    assert summary.exit_code == 0, summary.failed
    return root, plan, summary
