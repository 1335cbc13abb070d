"""A reproduction leaves the tree clean: machine-dependent results (wall times) are written where git
ignores them, no committed table carries one, and the provenance line names what it says it names."""

from __future__ import annotations

import datetime
import json
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from fastslam_lite.analysis import runfiles

REPOSITORY = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(shutil.which("git") is None or not (REPOSITORY / ".git").exists(), reason="needs a git checkout")
def test_machine_dependent_results_are_ignored_by_git():
    paths = ["reports/thesis/machine/seconds_per_variant.csv", "reports/dynamic/machine/anything.md",
             "reports/thesis/tables/per_run_metrics.csv"]
    out = subprocess.run(["git", "check-ignore", *paths], cwd=REPOSITORY, capture_output=True, text=True)
    assert out.stdout.split() == paths
    tracked = subprocess.run(["git", "ls-files", "reports"], cwd=REPOSITORY, capture_output=True, text=True).stdout
    assert "seconds_per_variant" not in tracked and "/machine/" not in tracked


def test_no_committed_table_holds_a_wall_time():
    for path in (REPOSITORY / "reports").glob("*/tables/*.csv"):
        table = pd.read_csv(path)
        assert not [c for c in table.columns if "seconds" in str(c)], path.name
        text = path.with_suffix(".md").read_text() if path.with_suffix(".md").is_file() else ""
        assert "seconds run alone" not in text and "filter seconds" not in text, path.name


def test_the_aggregate_times_into_the_machine_folder_only():
    cells = json.loads((REPOSITORY / "notebooks" / "20_aggregate.ipynb").read_text())["cells"]
    timing = ["".join(c["source"]) for c in cells if "time_variants(" in "".join(c["source"])]
    assert len(timing) == 1 and "machine_dir" in timing[0] and "tables_dir" not in timing[0]
    assert "timing=" not in " ".join("".join(c["source"]) for c in cells)  # the claims are made without it


def test_the_provenance_line_names_its_parts():
    line = runfiles.provenance_line(command="make reproduce", today=datetime.date(2024, 1, 2))
    for part in ("made 2024-01-02", "commit ", "Python 3.", "numpy ", "numba ", "environment.lock ",
                 "command: `make reproduce`"):
        assert part in line, part
    assert line.count("\n") == 0
