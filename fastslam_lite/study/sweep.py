"""The sweep: a study's plan through an executor into its run set, then the study's report steps.

* :func:`run_sweep` -> :class:`SweepSummary` - every configuration of a
  :class:`~fastslam_lite.study.runsets.SweepPlan` that is not done, one task each on an executor, each
  result stored as it arrives; then the study's report notebooks, the HTML pages of every
  notebook (a reader's page and one with the code, :mod:`~fastslam_lite.study.pages`) and the set's
  ``index.html``.

The other rooms: :mod:`~fastslam_lite.study.studies` (what a study is; the thesis's),
:mod:`~fastslam_lite.study.runsets` (the plan, the set's files, configuration states, storing a result),
:mod:`~fastslam_lite.study.executors` (process pool, Dask, the worker's task),
:mod:`~fastslam_lite.study.notebooks` (parameters cells, papermill), :mod:`~fastslam_lite.study.pages` (HTML
pages and the index) and :mod:`~fastslam_lite.analysis.runfiles` (reading a finished set, writing tables).

Reliability rules:

* Everything is validated before any work and before anything is written
  (:func:`~fastslam_lite.study.runsets.make_plan`).
* The client accepts a result only if its parquet file holds the configuration it asked for and
  was made by the client's own code version (``code_hash``).
* Resume: a configuration whose parquet file holds the same configuration and was made by the same
  code is skipped; everything else is (re)computed.
* A notebook that raises is kept with its error (papermill saves it), recorded as failed, and the
  others still complete; the sweep then exits non-zero.  An exception outside the notebook's cells
  (a kernel that does not start or dies) is retried once.
* Results do not depend on the worker count, the executor or the order of completion: every
  configuration carries its explicit seed list, and nothing is derived from completion order.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import multiprocessing
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment import records
from fastslam_lite.files import atomic_write_text, remove_leftovers
from fastslam_lite.slam.filter import warm_up
from fastslam_lite.study import notebooks, pages
from fastslam_lite.study.executors import die_with_parent, execute_configuration, make_task, open_executor
from fastslam_lite.study.runsets import SweepPlan, configuration_state, lock, store_result
from fastslam_lite.study.spec import ReportContext

EXIT_FAILED = 1


@dataclass
class SweepSummary:
    """What a sweep did.

    ``failed`` maps config ids and report step names to errors; ``seconds`` the phases (``sweep``,
    each report step, ``html``, ``total``) to wall seconds; ``pages`` each report step that
    succeeded to its reader's page; ``index`` the set's ``index.html`` once written.
    """

    name: str
    total: int
    done: int = 0
    skipped: int = 0
    failed: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    pages: dict = field(default_factory=dict)
    index: Path | None = None

    @property
    def exit_code(self) -> int:
        return EXIT_FAILED if self.failed else 0

    def line(self) -> str:
        phases = ", ".join(f"{k} {_fmt_seconds(v)}" for k, v in self.seconds.items() if k != "total")
        return (f"sweep {self.name}: {self.total} configurations: {self.done} done, {self.skipped} skipped, "
                f"{len(self.failed)} failed in {_fmt_seconds(self.seconds.get('total', 0.0))} ({phases})")


def _fmt_seconds(s: float) -> str:
    m, s = divmod(s, 60.0)
    return f"{int(m)}m{s:04.1f}s" if m else f"{s:.1f}s"


def run_sweep(plan: SweepPlan, workers: int = 2, scheduler: str | None = None, executor=None, retries: int = 1,
              reports: bool = True, allow_mixed: bool = False, progress: bool = True, log=print,
              optional_reports=(), command=None) -> SweepSummary:
    """Run every configuration of ``plan`` that is not done, then (``reports``) the study's reports.

    Parameters
    ----------
    plan : SweepPlan
    workers : int
        Worker processes (process pool or ``LocalCluster``); also given to the report steps.
    scheduler : str, optional
        ``None`` (process pool), ``'local'`` or ``'tcp://HOST:PORT'``; see
        :func:`~fastslam_lite.study.executors.open_executor`.
    executor : concurrent.futures.Executor, optional
        Use this executor instead (the caller owns it and shuts it down).
    retries : int
        Times a task that raised (a kernel that did not start or died) is submitted again, by the
        client for a process pool or ``executor``, by Dask itself (``retries=``) on a cluster.
    reports : bool
        Also execute the study's report steps and render every notebook to HTML.  A step that
        needs every configuration is skipped when one failed.
    allow_mixed : bool
        Passed to the report steps (the thesis's aggregate notebook).
    optional_reports : sequence of str
        Names of the study's optional report steps to run as well (``'sensitivity'``).
    command : str, optional
        The command that started the sweep, for the report pages' provenance line (default: this
        call, ``run_sweep(<set name>)``).

    Raises
    ------
    ConfigError
        For bad ``workers`` or an optional report the study does not have, before any work.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers: must be an integer >= 1, got {workers!r}")
    optional = {s.name for s in plan.study.reports if s.optional}
    for name in optional_reports:
        if name not in optional:
            raise ConfigError(f"--{name}: the study {plan.study.name!r} has no optional report {name!r}; "
                              f"its optional reports: {', '.join(sorted(optional)) or 'none'}")
    tic = time.perf_counter()
    summary = SweepSummary(plan.name, len(plan.configurations))
    with lock(plan):
        remove_leftovers(plan.data_dir, plan.runs_dir, plan.reports_dir, plan.reports_dir / "figures",
                         plan.reports_dir / "tables")
        if not plan.record_path.is_file():
            atomic_write_text(plan.record_path, json.dumps(plan.record(), indent=1))
        code = records.code_hash()
        todo = [c for c in plan.configurations if configuration_state(plan, c, code)[0] != "done"]
        summary.skipped = len(plan.configurations) - len(todo)
        if summary.skipped:
            log(f"sweep {plan.name}: {summary.skipped} of {len(plan.configurations)} configurations are done "
                "already (same parameters and code version); skipping them")
        if todo:
            # Compile the filter kernels here, once, so that the workers only load them from numba's
            # cache instead of compiling them side by side.
            seconds = warm_up()
            if seconds > 2.0:
                log(f"sweep {plan.name}: compiled the filter kernels in {seconds:.0f} s (cached for later runs)")
            if executor is not None:
                _run_configurations(plan, todo, executor, retries, summary, progress)
            else:
                with open_executor(workers, scheduler, retries) as (ex, client_retries):
                    _run_configurations(plan, todo, ex, client_retries, summary, progress,
                                        executor_retries=retries - client_retries)
        summary.seconds["sweep"] = time.perf_counter() - tic
        if reports:
            context = ReportContext(plan.name, plan.root, plan.data_dir, plan.reports_dir, plan.settings,
                                    allow_mixed, workers, command or f"run_sweep({plan.name!r})")
            _reports(plan, summary, context, set(optional_reports), log)
    summary.seconds["total"] = time.perf_counter() - tic
    return summary


