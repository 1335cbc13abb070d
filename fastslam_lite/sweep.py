"""The study grid: one papermill run of ``10_configuration.ipynb`` per configuration, then the reports.

A *run set* (``--name``) is a grid of configurations (environment x landmark density x miss rate)
that share every other notebook parameter (its *settings*: seeds, particles, thresholds, ...).
Its files live together under a root folder (default: the current directory)::

    data/runs/NAME/sweep.json              the set's settings and grid; a set is never redefined
    data/runs/NAME/<config-id>.parquet     one run table per configuration (the "done" marker)
    data/runs/NAME/<config-id>.failed.json why a configuration failed (removed once it succeeds)
    reports/NAME/runs/<config-id>.ipynb    the executed configuration notebook (kept on failure)
    reports/NAME/runs/<config-id>.html
    reports/NAME/environments.ipynb|html   00_environments.ipynb, executed
    reports/NAME/summary.ipynb|html        20_aggregate.ipynb, executed on the set
    reports/NAME/figures/*.png|svg, reports/NAME/tables/*.csv|md

The configuration notebooks run through papermill's Python API inside long-lived worker
processes behind a :class:`concurrent.futures.Executor`: a local
:class:`~concurrent.futures.ProcessPoolExecutor` by default, or a Dask cluster through
``distributed.Client.get_executor`` (``--scheduler tcp://HOST:PORT``, the environment variable
``FASTSLAM_LITE_SCHEDULER``, or ``--scheduler local`` for a ``LocalCluster`` on this machine).
A worker executes the notebook in a private temporary folder and returns the parquet bytes and
the executed notebook to the client, which writes them atomically (temporary name, then
:func:`os.replace`); workers need no filesystem shared with the client, only the same version of
fastslam_lite and a ``python3`` Jupyter kernel (and a ``map_path`` file, if one is used, at the
same path).

Reliability rules:

* Everything is validated before any work and before anything is written: notebook parameter names
  (against the notebook's ``parameters`` cell), their values (an
  :class:`~fastslam_lite.experiment.ExperimentConfig` per configuration, the map file, the memory
  estimate), and the set's identity (an existing name with other settings is refused).
* The client accepts a result only if its parquet file holds the configuration it asked for and
  was made by the client's own code version (``code_hash``).
* Resume: a configuration whose parquet file holds the same configuration and was made by the same
  code (``code_hash``) is skipped; everything else is (re)computed.
* A notebook that raises is kept with its error (papermill saves it), recorded as failed, and the
  others still complete; the sweep then exits non-zero.  An exception outside the notebook's cells
  (a kernel that does not start or dies) is retried once.
* Results do not depend on the worker count, the executor or the order of completion: every
  configuration carries its explicit seed list, and nothing is derived from completion order.
"""

from __future__ import annotations

import argparse
import ast
import concurrent.futures as cf
import contextlib
import json
import math
import multiprocessing
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from . import experiment, metrics
from .experiment import ConfigError, ExperimentConfig
from .files import atomic_target, atomic_write_bytes

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"
CONFIGURATION_NOTEBOOK = NOTEBOOKS / "10_configuration.ipynb"
AGGREGATE_NOTEBOOK = NOTEBOOKS / "20_aggregate.ipynb"
ENVIRONMENTS_NOTEBOOK = NOTEBOOKS / "00_environments.ipynb"
SENSITIVITY_NOTEBOOK = NOTEBOOKS / "30_sensitivity.ipynb"
KERNEL_NAME = "python3"
#: Notebook parameters that the sweep sets per configuration.
GRID_PARAMETERS = ("environment", "landmarks", "miss_rate")
#: Notebook parameters that the sweep owns (the grid and the output path).
MANAGED_PARAMETERS = GRID_PARAMETERS + ("out",)
THESIS_MISS_RATES = (0.10, 0.25, 0.50)
#: Seeds per configuration of the canonical study.
CANONICAL_SEEDS = 10
SCHEDULER_ENV = "FASTSLAM_LITE_SCHEDULER"
#: Seconds papermill waits for a kernel to start.
KERNEL_START_TIMEOUT = 120
EXIT_FAILED = 1
STATES = ("done", "missing", "failed", "stale")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


# --------------------------------------------------------------------------- atomic files


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _remove_leftovers(*directories):
    """Delete temporaries that a killed process left behind (``.*.tmp*``, never a real name)."""
    for d in directories:
        if Path(d).is_dir():
            for p in Path(d).glob(".*.tmp*"):
                with contextlib.suppress(OSError):
                    p.unlink()


# --------------------------------------------------------------------------- notebook parameters


def parameters_cell(nb):
    """The one code cell tagged ``parameters`` of a notebook (``ValueError`` unless exactly one)."""
    cells = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    if len(cells) != 1:
        raise ValueError(f"a notebook needs exactly one cell tagged 'parameters', found {len(cells)}")
    return cells[0]


