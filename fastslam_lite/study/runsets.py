"""Run sets: a study's grid with shared settings, its files, and the state of each configuration.

A *run set* (``--name``) is a grid of configurations of one study that share every other notebook
parameter (its *settings*: seeds, particles, thresholds, ...).  Its files live together under a
root folder (default: the current directory)::

    data/runs/NAME/sweep.json              the set's study, settings and grid; a set is never redefined
    data/runs/NAME/<config-id>.parquet     one run table per configuration (the "done" marker)
    data/runs/NAME/<config-id>.failed.json why a configuration failed (removed once it succeeds)
    reports/NAME/runs/<config-id>.ipynb    the executed configuration notebook (kept on failure)
    reports/NAME/runs/<config-id>.html     its reader's page; <config-id>-code.html with the code
    reports/NAME/index.html                every page, figure and table of the set
    reports/NAME/<page>.ipynb|html         the study's report steps, executed on the set
    reports/NAME/figures/*.png|svg, reports/NAME/tables/*.csv|md

* :class:`Configuration`, :class:`SweepPlan` - one grid point, and a validated set with its paths;
* :func:`make_plan` (from user input, everything validated, nothing written) and :func:`load_plan`
  (from ``sweep.json``); :func:`run_set_names`;
* :func:`notebook_changes` - how a configuration notebook differs from its committed version (a
  JupyterLab autosave of a tweak), which the plan carries, the command line warns about and every
  refusal it could explain names (:meth:`SweepPlan.notebook_note`);
* :func:`configuration_state`, :func:`status` - done, missing, failed or stale (:data:`STATES`);
* :func:`store_result` - accept or refuse a worker's result and write it; :func:`lock` - one sweep
  per set at a time.

Identity: a configuration is done when its parquet file stores the configuration that the study's
``configure`` makes of its parameters and was made by the current code (``code_hash``); anything
else is recomputed.  Reading a finished set for analysis is :mod:`fastslam_lite.analysis.runfiles`.
"""

from __future__ import annotations

import ast
import contextlib
import itertools
import json
import os
import re
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from fastslam_lite import __version__
from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment import records
from fastslam_lite.files import atomic_write_bytes, atomic_write_text
from fastslam_lite.study.notebooks import notebook_parameters
from fastslam_lite.study.spec import OUT_PARAMETER, Study
from fastslam_lite.study.studies import get_study
from fastslam_lite.study.thesis import THESIS

STATES = ("done", "missing", "failed", "stale")  # the command line's status repeats them (it imports no runsets)
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def _jsonable(obj):
    """Round trip through JSON: tuples become lists, so stored and fresh values compare equal."""
    return json.loads(json.dumps(obj))


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class Configuration:
    """One grid point: its file stem, its notebook parameters (without ``out``) and its config."""

    config_id: str
    parameters: dict
    config: object


@dataclass
class SweepPlan:
    """A validated run set: its study, where its files go and every configuration to run.

    Build it with :func:`make_plan` (from user input) or :func:`load_plan` (from ``sweep.json``).
    """

    name: str
    root: Path
    study: Study
    settings: dict
    grid: dict
    configurations: list
    notebook: Path
    #: :func:`notebook_changes` of ``notebook`` when planned (None: unknown, e.g. without git).
    notebook_changes: tuple | None = ()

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
        """What ``sweep.json`` holds; ``study``, ``settings`` and ``grid`` define the set."""
        return {"name": self.name, "study": self.study.name, "settings": _jsonable(self.settings),
                "grid": _jsonable(self.grid), "notebook": self.notebook.name,
                "notebook_changes": None if self.notebook_changes is None else list(self.notebook_changes),
                "package_version": __version__}

    def notebook_note(self) -> str:
        """A sentence naming the notebook and how it differs from its committed version, or ''."""
        if not self.notebook_changes:
            return ""
        shown = _shown_path(self.notebook)
        return (f"{shown} differs from its committed version (git HEAD): {'; '.join(self.notebook_changes)}. "
                f"The sweep takes its defaults and code from the notebook as it is; restore it with "
                f"`git checkout -- {shown}`, or tweak with --set NAME=VALUE or in a copy run with --notebook COPY")


