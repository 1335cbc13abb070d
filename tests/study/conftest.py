"""Tiny run sets with their reports, swept once for every test that only reads them: the thesis's
(2 configurations: environments 1 and 2, 25 landmarks, p = 0.5, 2 seeds, 6 particles, 2 laps; 2
workers) and the dynamic study's (2 layouts x 1 scenario x 2 proposals through the command line).

Once per test run, not once per pytest-xdist process: the first process that needs a set sweeps it
into the run's shared temporary folder while holding a lock, and the other processes wait for the
lock and read the same folder (a sweep takes 30-45 s; the tests only read these sets, and a resume
of a finished set writes nothing)."""

import contextlib
import fcntl
import io
import json
import os
import pickle
import shutil

import pytest

from fastslam_lite.study import runsets, sweep

NAME = "tiny"
GRID = {"environments": ["1", "2"], "landmarks": [25], "miss_rates": [0.5]}
SETTINGS = {"seeds": 2, "particles": 6, "overrides": {"laps": 2}}


@contextlib.contextmanager
def _built_once(tmp_path_factory, name):
    """Yield ``(folder, done)`` under a lock held across the test processes of this run: ``folder`` is
    where the set lives, ``done`` the file its builder writes last (present: built already)."""
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # xdist: the run's own folder
    folder, done = shared / name, shared / f"{name}.done"
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not done.exists() and folder.exists():
                shutil.rmtree(folder)  # a builder that failed half way
            yield folder, done
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def tiny_sweep(tmp_path_factory):
    with _built_once(tmp_path_factory, "tiny-sweep") as (root, done):
        root.mkdir(exist_ok=True)
        plan = runsets.make_plan(name=NAME, root=root, **SETTINGS, grid=GRID)
        if done.exists():
            summary = pickle.loads(done.read_bytes())
        else:
            summary = sweep.run_sweep(plan, workers=2, progress=False, log=lambda *a: None)
            if summary.exit_code == 0:
                done.write_bytes(pickle.dumps(summary))
    assert summary.exit_code == 0, summary.failed
    return root, plan, summary


#: The dynamic study's tiny sweep, as typed on the command line (ROOT replaced by the fixture's folder).
DYNAMIC_ARGS = ["sweep", "--study", "dynamic", "--root", "ROOT", "--environments", "1,2", "--landmarks", "25",
                "--scenarios", "vanish", "--seeds", "2", "--particles", "8", "--workers", "2"]


@pytest.fixture(scope="session")
def tiny_dynamic_sweep(tmp_path_factory):
    """``sweep --study dynamic`` on 2 layouts x the vanish scenario x both proposals; returns (root, args,
    exit code, stdout)."""
    from fastslam_lite import cli

    with _built_once(tmp_path_factory, "tiny-dynamic") as (folder, done):
        root = folder / "root"
        args = [str(root) if a == "ROOT" else a for a in DYNAMIC_ARGS]
        if done.exists():
            code, out = json.loads(done.read_text())
        else:
            folder.mkdir()
            stdout = io.StringIO()
            with contextlib.redirect_stdout(stdout):
                code = cli.main(args)
            out = stdout.getvalue()
            done.write_text(json.dumps([code, out]))
    return root, args, code, out
