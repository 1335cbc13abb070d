"""The thesis study as data: its grid (6 environments x 3 densities x 3 miss rates of the
configuration notebook) and its report steps (:data:`THESIS`).  Its claims are
:mod:`fastslam_lite.study.thesis_claims`."""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

from fastslam_lite.errors import ConfigError
from fastslam_lite.model.environments import DENSITIES, ENVIRONMENTS
from fastslam_lite.study.simulated import SIMULATED_CONFIGURATION
from fastslam_lite.study.spec import CANONICAL_SEEDS, NOTEBOOKS, Axis, ReportContext, ReportStep, Study, value_text

THESIS_MISS_RATES = (0.10, 0.25, 0.50)


THESIS_AXES = (
    Axis("environment", "environments", ENVIRONMENTS, str, "e", "environments"),
    Axis("landmarks", "landmarks", DENSITIES, int, "l", "landmark densities"),
    Axis("miss_rate", "miss_rates", THESIS_MISS_RATES, float, "p", "miss rates"),
)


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


def _thesis_stem(parameters: dict) -> str:
    """``e5-l50-p0.25``, or ``<map stem>-p0.25`` for a map file."""
    if parameters.get("map_path"):
        return f"{Path(parameters['map_path']).stem}-p{value_text(parameters['miss_rate'])}"
    return THESIS.axes_stem(parameters)


def _environments_parameters(ctx: ReportContext) -> dict:
    return {"out_dir": ctx.relative(ctx.root / "data" / "environments"),
            "figures_dir": ctx.relative(ctx.reports_dir / "figures"), "command": ctx.command}


def _aggregate_parameters(ctx: ReportContext) -> dict:
    # The aggregate notebook takes the folders of all sets and finds this one by its name.
    return {"run_set": ctx.name, "data_dir": ctx.relative(ctx.data_dir.parent),
            "reports_dir": ctx.relative(ctx.reports_dir.parent), "allow_mixed": bool(ctx.allow_mixed),
            "command": ctx.command}


def _sensitivity_parameters(ctx: ReportContext) -> dict:
    return {"reports_dir": ctx.relative(ctx.reports_dir), "workers": ctx.workers,
            "particles": ctx.settings["particles"], "command": ctx.command}


THESIS = Study(
    name="thesis",
    **SIMULATED_CONFIGURATION,
    axes=THESIS_AXES,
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
    title="The thesis study: does pruning unseen landmarks make FastSLAM worse?",
    abstract=("The bachelor thesis's question, reproduced: FastSLAM 1.0 with known association, misses injected "
              "per pass at 10, 25 and 50 %, and two rules that prune landmarks expected but not seen (counter, "
              "ellipse) against the original filter; 6 environments × 3 landmark densities × 3 miss rates, 10 seeds, "
              "N = 100, 3 laps, the 18 layouts the independent units."),
    answer_figure="forest.png",
    prepare=_thesis_prepare,
    stem=_thesis_stem,
)

