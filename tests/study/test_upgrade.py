"""Run sets survive upgrades: a set recorded before a parameter existed is the same set while the new
parameter has its neutral value (its configurations are stale, another code version, and rerun); a
real difference is still refused, with the way to start afresh (--name, or --fresh, which moves the
old set aside)."""

import json

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fastslam_lite import cli
from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment.records import METADATA_KEY
from fastslam_lite.study import runsets
from fastslam_lite.study.thesis import THESIS

GRID = {"environments": ["1"], "landmarks": [25], "miss_rates": [0.5]}


def _old_set(root, dropped=("sensor_every", "resampler")):
    """A run set as an older version recorded it: its sweep.json lacks ``dropped`` (parameters
    declared since) and its one run file was made by another code version."""
    plan = runsets.make_plan(THESIS, name="old", root=root, seeds=2, grid=GRID)
    record = plan.record()
    for key in dropped:
        del record["settings"][key]
    plan.record_path.parent.mkdir(parents=True)
    plan.record_path.write_text(json.dumps(record))
    [c] = plan.configurations
    config = {k: v for k, v in c.config.to_dict().items() if k not in dropped}
    meta = {"config": config, "code_hash": "0123456789abcdef"}
    table = pa.Table.from_pandas(pd.DataFrame({"step": [1]}))
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()}), plan.parquet(c))
    return plan


def test_a_set_from_before_a_parameter_resumes_and_its_runs_are_stale(tmp_path):
    _old_set(tmp_path)
    # The parameters it lacks are at their neutral values now: the same set, nothing refused.
    plan = runsets.make_plan(THESIS, name="old", root=tmp_path, seeds=2, grid=GRID)
    table = runsets.status(plan)
    assert table[["state", "detail"]].values.tolist() == [["stale", "other code version"]]


def test_a_real_difference_is_refused_with_the_way_out(tmp_path):
    _old_set(tmp_path)
    with pytest.raises(ConfigError) as e:
        runsets.make_plan(THESIS, name="old", root=tmp_path, seeds=2, grid=GRID, overrides={"sensor_every": 9})
    message = str(e.value)
    assert "sensor_every = 9 (the set has '<absent>')" in message
    assert "--name old-2" in message and "--fresh" in message and "old.moved-" in message
    # A parameter the set had, at another value, is refused too.
    with pytest.raises(ConfigError, match="particles = 50 .the set has 100."):
        runsets.make_plan(THESIS, name="old", root=tmp_path, seeds=2, grid=GRID, particles=50)


def test_fresh_moves_the_old_set_aside(tmp_path, monkeypatch, capsys):
    old = _old_set(tmp_path)
    (old.reports_dir / "runs").mkdir(parents=True)
    (old.reports_dir / "index.html").write_text("old")
    planned = []
    monkeypatch.setattr(cli, "run_sweep", lambda plan, **kw: planned.append(plan) or _Summary())
    args = ["sweep", "--root", str(tmp_path), "--name", "old", "--seeds", "2", "--environments", "1", "--landmarks",
            "25", "--miss-rates", "0.5", "--set", "sensor_every=9", "--no-reports"]
    assert cli.main(args) == 2                              # refused without --fresh
    assert old.data_dir.is_dir() and not planned
    assert cli.main(args + ["--fresh"]) == 0
    out = capsys.readouterr().out
    aside = list((tmp_path / "data" / "runs").iterdir())
    assert len(aside) == 1 and aside[0].name.startswith("old.moved-")
    assert (aside[0] / "sweep.json").is_file() and list(aside[0].glob("*.parquet"))   # nothing was deleted
    assert (tmp_path / "reports" / aside[0].name / "index.html").read_text() == "old"
    assert not old.data_dir.exists() and f"moved the old set aside: {aside[0]}" in out
    assert planned[0].settings["sensor_every"] == 9


class _Summary:
    failed, pages, index, exit_code = {}, {}, None, 0

    def line(self):
        return "done"
