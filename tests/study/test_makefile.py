"""The Makefile's lab target: JupyterLab gets --allow-root exactly when make runs as root."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
@pytest.mark.parametrize("uid", ["0", "1000"])
def test_lab_allows_root_only_as_root(tmp_path, uid):
    # A stand-in `id` first on PATH plays the user; -n prints the commands without running them.
    fake = tmp_path / "id"
    fake.write_text(f"#!/bin/sh\necho {uid}\n")
    fake.chmod(0o755)
    env = {**os.environ, "PATH": f"{tmp_path}{os.pathsep}{os.environ['PATH']}"}
    out = subprocess.run(["make", "-n", "-s", "lab"], cwd=REPO, env=env, capture_output=True, text=True,
                         check=True).stdout
    line = [x for x in out.splitlines() if "jupyter lab" in x][-1]
    assert line.endswith("jupyter lab notebooks/ --allow-root" if uid == "0" else "jupyter lab notebooks/")