def notebook_parameters(path) -> dict:
    """Names and default values of a notebook's ``parameters`` cell, in order.

    The cell may hold only ``name = literal`` lines (comments allowed); the defaults are read with
    :func:`ast.literal_eval`, without running anything.
    """
    import nbformat

    path = Path(path)
    try:
        nb = nbformat.read(path, as_version=4)
    except (OSError, ValueError) as e:
        raise ConfigError(f"notebook: cannot read {str(path)!r} ({e})") from None
    try:
        source = parameters_cell(nb).source
    except ValueError as e:
        raise ConfigError(f"notebook: {path.name}: {e}") from None
    params = {}
    for node in ast.parse(source).body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else getattr(node, "target", None)
        if not isinstance(target, ast.Name) or getattr(node, "value", None) is None:
            raise ConfigError(f"notebook: {path.name}: the parameters cell may hold only `name = literal` "
                              f"lines, found {ast.unparse(node)!r}")
        try:
            params[target.id] = ast.literal_eval(node.value)
        except ValueError:
            raise ConfigError(f"notebook: {path.name}: parameter {target.id} must be a plain literal, "
                              f"got {ast.unparse(node.value)!r}") from None
    return params


def parse_value(text: str):
    """A ``--set`` value: a Python literal (``0.3``, ``None``, ``['counter']``), else the text itself.

    ``nan``, ``inf`` and ``-inf`` become floats (so that they can be refused by name).
    """
    text = text.strip()
    if text.lower() in ("nan", "inf", "+inf", "-inf"):
        return float(text)
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text


def parse_assignments(items) -> dict:
    """``['a=1', 'b=x']`` -> ``{'a': 1, 'b': 'x'}`` (:func:`parse_value`); malformed items are refused."""
    out = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name.isidentifier():
            raise ConfigError(f"--set: expected PARAM=VALUE, got {item!r}")
        if name in out:
            raise ConfigError(f"--set {name}: given more than once")
        out[name] = parse_value(text)
    return out


def config_from_parameters(p: dict) -> ExperimentConfig:
    """The :class:`ExperimentConfig` that ``10_configuration.ipynb`` builds from its parameters.

    The notebook builds it explicitly, with the same mapping (``seeds`` is a count from
    ``first_seed``); the sweep calls this to validate values before any work, and to recognise a
    finished configuration by the configuration stored in its parquet file.
    """
    for name in ("seeds", "first_seed"):
        v = p.get(name)
        low = 1 if name == "seeds" else 0
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ConfigError(f"{name}: must be an integer >= {low}, got {v!r}")
    variants = p.get("variants")
    if not isinstance(variants, (list, tuple)) or not all(isinstance(v, str) for v in variants):
        raise ConfigError(f"variants: must be a list of variant names, got {variants!r}")
    try:
        return ExperimentConfig(
            environment=p["environment"], landmarks=p["landmarks"], miss_rate=p["miss_rate"],
            seeds=tuple(range(p["first_seed"], p["first_seed"] + p["seeds"])), particles=p["particles"],
            variants=tuple(variants), counter_threshold=p["counter_threshold"],
            ellipse_factor=p["ellipse_factor"], ellipse_threshold=p["ellipse_threshold"],
            miss_model=p["miss_model"], laps=p["laps"], map_path=p["map_path"],
        )
    except KeyError as e:
        raise ConfigError(f"notebook: the parameters cell lacks {e.args[0]!r}") from None
    except TypeError as e:
        raise ConfigError(f"invalid parameter value ({e})") from None


# --------------------------------------------------------------------------- the plan


def _jsonable(obj):
    """Round trip through JSON: tuples become lists, so stored and fresh values compare equal."""
    return json.loads(json.dumps(obj))


def configuration_id(config: ExperimentConfig) -> str:
    """File stem of a configuration: ``e5-l50-p0.25``, or ``<map stem>-p0.25`` for a map file."""
    p = f"p{config.miss_rate:g}"
    if config.map_path:
        return f"{Path(config.map_path).stem}-{p}"
    return f"e{config.environment}-l{config.landmarks}-{p}"


@dataclass(frozen=True)
class Configuration:
    """One grid point: its file stem, its notebook parameters (without ``out``) and its config."""

    config_id: str
    parameters: dict
    config: ExperimentConfig


@dataclass
class SweepPlan:
    """A validated run set: where its files go and every configuration to run.

    Build it with :func:`make_plan` (from user input) or :func:`load_plan` (from ``sweep.json``).
    """

    name: str
    root: Path
    settings: dict
    grid: dict
    configurations: list
    notebook: Path = CONFIGURATION_NOTEBOOK

    @property
    def data_dir(self) -> Path:
        return self.root / "data" / "runs" / self.name

    @property
    def reports_dir(self) -> Path:
        return self.root / "reports" / self.name

    @property
    def runs_dir(self) -> Path:
        return self.reports_dir / "runs"

    @property
    def record_path(self) -> Path:
        return self.data_dir / "sweep.json"

    def parquet(self, c: Configuration) -> Path:
        return self.data_dir / f"{c.config_id}.parquet"

    def failure(self, c: Configuration) -> Path:
        return self.data_dir / f"{c.config_id}.failed.json"

    def executed(self, c: Configuration) -> Path:
        return self.runs_dir / f"{c.config_id}.ipynb"

    def record(self) -> dict:
        """What ``sweep.json`` holds; ``settings`` and ``grid`` define the set."""
        return {"name": self.name, "settings": _jsonable(self.settings), "grid": _jsonable(self.grid),
                "notebook": self.notebook.name, "package_version": experiment.__version__}


