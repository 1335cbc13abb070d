"""The sweep on other executors and through failures: one worker, a Dask local cluster, a failing
notebook, a kernel that fails to start, a real SIGKILL half way, reused against fresh kernels; each
ends with the data of the tiny run set (``conftest.tiny_sweep``) computed once per test run."""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import pandas as pd
import pytest

from fastslam_lite import cli
from fastslam_lite.experiment import records
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.study import executors, notebooks, runsets, spec, sweep, thesis

from conftest import NAME  # noqa: E402  (the shared tiny run set's)
from sweep_shared import CLI_ARGS, FASTSLAM, IDS, _assert_same_data, _files, _frames, _plan  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tiny_sweep):
    return tiny_sweep


@pytest.mark.slow
def test_one_worker_gives_the_same_data(tiny, tmp_path):
    root, _, _ = tiny
    summary = sweep.run_sweep(_plan(tmp_path), workers=1, reports=False, progress=False, log=lambda *a: None)
    assert summary.done == 2
    _assert_same_data(_frames(tmp_path), _frames(root))


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_data(tiny, tmp_path):
    root, _, _ = tiny
    summary = sweep.run_sweep(_plan(tmp_path), workers=2, scheduler="local", reports=False, progress=False,
                              log=lambda *a: None)
    assert summary.done == 2 and not summary.failed
    _assert_same_data(_frames(tmp_path), _frames(root))
    for cid in IDS:
        a = records.read_metadata(tmp_path / "data" / "runs" / NAME / f"{cid}.parquet")
        b = records.read_metadata(root / "data" / "runs" / NAME / f"{cid}.parquet")
        assert a["config"] == b["config"] and a["code_hash"] == b["code_hash"]