def _run_configurations(plan, todo, executor, client_retries, summary, progress, executor_retries=0):
    from tqdm.auto import tqdm

    notebook_text = plan.notebook.read_text()
    by_id = {c.config_id: c for c in todo}
    tasks = {c.config_id: make_task(c.config_id, notebook_text, c.parameters, plan.root) for c in todo}
    attempts, pending = {}, {}

    def submit(cid):
        attempts[cid] = attempts.get(cid, 0) + 1
        pending[executor.submit(execute_configuration, tasks[cid])] = cid

    for c in todo:  # submission in grid order; results never depend on the completion order
        submit(c.config_id)
    bar = tqdm(total=len(todo), desc=f"sweep {plan.name}", unit="config", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    try:
        while pending:
            finished, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                cid = pending.pop(fut)
                try:
                    res = fut.result()
                except Exception as e:  # noqa: BLE001 - kernel start failure or lost worker
                    if attempts[cid] <= client_retries:
                        try:
                            submit(cid)
                            continue
                        except Exception:  # noqa: BLE001 - a broken pool cannot take the retry
                            pass
                    tries = attempts[cid] + executor_retries
                    res = {"ok": False, "notebook": None,
                           "error": f"{type(e).__name__}: {e} (after {tries} attempt{'s' if tries > 1 else ''})"}
                error = store_result(plan, by_id[cid], res)
                if error is None:
                    summary.done += 1
                else:
                    summary.failed[cid] = error
                    bar.write(f"failed: {cid}: {error}" + (f" (notebook: {plan.executed(by_id[cid])})"
                                                          if res.get("notebook") else ""), file=sys.stderr)
                bar.update(1)
                bar.set_postfix(done=summary.done, failed=len(summary.failed), refresh=False)
    finally:
        bar.close()
        for fut in pending:
            fut.cancel()


def _reports(plan, summary, context, asked, log):
    """The study's report steps in order on this machine, then the pages of every executed
    notebook and the set's index.

    The report notebooks run one after another on one core, so the configurations' pages, which
    need nothing from them, are rendered meanwhile in a process of their own; the ``html`` phase is
    what remains after the last report step: the report pages, the wait for that process, the index.
    """
    configurations = [plan.executed(c) for c in plan.configurations if plan.executed(c).is_file()]
    index = plan.reports_dir / "index.html"
    failed = summary.failed.keys() & {c.config_id for c in plan.configurations}
    with _background_pages(configurations, index) as configuration_pages:
        reports = []
        for step in plan.study.reports:
            if step.optional and step.name not in asked:
                continue
            if step.needs_every_configuration and failed:
                log(f"sweep {plan.name}: {step.name} skipped, since {len(failed)} configuration(s) failed; "
                    "fix them and rerun the same command to resume")
                continue
            t0 = time.perf_counter()
            page = plan.reports_dir / f"{step.page}.ipynb"
            error = notebooks.execute_to(step.notebook, page, step.parameters(context), plan.root)
            if error:
                summary.failed[step.name] = error
                log(f"sweep {plan.name}: the {step.name} notebook failed: {error} (see {page})")
            else:
                summary.pages[step.name] = pages.reader_page(page)
            reports.append(page)
            summary.seconds[step.name] = time.perf_counter() - t0
        t0 = time.perf_counter()
        pages.render_html([p for p in reports if p.is_file()], index=index)
        configuration_pages()
    summary.index = pages.write_index(plan)
    summary.seconds["html"] = time.perf_counter() - t0


@contextlib.contextmanager
def _background_pages(notebooks_, index):
    """Render ``notebooks_``' pages (:func:`~fastslam_lite.study.pages.render_html`) in a process of
    their own; yields a function that waits for them and raises what the rendering raised.  Leaving
    early (an exception, Ctrl-C) stops that process; the pages are written atomically, so none is
    left half-written."""
    if not notebooks_:
        yield lambda: None
        return
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    process = ctx.Process(target=_render_pages, args=(send, [str(p) for p in notebooks_], str(index)), daemon=True)
    process.start()
    send.close()

    def wait():
        try:
            error = receive.recv()
        except EOFError:
            error = f"the process rendering the pages exited with code {process.exitcode}"
        process.join()
        if error:
            raise RuntimeError(f"rendering the configurations' pages failed: {error}")

    try:
        yield wait
    finally:
        if process.is_alive():
            process.terminate()
        process.join()
        receive.close()


def _render_pages(send, notebooks_, index):
    """Child of :func:`_background_pages`: render the pages, send ``None`` or the error's text.  A
    SIGTERM (the sweep stopping it, or dying) exits through the writers' clean-up, so that no
    temporary file is left beside a page."""
    import signal

    die_with_parent()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    try:
        pages.render_html(notebooks_, index=index)
    except Exception as e:  # noqa: BLE001 - every failure goes back to the sweep
        send.send(f"{type(e).__name__}: {e}")
    else:
        send.send(None)
    finally:
        send.close()
