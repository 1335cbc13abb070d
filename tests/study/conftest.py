"""Tiny run sets with their reports, swept once for every test that only reads them: the thesis's
(2 configurations: environments 1 and 2, 25 landmarks, p = 0.5, 2 seeds, 6 particles, 2 laps; 2
workers) and the dynamic study's (2 layouts x 2 scenarios through the command line)."""

import contextlib
import io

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


#: The dynamic study's tiny sweep, as typed on the command line (ROOT replaced by the fixture's folder).
DYNAMIC_ARGS = ["sweep", "--study", "dynamic", "--root", "ROOT", "--environments", "1,2", "--landmarks", "25",
                "--scenarios", "static,vanish", "--seeds", "2", "--particles", "8", "--workers", "2"]


@pytest.fixture(scope="session")
def tiny_dynamic_sweep(tmp_path_factory):
    """``sweep --study dynamic`` on 2 layouts x 2 scenarios; returns (root, args, exit code, stdout)."""
    from fastslam_lite import cli

    root = tmp_path_factory.mktemp("dynamic") / "root"
    args = [str(root) if a == "ROOT" else a for a in DYNAMIC_ARGS]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.main(args)
    return root, args, code, out.getvalue()
