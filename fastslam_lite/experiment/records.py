"""The run file: the tidy table's schema (:data:`SCHEMA`, ``docs/run-records.md`` is made from it),
provenance (:func:`code_hash` of every subpackage, :func:`provenance`), and parquet I/O with the
metadata that identifies a configuration (:func:`write_parquet`, atomic; :func:`read_metadata`,
:func:`read_run`)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from functools import lru_cache
from pathlib import Path

from fastslam_lite import __version__
from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.parameters import declared
from fastslam_lite.files import atomic_target

SCHEMA = {
    "environment": "environment name, or the map file's stem",
    "landmarks": "landmark density (number of landmarks in the world)",
    "miss_rate": "miss probability p in laps 2+",
    "seed": "seed of the run",
    "variant": "original-nomiss, original, counter, ellipse (or an ablation, existence); a reference: unchanged, "
               "true-map, dead-reckoning",
    "association": "the filter's data association: known (ids), unknown (per-particle maximum likelihood); "
                   "none for dead reckoning",
    "step": "control step after which the observation step happened",
    "time": "seconds since the start",
    "lap": "1-based lap of the true vehicle",
    "x_true": "true x (m)", "y_true": "true y (m)", "heading_true": "true heading (rad)",
    "x_est": "x of the highest-weight particle, the thesis's estimate (m)",
    "y_est": "y of the highest-weight particle (m)", "heading_est": "heading of the highest-weight particle (rad)",
    "x_mean": "weighted mean x (m)", "y_mean": "weighted mean y (m)",
    "heading_mean": "weighted circular mean heading (rad)",
    "position_error": "Euclidean distance estimate-truth (m)",
    "heading_error": "wrapped heading difference estimate-truth (rad)",
    "position_error_mean": "Euclidean error of the weighted mean pose (m)",
    "map_size": "landmarks per particle map, mean over particles",
    "map_rmse": "RMSE of the best particle's landmark means against the truth (m; NaN with an empty map)",
    "pruned": "prunes at this step, summed over particles",
    "pruned_streak": "consecutive misses of the landmarks pruned at this step, at their prune, summed",
    "observed": "landmarks observed at this step (false detections included)",
    "dropped": "true landmarks in view not detected: dropped by the miss model or by the sensor (Pd)",
    "clutter": "false detections at this step (the row's seed; each a landmark id of its own)",
    "expected": "landmarks expected (in view of the map), mean per particle",
    "missed": "expected but not observed, mean per particle",
    "updates": "landmark EKF updates, summed over particles",
    "checks": "map entries tested exactly for the expected set, summed over particles (others ruled out by a bound)",
    "neff": "effective sample size before the resampling test",
    "resampled": "whether the particles were resampled at this step",
    "associations": "detections of true landmarks, times the particles (the association accuracy's denominator)",
    "associations_correct": "of them, those that went to their own landmark's entry (or started it when the "
                            "particle had none near); equal to associations with known association",
    "map_overflow": "new landmarks dropped because a particle's map was full (unknown association), summed",
    "spurious": "entries of the best particle's map created by false detections, plus duplicates",
    "missing": "true landmarks without an entry in the best particle's map",
    "gospa": "GOSPA distance of the best particle's map to the true map (c = 1 m, order 2, alpha = 2; m)",
    "gospa_localisation": "GOSPA's localisation part: sum of squared distances of the assigned pairs (m^2)",
    "gospa_false": "GOSPA's false part: best-map entries not assigned to a true landmark",
    "gospa_missed": "GOSPA's missed part: true landmarks not assigned to an entry",
    "nees": "NEES of the weighted particle cloud's pose against the truth (3 dof; NaN if its covariance is singular)",
    # The evaluation records (spurious .. nees) are NaN at the steps not evaluated (evaluate_every > 1).
    "scenario": "the world's scenario: static, vanish, relocate, clutter or dropout (fastslam_lite.model.scenarios)",
}
#: Every other parameter declared as a column (``parameter(..., column=True)``): its value in every row.
DECLARED_COLUMNS = tuple(name for name, (_, p) in declared(ExperimentConfig).items() if p.column and name not in SCHEMA)
SCHEMA.update({name: declared(ExperimentConfig)[name][1].help for name in DECLARED_COLUMNS})


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


@lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 of the package's source files, every subpackage included: the code version a result
    depends on (a file's path inside the package is hashed with it, so a move counts as a change)."""
    h = hashlib.sha256()
    package = Path(__file__).resolve().parents[1]
    for p in sorted(package.rglob("*.py")):
        h.update(p.relative_to(package).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def provenance() -> dict:
    """Package version, code hash, git commit and dirtiness, and the hash of ``environment.lock``."""
    root = _repo_root()
    info = {"package_version": __version__, "code_hash": code_hash(), "git_commit": None,
            "git_dirty": None, "lock_sha256": None}
    try:
        info["git_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                            text=True, check=True, timeout=10).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, check=True, timeout=10).stdout
        info["git_dirty"] = bool(status.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    lock = root / "environment.lock"
    if lock.is_file():
        info["lock_sha256"] = hashlib.sha256(lock.read_bytes()).hexdigest()
    return info


METADATA_KEY = b"fastslam_lite"


def check_writable(path) -> Path:
    """Refuse an output path that cannot be written, before any work (creates missing parents)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"out: {str(path)!r} is a directory; give a file name ending in .parquet")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"out: cannot create the folder {str(path.parent)!r} ({e.strerror})") from None
    if not os.access(path.parent, os.W_OK):
        raise ConfigError(f"out: the folder {str(path.parent)!r} is not writable")
    return path


def write_parquet(df, path, extra: dict | None = None) -> Path:
    """Write a run table with its metadata, atomically (temporary name, then rename).

    The metadata (key ``fastslam_lite``) holds the configuration, the seeds, :func:`provenance` and
    ``extra``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    meta = {"config": df.attrs.get("config"), "seconds": df.attrs.get("seconds"), **provenance(), **(extra or {})}
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), METADATA_KEY: json.dumps(meta).encode()})
    with atomic_target(path) as tmp:
        pq.write_table(table, tmp)
    return path


def read_metadata(path, schema=None) -> dict:
    """The ``fastslam_lite`` metadata of a run file (raises on a corrupt or foreign file);
    ``schema``: the file's ``pyarrow`` schema, if the caller has read it already."""
    import pyarrow.parquet as pq

    meta = (pq.read_schema(path) if schema is None else schema).metadata or {}
    if METADATA_KEY not in meta:
        raise ValueError(f"{path}: not a fastslam_lite run file (no metadata)")
    return json.loads(meta[METADATA_KEY])


def read_run(path) -> tuple:
    """Read a run file: the table and its metadata."""
    import pandas as pd

    return pd.read_parquet(path), read_metadata(path)

