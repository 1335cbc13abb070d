"""The sweep: layout, resume, refusals, failures, determinism across executors, and a real SIGKILL.

One tiny run set (2 configurations: environments 1 and 2, 25 landmarks, p = 0.5, 2 seeds,
6 particles, 2 laps) is computed once per module with 2 workers and the reports; the other tests
compare against it.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import pandas as pd
import pytest

from fastslam_lite import cli
from fastslam_lite.analysis import runfiles
from fastslam_lite.experiment import records
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.study import executors, notebooks, runsets, spec, sweep, thesis

from conftest import GRID, NAME, SETTINGS  # noqa: E402  (the shared tiny run set's)
CLI_ARGS = ["--seeds", "2", "--particles", "6", "--set", "laps=2", "--environments", "1,2", "--landmarks", "25",
            "--miss-rates", "0.5"]
IDS = ["e1-l25-p0.5", "e2-l25-p0.5"]
FASTSLAM = str(Path(sys.executable).with_name("fastslam-lite"))


def _plan(root, name=NAME, **grid):
    return runsets.make_plan(name=name, root=root, **SETTINGS, grid={**GRID, **grid})


def _frames(root, name=NAME):
    return {p.stem: pd.read_parquet(p) for p in sorted((Path(root) / "data" / "runs" / name).glob("*.parquet"))}


def _assert_same_data(a, b):
    assert sorted(a) == sorted(b) == IDS
    for key in a:
        pd.testing.assert_frame_equal(a[key], b[key], check_exact=True)


def _files(root):
    return sorted(str(p.relative_to(root)) for p in Path(root).rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def tiny(tiny_sweep):
    return tiny_sweep


def test_layout_and_summary(tiny):
    root, plan, summary = tiny
    assert (summary.done, summary.skipped, summary.failed, summary.exit_code) == (2, 0, {}, 0)
    assert set(summary.seconds) == {"sweep", "environments", "aggregate", "html", "total"}
    data, rep = root / "data" / "runs" / NAME, root / "reports" / NAME
    for cid in IDS:
        assert (data / f"{cid}.parquet").is_file()
        assert (rep / "runs" / f"{cid}.ipynb").is_file() and (rep / "runs" / f"{cid}.html").is_file()
    for name in ("summary.ipynb", "summary.html", "environments.ipynb", "environments.html",
                 "figures/figure4.png", "figures/figure4.svg", "figures/figure1_environments.png",
                 "tables/table1.csv", "tables/table1.md"):
        assert (rep / name).is_file(), name
    assert len(list((root / "data" / "environments").glob("*.csv"))) == 18
    assert json.loads((data / "sweep.json").read_text())["grid"] == GRID
    assert not [f for f in _files(root) if ".tmp" in f], "temporary files left behind"
    # The executed notebook ran the configuration the sweep asked for, and says so.
    meta = records.read_metadata(data / "e2-l25-p0.5.parquet")
    assert meta["config"]["environment"] == "2" and meta["config"]["seeds"] == 2 and meta["config"]["first_seed"] == 0
    assert meta["config"]["particles"] == 6 and meta["config"]["laps"] == 2
    nb = nbformat.read(rep / "runs" / "e2-l25-p0.5.ipynb", as_version=4)
    assert any("injected-parameters" in c.metadata.get("tags", []) for c in nb.cells)


def test_resume_skips_finished_work(tiny, capsys):
    root, plan, _ = tiny
    watched = [p for p in _files(root) if p.endswith(".parquet") or "/runs/" in p]
    before = {p: os.stat(root / p).st_mtime_ns for p in watched}
    rc = cli.main(["sweep", "--root", str(root), "--name", NAME, *CLI_ARGS, "--workers", "2", "--no-reports"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "2 configurations: 0 done, 2 skipped, 0 failed" in out
    assert {p: os.stat(root / p).st_mtime_ns for p in watched} == before


def test_status_lists_each_state(tiny, tmp_path, capsys):
    root, _, _ = tiny
    assert cli.main(["status", "--root", str(root), "--name", NAME]) == 0
    out = capsys.readouterr().out
    assert "2 done, 0 missing, 0 failed, 0 stale" in out
    # A copy of the set with one stale file (other code version) and one failure record.
    shutil.copytree(root / "data", tmp_path / "data")
    runs = tmp_path / "data" / "runs" / NAME
    df, meta = records.read_run(runs / "e1-l25-p0.5.parquet")
    df.attrs["config"] = meta["config"]
    records.write_parquet(df, runs / "e1-l25-p0.5.parquet", extra={"code_hash": "0" * 16})
    (runs / "e2-l25-p0.5.parquet").unlink()
    assert cli.main(["status", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "0 done, 1 missing, 0 failed, 1 stale" in out and "other code version" in out
    (runs / "e2-l25-p0.5.failed.json").write_text(json.dumps({"error": "ZeroDivisionError: boom"}))
    assert cli.main(["status", "--root", str(tmp_path), "--name", NAME]) == 0
    out = capsys.readouterr().out
    assert "0 done, 0 missing, 1 failed, 1 stale" in out and "boom" in out


# Each is refused before any work: exit status 2, a message naming the parameter, nothing written.
REFUSED = [
    (["--set", "bogus=1"], "bogus"),
    (["--set", "environment=2"], "--environments"),
    (["--set", "out=x.parquet"], "out"),
    (["--set", "laps"], "PARAM=VALUE"),
    (["--miss-rates", "1.5"], "miss_rate"),
    (["--miss-rates", "nan"], "miss_rate"),
    (["--set", "ellipse_threshold=-1"], "ellipse_threshold"),
    (["--set", "ellipse_factor=inf"], "ellipse_factor"),
    (["--set", "counter_threshold=0"], "counter_threshold"),
    (["--set", "miss_model=sometimes"], "miss_model"),
    (["--set", "variants=['original', 'nope']"], "variants"),
    (["--set", "laps=1"], "laps"),
    (["--seeds", "0"], "seeds"),
    (["--set", "first_seed=-1"], "first_seed"),
    (["--particles", "0"], "particles"),
    (["--particles", "100000000"], "particles"),
    (["--environments", "9"], "environment"),
    (["--landmarks", "30"], "landmarks"),
    (["--set", "map_path='no/such/map.csv'"], "map_path"),
    (["--name", "../escape"], "name"),
    (["--scheduler", "nonsense"], "scheduler"),
    (["--workers", "0"], "workers"),
    (["--study", "nope"], "study"),
]


@pytest.mark.parametrize("extra, named", REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_bad_input_is_refused_before_anything_is_written(tmp_path, capsys, extra, named):
    base = ["--name", "bad", "--environments", "1", "--landmarks", "25", "--miss-rates", "0.5"]
    rc = cli.main(["sweep", "--root", str(tmp_path), *base, *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert "error:" in err and named in err, err
    assert _files(tmp_path) == []


def test_an_existing_set_is_never_redefined(tiny, capsys):
    root, _, _ = tiny
    before = _files(root)
    rc = cli.main(["sweep", "--root", str(root), "--name", NAME, *CLI_ARGS, "--set", "ellipse_threshold=0.3"])
    err = capsys.readouterr().err
    assert rc == 2 and "ellipse_threshold = 0.3 (the set has 0.5)" in err and "new --name" in err
    assert _files(root) == before


def test_one_worker_gives_the_same_data(tiny, tmp_path):
    root, _, _ = tiny
    summary = sweep.run_sweep(_plan(tmp_path), workers=1, reports=False, progress=False, log=lambda *a: None)
    assert summary.done == 2
    _assert_same_data(_frames(tmp_path), _frames(root))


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


def test_load_run_set_refuses_corrupt_mixed_and_duplicate_files(tiny, tmp_path):
    root, _, _ = tiny
    src = root / "data" / "runs" / NAME
    good = runfiles.load_run_set(src)
    assert list(good.files["file"]) == [f"{c}.parquet" for c in IDS]
    assert len(good.headline) == 2 * 2 * 4  # configurations x seeds x variants
    # Mixed: a file made with other settings is named with the difference, unless allowed.
    mixed = tmp_path / "mixed"
    shutil.copytree(src, mixed)
    df, meta = records.read_run(mixed / "e2-l25-p0.5.parquet")
    df.attrs["config"] = {**meta["config"], "particles": 7}
    records.write_parquet(df, mixed / "e2-l25-p0.5.parquet")
    with pytest.raises(runfiles.RunSetError, match=r"e2-l25-p0\.5\.parquet: particles = 7 \(vs 6\)"):
        runfiles.load_run_set(mixed)
    assert len(runfiles.load_run_set(mixed, allow_mixed=True).headline) == 16
    # Corrupt: a truncated file is named, never dropped.
    corrupt = tmp_path / "corrupt"
    shutil.copytree(src, corrupt)
    data = (corrupt / "e1-l25-p0.5.parquet").read_bytes()
    (corrupt / "e1-l25-p0.5.parquet").write_bytes(data[: len(data) // 2])
    with pytest.raises(runfiles.RunSetError, match=r"cannot be read: e1-l25-p0\.5\.parquet"):
        runfiles.load_run_set(corrupt, allow_mixed=True)
    # Duplicate: the same runs in two files.
    dup = tmp_path / "dup"
    shutil.copytree(src, dup)
    shutil.copy(dup / "e1-l25-p0.5.parquet", dup / "copy.parquet")
    with pytest.raises(runfiles.RunSetError, match="hold the same runs"):
        runfiles.load_run_set(dup)


def test_a_reused_kernel_gives_a_fresh_kernels_notebook(tmp_path):
    # A worker runs its configurations one after another in one kernel, reset in between: the
    # second notebook must see none of the first one's variables, run in its own folder, and give
    # the data a fresh kernel gives (the tiny set's, made by workers whose kernels were reused too,
    # so compare with a fresh kernel's run of one configuration here).
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "language": "python",
                                                           "display_name": "Python 3"}})
    nb.cells = [nbformat.v4.new_code_cell("x = 1", metadata={"tags": ["parameters"]}),
                nbformat.v4.new_code_cell("assert 'leftover' not in dir(), 'state leaked'\n"
                                          "import os\nleftover = x\nopen('here.txt', 'w').write(os.getcwd())")]
    src = tmp_path / "probe.ipynb"
    nbformat.write(nb, src)
    session = notebooks.KernelSession()
    pids = []
    try:
        for i in range(2):
            cwd = tmp_path / f"cwd{i}"
            cwd.mkdir()
            session.execute(src, tmp_path / f"out{i}.ipynb", {"x": i}, cwd)
            assert (cwd / "here.txt").read_text() == str(cwd)
            pids.append(session._km.provisioner.pid)
        assert pids[0] == pids[1]  # one kernel for both
        pid = pids[0]
        # A dead kernel is replaced by a new one at the next execution.
        session._km.shutdown_kernel(now=True)
        cwd = tmp_path / "cwd2"
        cwd.mkdir()
        session.execute(src, tmp_path / "out2.ipynb", {"x": 2}, cwd)
        assert session._km.provisioner.pid != pid
    finally:
        session.shutdown()


def test_reused_and_fresh_kernels_write_the_same_configuration(tiny, tmp_path):
    root, plan, _ = tiny
    c = plan.configurations[-1]  # the second of a worker's notebooks, if one worker ran both
    fresh = tmp_path / "fresh.parquet"
    task = executors.make_task(c.config_id, "", c.parameters, tmp_path)
    notebooks.execute_notebook(plan.study.notebook, tmp_path / "fresh.ipynb",
                               {**task["parameters"], spec.OUT_PARAMETER: str(fresh)}, tmp_path)
    pd.testing.assert_frame_equal(pd.read_parquet(fresh), _frames(root)[c.config_id], check_exact=True)
