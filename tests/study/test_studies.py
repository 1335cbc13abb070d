"""Studies as data: the thesis is one value of the registry, and a second study declared here runs
end to end through the same machinery (plan -> executor -> store -> status -> report step).

The second study has its own configuration notebook (written below, with its own parameters cell:
``world``, ``drop``, ``particles``, ``out``), one axis of two worlds, a default of its own for
``particles``, and one report step (its own notebook, which reads the finished set and writes a
table).
"""

from __future__ import annotations

import json
from types import MappingProxyType

import nbformat
import pandas as pd
import pytest

from fastslam_lite import cli
from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment import records
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.study import runsets, spec, studies, thesis
from fastslam_lite.study.dynamic import DYNAMIC_METHODS

KERNELSPEC = {"name": "python3", "display_name": "Python 3", "language": "python"}


def _notebook(path, parameters: str, code: str):
    nb = nbformat.v4.new_notebook(metadata={"kernelspec": KERNELSPEC})
    nb.cells = [nbformat.v4.new_markdown_cell(f"# {path.stem}"),
                nbformat.v4.new_code_cell(parameters, metadata={"tags": ["parameters"]}),
                nbformat.v4.new_code_cell(code)]
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, path)
    return path


def _tiny_config(p: dict) -> ExperimentConfig:
    """What the tiny configuration notebook builds from its parameters (the study's ``configure``)."""
    return ExperimentConfig(environment=p["world"], landmarks=25, miss_rate=p["drop"], seeds=1,
                            particles=p["particles"], variants=("original", "counter"), laps=2)


def _tiny_study(folder) -> spec.Study:
    configuration = _notebook(
        folder / "tiny_configuration.ipynb",
        'world = "1"  # study environment\ndrop = 0.5  # miss rate\nparticles = 4  # particles\nout = None  # run file',
        "from fastslam_lite.experiment import records\n"
        "from fastslam_lite.experiment.config import ExperimentConfig\n"
        "from fastslam_lite.experiment.run import run_configuration\n"
        "config = ExperimentConfig(environment=world, landmarks=25, miss_rate=drop, seeds=1,\n"
        "                                     particles=particles, variants=('original', 'counter'), laps=2)\n"
        "records.write_parquet(run_configuration(config), out)")
    report = _notebook(
        folder / "tiny_report.ipynb",
        'data_dir = "."  # the run set\ntables_dir = "."  # where the table goes',
        "from fastslam_lite.analysis import runfiles, tables\n"
        "runs = runfiles.load_run_set(data_dir)\n"
        "tables.write_table(runs.headline, tables_dir, 'headline')")
    return spec.Study(
        name="tiny-study",
        notebook=configuration,
        axes=(spec.Axis("world", "worlds", ("1", "3"), str, "w", "worlds"),),
        configure=_tiny_config,
        defaults=MappingProxyType({"particles": 5}),
        reports=(spec.ReportStep(
            "headline", report, "overview",
            lambda ctx: {"data_dir": str(ctx.data_dir), "tables_dir": str(ctx.reports_dir / "tables")},
            needs_every_configuration=True),),
        front_page="headline",
    )


def test_the_thesis_is_one_value_of_the_registry(tmp_path):
    registered = studies.get_study("thesis")
    assert registered is thesis.THESIS is studies.STUDIES["thesis"]
    assert [a.key for a in registered.axes] == ["environments", "landmarks", "miss_rates"]
    assert registered.managed_parameters == ("environment", "landmarks", "miss_rate", "out")
    assert [(s.name, s.page, s.optional) for s in registered.reports] == [
        ("environments", "environments", False), ("aggregate", "summary", False), ("sensitivity", "sensitivity", True)]
    plan = runsets.make_plan(root=tmp_path, grid={"environments": ["2"]})
    assert plan.name == "thesis" and plan.settings["seeds"] == spec.CANONICAL_SEEDS
    assert [c.config_id for c in plan.configurations][:4] == ["e2-l25-p0.1", "e2-l25-p0.25", "e2-l25-p0.5", "e2-l50-p0.1"]
    assert len(plan.configurations) == 9
    with pytest.raises(ConfigError, match="study: unknown study 'nope'; known studies: .*thesis"):
        studies.get_study("nope")