def _shown_path(path: Path) -> str:
    """``path`` relative to the current folder when it is inside it, else as it is."""
    rel = os.path.relpath(path)
    return path.as_posix() if rel.startswith("..") else Path(rel).as_posix()


def notebook_changes(notebook) -> tuple | None:
    """How ``notebook`` differs from its version in git's ``HEAD``.

    Returns
    -------
    tuple of str or None
        One item per parameter whose default differs (``ellipse_threshold = 0.05 (committed:
        0.5)``), was added or removed, and one if the source of any other code cell differs;
        outputs, execution counts and markdown do not count.  Empty when the notebook is as
        committed; None when that cannot be told: no git, not in a repository, not committed, or
        a committed version that cannot be read.
    """
    import nbformat

    notebook = Path(notebook).resolve()
    try:
        shown = subprocess.run(["git", "show", f"HEAD:./{notebook.name}"], cwd=notebook.parent,
                               capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    if shown.returncode != 0:
        return None
    with tempfile.TemporaryDirectory(prefix="fastslam-lite-committed-") as tmp:
        committed_path = atomic_write_bytes(Path(tmp) / notebook.name, shown.stdout)
        try:
            committed, current = notebook_parameters(committed_path), notebook_parameters(notebook)
            code = [nbformat.read(p, as_version=4) for p in (committed_path, notebook)]
        except (ConfigError, ValueError):
            return None
    changes = []
    for key in list(current) + [k for k in committed if k not in current]:
        if key not in committed:
            changes.append(f"{key} = {current[key]!r} (not in the committed version)")
        elif key not in current:
            changes.append(f"{key} removed (committed: {committed[key]!r})")
        elif _jsonable(current[key]) != _jsonable(committed[key]) or type(current[key]) is not type(committed[key]):
            changes.append(f"{key} = {current[key]!r} (committed: {committed[key]!r})")
    sources = [[c.source for c in nb.cells if c.cell_type == "code" and "parameters" not in c.metadata.get("tags", [])]
               for nb in code]
    if sources[0] != sources[1]:
        changes.append("its code cells differ")
    return tuple(changes)


def _configurations(study: Study, settings: dict, grid: dict) -> list:
    out = []
    for values in itertools.product(*(grid[a.key] for a in study.axes)):
        params = {**settings, **{a.parameter: v for a, v in zip(study.axes, values)}}
        out.append(Configuration(study.configuration_id(params), params, study.configure(params)))
    seen = set()
    for c in out:
        if c.config_id in seen:
            raise ConfigError(f"grid: two configurations share the file name {c.config_id!r}; "
                              f"give distinct {', '.join(a.label for a in study.axes)}")
        seen.add(c.config_id)
    return out


def _check_writable_root(root: Path):
    """Refuse a root whose data/ and reports/ folders could not be created, without creating them."""
    for sub in ("data", "reports"):
        p = root / sub
        while not p.exists():
            p = p.parent
        if not p.is_dir() or not os.access(p, os.W_OK | os.X_OK):
            raise ConfigError(f"root: cannot write under {str(p)!r}; choose another --root")


def _grid(study: Study, given: dict) -> dict:
    """Every axis's values: the given ones, else the study's defaults; checked non-empty and distinct."""
    grid = {}
    for a in study.axes:
        values = given.get(a.key, a.values)
        # A name is text however it was typed (5 or "5"); numbers stay as given, so that the
        # configuration refuses a wrong one by name instead of a silent conversion.
        values = [str(v) for v in values] if a.kind is str else list(values)
        if not values:
            raise ConfigError(f"{a.key}: at least one value is needed")
        if len(set(map(str, values))) != len(values):
            raise ConfigError(f"{a.key}: values must be distinct, got {values!r}")
        grid[a.key] = values
    return grid


def make_plan(study: Study = THESIS, name=None, root=".", seeds=None, particles=None, overrides=None, grid=None,
              notebook=None, fresh=False) -> SweepPlan:
    """Validate a sweep request completely and return its plan; writes nothing.

    Parameters
    ----------
    study : Study
        What to run (default the thesis's).
    name : str, optional
        Run set name (letters, digits, ``.``, ``_``, ``-``); default the study's name.
    root : path
        Folder holding ``data/`` and ``reports/``.
    seeds, particles : int, optional
        The same as ``overrides={'seeds': ..., 'particles': ...}``; the defaults are the study's
        (``study.defaults``), else the notebook's.
    overrides : dict, optional
        Notebook parameters to change (``--set``); names must be in the notebook's parameters
        cell, and not one the sweep sets itself (``study.managed_parameters``).
    grid : dict, optional
        Values per axis key (``{'environments': ['1', '2'], 'miss_rates': [0.5]}``); an axis not
        given, or given as None, takes the study's default values.
    notebook : path, optional
        Another configuration notebook for the study (default ``study.notebook``).
    fresh : bool
        Plan a new set even if one of this name exists with other parameters (the sweep then moves
        the old one aside, :func:`move_aside`); without it such a set is refused.

    Raises
    ------
    ConfigError
        For any bad input, with a message naming the parameter, the value and what is allowed.
    """
    name = study.name if name is None else name
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ConfigError(f"name: {name!r} is not allowed; use letters, digits, '.', '_' and '-', "
                          "starting with a letter or digit")
    root = Path(root).resolve()
    notebook = Path(study.notebook if notebook is None else notebook).resolve()
    defaults = notebook_parameters(notebook)
    changes = notebook_changes(notebook)
    managed = study.managed_parameters
    missing = [p for p in (*managed, *study.defaults) if p not in defaults]
    if missing:
        raise ConfigError(f"notebook: {notebook.name} lacks the parameters {', '.join(missing)}")
    overrides = dict(overrides or {})
    for key, value in (("seeds", seeds), ("particles", particles)):
        if value is not None:
            if key in overrides and overrides[key] != value:
                raise ConfigError(f"{key}: given as --{key} {value} and as --set {key}={overrides[key]!r}; give it once")
            overrides[key] = value
    axes = {a.parameter: a for a in study.axes}
    for key in overrides:
        if key not in defaults:
            raise ConfigError(f"--set {key}: not a parameter of {notebook.name}; its parameters are: "
                              f"{', '.join(k for k in defaults if k not in managed)}")
        if key in managed:
            raise ConfigError(f"--set {key}: the sweep sets this per configuration"
                              + (f"; use {axes[key].flag}" if key in axes else ""))
    given = {k: v for k, v in (grid or {}).items() if v is not None}
    keys = {a.key: a for a in study.axes}
    for key in given:
        if key not in keys:
            flag = "--" + key.replace("_", "-")
            raise ConfigError(f"{flag}: the study {study.name!r} has no such axis; its axes are "
                              f"{', '.join(a.flag for a in study.axes)}")
    settings = {k: v for k, v in defaults.items() if k not in managed}
    settings.update(study.defaults)
    settings.update(overrides)
    if study.prepare is not None:
        settings, given = study.prepare(settings, given, defaults)
    grid = _grid(study, given)
    configurations = _configurations(study, settings, grid)
    if study.check is not None:
        study.check([c.config for c in configurations])
    _check_writable_root(root)
    plan = SweepPlan(name, root, study, settings, grid, configurations, notebook, changes)
    if not fresh:
        _check_same_set(plan)
    return plan


def _check_same_set(plan: SweepPlan):
    """An existing set may be resumed, never redefined: refuse another study, other settings or another grid.

    A setting the set's ``sweep.json`` lacks is no difference when its value now is the parameter's
    neutral one (the value with which the code behaves as before the parameter existed,
    ``Study.neutral``): a set made before an upgrade that added it stays the same set, and its
    configurations show as stale (another code version) and are rerun.
    """
    path = plan.record_path
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"name: {plan.name!r}: cannot read {path} ({e})") from None
    new = plan.record()
    fresh = (f"choose a new --name (e.g. --name {plan.name}-2), or start the set afresh with --fresh (which moves "
             f"the old set's files aside, to {plan.name}{MOVED}<date>)")
    if old.get("study", THESIS.name) != new["study"]:
        raise ConfigError(f"name: the run set {plan.name!r} belongs to the study {old.get('study', THESIS.name)!r}, "
                          f"not {new['study']!r}; {fresh}")
    neutral = _jsonable(dict(plan.study.neutral))
    diffs = []
    for part in ("settings", "grid"):
        a, b = old.get(part, {}), new[part]
        for key in sorted(set(a) | set(b)):
            if part == "settings" and key not in a and key in neutral and b.get(key) == neutral[key]:
                continue
            if a.get(key, "<absent>") != b.get(key, "<absent>"):
                diffs.append(f"{key} = {b.get(key, '<absent>')!r} (the set has {a.get(key, '<absent>')!r})")
    if diffs:
        note = plan.notebook_note()
        raise ConfigError(f"name: the run set {plan.name!r} exists with other parameters: {'; '.join(diffs)}. "
                          f"A set is never redefined; {fresh}; or rerun with the set's own parameters to resume it"
                          + (f". The other parameters may come from the notebook: {note}" if note else ""))


