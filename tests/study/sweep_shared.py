"""What the sweep's test files share: the tiny run set's command-line options, its configuration
ids and helpers that plan, read and compare run sets like it (the set itself: ``conftest.tiny_sweep``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from fastslam_lite.study import runsets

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
