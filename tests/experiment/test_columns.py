"""The parameters a study varies are columns of its run tables, as the declaration says."""

import numpy as np

from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.parameters import declared
from fastslam_lite.experiment.real_config import REAL_SCHEMA, RealConfig
from fastslam_lite.experiment.records import DECLARED_COLUMNS, SCHEMA
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.study.studies import STUDIES


def test_every_axis_of_every_study_is_a_declared_column():
    columns = {name for name, (_, p) in declared(ExperimentConfig).items() if p.column}
    real_columns = {name for name, (_, p) in declared(RealConfig).items() if p.column}
    for study in STUDIES.values():
        # A study's configuration class is the one its ``configure`` classmethod builds.
        own = real_columns if getattr(study.configure, "__self__", None) is RealConfig else columns
        for axis in study.axes:
            assert axis.parameter in own, (study.name, axis.parameter)
    assert columns <= set(SCHEMA)
    assert real_columns <= set(REAL_SCHEMA)


def test_a_declared_column_is_in_every_row(monkeypatch):
    # Declare one more parameter a column (as a later issue would) and run: its value fills a column.
    import fastslam_lite.experiment.run as run

    monkeypatch.setattr(run, "DECLARED_COLUMNS", DECLARED_COLUMNS + ("particles",))
    monkeypatch.setitem(SCHEMA, "particles", "N, particles per run")
    df = run_configuration(ExperimentConfig(environment="1", landmarks=25, seeds=1, particles=3, laps=2,
                                            variants=("original",), references=("dead-reckoning",)))
    assert set(df.columns) == set(SCHEMA) and np.all(df["particles"] == 3)
