"""What a study is, as data: :class:`Axis` (one grid dimension), :class:`ReportStep` and
:class:`ReportContext` (a notebook executed on a finished run set), :class:`Study` (a name, a
configuration notebook, the axes, how its parameters become a configuration, the report steps).  A
new study is one more :class:`Study` value in :mod:`fastslam_lite.study.studies`; the run-set,
executor and sweep machinery take any study."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


#: The parameter through which the sweep tells every configuration notebook where to write its
#: run table; the notebook must write it with :func:`fastslam_lite.experiment.write_parquet`.
OUT_PARAMETER = "out"


def value_text(value) -> str:
    """A grid value as it appears in file names and help texts: ``0.25``, ``25``, ``5``."""
    return f"{value:g}" if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class Axis:
    """One dimension of a study's grid.

    Attributes
    ----------
    parameter : str
        The configuration notebook's parameter that this axis sets per configuration.
    key : str
        Its name in the grid (``sweep.json``) and, with ``-`` for ``_``, its command-line flag.
    values : tuple
        The study's default values.
    kind : type
        ``str``, ``int`` or ``float``: how the command line reads a value.
    prefix : str
        Its part of a configuration's file stem: prefix and value (``e5``, ``p0.25``).
    label : str
        What the values are, for help texts (``landmark densities``).
    """

    parameter: str
    key: str
    values: tuple
    kind: type
    prefix: str
    label: str

    @property
    def flag(self) -> str:
        return "--" + self.key.replace("_", "-")


@dataclass(frozen=True)
class ReportContext:
    """What a report step's parameters may depend on: the run set, its folders, the sweep's options.

    The report notebook's kernel runs in ``root``; :meth:`relative` gives a folder as a path from
    there, so that the parameters a page shows name no machine's absolute path.  ``command`` is the
    command that started the sweep, for the pages' provenance line.
    """

    name: str
    root: Path
    data_dir: Path
    reports_dir: Path
    settings: Mapping[str, Any]
    allow_mixed: bool
    workers: int
    command: str = ""

    def relative(self, path) -> str:
        """``path`` relative to ``root`` (the kernel's working folder), in POSIX form."""
        return Path(os.path.relpath(Path(path), self.root)).as_posix()


@dataclass(frozen=True)
class ReportStep:
    """A notebook that the sweep executes on a run set once its configurations are computed.

    Attributes
    ----------
    name : str
        The step's name in the sweep's summary (its failures and seconds).
    notebook : Path
    page : str
        File stem of the executed notebook and its HTML under ``reports/NAME/``.
    parameters : callable
        :class:`ReportContext` -> the notebook's parameters; the kernel runs in the set's root
        folder, so paths may be relative to it (:meth:`ReportContext.relative`).
    needs_every_configuration : bool
        Skipped while a configuration of the set has failed (an analysis of part of the grid would
        look like one of the whole).
    optional : bool
        Runs only when asked for, with the command-line flag ``--<name>``.
    description : str
        Help text of that flag.
    """

    name: str
    notebook: Path
    page: str
    parameters: Callable[[ReportContext], dict]
    needs_every_configuration: bool = False
    optional: bool = False
    description: str = ""


@dataclass(frozen=True)
class Study:
    """Everything the sweep needs to know about one study.

    Attributes
    ----------
    name : str
        The study's name, and the default name of its run set.
    notebook : Path
        The configuration notebook: executed once per grid point with the axes' parameters and
        :data:`OUT_PARAMETER` set; every other parameter of its ``parameters`` cell is a setting
        that the user may change (``--set``) and that every configuration of a set shares.
    axes : tuple of Axis
        The grid, in the order configurations are listed and submitted.
    configure : callable
        The notebook's parameters -> the configuration the notebook builds from them, an object
        with ``to_dict()`` whose value the notebook's run table stores as its ``config`` (that is
        how a finished configuration is recognised); refuses bad values with
        :class:`~fastslam_lite.errors.ConfigError`.
    neutral : mapping
        The neutral value of each notebook parameter (:func:`fastslam_lite.experiment.parameters.neutral_values`):
        a run set recorded before a parameter existed is the same set when its value now is neutral.
    defaults : mapping
        Settings that the sweep gives the notebook unless the user does (the canonical seed count).
    reports : tuple of ReportStep
        Executed in order on the finished set; then every executed notebook is rendered to HTML.
    front_page : str, optional
        The report step whose page the command line names at the end.
    title, abstract : str
        The index page's heading and its three-line abstract (the question and the design).
    answer_figure : str, optional
        File name under ``reports/NAME/figures/`` of the figure that answers the question; the index
        shows its thumbnail.
    prepare : callable, optional
        ``(settings, grid, notebook defaults) -> (settings, grid)`` before the grid is expanded;
        ``grid`` holds only the axes the user gave.
    check : callable, optional
        Further validation of the list of configurations before any work (files, memory).
    stem : callable, optional
        A configuration's parameters -> its file stem; default :meth:`axes_stem`.
    """

    name: str
    notebook: Path
    axes: tuple
    configure: Callable[[dict], Any]
    neutral: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    defaults: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    reports: tuple = ()
    front_page: str | None = None
    title: str = ""
    abstract: str = ""
    answer_figure: str | None = None
    prepare: Callable | None = None
    check: Callable | None = None
    stem: Callable[[dict], str] | None = None

    @property
    def managed_parameters(self) -> tuple:
        """Notebook parameters that the sweep sets itself: the axes' and the output path."""
        return tuple(a.parameter for a in self.axes) + (OUT_PARAMETER,)

    def axes_stem(self, parameters: dict) -> str:
        """``e5-l50-p0.25``: each axis's prefix and value, joined by ``-``."""
        return "-".join(f"{a.prefix}{value_text(parameters[a.parameter])}" for a in self.axes)

    def configuration_id(self, parameters: dict) -> str:
        """File stem of the configuration with these notebook parameters."""
        return (self.stem or self.axes_stem)(parameters)


#: Seeds per configuration of the canonical study.
CANONICAL_SEEDS = 10

