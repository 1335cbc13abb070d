"""The interactive configuration notebook as a user runs it: its default output file and its prune report."""

import json
import re
from pathlib import Path

import base64
import io

import nbformat
import pandas as pd
import papermill as pm
import pytest
from PIL import Image

from fastslam_lite.analysis import plots
from fastslam_lite.experiment import records
from fastslam_lite.experiment.config import VARIANTS, ExperimentConfig, load_world
from fastslam_lite.experiment.run import run_configuration

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "10_configuration.ipynb"
TINY = {"landmarks": 25, "miss_rate": 0.5, "seeds": 1, "particles": 6, "laps": 2}


def _run(tmp_path, tag, **parameters):
    cwd = tmp_path / "notebooks"  # the notebook's ../data is then tmp_path/data
    cwd.mkdir(exist_ok=True)
    out = tmp_path / f"{tag}.ipynb"
    pm.execute_notebook(str(NOTEBOOK), str(out), parameters={**TINY, **parameters}, kernel_name="python3",
                        progress_bar=False, log_output=False, cwd=str(cwd))
    return nbformat.read(out, as_version=4)


def _stdout(nb):
    """What the notebook printed or showed as text (streams and Markdown outputs)."""
    return "".join(o.get("text", "") + o.get("data", {}).get("text/markdown", "") + "\n"
                   for c in nb.cells if c.cell_type == "code" for o in c.outputs)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """The notebook run once at the tiny defaults: its folder and the executed notebook."""
    folder = tmp_path_factory.mktemp("configuration")
    return folder, _run(folder, "a")


@pytest.mark.slow
def test_default_output_is_named_after_the_configuration_and_prunes_are_printed(default_run):
    tmp_path, first = default_run
    _run(tmp_path, "b", ellipse_threshold=0.05)
    files = sorted((tmp_path / "data" / "runs" / "lab").glob("*.parquet"))
    assert len(files) == 2, "a tweaked configuration overwrote the other one's file"
    for f in files:
        meta = records.read_metadata(f)
        assert f.name.startswith(f"{meta['config']['environment']}-l25-p0.5-")
    thresholds = sorted(records.read_metadata(f)["config"]["ellipse_threshold"] for f in files)
    assert thresholds == [0.05, 0.5]
    # The printed prunes per variant are the parquet file's, summed independently here.
    printed = dict(re.findall(r"([a-z-]+) (\d+)", _stdout(first).split("prunes per variant")[1].splitlines()[0]))
    default = next(f for f in files if records.read_metadata(f)["config"]["ellipse_threshold"] == 0.5)
    df = pd.read_parquet(default)
    expected = {v: str(int(n)) for v, n in df.groupby("variant")["pruned"].sum().items()}
    assert printed == expected and set(printed) == set(VARIANTS)


@pytest.mark.slow
def test_the_figures_are_shown_whole_as_laid_out(default_run):
    # Each figure inline is its whole canvas (drawn once), not cropped to its ink: the pixel sizes
    # are those of the same figures drawn here, at the inline backend's 100 dpi.
    _, nb = default_run
    shown = [Image.open(io.BytesIO(base64.b64decode(o["data"]["image/png"]))).size
             for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    config = ExperimentConfig(**TINY)
    df, result = run_configuration(config, return_result=True)
    figures = [plots.error_over_time(df, seed=config.first_seed),
               plots.map_figure(load_world(config), df, result, config, seed=config.first_seed)]
    for fig in figures:
        fig.set_dpi(100)
    assert shown == [fig.canvas.get_width_height() for fig in figures]
    plots.plt.close("all")


def test_the_suggested_threshold_changes_the_result_and_0_3_does_not():
    """The parameter comment's example: P00*P11 grows by factor^2 = 4 per miss, so 0.3 prunes the
    landmarks that 0.5 prunes before they return (same errors), while 0.05 prunes more and changes them."""
    cell = next(c for c in json.loads(NOTEBOOK.read_text())["cells"] if "parameters" in c["metadata"].get("tags", []))
    line = next(x for x in "".join(cell["source"]).splitlines() if x.startswith("ellipse_threshold"))
    assert "try 0.05" in line
    runs = {}
    for t in (0.5, 0.3, 0.05):
        config = ExperimentConfig(environment="5", landmarks=50, miss_rate=0.25, seeds=1,
                                             variants=("ellipse",), ellipse_threshold=t)
        df = run_configuration(config)
        runs[t] = (df["position_error"].to_numpy(), int(df["pruned"].sum()))
    assert (runs[0.3][0] == runs[0.5][0]).all()
    assert runs[0.05][1] > runs[0.5][1] and not (runs[0.05][0] == runs[0.5][0]).all()
