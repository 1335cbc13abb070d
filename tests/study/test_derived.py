"""The files made from declarations are current: the configuration notebook's parameters cell,
docs/parameters.md and docs/run-records.md (``make parameters`` rewrites them)."""

import ast

from fastslam_lite.experiment import parameters
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.records import SCHEMA
from fastslam_lite.study import derived
from fastslam_lite.study.notebooks import notebook_parameters

HINT = "run `make parameters` to rewrite it from the declaration"


def test_the_notebooks_parameters_cell_is_the_declaration():
    import json

    nb = json.loads(derived.CONFIGURATION_NOTEBOOK.read_text())
    [cell] = [c for c in nb["cells"] if "parameters" in c["metadata"].get("tags", [])]
    assert "".join(cell["source"]) == derived.configuration_cell(), HINT


def test_the_cell_holds_every_parameter_with_its_default_and_help():
    # Independently of how the cell is written: parse it and compare with the dataclass fields.
    params = notebook_parameters(derived.CONFIGURATION_NOTEBOOK)
    fields = parameters.declared(ExperimentConfig)
    assert list(params) == [*fields, "out"]
    for name, (f, p) in fields.items():
        default = list(f.default) if isinstance(f.default, tuple) else f.default
        assert params[name] == default, name
    source = derived.configuration_cell()
    for line, (name, (_, p)) in zip(source.splitlines(), fields.items()):
        assert ast.parse(line).body[0].targets[0].id == name and p.help in line


def test_the_docs_are_the_declarations():
    assert derived.PARAMETERS_DOC.read_text() == derived.parameters_doc(), HINT
    assert derived.RUN_RECORDS_DOC.read_text() == derived.run_records_doc(), HINT
    doc = derived.PARAMETERS_DOC.read_text()
    for name in parameters.declared(ExperimentConfig):
        assert f"| `{name}` |" in doc, name
    for column, meaning in SCHEMA.items():
        assert f"| `{column}` | {meaning} |" in derived.RUN_RECORDS_DOC.read_text(), column