def _configurations(settings: dict, grid: dict) -> list:
    out = []
    for env in grid["environments"]:
        for lm in grid["landmarks"]:
            for p in grid["miss_rates"]:
                params = {**settings, "environment": env, "landmarks": lm, "miss_rate": p}
                config = config_from_parameters(params)
                out.append(Configuration(configuration_id(config), params, config))
    seen = {}
    for c in out:
        if c.config_id in seen:
            raise ConfigError(f"grid: two configurations share the file name {c.config_id!r}; "
                              "give distinct environments, densities and miss rates")
        seen[c.config_id] = c
    return out


def _check_writable_root(root: Path):
    """Refuse a root whose data/ and reports/ folders could not be created, without creating them."""
    for sub in ("data", "reports"):
        p = root / sub
        while not p.exists():
            p = p.parent
        if not p.is_dir() or not os.access(p, os.W_OK | os.X_OK):
            raise ConfigError(f"root: cannot write under {str(p)!r}; choose another --root")


def make_plan(name="thesis", root=".", seeds=None, particles=None, overrides=None, environments=None,
              landmarks=None, miss_rates=None, notebook=CONFIGURATION_NOTEBOOK) -> SweepPlan:
    """Validate a sweep request completely and return its plan; writes nothing.

    Parameters
    ----------
    name : str
        Run set name (letters, digits, ``.``, ``_``, ``-``).
    root : path
        Folder holding ``data/`` and ``reports/``.
    seeds, particles : int, optional
        Seeds per configuration (default ``CANONICAL_SEEDS``) and particles (default: the
        notebook's); the same as ``overrides={'seeds': ..., 'particles': ...}``.
    overrides : dict, optional
        Notebook parameters to change (``--set``); names must be in the notebook's parameters
        cell, and not one the sweep sets itself (``MANAGED_PARAMETERS``).
    environments, landmarks, miss_rates : sequence, optional
        The grid; default the thesis's (6 x 3 x 3 = 54 configurations).
    notebook : path
        The configuration notebook.

    Raises
    ------
    ConfigError
        For any bad input, with a message naming the parameter, the value and what is allowed.
    """
    from .environments import DENSITIES, ENVIRONMENTS

    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ConfigError(f"name: {name!r} is not allowed; use letters, digits, '.', '_' and '-', "
                          "starting with a letter or digit")
    root = Path(root).resolve()
    notebook = Path(notebook).resolve()
    defaults = notebook_parameters(notebook)
    missing = [p for p in MANAGED_PARAMETERS if p not in defaults]
    if missing:
        raise ConfigError(f"notebook: {notebook.name} lacks the parameters {', '.join(missing)}")
    overrides = dict(overrides or {})
    for key, value in (("seeds", seeds), ("particles", particles)):
        if value is not None:
            if key in overrides and overrides[key] != value:
                raise ConfigError(f"{key}: given as --{key} {value} and as --set {key}={overrides[key]!r}; give it once")
            overrides[key] = value
    for key in overrides:
        if key not in defaults:
            raise ConfigError(f"--set {key}: not a parameter of {notebook.name}; its parameters are: "
                              f"{', '.join(k for k in defaults if k not in MANAGED_PARAMETERS)}")
        if key in MANAGED_PARAMETERS:
            flag = {"environment": "--environments", "landmarks": "--landmarks", "miss_rate": "--miss-rates"}.get(key)
            raise ConfigError(f"--set {key}: the sweep sets this per configuration"
                              + (f"; use {flag}" if flag else ""))
    settings = {k: v for k, v in defaults.items() if k not in MANAGED_PARAMETERS}
    if "seeds" not in overrides:
        overrides["seeds"] = CANONICAL_SEEDS
    settings.update(overrides)
    if settings.get("map_path") is not None:
        if environments is not None or landmarks is not None:
            raise ConfigError("map_path: a map file replaces the environments and densities; "
                              "do not give --environments or --landmarks with it")
        mp = Path(str(settings["map_path"])).expanduser()
        settings["map_path"] = str(mp.resolve())
        environments, landmarks = (defaults["environment"],), (defaults["landmarks"],)
    grid = {
        "environments": [str(e) for e in (ENVIRONMENTS if environments is None else environments)],
        "landmarks": list(DENSITIES if landmarks is None else landmarks),
        "miss_rates": list(THESIS_MISS_RATES if miss_rates is None else miss_rates),
    }
    for key, values in grid.items():
        if not values:
            raise ConfigError(f"{key}: at least one value is needed")
        if len(set(map(str, values))) != len(values):
            raise ConfigError(f"{key}: values must be distinct, got {values!r}")
    configurations = _configurations(settings, grid)
    # The map file (when given) and the memory estimate, once per distinct world.
    worlds = {}
    for c in configurations:
        key = (c.config.environment, c.config.landmarks, c.config.map_path)
        if key not in worlds:
            worlds[key] = experiment.load_world(c.config)
        experiment.check_memory(c.config, worlds[key].n_landmarks)
    _check_writable_root(root)
    plan = SweepPlan(name, root, settings, grid, configurations, notebook)
    _check_same_set(plan)
    return plan


