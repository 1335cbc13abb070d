"""Where configurations run: a local process pool or a Dask cluster, and the task each worker executes.

* :func:`open_executor` - a :class:`concurrent.futures.Executor`: a local
  :class:`~concurrent.futures.ProcessPoolExecutor` by default, or a Dask cluster through
  ``distributed.Client.get_executor`` (``'local'`` for a ``LocalCluster`` on this machine, or
  ``tcp://HOST:PORT``; the command line also reads :data:`SCHEDULER_ENV`);
* :func:`make_task`, :func:`execute_configuration` - the worker's task: one configuration notebook
  executed in a private temporary folder, its parquet bytes and executed notebook returned to the
  client; each worker process keeps one kernel for all its tasks (:func:`worker_kernel`).

Workers need no filesystem shared with the client, only the same version of fastslam_lite and a
``python3`` Jupyter kernel (and a ``map_path`` file, if one is used, at the same path); the client
writes what they return (:func:`fastslam_lite.study.runsets.store_result`).
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import contextlib
import functools
import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

from fastslam_lite.files import atomic_write_text
from fastslam_lite.study import notebooks
from fastslam_lite.study.spec import OUT_PARAMETER

SCHEDULER_ENV = "FASTSLAM_LITE_SCHEDULER"


def die_with_parent():
    """Worker process set-up: die with the sweep process (Linux), so that a killed sweep leaves no
    worker running; the workers' kernels exit by themselves when their parent goes away."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes
            import signal

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG


@contextlib.contextmanager
def open_executor(workers: int = 2, scheduler: str | None = None, retries: int = 1):
    """Yield ``(executor, client_retries)`` for the sweep.

    ``scheduler`` None: a local process pool of ``workers`` processes, started with ``spawn``
    (the client resubmits a task that raised, ``client_retries = retries``).  ``'local'``: a Dask
    ``LocalCluster`` with ``workers`` single-threaded worker processes on loopback.
    ``'tcp://HOST:PORT'``: an existing Dask scheduler.  With Dask, tasks are submitted with
    ``pure=False`` and ``retries=retries`` and the client does not retry (``client_retries = 0``).
    """
    if scheduler is None:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=die_with_parent) as ex:
            yield ex, retries
        return
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout="30s")
    try:
        yield client.get_executor(pure=False, retries=retries), 0
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@functools.lru_cache(maxsize=1)
def worker_kernel() -> notebooks.KernelSession:
    """This worker process's kernel, started at its first task and stopped when the process exits."""
    session = notebooks.KernelSession()
    atexit.register(session.shutdown)
    return session


def make_task(config_id: str, notebook_text: str, parameters: dict, cwd) -> dict:
    """The task of one configuration for :func:`execute_configuration`.

    The parameters travel as JSON values (tuples as lists), the form in which papermill writes
    them into the notebook.
    """
    return {"config_id": config_id, "notebook": notebook_text, "parameters": json.loads(json.dumps(parameters)),
            "cwd": str(cwd)}


def execute_configuration(task: dict) -> dict:
    """Worker side: execute a configuration notebook once, in a private temporary folder.

    Parameters
    ----------
    task : dict
        From :func:`make_task`: ``config_id``, ``notebook`` (the notebook's JSON text),
        ``parameters`` (without ``out``) and ``cwd`` (the kernel's working folder, used if it
        exists on this machine).

    Returns
    -------
    dict
        ``config_id``, ``ok``, ``parquet`` (bytes or None), ``notebook`` (the executed notebook's
        bytes, or None), ``error`` and ``seconds``.  An error inside a cell is a result (``ok``
        False, the notebook with its error); any other exception (kernel start, lost kernel)
        propagates, so that the executor retries the task.
    """
    from papermill.exceptions import PapermillExecutionError

    tic = time.perf_counter()
    cid = task["config_id"]
    with tempfile.TemporaryDirectory(prefix="fastslam-lite-") as tmp:
        tmp = Path(tmp)
        nb_in, nb_out, out = tmp / "input.ipynb", tmp / f"{cid}.ipynb", tmp / f"{cid}.parquet"
        atomic_write_text(nb_in, task["notebook"])
        cwd = task.get("cwd") if task.get("cwd") and os.path.isdir(task["cwd"]) else tmp
        result = {"config_id": cid, "ok": False, "parquet": None, "notebook": None, "error": None}
        try:
            worker_kernel().execute(nb_in, nb_out, {**task["parameters"], OUT_PARAMETER: str(out)}, cwd)
        except PapermillExecutionError as e:
            result["error"] = notebooks.cell_error(e)
        else:
            if out.is_file():
                result["ok"], result["parquet"] = True, out.read_bytes()
            else:
                result["error"] = "the notebook finished without writing its out file"
        if nb_out.is_file():
            result["notebook"] = nb_out.read_bytes()
    result["seconds"] = time.perf_counter() - tic
    return result