@pytest.mark.slow
def test_a_second_study_declared_here_runs_end_to_end(tmp_path, monkeypatch, capsys):
    study = _tiny_study(tmp_path / "notebooks")
    monkeypatch.setitem(studies.STUDIES, study.name, study)
    root = tmp_path / "root"
    args = ["sweep", "--study", study.name, "--root", str(root), "--workers", "2"]

    # Its own grid and its own notebook parameters are what is checked, before anything is written.
    for extra, named in ((["--miss-rates", "0.5"], "--miss-rates: the study 'tiny-study' has no such axis"),
                         (["--set", "laps=3"], "--set laps: not a parameter of tiny_configuration.ipynb"),
                         (["--set", "world=2"], "use --worlds"),
                         (["--worlds", "9"], "environment"),
                         (["--sensitivity"], "no optional report 'sensitivity'")):
        assert cli.main([*args, *extra]) == 2
        assert named in capsys.readouterr().err
    assert not root.exists()

    plan = runsets.make_plan(study, root=root)
    assert plan.name == study.name and plan.notebook == study.notebook
    assert plan.settings == {"drop": 0.5, "particles": 5}  # the study's default beats the notebook's
    assert [c.config_id for c in plan.configurations] == ["w1", "w3"]

    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "sweep tiny-study: 2 configurations, 5 particles, on a local process pool with 2 worker(s)" in out
    assert "2 configurations: 2 done, 0 skipped, 0 failed" in out
    data, reports = root / "data" / "runs" / study.name, root / "reports" / study.name
    assert f"reports: {reports / 'overview.html'}" in out
    record = json.loads((data / "sweep.json").read_text())
    assert (record["study"], record["grid"], record["notebook"]) == ("tiny-study", {"worlds": ["1", "3"]},
                                                                    "tiny_configuration.ipynb")
    for cid, world in (("w1", "1"), ("w3", "3")):
        meta = records.read_metadata(data / f"{cid}.parquet")
        expected = _tiny_config({"world": world, "drop": 0.5, "particles": 5}).to_dict()
        assert meta["config"] == json.loads(json.dumps(expected))
        assert meta["code_hash"] == records.code_hash()
        assert (reports / "runs" / f"{cid}.ipynb").is_file() and (reports / "runs" / f"{cid}.html").is_file()
    # The report step read the finished set: 2 configurations x 1 seed x 2 variants.
    headline = pd.read_csv(reports / "tables" / "headline.csv")
    assert sorted(headline["environment"].astype(str).unique()) == ["1", "3"] and len(headline) == 4
    assert (reports / "overview.ipynb").is_file() and (reports / "overview.html").is_file()

    assert cli.main(["status", "--root", str(root)]) == 0
    assert "tiny-study: 2 configurations: 2 done, 0 missing, 0 failed, 0 stale" in capsys.readouterr().out
    assert cli.main([*args, "--no-reports"]) == 0
    assert "2 configurations: 0 done, 2 skipped, 0 failed" in capsys.readouterr().out

    # A run set belongs to its study: the thesis cannot take it over.
    thesis = ["sweep", "--root", str(root), "--name", study.name, "--environments", "1", "--landmarks", "25",
              "--miss-rates", "0.5"]
    assert cli.main(thesis) == 2
    assert "belongs to the study 'tiny-study', not 'thesis'" in capsys.readouterr().err


@pytest.mark.slow
def test_the_dynamic_study_runs_end_to_end_on_a_small_grid(tiny_dynamic_sweep, capsys):
    """``sweep --study dynamic`` on 2 layouts x the vanish scenario x both proposals, 2 seeds, 8 particles: every
    configuration notebook, the aggregate notebook and its pages; the headline table has a verdict
    for every (scenario, association, method, metric), and status and resume know the set."""
    root, args, code, out = tiny_dynamic_sweep
    assert code == 0
    assert "4 configurations: 4 done, 0 skipped, 0 failed" in out  # 2 layouts x both proposals
    assert (root / "reports" / "dynamic" / "summary.html").is_file()
    helps = pd.read_csv(root / "reports" / "dynamic" / "tables" / "when_it_helps.csv")
    methods = len(DYNAMIC_METHODS) - 1  # each against original
    assert len(helps) == 2 * 1 * 2 * methods  # metrics x scenarios x associations x methods
    assert set(helps["method"]) == set(DYNAMIC_METHODS) - {"original"}
    assert set(helps["verdict"]) <= {"helps", "hurts", "equivalent", "inconclusive"}
    from fastslam_lite.analysis.verdicts import contradictions

    assert contradictions(helps).empty
    assert (root / "reports" / "dynamic" / "figures" / "answer.png").is_file()
    refs = pd.read_csv(root / "reports" / "dynamic" / "tables" / "references.csv")
    assert list(refs["scenario"]) == ["vanish"]
    assert (refs["true-map"] < refs["dead-reckoning"]).all()
    # FastSLAM 2.0's verdicts beside FastSLAM 1.0's, row for row.
    helps2 = pd.read_csv(root / "reports" / "dynamic" / "tables" / "when_it_helps_fastslam2.csv")
    keys = ["metric", "scenario", "association", "method"]
    assert sorted(map(tuple, helps2[keys].to_numpy())) == sorted(map(tuple, helps[keys].to_numpy()))
    changes = pd.read_csv(root / "reports" / "dynamic" / "tables" / "verdict_changes_fastslam2.csv")
    both = helps.merge(helps2, on=keys, suffixes=("_1", "_2"))
    assert len(changes) == len(helps)
    assert int(changes["changed"].sum()) == int((both["verdict_1"] != both["verdict_2"]).sum())
    filters = pd.read_csv(root / "reports" / "dynamic" / "tables" / "filters.csv")
    assert list(filters["proposal"]) == ["fastslam1", "fastslam2"]
    assert cli.main(["status", "--root", str(root)]) == 0
    assert "dynamic: 4 configurations: 4 done" in capsys.readouterr().out
    assert cli.main([*args, "--no-reports"]) == 0
    assert "4 configurations: 0 done, 4 skipped, 0 failed" in capsys.readouterr().out
