"""The notebooks: committed clean, one parameters cell, and they run end to end with papermill.

The execution tests use a tiny configuration (6 particles, 2 seeds, 2 laps, 25 landmarks) so that
a notebook takes a few seconds, most of it the kernel's start.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import papermill as pm
import pytest
from scipy import stats as st

from fastslam_lite.analysis import metrics, tables
from fastslam_lite.experiment import records
from fastslam_lite.experiment.config import VARIANTS, ExperimentConfig
from fastslam_lite.study import notebooks, thesis, thesis_claims

NOTEBOOK_DIR = Path(__file__).resolve().parents[2] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
TINY = {"landmarks": 25, "miss_rate": 0.5, "seeds": 2, "particles": 6, "laps": 2}


def _execute(name, out_nb, cwd, **parameters):
    pm.execute_notebook(str(NOTEBOOK_DIR / name), str(out_nb), parameters=parameters, kernel_name="python3",
                        progress_bar=False, log_output=False, cwd=str(cwd))
    return nbformat.read(out_nb, as_version=4)


def _outputs(nb, kind):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
            if kind in o.get("data", {}) or o.get("output_type") == kind]


def test_the_notebooks_are_there():
    assert [p.name for p in NOTEBOOKS] == ["00_environments.ipynb", "10_configuration.ipynb", "20_aggregate.ipynb",
                                           "30_sensitivity.ipynb", "40_dynamic.ipynb", "50_real_configuration.ipynb",
                                           "60_real.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name}: a code cell holds outputs"
            assert cell.execution_count is None, f"{path.name}: a code cell holds an execution count"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_one_parameters_cell_of_commented_literals(path):
    nb = nbformat.read(path, as_version=4)
    tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1 and tagged[0].cell_type == "code"
    lines = [ln for ln in tagged[0].source.splitlines() if ln.strip()]
    for line in lines:
        assert "  # " in line, f"{path.name}: parameter line without a comment: {line!r}"
        # Papermill's own parser gives up on a line with a second '=' (e.g. in its comment).
        assert line.count("=") == 1, f"{path.name}: {line!r}"
    # Plain literals only (notebooks.notebook_parameters reads them without running anything) ...
    params = notebooks.notebook_parameters(path)
    assert len(params) == len(lines)
    # ... and papermill sees the same names.
    assert list(pm.inspect_notebook(str(path))) == list(params)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_starts_with_a_title_and_defines_nothing(path):
    nb = nbformat.read(path, as_version=4)
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    for cell in nb.cells:
        if cell.cell_type == "code":
            for node in ast.walk(ast.parse(cell.source)):
                assert not isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.Lambda)), \
                    f"{path.name}: code belongs in the package, not in a notebook cell"


def test_configuration_defaults_are_a_valid_config():
    params = notebooks.notebook_parameters(NOTEBOOK_DIR / "10_configuration.ipynb")
    config = ExperimentConfig.from_parameters({k: v for k, v in params.items() if k != "out"})
    assert config.variants == VARIANTS
    assert set(thesis.THESIS.managed_parameters) <= set(params)


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """10_configuration on two tiny configurations, then 20_aggregate on the two files."""
    root = tmp_path_factory.mktemp("notebooks")
    runs = root / "data" / "runs" / "nbtest"
    books, params = {}, {}
    for env in ("1", "2"):
        p = {**TINY, "environment": env, "out": str(runs / f"e{env}.parquet")}
        books[env] = _execute("10_configuration.ipynb", root / f"config{env}.ipynb", root, **p)
        params[env] = p
    books["aggregate"] = _execute("20_aggregate.ipynb", root / "aggregate.ipynb", root, run_set="nbtest",
                                  data_dir="data/runs", reports_dir="reports")
    return root, runs, books, params


@pytest.mark.slow
def test_configuration_notebook_writes_its_run_file(executed):
    root, runs, books, params = executed
    for env in ("1", "2"):
        df, meta = records.read_run(runs / f"e{env}.parquet")
        assert set(df.columns) == set(records.SCHEMA)
        # 2 seeds x 4 variants, every observation step of two laps.
        assert df.groupby(["seed", "variant"]).ngroups == 8
        assert set(df["variant"]) == set(VARIANTS) and set(df["seed"]) == {0, 1}
        assert df["lap"].max() == 2 and len(df) == 8 * df.groupby(["seed", "variant"]).size().iloc[0]
        assert (df["environment"] == env).all() and (df["landmarks"] == 25).all()
        assert np.isfinite(df["position_error"]).all()
        # The notebook builds the same configuration as the sweep's validation does.
        given = {**notebooks.notebook_parameters(NOTEBOOK_DIR / "10_configuration.ipynb"), **params[env]}
        expected = ExperimentConfig.from_parameters({k: v for k, v in given.items() if k != "out"})
        assert meta["config"] == json.loads(json.dumps(expected.to_dict()))
        assert meta["code_hash"] == records.code_hash()
        # Two figures (error over time, maps) and the last-lap table of 2 seeds x 4 variants.
        nb = books[env]
        assert len(_outputs(nb, "image/png")) == 2
        assert not _outputs(nb, "error")
        table = metrics.headline(df).pivot_table(index="seed", columns="variant", values="last_lap_error")
        assert table.shape == (2, 4)


@pytest.mark.slow
def test_aggregate_notebook_writes_figure_and_tables(executed):
    root, runs, books, _ = executed
    out = root / "reports" / "nbtest"
    for name in ("figure4.png", "figure4.svg"):
        assert (out / "figures" / name).stat().st_size > 1000
    for name in ("table1", "table1_by_miss_rate", "last_lap_error_means"):
        assert (out / "tables" / f"{name}.csv").is_file() and (out / "tables" / f"{name}.md").is_file()
    assert (out / "tables" / "per_run_metrics.csv").is_file()  # every run's metrics, renamed from "headline"
    # Wall times go to the machine folder, never among the committed tables.
    assert (out / "machine" / "seconds_per_variant.csv").is_file()
    assert not list((out / "tables").glob("seconds*"))
    for name in ("forest.png", "forest.svg"):
        assert (out / "figures" / name).stat().st_size > 1000
    assert len(_outputs(books["aggregate"], "image/png")) == 2  # figure 4 and the forest plot
    # The findings box comes first among the outputs, the answer figure beside it; the verdict rule
    # right under the figure at full size.
    outputs = [o for c in books["aggregate"].cells if c.cell_type == "code" for o in c.outputs]
    box = outputs[0]["data"]["text/html"]
    assert 'class="findings"' in box and 'src="data:image/png;base64,' in box
    assert "image/png" in outputs[1]["data"] and "Verdict rule" in outputs[2]["data"]["text/markdown"]
    assert not list(out.rglob(".*.tmp*")), "a temporary file was left behind"
    md = (out / "tables" / "table1.md").read_text()
    assert md.startswith("| pairing | method |") and "0.002" in md and "0.422" in md
    assert thesis_claims.CLUSTER_PAIRING in md and "ratio [CI]" in md and "p (verdict)" in md
    # Every p-value cell of the Markdown is the CSV's value written as tables.format_p writes it.
    csv = pd.read_csv(out / "tables" / "table1.csv")
    rows = [line.split(" | ") for line in md.splitlines()[2:]]
    header = md.splitlines()[0].strip("| ").split(" | ")
    for column, short in (("t_p", "t-test p"), ("p_verdict", "p (verdict)")):
        cells = [r[header.index(short)].strip(" |") for r in rows]
        assert cells == [tables.format_p(v) for v in csv[column]]
    first = pd.read_csv(out / "tables" / "first_difference.csv")
    assert set(first["variant"]) == {"original-nomiss", "counter", "ellipse"} and len(first) == 3 * 2 * 2


@pytest.mark.slow
def test_table1_equals_scipy_ttest_rel(executed):
    """Table 1's t statistics and p-values are scipy.stats.ttest_rel on the headline metric, for
    the thesis's pairing (every configuration and seed) and the primary one (seeds averaged)."""
    root, runs, _, _ = executed
    head = pd.concat([metrics.headline(pd.read_parquet(p)) for p in sorted(runs.glob("*.parquet"))])
    table = pd.read_csv(root / "reports" / "nbtest" / "tables" / "table1.csv")
    wide = head.pivot_table(index=["environment", "landmarks", "miss_rate", "seed"], columns="variant",
                            values="last_lap_error")
    by_config = wide.groupby(level=["environment", "landmarks", "miss_rate"]).mean()
    for pairing, data in ((thesis_claims.PAIRINGS["seed"], wide), (thesis_claims.PAIRINGS["configuration"], by_config)):
        for method in ("counter", "ellipse"):
            row = table[(table["pairing"] == pairing) & (table["method"] == method)].iloc[0]
            with np.errstate(all="ignore"):
                ref = st.ttest_rel(data[method], data["original"])
            assert row["n"] == len(data)
            np.testing.assert_allclose([row["t_stat"], row["t_p"]], [ref.statistic, ref.pvalue], rtol=1e-12)
            assert row["thesis_p"] == thesis_claims.THESIS_P[method]


