"""The edited-template trap: a configuration notebook that differs from its committed version (a
JupyterLab autosave of a tweak) is detected, warned about by name, and named in the refusal of a
set it would redefine; without git the sweep goes on as before.

Each test works on a git repository made in a temporary folder with a copy of the thesis's
configuration notebook committed in it.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import nbformat
import pytest

from fastslam_lite import cli
from fastslam_lite.errors import ConfigError
from fastslam_lite.study import runsets, sweep, thesis
from fastslam_lite.study.notebooks import parameters_cell

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
GRID = {"environments": ["1"], "landmarks": [25], "miss_rates": [0.5]}
CLI_GRID = ["--environments", "1", "--landmarks", "25", "--miss-rates", "0.5"]


def _git(repo, *args):
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@example.org", *args], cwd=repo, check=True,
                   capture_output=True)


@pytest.fixture
def repo(tmp_path):
    """A repository holding notebooks/10_configuration.ipynb as committed."""
    repo = tmp_path / "repo"
    (repo / "notebooks").mkdir(parents=True)
    shutil.copy(thesis.THESIS.notebook, repo / "notebooks" / "10_configuration.ipynb")
    _git(repo, "init", "-q")
    _git(repo, "add", "notebooks/10_configuration.ipynb")
    _git(repo, "commit", "-q", "-m", "the notebook")
    return repo


def _tweak(path, old="ellipse_threshold = 0.5 ", new="ellipse_threshold = 0.05 ", saved_outputs=True):
    """Change a line of the parameters cell as a user in JupyterLab would, who also ran the cell."""
    nb = nbformat.read(path, as_version=4)
    cell = parameters_cell(nb)
    assert old in cell.source
    cell.source = cell.source.replace(old, new)
    if saved_outputs:  # an autosave keeps outputs and counts; they are no difference of the template
        cell.execution_count = 1
        nb.cells[-1].outputs = [nbformat.v4.new_output("stream", name="stdout", text="ran\n")]
    nbformat.write(nb, path)


def test_an_unchanged_notebook_has_no_changes(repo):
    notebook = repo / "notebooks" / "10_configuration.ipynb"
    assert runsets.notebook_changes(notebook) == ()
    plan = runsets.make_plan(root=repo, notebook=notebook, grid=GRID)
    assert plan.notebook_changes == () and plan.notebook_note() == ""


def test_a_tweaked_parameter_and_code_are_named(repo):
    notebook = repo / "notebooks" / "10_configuration.ipynb"
    _tweak(notebook)
    assert runsets.notebook_changes(notebook) == ("ellipse_threshold = 0.05 (committed: 0.5)",)
    plan = runsets.make_plan(root=repo, notebook=notebook, grid=GRID)
    assert plan.settings["ellipse_threshold"] == 0.05  # the sweep does run the notebook as it is ...
    note = plan.notebook_note()  # ... but says so
    assert "10_configuration.ipynb differs from its committed version" in note and "ellipse_threshold = 0.05" in note
    assert "--set" in note and "--notebook" in note
    assert plan.record()["notebook_changes"] == ["ellipse_threshold = 0.05 (committed: 0.5)"]
    # A changed code cell and a new parameter count too.
    nb = nbformat.read(notebook, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("print('mine')"))
    parameters_cell(nb).source += "\nextra = 1  # a new parameter"
    nbformat.write(nb, notebook)
    assert runsets.notebook_changes(notebook) == ("ellipse_threshold = 0.05 (committed: 0.5)",
                                                  "extra = 1 (not in the committed version)",
                                                  "its code cells differ")


def test_the_sweep_warns_and_names_the_notebook_in_its_refusal(repo, capsys, monkeypatch):
    notebook = repo / "notebooks" / "10_configuration.ipynb"
    args = ["sweep", "--root", str(repo), "--name", "thesis", "--notebook", str(notebook), *CLI_GRID]
    ran = []

    def fake_sweep(plan, **kwargs):  # what the sweep would do first: record the set
        ran.append(plan)
        plan.record_path.parent.mkdir(parents=True, exist_ok=True)
        plan.record_path.write_text(json.dumps(plan.record()))
        return sweep.SweepSummary(plan.name, len(plan.configurations))

    monkeypatch.setattr(cli, "run_sweep", fake_sweep)
    assert cli.main(args) == 0  # the committed notebook: no warning
    assert "warning" not in capsys.readouterr().err
    _tweak(notebook)
    before = sorted(p for p in repo.rglob("*") if ".git" not in p.parts)
    # The same set again, as `make reproduce` would: refused, and the refusal names the notebook.
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "exists with other parameters: ellipse_threshold = 0.05 (the set has 0.5)" in err
    assert "notebooks/10_configuration.ipynb differs from its committed version" in err
    assert "ellipse_threshold = 0.05 (committed: 0.5)" in err
    assert sorted(p for p in repo.rglob("*") if ".git" not in p.parts) == before and len(ran) == 1
    # A new set runs with the tweak, after a warning that names the notebook and the parameter.
    assert cli.main([*args, "--name", "tweaked"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "10_configuration.ipynb differs from its committed version" in err
    assert "ellipse_threshold = 0.05 (committed: 0.5)" in err
    assert ran[-1].settings["ellipse_threshold"] == 0.05


def test_without_git_the_sweep_goes_on(repo, tmp_path, monkeypatch):
    notebook = repo / "notebooks" / "10_configuration.ipynb"
    _tweak(notebook)
    # Not in a repository: a copy elsewhere (docs/usage.md's safe way to tweak).
    copy = tmp_path / "elsewhere" / "mine.ipynb"
    copy.parent.mkdir()
    shutil.copy(notebook, copy)
    assert runsets.notebook_changes(copy) is None
    # No git program at all.
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert runsets.notebook_changes(notebook) is None
    plan = runsets.make_plan(root=repo, notebook=notebook, grid=GRID)
    assert plan.notebook_changes is None and plan.notebook_note() == ""
    assert plan.settings["ellipse_threshold"] == 0.05
    # And a refusal of another set stays what it was.
    plan.record_path.parent.mkdir(parents=True)
    plan.record_path.write_text(json.dumps(plan.record()))
    with pytest.raises(ConfigError, match=r"exists with other parameters: particles = 7 \(the set has 100\)\. "
                                          r"A set is never redefined.*resume it$"):
        runsets.make_plan(root=repo, notebook=notebook, grid=GRID, particles=7)