def _check_same_set(plan: SweepPlan):
    """An existing set may be resumed, never redefined: refuse other settings or another grid."""
    path = plan.record_path
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"name: {plan.name!r}: cannot read {path} ({e})") from None
    new = plan.record()
    diffs = []
    for part in ("settings", "grid"):
        a, b = old.get(part, {}), new[part]
        for key in sorted(set(a) | set(b)):
            if a.get(key, "<absent>") != b.get(key, "<absent>"):
                diffs.append(f"{key} = {b.get(key, '<absent>')!r} (the set has {a.get(key, '<absent>')!r})")
    if diffs:
        raise ConfigError(f"name: the run set {plan.name!r} exists with other parameters: {'; '.join(diffs)}. "
                          f"A set is never redefined; choose a new --name (e.g. --name {plan.name}-2), "
                          "or rerun with the set's own parameters to resume it")


def load_plan(name, root=".") -> SweepPlan:
    """The plan of an existing run set, from its ``sweep.json``."""
    root = Path(root).resolve()
    path = root / "data" / "runs" / name / "sweep.json"
    if not path.is_file():
        sets = sorted(p.parent.name for p in (root / "data" / "runs").glob("*/sweep.json"))
        raise ConfigError(f"name: no run set {name!r} under {root / 'data' / 'runs'}; existing sets: "
                          f"{', '.join(sets) if sets else 'none'}")
    rec = json.loads(path.read_text())
    return SweepPlan(name, root, rec["settings"], rec["grid"], _configurations(rec["settings"], rec["grid"]),
                     NOTEBOOKS / rec.get("notebook", CONFIGURATION_NOTEBOOK.name))


# --------------------------------------------------------------------------- states


def _matches(meta: dict, c: Configuration, code: str) -> bool:
    return _jsonable(meta.get("config")) == _jsonable(c.config.to_dict()) and meta.get("code_hash") == code


def configuration_state(plan: SweepPlan, c: Configuration, code: str | None = None) -> tuple[str, str]:
    """(state, detail) of one configuration: ``done``, ``missing``, ``failed`` or ``stale``.

    ``done``: its parquet file holds this configuration and was made by the current code.
    ``failed``: the last attempt failed (detail: the error).  ``stale``: a parquet file exists but
    was made with other parameters or another code version, or cannot be read.
    """
    code = code or experiment.code_hash()
    pq_path = plan.parquet(c)
    detail = ""
    if pq_path.is_file():
        try:
            meta = experiment.read_metadata(pq_path)
        except Exception as e:  # noqa: BLE001 - any unreadable file is stale, named in the detail
            detail = f"unreadable ({type(e).__name__})"
        else:
            if _matches(meta, c, code):
                return "done", ""
            detail = ("other code version" if meta.get("code_hash") != code else "other parameters")
    if plan.failure(c).is_file():
        try:
            err = json.loads(plan.failure(c).read_text()).get("error", "")
        except (OSError, ValueError):
            err = ""
        return "failed", err
    if pq_path.is_file():
        return "stale", detail
    return "missing", ""


def status(plan: SweepPlan) -> pd.DataFrame:
    """One row per configuration: ``config_id``, ``state``, ``detail``."""
    code = experiment.code_hash()
    rows = []
    for c in plan.configurations:
        state, detail = configuration_state(plan, c, code)
        rows.append({"config_id": c.config_id, "state": state, "detail": detail})
    return pd.DataFrame(rows, columns=["config_id", "state", "detail"])


# --------------------------------------------------------------------------- executors and workers


def _worker_init():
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
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as ex:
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


def _kernel_manager_class(socket_dir):
    """A kernel manager whose kernel talks over Unix sockets in ``socket_dir`` instead of TCP ports.

    Parallel kernels then never race for ports, and no kernel warns about unencrypted TCP.  The
    socket folder must be private to one kernel (jupyter_client numbers the sockets 1..5 within
    it).  Falls back to TCP (the default manager) when the path is too long for a socket name.
    """
    from jupyter_client.manager import AsyncKernelManager
    from traitlets import CaselessStrEnum, Unicode

    prefix = str(Path(socket_dir) / "kernel")
    if len(prefix) > 90:  # Linux allows 107 bytes in a socket name; the suffix is "-<n>"
        return AsyncKernelManager

    class IPCKernelManager(AsyncKernelManager):
        transport = CaselessStrEnum(["tcp", "ipc"], default_value="ipc", config=True)
        ip = Unicode(prefix, config=True)

    return IPCKernelManager


#: Environment variables that a kernel must not inherit from its worker process.  Dask's nanny
#: sets ``MALLOC_TRIM_THRESHOLD_=65536`` for its workers (``distributed.nanny.pre-spawn-environ``);
#: in a kernel it makes glibc hand every large temporary array back to the system at once, which
#: slowed the filter by 60 % (4.6 s -> 7.3 s for one configuration of 10 seeds).
KERNEL_ENV_DROP = ("MALLOC_TRIM_THRESHOLD_",)


def _execute_notebook(input_path, output_path, parameters, cwd):
    import papermill as pm

    for name in KERNEL_ENV_DROP:  # the kernel inherits this process's environment
        os.environ.pop(name, None)

    with tempfile.TemporaryDirectory(prefix="fastslam-lite-kernel-") as sockets:
        pm.execute_notebook(str(input_path), str(output_path), parameters=parameters, kernel_name=KERNEL_NAME,
                            progress_bar=False, log_output=False, cwd=str(cwd), start_timeout=KERNEL_START_TIMEOUT,
                            kernel_manager_class=_kernel_manager_class(sockets))