@pytest.mark.slow
def test_environments_notebook(tmp_path):
    nb = _execute("00_environments.ipynb", tmp_path / "env.ipynb", tmp_path, out_dir="layouts", figures_dir="figs")
    assert len(list((tmp_path / "layouts").glob("env*_*.csv"))) == 18
    for name in ("figure1_environments", "figure2_densities"):
        assert (tmp_path / "figs" / f"{name}.png").is_file() and (tmp_path / "figs" / f"{name}.svg").is_file()
    assert len(_outputs(nb, "image/png")) == 2
    assert any("mean in view" in o["data"].get("text/html", "") for o in _outputs(nb, "text/html"))


@pytest.mark.slow
def test_sensitivity_notebook_writes_what_the_package_computes(tmp_path):
    from fastslam_lite.study import sensitivity

    params = dict(environments=["3"], seeds=1, particles=6, counter_thresholds=[0.5, 2.0],
                  ellipse_thresholds=[0.01, 0.5], ellipse_factors=[1.5, 3.0], miss_rates=[0.5], workers=1)
    _execute("30_sensitivity.ipynb", tmp_path / "s.ipynb", NOTEBOOK_DIR, reports_dir=str(tmp_path / "rep"), **params)
    for name in ("sensitivity", "miss_models"):
        assert (tmp_path / "rep" / "figures" / f"{name}.png").stat().st_size > 0
        assert (tmp_path / "rep" / "tables" / f"{name}.md").is_file()
    table = pd.read_csv(tmp_path / "rep" / "tables" / "sensitivity.csv")
    direct = sensitivity.summarise(sensitivity.parameter_sweep(
        environments=("3",), seeds=1, particles=6, counter_thresholds=(0.5, 2.0),
        ellipse_thresholds=(0.01, 0.5), ellipse_factors=(1.5, 3.0)))
    merged = table.merge(direct, on="variant", suffixes=("_nb", "_direct"))
    assert len(merged) == len(direct) == 1 + 2 + 2 + 2 + 2
    np.testing.assert_allclose(merged["median_normalised_nb"], merged["median_normalised_direct"], rtol=1e-3)


