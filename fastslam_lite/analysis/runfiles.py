"""A finished run set read for analysis: :func:`load_run_set` -> :class:`RunSet`, every run file with
its provenance and headline metrics, refusing (:class:`RunSetError`) corrupt files, duplicated runs
and, unless allowed, files made with different settings or code versions."""

from __future__ import annotations

import datetime
import json
import platform
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from fastslam_lite.analysis import metrics
from fastslam_lite.experiment import records


class RunSetError(ValueError):
    """A run set that cannot be analysed as it is: corrupt files, duplicates, or mixed versions."""


@dataclass
class RunSet:
    """The run files of a set: ``files`` (one row per file, with its provenance) and ``headline``
    (:func:`fastslam_lite.analysis.metrics.headline` of every file, concatenated)."""

    directory: Path
    files: pd.DataFrame
    headline: pd.DataFrame


#: The configuration parameters that a study's grid varies (the simulated studies' axes).
GRID_KEYS = ("environment", "landmarks", "miss_rate", "scenario", "proposal")

#: The grid axes a run set may vary beyond the thesis's, each with the value the thesis holds.
SET_AXES = {"scenario": "static", "proposal": "fastslam1"}


def _signature(meta: dict) -> dict:
    """What must agree between the files of one analysis: the settings (the configuration without
    its grid coordinates) and the code version.  ``meta`` was read from JSON, so its values compare
    as stored."""
    config = {k: v for k, v in (meta.get("config") or {}).items() if k not in GRID_KEYS}
    return {**config, "code_hash": meta.get("code_hash")}


def load_run_set(directory, allow_mixed: bool = False) -> RunSet:
    """Read every parquet file of a run set, refusing what would make the analysis wrong.

    Refused (:class:`RunSetError`, naming the files): a file that cannot be read (corrupt,
    truncated, not a run file), two files holding the same run, and files made with different
    settings or code versions, unless ``allow_mixed``.  Only the columns of
    :data:`~fastslam_lite.analysis.metrics.HEADLINE_COLUMNS` are read, so damage confined to another
    column's data goes unnoticed here (the analysis does not read it).
    """
    directory = Path(directory)
    paths = sorted(directory.glob("*.parquet"))
    if not paths:
        raise RunSetError(f"{directory}: no run files (*.parquet); run `fastslam-lite sweep --name "
                          f"{directory.name}` first")
    import pyarrow.parquet as pq

    metas, frames, bad = {}, {}, []
    for p in paths:
        try:
            schema = pq.read_schema(p)
            metas[p] = records.read_metadata(p, schema)
            # Only the columns the headline reads: about half the time of reading every column.
            frames[p] = pd.read_parquet(p, columns=[c for c in metrics.HEADLINE_COLUMNS if c in schema.names])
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
    keys = list(metrics.RUN_KEYS)
    # A set that varies a grid axis the thesis holds fixed (the dynamic study's scenarios, its
    # proposals) gets that axis as one more key; a set that does not keeps its columns as they were.
    axis_values = {}
    for axis, fixed in SET_AXES.items():
        values = {p: (metas[p]["config"] or {}).get(axis, fixed) for p in paths}
        if set(values.values()) != {fixed}:
            heads = {p: h.assign(**{axis: values[p]}) for p, h in heads.items()}
            keys.append(axis)
            axis_values[axis] = values
    headline = pd.concat(heads.values(), ignore_index=True)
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
        **{axis: values[p] for axis, values in axis_values.items()},
        "seeds": metas[p]["config"].get("seeds"),
        "particles": metas[p]["config"].get("particles"),
        "rows": len(frames[p]),
        "code_hash": metas[p].get("code_hash"),
        "git_commit": (metas[p].get("git_commit") or "")[:10],
        "git_dirty": metas[p].get("git_dirty"),
    } for p in paths])
    return RunSet(directory, files, headline)



def provenance_line(runs=None, command="", today=None) -> str:
    """One line of provenance for a report page: the date, the code that made the page (git commit
    and whether its tree was dirty, Python, numpy and numba versions, the hash of
    ``environment.lock``), the commits the run files were made at (when ``runs`` is given) and the
    command.  ``today``: a :class:`datetime.date` (default today, UTC)."""
    import numba
    import numpy

    info = records.provenance()
    today = today or datetime.datetime.now(datetime.timezone.utc).date()
    commit = (info.get("git_commit") or "unknown")[:10]
    dirty = {True: "dirty tree", False: "clean tree", None: "no git"}[info.get("git_dirty")]
    lock = (info.get("lock_sha256") or "none")[:12]
    parts = [f"made {today.isoformat()}", f"commit {commit} ({dirty})", f"Python {platform.python_version()}",
             f"numpy {numpy.__version__}", f"numba {numba.__version__}", f"environment.lock {lock}"]
    if runs is not None and len(runs.files):
        files = runs.files
        made = ", ".join(f"{c or 'unknown'}{' (dirty)' if d else ''}"
                         for c, d in dict.fromkeys(zip(files["git_commit"], files["git_dirty"].fillna(False))))
        parts.append(f"{len(files)} run files from commit {made}, code hash {files['code_hash'].iloc[0][:12]}")
    if command:
        parts.append(f"command: `{command}`")
    return "Provenance: " + "; ".join(parts) + "."
