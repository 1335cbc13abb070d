"""Studies as data: what the sweep runs, over which grid, and which reports it makes of the result.

* :class:`Axis` - one grid dimension: the notebook parameter it sets, its name in the grid (and the
  ``--flag`` of the command line), its default values;
* :class:`ReportStep`, :class:`ReportContext` - a notebook executed on a finished run set, and what
  its parameters may depend on;
* :class:`Study` - a name, a configuration notebook, the axes, how the notebook's parameters become
  a configuration, and the report steps;
* :data:`THESIS` - the thesis's study (``10_configuration.ipynb`` over 6 environments x 3
  densities x 3 miss rates; environments, aggregate and, on request, sensitivity reports), with
  :func:`config_from_parameters`, the mapping its notebook makes;
* :data:`DYNAMIC` - the second study: when does negative information help (four methods x two
  association modes in five changing worlds, with references; ``40_dynamic.ipynb``);
* :data:`STUDIES`, :func:`get_study` - the registry by name that ``fastslam-lite sweep --study``
  and ``status`` read.

A new study is one more :class:`Study` value in :data:`STUDIES`; the run-set, executor and sweep
machinery take any study.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping

from . import experiment
from .environments import DENSITIES, ENVIRONMENTS
from .experiment import ConfigError, ExperimentConfig
from .scenarios import SCENARIOS

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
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
    there, so that the parameters a page shows name no machine's absolute path.
    """

    name: str
    root: Path
    data_dir: Path
    reports_dir: Path
    settings: Mapping[str, Any]
    allow_mixed: bool
    workers: int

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
        :class:`~fastslam_lite.experiment.ConfigError`.
    defaults : mapping
        Settings that the sweep gives the notebook unless the user does (the canonical seed count).
    reports : tuple of ReportStep
        Executed in order on the finished set; then every executed notebook is rendered to HTML.
    front_page : str, optional
        The report step whose page the command line names at the end.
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
    defaults: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    reports: tuple = ()
    front_page: str | None = None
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


# --------------------------------------------------------------------------- the thesis study


#: Seeds per configuration of the canonical study.
CANONICAL_SEEDS = 10
THESIS_MISS_RATES = (0.10, 0.25, 0.50)
THESIS_AXES = (
    Axis("environment", "environments", ENVIRONMENTS, str, "e", "environments"),
    Axis("landmarks", "landmarks", DENSITIES, int, "l", "landmark densities"),
    Axis("miss_rate", "miss_rates", THESIS_MISS_RATES, float, "p", "miss rates"),
)


#: Configuration-notebook parameters added after the thesis study: a notebook copied before they
#: existed builds its configuration with :class:`ExperimentConfig`'s defaults for them.
OPTIONAL_PARAMETERS = ("detection_probability", "clutter_rate", "association", "gate_probability", "gate_drift",
                       "new_landmark_likelihood", "existence_initial", "existence_hit", "existence_miss",
                       "existence_prune", "existence_clamp", "scenario", "severity", "references")


def config_from_parameters(p: dict) -> ExperimentConfig:
    """The :class:`ExperimentConfig` that ``10_configuration.ipynb`` builds from its parameters.

    The notebook builds it explicitly, with the same mapping (``seeds`` is a count from
    ``first_seed``); the sweep calls this to validate values before any work, and to recognise a
    finished configuration by the configuration stored in its parquet file.  The
    :data:`OPTIONAL_PARAMETERS` take :class:`ExperimentConfig`'s defaults when the cell lacks them,
    as a notebook copied before they existed builds its configuration.
    """
    for name in ("seeds", "first_seed"):
        v = p.get(name)
        low = 1 if name == "seeds" else 0
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ConfigError(f"{name}: must be an integer >= {low}, got {v!r}")
    variants = p.get("variants")
    if not isinstance(variants, (list, tuple)) or not all(isinstance(v, str) for v in variants):
        raise ConfigError(f"variants: must be a list of variant names, got {variants!r}")
    sensor = {k: p[k] for k in OPTIONAL_PARAMETERS if k in p}
    try:
        return ExperimentConfig(
            environment=p["environment"], landmarks=p["landmarks"], miss_rate=p["miss_rate"],
            seeds=tuple(range(p["first_seed"], p["first_seed"] + p["seeds"])), particles=p["particles"],
            variants=tuple(variants), counter_threshold=p["counter_threshold"],
            ellipse_factor=p["ellipse_factor"], ellipse_threshold=p["ellipse_threshold"],
            miss_model=p["miss_model"], laps=p["laps"], map_path=p["map_path"], **sensor,
        )
    except KeyError as e:
        raise ConfigError(f"notebook: the parameters cell lacks {e.args[0]!r}") from None
    except TypeError as e:
        raise ConfigError(f"invalid parameter value ({e})") from None