def execute_configuration(task: dict) -> dict:
    """Worker side: execute the configuration notebook once, in a private temporary folder.

    ``task`` holds ``config_id``, ``notebook`` (the notebook's JSON text), ``parameters`` (without
    ``out``) and ``cwd`` (the kernel's working folder if it exists on this machine).  Returns a
    dict with ``ok``, ``parquet`` (bytes or None), ``notebook`` (the executed notebook's bytes, or
    None), ``error`` and ``seconds``.  An error inside a cell is a result (``ok`` False, the
    notebook with its error); any other exception (kernel start, lost kernel) propagates, so that
    the executor retries the task.
    """
    from papermill.exceptions import PapermillExecutionError

    tic = time.perf_counter()
    cid = task["config_id"]
    with tempfile.TemporaryDirectory(prefix="fastslam-lite-") as tmp:
        tmp = Path(tmp)
        nb_in, nb_out, out = tmp / "input.ipynb", tmp / f"{cid}.ipynb", tmp / f"{cid}.parquet"
        nb_in.write_text(task["notebook"])
        cwd = task.get("cwd") if task.get("cwd") and os.path.isdir(task["cwd"]) else tmp
        result = {"config_id": cid, "ok": False, "parquet": None, "notebook": None, "error": None}
        try:
            _execute_notebook(nb_in, nb_out, {**task["parameters"], "out": str(out)}, cwd)
        except PapermillExecutionError as e:
            result["error"] = f"cell {e.exec_count}: {e.ename}: {e.evalue}"
        else:
            if out.is_file():
                result["ok"], result["parquet"] = True, out.read_bytes()
            else:
                result["error"] = "the notebook finished without writing its out file"
        if nb_out.is_file():
            result["notebook"] = nb_out.read_bytes()
    result["seconds"] = time.perf_counter() - tic
    return result


# --------------------------------------------------------------------------- the sweep


@dataclass
class SweepSummary:
    """What a sweep did.  ``failed`` maps config ids (and ``'aggregate'``/``'environments'``) to errors."""

    name: str
    total: int
    done: int = 0
    skipped: int = 0
    failed: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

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


@contextlib.contextmanager
def _set_lock(plan: SweepPlan):
    """One sweep per run set at a time (an advisory lock, released even when the process is killed)."""
    import fcntl

    plan.data_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(plan.data_dir / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"name: another sweep of the run set {plan.name!r} is running") from None
        yield
    finally:
        os.close(fd)


def _store(plan: SweepPlan, c: Configuration, res: dict) -> str | None:
    """Client side: write a worker's result atomically; return the error, or None on success.

    The executed notebook is written first and the parquet file last, since the parquet file is
    what marks the configuration done.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if res.get("notebook"):
        atomic_write_bytes(plan.executed(c), res["notebook"])
    error = res.get("error")
    if res.get("ok"):
        try:
            meta = json.loads(pq.read_schema(pa.BufferReader(res["parquet"])).metadata[experiment.METADATA_KEY])
        except Exception as e:  # noqa: BLE001 - a broken result is a failure of this configuration
            error = f"the notebook's parquet file cannot be read ({type(e).__name__}: {e})"
        else:
            if _jsonable(meta.get("config")) != _jsonable(c.config.to_dict()):
                error = ("the notebook ran another configuration than the sweep asked for: "
                         f"{meta.get('config')} instead of {c.config.to_dict()}")
            elif meta.get("code_hash") != experiment.code_hash():
                error = (f"the kernel ran another version of fastslam_lite (code_hash {meta.get('code_hash')}) "
                         f"than this sweep (code_hash {experiment.code_hash()}): the package changed during "
                         "the sweep, or the workers have another version installed")
    if error is None:
        atomic_write_bytes(plan.parquet(c), res["parquet"])
        with contextlib.suppress(FileNotFoundError):
            plan.failure(c).unlink()
        return None
    atomic_write_text(plan.failure(c), json.dumps({
        "config_id": c.config_id, "error": error, "notebook": str(plan.executed(c)) if res.get("notebook") else None,
        "code_hash": experiment.code_hash(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }, indent=1))
    return error


def _run_configurations(plan, todo, executor, client_retries, summary, progress, executor_retries=0):
    from tqdm.auto import tqdm

    notebook_text = plan.notebook.read_text()
    by_id = {c.config_id: c for c in todo}
    tasks = {c.config_id: {"config_id": c.config_id, "notebook": notebook_text,
                           "parameters": _jsonable(c.parameters), "cwd": str(plan.root)} for c in todo}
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
                error = _store(plan, by_id[cid], res)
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


def execute_local(notebook, output, parameters, cwd) -> str | None:
    """Execute a notebook in this process's machine, written atomically to ``output``.

    Returns None on success, else the error (the executed notebook is kept with it).
    """
    from papermill.exceptions import PapermillExecutionError

    error = None
    with atomic_target(output, suffix=".ipynb") as tmp:
        try:
            _execute_notebook(notebook, tmp, parameters, cwd)
        except PapermillExecutionError as e:
            error = f"cell {e.exec_count}: {e.ename}: {e.evalue}"
    return error


def render_html(notebooks) -> list:
    """Render executed notebooks to HTML beside them, in one batch, skipping those already current."""
    from nbconvert import HTMLExporter

    exporter = None
    written = []
    for nb_path in notebooks:
        nb_path = Path(nb_path)
        html = nb_path.with_suffix(".html")
        if html.exists() and html.stat().st_mtime >= nb_path.stat().st_mtime:
            continue
        exporter = exporter or HTMLExporter()
        body, _ = exporter.from_filename(str(nb_path))
        atomic_write_text(html, body)
        written.append(html)
    return written


def run_sweep(plan: SweepPlan, workers: int = 2, scheduler: str | None = None, executor=None, retries: int = 1,
              reports: bool = True, allow_mixed: bool = False, progress: bool = True, log=print,
              sensitivity: bool = False) -> SweepSummary:
    """Run every configuration of ``plan`` that is not done, then (``reports``) the reports.

    Parameters
    ----------
    plan : SweepPlan
    workers : int
        Worker processes (process pool or ``LocalCluster``).
    scheduler : str, optional
        ``None`` (process pool), ``'local'`` or ``'tcp://HOST:PORT'``; see :func:`open_executor`.
    executor : concurrent.futures.Executor, optional
        Use this executor instead (the caller owns it and shuts it down).
    retries : int
        Times a task that raised (a kernel that did not start or died) is submitted again, by the
        client for a process pool or ``executor``, by Dask itself (``retries=``) on a cluster.
    reports : bool
        Also execute ``00_environments`` and ``20_aggregate`` and render all notebooks to HTML.
        The aggregate is skipped when a configuration failed.
    allow_mixed : bool
        Passed to the aggregate notebook.
    sensitivity : bool
        Also execute ``30_sensitivity`` (with ``workers`` local processes and the set's particle
        count) into ``reports/NAME/sensitivity.ipynb``; part of ``make reproduce``.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers: must be an integer >= 1, got {workers!r}")
    tic = time.perf_counter()
    summary = SweepSummary(plan.name, len(plan.configurations))
    with _set_lock(plan):
        _remove_leftovers(plan.data_dir, plan.runs_dir, plan.reports_dir, plan.reports_dir / "figures",
                          plan.reports_dir / "tables")
        if not plan.record_path.is_file():
            atomic_write_text(plan.record_path, json.dumps(plan.record(), indent=1))
        code = experiment.code_hash()
        todo = [c for c in plan.configurations if configuration_state(plan, c, code)[0] != "done"]
        summary.skipped = len(plan.configurations) - len(todo)
        if summary.skipped:
            log(f"sweep {plan.name}: {summary.skipped} of {len(plan.configurations)} configurations are done "
                "already (same parameters and code version); skipping them")
        if todo:
            if executor is not None:
                _run_configurations(plan, todo, executor, retries, summary, progress)
            else:
                with open_executor(workers, scheduler, retries) as (ex, client_retries):
                    _run_configurations(plan, todo, ex, client_retries, summary, progress,
                                        executor_retries=retries - client_retries)
        summary.seconds["sweep"] = time.perf_counter() - tic
        if reports:
            _reports(plan, summary, allow_mixed, log, sensitivity_workers=workers if sensitivity else 0)
    summary.seconds["total"] = time.perf_counter() - tic
    return summary


