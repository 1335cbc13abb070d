"""The files made from declarations: the configuration notebooks' parameters cells and
``docs/parameters.md`` (from :class:`~fastslam_lite.experiment.config.ExperimentConfig` and, for the
real-data study, :class:`~fastslam_lite.experiment.real_config.RealConfig`), and
``docs/run-records.md`` (from :data:`~fastslam_lite.experiment.records.SCHEMA` and the real-data
study's ``REAL_SCHEMA``).  ``make parameters``
(``python -m fastslam_lite.study.derived``) rewrites them; a test fails while one differs from what its
declaration makes.
"""

from __future__ import annotations

import json
from pathlib import Path

from fastslam_lite.experiment import parameters
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.real_config import REAL_SCHEMA, RealConfig
from fastslam_lite.experiment.records import METADATA_KEY, SCHEMA
from fastslam_lite.files import atomic_write_text
from fastslam_lite.study.spec import NOTEBOOKS, OUT_PARAMETER

REPOSITORY = NOTEBOOKS.parent
CONFIGURATION_NOTEBOOK = NOTEBOOKS / "10_configuration.ipynb"
REAL_CONFIGURATION_NOTEBOOK = NOTEBOOKS / "50_real_configuration.ipynb"
PARAMETERS_DOC = REPOSITORY / "docs" / "parameters.md"
RUN_RECORDS_DOC = REPOSITORY / "docs" / "run-records.md"
#: The configuration notebook's one parameter that is not the configuration's: where it writes.
OUT_LINE = {OUT_PARAMETER: (None, "output parquet file; None: ../data/runs/lab/ named after the configuration "
                                  "(never overwritten by another one)")}

DOC_HEAD = """# Parameters

Every parameter of a configuration, as `fastslam_lite/experiment/config.py` declares it: the
configuration notebook's parameters cell (`notebooks/10_configuration.ipynb`), the options of
`fastslam-lite run` (`--name-with-dashes`) and the names `fastslam-lite sweep --set NAME=VALUE`
takes. This page is made from the declaration (`make parameters`); a test fails when they differ.
The columns marked in the declaration (`environment`, `landmarks`, `miss_rate`, `scenario`,
`association`) are also columns of every run table; all of them are in each run file's metadata
(`docs/run-records.md`).

"""


REAL_OUT_LINE = {OUT_PARAMETER: (None, "output parquet file; None: ../data/runs/lab/ named after the recording "
                                       "and a digest of every parameter")}

REAL_HEAD = """
## The real-data study

The parameters of a run on a recording (`fastslam_lite/experiment/real_config.py`, `RealConfig`):
the parameters cell of `notebooks/50_real_configuration.ipynb` and the names `fastslam-lite sweep
--study real --set NAME=VALUE` takes (`--recordings` sets the grid). `recording` is also a column of
its run tables ([real-data.md](real-data.md#the-study-on-real-robots)).

"""


def configuration_cell() -> str:
    """The configuration notebook's parameters cell, as the declaration makes it."""
    return parameters.notebook_cell(ExperimentConfig, OUT_LINE)


def real_configuration_cell() -> str:
    """The real-data configuration notebook's parameters cell, as :class:`RealConfig` makes it."""
    return parameters.notebook_cell(RealConfig, REAL_OUT_LINE)


def parameters_doc() -> str:
    """``docs/parameters.md`` as the declarations make it."""
    return DOC_HEAD + parameters.markdown_table(ExperimentConfig) + REAL_HEAD + parameters.markdown_table(RealConfig)


def run_records_doc() -> str:
    """``docs/run-records.md``: the run file's metadata and one row per column of the schema."""
    head = f"""# Run records

One parquet file per configuration, one row per (variant, association, seed, observation step): what
`fastslam-lite run` writes and every sweep stores under `data/runs/<set>/`. Read one with
`pandas.read_parquet`, its metadata with `fastslam_lite.experiment.records.read_run`. The metadata
(key `{METADATA_KEY.decode()}`) holds every parameter of the configuration (`docs/parameters.md`), the
filter's wall time, the package version, a hash of the package source (`code_hash`, every subpackage),
the git commit and whether the tree was dirty, and the SHA-256 of `environment.lock`. This page is
made from `fastslam_lite/experiment/records.py` (`make parameters`).

| column | meaning |
| --- | --- |
"""
    real = """
## The real-data study

One parquet file per recording, one row per (variant, association, seed, scan)
(`fastslam_lite/experiment/real_config.py`, `REAL_SCHEMA`). Its metadata holds, besides the above,
`final_maps` (per run: the best particle's final map `x`, `y`, `id` and the prunes of each true
landmark), `landmarks` (the Vicon landmarks, or null) and `models` (the noise, field of view,
detection probability and MRCLAM's fitted detection table `bin_edges_range`, `bin_edges_bearing`,
`pd`, `trials`).

| column | meaning |
| --- | --- |
"""
    return (head + "".join(f"| `{column}` | {meaning} |\n" for column, meaning in SCHEMA.items())
            + real + "".join(f"| `{column}` | {meaning} |\n" for column, meaning in REAL_SCHEMA.items()))


def write_configuration_cell(notebook: Path = CONFIGURATION_NOTEBOOK, source: str | None = None) -> bool:
    """Replace the notebook's parameters cell by ``source`` (default :func:`configuration_cell`);
    True if it changed.

    The file is edited as JSON, keeping the repository's layout (one-space indents, sources as lists
    of lines, no outputs)."""
    nb = json.loads(notebook.read_text())
    cells = [c for c in nb["cells"] if "parameters" in c.get("metadata", {}).get("tags", [])]
    if len(cells) != 1:
        raise ValueError(f"{notebook.name}: needs exactly one cell tagged 'parameters', found {len(cells)}")
    source = configuration_cell() if source is None else source
    if "".join(cells[0]["source"]) == source:
        return False
    cells[0]["source"] = source.splitlines(keepends=True)
    atomic_write_text(notebook, json.dumps(nb, indent=1, ensure_ascii=False) + "\n")
    return True


def main() -> None:
    changed = [CONFIGURATION_NOTEBOOK.name] if write_configuration_cell() else []
    if write_configuration_cell(REAL_CONFIGURATION_NOTEBOOK, real_configuration_cell()):
        changed.append(REAL_CONFIGURATION_NOTEBOOK.name)
    for path, text in ((PARAMETERS_DOC, parameters_doc()), (RUN_RECORDS_DOC, run_records_doc())):
        if not path.is_file() or path.read_text() != text:
            atomic_write_text(path, text)
            changed.append(path.name)
    print(f"rewrote {', '.join(changed)}" if changed else "every derived file is current")


if __name__ == "__main__":
    main()
