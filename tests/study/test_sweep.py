"""The sweep: layout, resume, status, refusals, a set never redefined, corrupt run sets, reused kernels
(the other executors and the failures: ``test_sweep_executors.py``).

One tiny run set (2 configurations: environments 1 and 2, 25 landmarks, p = 0.5, 2 seeds,
6 particles, 2 laps) is computed once per test run with 2 workers and the reports; the other tests
compare against it.
"""

from __future__ import annotations

import json
import os
import shutil

import nbformat
import pytest

from fastslam_lite import cli
from fastslam_lite.analysis import runfiles
from fastslam_lite.experiment import records
from fastslam_lite.study import notebooks

from conftest import GRID, NAME  # noqa: E402  (the shared tiny run set's)
from sweep_shared import CLI_ARGS, IDS, _files  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tiny_sweep):
    return tiny_sweep


@pytest.mark.slow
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


@pytest.mark.slow
def test_resume_skips_finished_work(tiny, capsys):
    root, plan, _ = tiny
    watched = [p for p in _files(root) if p.endswith(".parquet") or "/runs/" in p]
    before = {p: os.stat(root / p).st_mtime_ns for p in watched}
    rc = cli.main(["sweep", "--root", str(root), "--name", NAME, *CLI_ARGS, "--workers", "2", "--no-reports"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "2 configurations: 0 done, 2 skipped, 0 failed" in out
    assert {p: os.stat(root / p).st_mtime_ns for p in watched} == before


@pytest.mark.slow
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


@pytest.mark.slow
def test_an_existing_set_is_never_redefined(tiny, capsys):
    root, _, _ = tiny
    before = _files(root)
    rc = cli.main(["sweep", "--root", str(root), "--name", NAME, *CLI_ARGS, "--set", "ellipse_threshold=0.3"])
    err = capsys.readouterr().err
    assert rc == 2 and "ellipse_threshold = 0.3 (the set has 0.5)" in err and "new --name" in err
    assert _files(root) == before


@pytest.mark.slow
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


@pytest.mark.slow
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




def test_the_reset_waits_for_its_own_shell_reply_and_gives_up_in_time():
    """The worker's reset reads only the shell channel: replies to other requests are skipped, and a
    kernel that does not answer fails the reset after the timeout rather than hanging."""
    import queue

    class Client:
        def __init__(self, messages):
            self.messages = list(messages)

        def get_shell_msg(self, timeout):
            if not self.messages:
                raise queue.Empty
            return self.messages.pop(0)

    other, mine = {"parent_header": {"msg_id": "b"}}, {"parent_header": {"msg_id": "a"}, "content": {}}
    assert notebooks._shell_reply(Client([other, mine]), "a", 1.0) is mine
    with pytest.raises(RuntimeError, match="did not answer within 0.5 s"):
        notebooks._shell_reply(Client([other]), "a", 0.5)


def test_a_worker_kernel_is_shut_down_without_an_interrupt(tmp_path, monkeypatch):
    """shutdown asks the kernel to exit instead of interrupting it first (jupyter_client's
    shutdown_kernel sends SIGINT, which an idle ipykernel logs as an ERROR), and the kernel's process
    is gone afterwards."""
    from jupyter_client.manager import KernelManager

    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "language": "python",
                                                           "display_name": "Python 3"}})
    nb.cells = [nbformat.v4.new_code_cell("x = 1", metadata={"tags": ["parameters"]})]
    src = tmp_path / "probe.ipynb"
    nbformat.write(nb, src)
    session = notebooks.KernelSession()
    try:
        session.execute(src, tmp_path / "out.ipynb", {"x": 2}, tmp_path)
        pid = session._km.provisioner.pid
        interrupts = []

        async def interrupt(self):
            interrupts.append(self)

        # shutdown_kernel interrupts through the async method, which interrupt_kernel wraps.
        monkeypatch.setattr(KernelManager, "_async_interrupt_kernel", interrupt)
        session.shutdown()
        assert interrupts == []
        assert session._km is None
        with pytest.raises(ProcessLookupError):  # reaped: no such process
            os.kill(pid, 0)
    finally:
        session.shutdown()