@pytest.mark.slow
def test_a_failing_notebook_is_kept_and_the_rest_completes(tiny, tmp_path, capsys):
    """A cell that raises for one configuration (after validation) fails that one only."""
    nb = nbformat.read(thesis.THESIS.notebook, as_version=4)
    at = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    nb.cells.insert(at + 1, nbformat.v4.new_code_cell(
        'if environment == "2":\n    raise RuntimeError("forced failure for the test")'))
    broken = tmp_path / "broken.ipynb"
    nbformat.write(nb, broken)
    root = tmp_path / "root"
    args = ["sweep", "--root", str(root), "--name", NAME, *CLI_ARGS, "--workers", "2", "--no-reports"]
    rc = cli.main([*args, "--notebook", str(broken)])
    captured = capsys.readouterr()
    assert rc == 1
    assert "1 done, 0 skipped, 1 failed" in captured.out
    assert "e2-l25-p0.5" in captured.err and "forced failure for the test" in captured.err
    runs, reports = root / "data" / "runs" / NAME, root / "reports" / NAME / "runs"
    assert (runs / "e1-l25-p0.5.parquet").is_file() and not (runs / "e2-l25-p0.5.parquet").exists()
    kept = nbformat.read(reports / "e2-l25-p0.5.ipynb", as_version=4)
    errors = [o for c in kept.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert errors and errors[0]["evalue"] == "forced failure for the test"
    assert "forced failure" in json.loads((runs / "e2-l25-p0.5.failed.json").read_text())["error"]
    assert cli.main(["status", "--root", str(root), "--name", NAME]) == 0
    assert "1 done, 0 missing, 1 failed, 0 stale" in capsys.readouterr().out
    # Fixed (the real notebook), the same command computes only the failed configuration.
    assert cli.main(args) == 0
    assert "1 done, 1 skipped, 0 failed" in capsys.readouterr().out
    assert not (runs / "e2-l25-p0.5.failed.json").exists()
    _assert_same_data(_frames(root), _frames(tiny[0]))


def _fake_notebook_run(failures):
    """A stand-in for papermill: raise like a kernel that does not start ``failures`` times,
    then run the configuration in-process and write what the notebook would."""
    calls = []

    def fake(input_path, output_path, parameters, cwd):
        calls.append(parameters["environment"])
        if len(calls) <= failures:
            raise RuntimeError("Kernel didn't respond in 120 seconds")
        df = run_configuration(ExperimentConfig.from_parameters({k: v for k, v in parameters.items() if k != "out"}))
        records.write_parquet(df, parameters["out"])
        nbformat.write(nbformat.v4.new_notebook(), output_path)

    return fake, calls


@pytest.mark.parametrize("failures, done", [(1, 1), (2, 0)])
def test_kernel_start_failure_is_retried_once(tmp_path, monkeypatch, failures, done):
    fake, calls = _fake_notebook_run(failures)
    monkeypatch.setattr(notebooks.KernelSession, "execute", lambda self, *args: fake(*args))
    plan = _plan(tmp_path, environments=["1"])
    with cf.ThreadPoolExecutor(1) as ex:
        summary = sweep.run_sweep(plan, executor=ex, reports=False, progress=False, log=lambda *a: None)
    assert len(calls) == 2
    assert summary.done == done and summary.exit_code == (0 if done else 1)
    if not done:
        assert "Kernel didn't respond" in summary.failed["e1-l25-p0.5"] and "after 2 attempts" in summary.failed["e1-l25-p0.5"]
        assert runsets.configuration_state(plan, plan.configurations[0])[0] == "failed"


def _descendants(pid):
    """Every live descendant of ``pid``, from the parent ids in /proc/*/stat."""
    parent = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        parent[int(stat.parent.name)] = int(fields[1])
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkill_half_way_then_resume(tiny, tmp_path):
    """Kill the sweep process with SIGKILL once the first run file is in place; its workers and
    kernels go with it, no half file is left under a real name, and the rerun computes only what
    is missing and ends with the data of the uninterrupted sweep."""
    cmd = [FASTSLAM, "sweep", "--root", str(tmp_path), "--name", NAME, *CLI_ARGS, "--workers", "1", "--no-reports"]
    runs = tmp_path / "data" / "runs" / NAME
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not list(runs.glob("*.parquet")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no run file after 120 s"
            time.sleep(0.05)
        family = _descendants(proc.pid)
        assert family, "the sweep has no worker processes"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    # The workers die with the sweep (PR_SET_PDEATHSIG), their kernels when their parent is gone.
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in family) and time.monotonic() < deadline:
        time.sleep(0.2)
    orphans = [p for p in family if _alive(p)]
    for p in orphans:
        os.kill(p, signal.SIGKILL)
    assert not orphans, f"processes outlived the killed sweep: {orphans}"
    finished = sorted(p.stem for p in runs.glob("*.parquet"))
    assert 1 <= len(finished) <= 2
    for p in runs.glob("*.parquet"):
        records.read_metadata(p)  # every file under a real name is complete
    for p in (tmp_path / "reports").rglob("*.ipynb"):
        nbformat.read(p, as_version=4)
    mtimes = {p: p.stat().st_mtime_ns for p in runs.glob("*.parquet")}
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{2 - len(finished)} done, {len(finished)} skipped, 0 failed" in rerun.stdout
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert not [f for f in _files(tmp_path) if ".tmp" in f]
    _assert_same_data(_frames(tmp_path), _frames(tiny[0]))


@pytest.mark.slow
def test_reused_and_fresh_kernels_write_the_same_configuration(tiny, tmp_path):
    root, plan, _ = tiny
    c = plan.configurations[-1]  # the second of a worker's notebooks, if one worker ran both
    fresh = tmp_path / "fresh.parquet"
    task = executors.make_task(c.config_id, "", c.parameters, tmp_path)
    notebooks.execute_notebook(plan.study.notebook, tmp_path / "fresh.ipynb",
                               {**task["parameters"], spec.OUT_PARAMETER: str(fresh)}, tmp_path)
    pd.testing.assert_frame_equal(pd.read_parquet(fresh), _frames(root)[c.config_id], check_exact=True)