#: What a set moved aside by ``--fresh`` is renamed to: ``NAME.moved-YYYYmmdd-HHMMSS``.
MOVED = ".moved-"


def move_aside(plan: SweepPlan) -> list:
    """Start the set afresh: rename its data and reports folders to ``NAME.moved-<date>`` (nothing is
    deleted), so that the next sweep of the name begins a new set.  Returns the folders moved."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    moved = []
    for folder in (plan.data_dir, plan.reports_dir):
        if folder.exists():
            target = folder.with_name(f"{folder.name}{MOVED}{stamp}")
            folder.rename(target)
            moved.append(target)
    return moved


def run_set_names(root=".") -> list:
    """Names of the run sets under ``root/data/runs``, sorted."""
    return sorted(p.parent.name for p in (Path(root) / "data" / "runs").glob("*/sweep.json"))


def load_plan(name, root=".") -> SweepPlan:
    """The plan of an existing run set, from its ``sweep.json`` (sets from before studies are the thesis's)."""
    root = Path(root).resolve()
    path = root / "data" / "runs" / name / "sweep.json"
    if not path.is_file():
        sets = run_set_names(root)
        raise ConfigError(f"name: no run set {name!r} under {root / 'data' / 'runs'}; existing sets: "
                          f"{', '.join(sets) if sets else 'none'}")
    rec = json.loads(path.read_text())
    study = get_study(rec.get("study", THESIS.name))
    return SweepPlan(name, root, study, rec["settings"], rec["grid"],
                     _configurations(study, rec["settings"], rec["grid"]),
                     study.notebook.with_name(rec.get("notebook", study.notebook.name)))


# --------------------------------------------------------------------------- states


def _matches(meta: dict, c: Configuration, code: str) -> bool:
    return _jsonable(meta.get("config")) == _jsonable(c.config.to_dict()) and meta.get("code_hash") == code


def configuration_state(plan: SweepPlan, c: Configuration, code: str | None = None) -> tuple[str, str]:
    """(state, detail) of one configuration: ``done``, ``missing``, ``failed`` or ``stale``.

    ``done``: its parquet file holds this configuration and was made by the current code.
    ``failed``: the last attempt failed (detail: the error).  ``stale``: a parquet file exists but
    was made with other parameters or another code version, or cannot be read.
    """
    code = code or records.code_hash()
    pq_path = plan.parquet(c)
    detail = ""
    if pq_path.is_file():
        try:
            meta = records.read_metadata(pq_path)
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


def status(plan: SweepPlan):
    """One row per configuration: ``config_id``, ``state``, ``detail``."""
    code = records.code_hash()
    rows = []
    for c in plan.configurations:
        state, detail = configuration_state(plan, c, code)
        rows.append({"config_id": c.config_id, "state": state, "detail": detail})
    import pandas as pd

    return pd.DataFrame(rows, columns=["config_id", "state", "detail"])


# --------------------------------------------------------------------------- writing results


@contextlib.contextmanager
def lock(plan: SweepPlan):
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


def _replace_text(node, old: str, new: str):
    """``node`` (JSON values) with ``old`` replaced by ``new`` in every string."""
    if isinstance(node, str):
        return node.replace(old, new)
    if isinstance(node, list):
        return [_replace_text(v, old, new) for v in node]
    if isinstance(node, dict):
        return {k: _replace_text(v, old, new) for k, v in node.items()}
    return node


def _as_stored(plan: SweepPlan, c: Configuration, notebook: bytes) -> bytes:
    """The executed notebook as the set keeps it: the worker's temporary run file renamed.

    A worker runs the notebook with ``out`` in its private temporary folder, which is gone once
    the result is stored; papermill's injected-parameters cell and whatever the notebook printed
    would show that folder on the pages.  Every mention of it becomes the run file's path relative
    to the set's root, and the cell says so.  A notebook without that cell is kept as it is.
    """
    try:
        nb = json.loads(notebook)
        cell = next(x for x in nb["cells"] if "injected-parameters" in x.get("metadata", {}).get("tags", []))
        source = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
        temporary = next(ast.literal_eval(node.value) for node in ast.parse(source).body
                         if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == OUT_PARAMETER)
    except (ValueError, KeyError, StopIteration, SyntaxError, TypeError):
        return notebook
    if not isinstance(temporary, str) or not temporary:
        return notebook
    stored = Path(os.path.relpath(plan.parquet(c), plan.root)).as_posix()
    nb = _replace_text(nb, temporary, stored)
    cell = next(x for x in nb["cells"] if "injected-parameters" in x.get("metadata", {}).get("tags", []))
    source = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
    cell["source"] = source.replace(f"{OUT_PARAMETER} = {json.dumps(stored)}",
                                    f"{OUT_PARAMETER} = {json.dumps(stored)}  # as stored by the sweep; "
                                    "the worker wrote it to a temporary folder", 1)
    return (json.dumps(nb, indent=1, ensure_ascii=False) + "\n").encode("utf-8")


def store_result(plan: SweepPlan, c: Configuration, res: dict) -> str | None:
    """Client side: write a worker's result atomically; return the error, or None on success.

    ``res`` is what :func:`fastslam_lite.study.executors.execute_configuration` returns.  The result is
    accepted only if its parquet file holds the configuration asked for and was made by this
    code version.  The executed notebook is written first (its temporary paths renamed,
    :func:`_as_stored`) and the parquet file last, since the parquet file is what marks the
    configuration done.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if res.get("notebook"):
        atomic_write_bytes(plan.executed(c), _as_stored(plan, c, res["notebook"]))
    error = res.get("error")
    if res.get("ok"):
        try:
            meta = json.loads(pq.read_schema(pa.BufferReader(res["parquet"])).metadata[records.METADATA_KEY])
        except Exception as e:  # noqa: BLE001 - a broken result is a failure of this configuration
            error = f"the notebook's parquet file cannot be read ({type(e).__name__}: {e})"
        else:
            if _jsonable(meta.get("config")) != _jsonable(c.config.to_dict()):
                error = ("the notebook ran another configuration than the sweep asked for: "
                         f"{meta.get('config')} instead of {c.config.to_dict()}"
                         + (f" ({plan.notebook_note()})" if plan.notebook_changes else ""))
            elif meta.get("code_hash") != records.code_hash():
                error = (f"the kernel ran another version of fastslam_lite (code_hash {meta.get('code_hash')}) "
                         f"than this sweep (code_hash {records.code_hash()}): the package changed during "
                         "the sweep, or the workers have another version installed")
    if error is None:
        atomic_write_bytes(plan.parquet(c), res["parquet"])
        with contextlib.suppress(FileNotFoundError):
            plan.failure(c).unlink()
        return None
    atomic_write_text(plan.failure(c), json.dumps({
        "config_id": c.config_id, "error": error, "notebook": str(plan.executed(c)) if res.get("notebook") else None,
        "code_hash": records.code_hash(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }, indent=1))
    return error