def _reports(plan, summary, allow_mixed, log, sensitivity_workers=0):
    t0 = time.perf_counter()
    out = plan.reports_dir
    executed = [plan.executed(c) for c in plan.configurations if plan.executed(c).is_file()]
    error = execute_local(ENVIRONMENTS_NOTEBOOK, out / "environments.ipynb",
                          {"out_dir": str(plan.root / "data" / "environments"), "figures_dir": str(out / "figures")},
                          plan.root)
    if error:
        summary.failed["environments"] = error
    executed.append(out / "environments.ipynb")
    summary.seconds["environments"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    failed = summary.failed.keys() - {"environments"}
    if failed:
        log(f"sweep {plan.name}: aggregate skipped, since {len(failed)} configuration(s) failed; "
            "fix them and rerun the same command to resume")
    else:
        error = execute_local(AGGREGATE_NOTEBOOK, out / "summary.ipynb",
                              {"run_set": plan.name, "data_dir": str(plan.root / "data" / "runs"),
                               "reports_dir": str(plan.root / "reports"), "allow_mixed": bool(allow_mixed)},
                              plan.root)
        if error:
            summary.failed["aggregate"] = error
            log(f"sweep {plan.name}: the aggregate notebook failed: {error} (see {out / 'summary.ipynb'})")
        executed.append(out / "summary.ipynb")
        summary.seconds["aggregate"] = time.perf_counter() - t0
    if sensitivity_workers:
        t0 = time.perf_counter()
        error = execute_local(SENSITIVITY_NOTEBOOK, out / "sensitivity.ipynb",
                              {"reports_dir": str(out), "workers": sensitivity_workers,
                               "particles": plan.settings["particles"]}, plan.root)
        if error:
            summary.failed["sensitivity"] = error
            log(f"sweep {plan.name}: the sensitivity notebook failed: {error} (see {out / 'sensitivity.ipynb'})")
        executed.append(out / "sensitivity.ipynb")
        summary.seconds["sensitivity"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    render_html([p for p in executed if p.is_file()])
    summary.seconds["html"] = time.perf_counter() - t0


# --------------------------------------------------------------------------- reading a run set


class RunSetError(ValueError):
    """A run set that cannot be analysed as it is: corrupt files, duplicates, or mixed versions."""


@dataclass
class RunSet:
    """The run files of a set: ``files`` (one row per file, with its provenance) and ``headline``
    (:func:`fastslam_lite.metrics.headline` of every file, concatenated)."""

    directory: Path
    files: pd.DataFrame
    headline: pd.DataFrame


def _signature(meta: dict) -> dict:
    """What must agree between the files of one analysis: the settings (the configuration without
    its grid coordinates) and the code version."""
    config = {k: v for k, v in (meta.get("config") or {}).items() if k not in ("environment", "landmarks", "miss_rate")}
    return {**_jsonable(config), "code_hash": meta.get("code_hash")}


def load_run_set(directory, allow_mixed: bool = False) -> RunSet:
    """Read every parquet file of a run set, refusing what would make the analysis wrong.

    Refused (:class:`RunSetError`, naming the files): a file that cannot be read (corrupt,
    truncated, not a run file), two files holding the same run, and files made with different
    settings or code versions, unless ``allow_mixed``.
    """
    directory = Path(directory)
    paths = sorted(directory.glob("*.parquet"))
    if not paths:
        raise RunSetError(f"{directory}: no run files (*.parquet); run `fastslam-lite sweep --name "
                          f"{directory.name}` first")
    metas, frames, bad = {}, {}, []
    for p in paths:
        try:
            metas[p] = experiment.read_metadata(p)
            frames[p] = pd.read_parquet(p)
        except Exception as e:  # noqa: BLE001 - every unreadable file is named, none dropped
            bad.append(f"{p.name} ({type(e).__name__}: {e})")
    if bad:
        raise RunSetError(f"{directory}: {len(bad)} run file(s) cannot be read: {'; '.join(bad)}. Delete them "
                          "and rerun the sweep, which recomputes what is missing")
    groups = {}
    for p in paths:
        groups.setdefault(json.dumps(_signature(metas[p]), sort_keys=True), []).append(p)
    if len(groups) > 1 and not allow_mixed:
        ordered = sorted(groups.values(), key=len, reverse=True)
        ref = _signature(metas[ordered[0][0]])
        parts = []
        for files in ordered[1:]:
            sig = _signature(metas[files[0]])
            diff = ", ".join(f"{k} = {sig.get(k)!r} (vs {ref.get(k)!r})" for k in sorted(set(sig) | set(ref))
                             if sig.get(k) != ref.get(k))
            parts.append(f"{', '.join(f.name for f in files)}: {diff}")
        raise RunSetError(f"{directory}: the run files were made with different parameters or code versions; "
                          f"differing from {ordered[0][0].name} and {len(ordered[0]) - 1} other(s): "
                          f"{'; '.join(parts)}. Recompute them (rerun the sweep) or pass allow_mixed=True "
                          "(--allow-mixed) to analyse them together")
    heads = {p: metrics.headline(frames[p]) for p in paths}
    headline = pd.concat(heads.values(), ignore_index=True)
    keys = list(metrics.RUN_KEYS)
    owner = pd.concat([pd.Series(p.name, index=pd.MultiIndex.from_frame(h[keys])) for p, h in heads.items()])
    dup = owner.index.duplicated(keep=False)
    if dup.any():
        names = sorted(set(owner[dup]))
        raise RunSetError(f"{directory}: the files {', '.join(names)} hold the same runs, e.g. "
                          f"{owner.index[dup][0]}; keep one of each")
    files = pd.DataFrame([{
        "file": p.name,
        "environment": metas[p]["config"].get("environment"),
        "landmarks": metas[p]["config"].get("landmarks"),
        "miss_rate": metas[p]["config"].get("miss_rate"),
        "seeds": len(metas[p]["config"].get("seeds", ())),
        "particles": metas[p]["config"].get("particles"),
        "rows": len(frames[p]),
        "code_hash": metas[p].get("code_hash"),
        "git_commit": (metas[p].get("git_commit") or "")[:10],
        "git_dirty": metas[p].get("git_dirty"),
    } for p in paths])
    return RunSet(directory, files, headline)


def markdown_table(df: pd.DataFrame, digits: int = 4) -> str:
    """A GitHub pipe table of ``df`` (floats with ``digits`` significant digits)."""
    def cell(v):
        if isinstance(v, float):
            return "" if math.isnan(v) else f"{v:.{digits}g}"
        return str(v).replace("|", "\\|")

    header = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def write_table(df: pd.DataFrame, directory, name: str, digits: int = 4, markdown_columns=None) -> list:
    """Write ``directory/name.csv`` (all columns, full precision) and ``name.md`` (Markdown, the
    ``markdown_columns`` if given), each atomically; returns the two paths."""
    directory = Path(directory)
    csv = atomic_write_text(directory / f"{name}.csv", df.to_csv(index=False))
    shown = df if markdown_columns is None else df[list(markdown_columns)]
    md = atomic_write_text(directory / f"{name}.md", markdown_table(shown, digits))
    return [csv, md]


# --------------------------------------------------------------------------- command line


def _list(cast):
    def parse(text):
        items = [t.strip() for t in text.split(",") if t.strip()]
        try:
            return [cast(t) for t in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}") from None
    return parse


def add_commands(sub):
    """Add ``sweep`` and ``status`` to the ``fastslam-lite`` sub-command parser."""
    p = sub.add_parser(
        "sweep", help="run the configuration notebook over the grid, then the aggregate and HTML reports",
        description="Execute notebooks/10_configuration.ipynb once per (environment, density, miss rate) "
                    "with papermill in long-lived worker processes, write data/runs/NAME/*.parquet and "
                    "reports/NAME/, then the aggregate notebook and the HTML reports. Finished "
                    "configurations (same parameters, same code) are skipped.")
    p.add_argument("--name", default="thesis", help="run set name (default: thesis); a set is never redefined")
    p.add_argument("--seeds", type=int, default=None, metavar="K",
                   help=f"seeds per configuration, consecutive from the notebook's first_seed (0); "
                        f"default {CANONICAL_SEEDS}, the canonical study")
    p.add_argument("--particles", type=int, default=None, metavar="N",
                   help="particles per run (default: the notebook's, 100)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="W",
                   help="worker processes (default: the number of CPUs)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PARAM=VALUE",
                   help="override a parameter of the configuration notebook (a Python literal, else text); "
                        "repeatable, e.g. --set ellipse_threshold=0.3")
    p.add_argument("--environments", type=_list(str), default=None, metavar="E,...",
                   help="environments, default 1,2,3,4,5,6")
    p.add_argument("--landmarks", type=_list(int), default=None, metavar="D,...",
                   help="landmark densities, default 25,50,75")
    p.add_argument("--miss-rates", type=_list(float), default=None, metavar="P,...",
                   help="miss rates, default 0.1,0.25,0.5")
    p.add_argument("--scheduler", default=None, metavar="local|tcp://HOST:PORT",
                   help=f"'local' (a Dask LocalCluster) or tcp://HOST:PORT of a Dask scheduler; default: "
                        f"${SCHEDULER_ENV} if set, else a local process pool")
    p.add_argument("--allow-mixed", action="store_true",
                   help="let the aggregate analyse run files of different parameters or code versions")
    p.add_argument("--no-reports", action="store_true",
                   help="only compute the run files; skip the environments and aggregate notebooks and HTML")
    p.add_argument("--sensitivity", action="store_true",
                   help="also run notebooks/30_sensitivity.ipynb (thresholds, ablation, miss models) into the reports")
    p.add_argument("--root", default=".", metavar="DIR",
                   help="folder holding data/ and reports/ (default: the current folder)")
    p.add_argument("--notebook", default=str(CONFIGURATION_NOTEBOOK), metavar="PATH",
                   help="configuration notebook to execute (default: notebooks/10_configuration.ipynb)")
    p.set_defaults(func=_cmd_sweep)

    s = sub.add_parser("status", help="list each configuration of a run set: done, missing, failed or stale",
                       description="done: its parquet file matches the set's parameters and the current code; "
                                   "missing: not run yet; failed: the last attempt failed; stale: a parquet "
                                   "file made with other parameters or another code version.")
    s.add_argument("--name", default=None, help="run set (default: every set under ROOT/data/runs)")
    s.add_argument("--root", default=".", metavar="DIR", help="folder holding data/ (default: the current folder)")
    s.set_defaults(func=_cmd_status)


def _cmd_sweep(args) -> int:
    scheduler = args.scheduler or os.environ.get(SCHEDULER_ENV) or None
    if scheduler is not None and scheduler != "local" and not re.match(r"^(tcp|tls|inproc|ucx)://", scheduler):
        raise ConfigError(f"scheduler: expected 'local' or tcp://HOST:PORT, got {scheduler!r}")
    if args.workers < 1:
        raise ConfigError(f"workers: must be >= 1, got {args.workers}")
    plan = make_plan(name=args.name, root=args.root, seeds=args.seeds, particles=args.particles,
                     overrides=parse_assignments(args.overrides), environments=args.environments,
                     landmarks=args.landmarks, miss_rates=args.miss_rates, notebook=args.notebook)
    where = "a local process pool" if scheduler is None else (
        "a Dask LocalCluster" if scheduler == "local" else f"the Dask scheduler {scheduler}")
    print(f"sweep {plan.name}: {len(plan.configurations)} configurations x {plan.settings['seeds']} seeds, "
          f"{plan.settings['particles']} particles, on {where} with {args.workers} worker(s)", flush=True)
    summary = run_sweep(plan, workers=args.workers, scheduler=scheduler, reports=not args.no_reports,
                        allow_mixed=args.allow_mixed, sensitivity=args.sensitivity)
    for cid, error in summary.failed.items():
        print(f"FAILED {cid}: {error}", file=sys.stderr)
    print(summary.line(), flush=True)
    if not args.no_reports and "aggregate" not in summary.failed and not (summary.failed.keys() - {"environments"}):
        print(f"reports: {plan.reports_dir / 'summary.html'}")
    return summary.exit_code


def _cmd_status(args) -> int:
    root = Path(args.root).resolve()
    if args.name is not None:
        names = [args.name]
    else:
        names = sorted(p.parent.name for p in (root / "data" / "runs").glob("*/sweep.json"))
        if not names:
            print(f"no run sets under {root / 'data' / 'runs'}")
            return 0
    for name in names:
        plan = load_plan(name, root)
        table = status(plan)
        counts = table["state"].value_counts()
        print(f"{name}: {len(table)} configurations: "
              + ", ".join(f"{int(counts.get(s, 0))} {s}" for s in STATES))
        for row in table.itertuples(index=False):
            print(f"  {row.config_id:<24} {row.state:<8} {row.detail}".rstrip())
    return 0