def _thesis_prepare(settings: dict, grid: dict, defaults: dict) -> tuple[dict, dict]:
    """A map file replaces the environments and densities: one of each, the notebook's defaults
    (which the configuration ignores), and the map's absolute path, so that any worker finds it."""
    if settings.get("map_path") is None:
        return settings, grid
    if "environments" in grid or "landmarks" in grid:
        raise ConfigError("map_path: a map file replaces the environments and densities; "
                          "do not give --environments or --landmarks with it")
    settings = {**settings, "map_path": str(Path(str(settings["map_path"])).expanduser().resolve())}
    return settings, {**grid, "environments": [defaults["environment"]], "landmarks": [defaults["landmarks"]]}


def _thesis_check(configs) -> None:
    """Load every distinct world once (a broken map file is refused) and check the memory estimate,
    with the ids of the configuration's false detections."""
    worlds = {}
    for config in configs:
        key = (config.environment, config.landmarks, config.map_path)
        if key not in worlds:
            worlds[key] = experiment.load_world(config)
        world = worlds[key]
        experiment.check_memory(config, world.n_landmarks,
                                n_false=experiment.count_false_detections(config, world))


def _thesis_stem(parameters: dict) -> str:
    """``e5-l50-p0.25``, or ``<map stem>-p0.25`` for a map file."""
    if parameters.get("map_path"):
        return f"{Path(parameters['map_path']).stem}-p{value_text(parameters['miss_rate'])}"
    return THESIS.axes_stem(parameters)


def _environments_parameters(ctx: ReportContext) -> dict:
    return {"out_dir": ctx.relative(ctx.root / "data" / "environments"),
            "figures_dir": ctx.relative(ctx.reports_dir / "figures")}


def _aggregate_parameters(ctx: ReportContext) -> dict:
    # The aggregate notebook takes the folders of all sets and finds this one by its name.
    return {"run_set": ctx.name, "data_dir": ctx.relative(ctx.data_dir.parent),
            "reports_dir": ctx.relative(ctx.reports_dir.parent), "allow_mixed": bool(ctx.allow_mixed)}


def _sensitivity_parameters(ctx: ReportContext) -> dict:
    return {"reports_dir": ctx.relative(ctx.reports_dir), "workers": ctx.workers,
            "particles": ctx.settings["particles"]}


THESIS = Study(
    name="thesis",
    notebook=NOTEBOOKS / "10_configuration.ipynb",
    axes=THESIS_AXES,
    configure=config_from_parameters,
    defaults=MappingProxyType({"seeds": CANONICAL_SEEDS}),
    reports=(
        ReportStep("environments", NOTEBOOKS / "00_environments.ipynb", "environments", _environments_parameters),
        ReportStep("aggregate", NOTEBOOKS / "20_aggregate.ipynb", "summary", _aggregate_parameters,
                   needs_every_configuration=True),
        ReportStep("sensitivity", NOTEBOOKS / "30_sensitivity.ipynb", "sensitivity", _sensitivity_parameters,
                   optional=True, description="also run notebooks/30_sensitivity.ipynb (thresholds, ablation, "
                                              "miss models) into the reports"),
    ),
    front_page="aggregate",
    prepare=_thesis_prepare,
    check=_thesis_check,
    stem=_thesis_stem,
)

# --------------------------------------------------------------------------- the dynamic study

DYNAMIC_DENSITIES = (25, 75)
DYNAMIC_METHODS = ("original", "counter", "ellipse", "existence")
DYNAMIC_AXES = (
    Axis("environment", "environments", ENVIRONMENTS, str, "e", "environments"),
    Axis("landmarks", "landmarks", DYNAMIC_DENSITIES, int, "l", "landmark densities"),
    Axis("scenario", "scenarios", SCENARIOS, str, "s", "scenarios"),
)


def _dynamic_parameters(ctx: ReportContext) -> dict:
    return {"run_set": ctx.name, "data_dir": ctx.relative(ctx.data_dir.parent),
            "reports_dir": ctx.relative(ctx.reports_dir.parent)}


#: When does negative information help?  The four methods with known and unknown association in five
#: worlds (:mod:`fastslam_lite.scenarios`), with the references; the thesis's misses are off (p = 0)
#: so that the scenario is the only cause of negative information.
DYNAMIC = Study(
    name="dynamic",
    notebook=NOTEBOOKS / "10_configuration.ipynb",
    axes=DYNAMIC_AXES,
    configure=config_from_parameters,
    defaults=MappingProxyType({"seeds": CANONICAL_SEEDS, "miss_rate": 0.0, "association": "both",
                               "variants": list(DYNAMIC_METHODS),
                               "references": list(experiment.REFERENCES)}),
    reports=(
        ReportStep("dynamic", NOTEBOOKS / "40_dynamic.ipynb", "summary", _dynamic_parameters,
                   needs_every_configuration=True),
    ),
    front_page="dynamic",
    check=_thesis_check,
)

#: Every study the command line knows, by name.
STUDIES: dict[str, Study] = {THESIS.name: THESIS, DYNAMIC.name: DYNAMIC}


def get_study(name: str) -> Study:
    """The registered study called ``name`` (:class:`ConfigError` naming the known ones otherwise)."""
    try:
        return STUDIES[name]
    except KeyError:
        raise ConfigError(f"study: unknown study {name!r}; known studies: {', '.join(STUDIES)}") from None