def test_notebooks_read_run_sets_through_results_not_sweep():
    """The aggregate reads its set with runfiles.load_run_set; sweep keeps no re-export for it."""
    from fastslam_lite.study import sweep

    assert not hasattr(sweep, "load_run_set")
    for path in NOTEBOOKS:
        cells = nbformat.read(path, as_version=4).cells
        imported = {alias.name for c in cells if c.cell_type == "code" for node in ast.walk(ast.parse(c.source))
                    if isinstance(node, ast.ImportFrom) and node.module == "fastslam_lite" for alias in node.names}
        assert "sweep" not in imported, path.name
    source = "\n".join(c.source for c in nbformat.read(NOTEBOOK_DIR / "20_aggregate.ipynb", as_version=4).cells)
    assert "runfiles.load_run_set(" in source


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_provenance_comes_last(path):
    """A reader meets the results first: the provenance is the last section of every notebook."""
    cells = nbformat.read(path, as_version=4).cells
    headings = [i for i, c in enumerate(cells) if c.cell_type == "markdown" and c.source.startswith("## ")]
    assert cells[headings[-1]].source.splitlines()[0] == "## Provenance"
    shown = {"20_aggregate": "Markdown(runfiles.provenance_line(runs, command))",
             "40_dynamic": "Markdown(runfiles.provenance_line(runs, command))",
             "10_configuration": "Markdown(runfiles.provenance_line())",
             "50_real_configuration": "Markdown(runfiles.provenance_line())",
             "60_real": "Markdown(runfiles.provenance_line())"}.get(path.stem, "Markdown(runfiles.provenance_line(command=command))")
    assert [i for i, c in enumerate(cells) if c.cell_type == "code" and c.source.strip() == shown] == [len(cells) - 1]
