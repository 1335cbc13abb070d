"""The dynamic study as data: when does negative information help?  Its grid (6 environments x 25
and 75 landmarks x five scenarios) and its report step (:data:`DYNAMIC`).  Its verdicts are
:mod:`fastslam_lite.study.dynamic_verdicts`."""

from __future__ import annotations

from types import MappingProxyType

from fastslam_lite.experiment.config import REFERENCES
from fastslam_lite.model.environments import ENVIRONMENTS
from fastslam_lite.model.scenarios import SCENARIOS
from fastslam_lite.slam.state import PROPOSALS
from fastslam_lite.study.simulated import SIMULATED_CONFIGURATION
from fastslam_lite.study.spec import CANONICAL_SEEDS, NOTEBOOKS, Axis, ReportContext, ReportStep, Study

DYNAMIC_DENSITIES = (25, 75)


#: The thesis's two map edits and the existence filter, the miss term in the weight on its own
#: (``weigh``) and with the existence filter (``existence+weigh``), each against ``original``.
DYNAMIC_METHODS = ("original", "counter", "ellipse", "existence", "weigh", "existence+weigh")


DYNAMIC_AXES = (
    Axis("environment", "environments", ENVIRONMENTS, str, "e", "environments"),
    Axis("landmarks", "landmarks", DYNAMIC_DENSITIES, int, "l", "landmark densities"),
    Axis("scenario", "scenarios", SCENARIOS, str, "s", "scenarios"),
    # FastSLAM 2.0 (with its tentative landmarks) beside the thesis's FastSLAM 1.0: does each verdict
    # hold for the better filter?
    Axis("proposal", "proposals", PROPOSALS, str, "f", "proposals"),
)


def _dynamic_parameters(ctx: ReportContext) -> dict:
    return {"run_set": ctx.name, "data_dir": ctx.relative(ctx.data_dir.parent),
            "reports_dir": ctx.relative(ctx.reports_dir.parent), "command": ctx.command}


#: When does negative information help?  The methods with known and unknown association in five
#: worlds (:mod:`fastslam_lite.model.scenarios`), with the references; the thesis's misses are off (p = 0)
#: so that the scenario is the only cause of negative information.
DYNAMIC = Study(
    name="dynamic",
    **SIMULATED_CONFIGURATION,
    axes=DYNAMIC_AXES,
    defaults=MappingProxyType({"seeds": CANONICAL_SEEDS, "miss_rate": 0.0, "association": "both",
                               "variants": list(DYNAMIC_METHODS),
                               "references": list(REFERENCES)}),
    reports=(
        ReportStep("dynamic", NOTEBOOKS / "40_dynamic.ipynb", "summary", _dynamic_parameters,
                   needs_every_configuration=True),
    ),
    front_page="dynamic",
    title="The dynamic study: when does negative information help?",
    abstract=("Negative information in changing worlds: landmarks that vanish or move after lap 1, false detections, "
              "a sensor that drops detections; the methods " + ", ".join(DYNAMIC_METHODS) + ", each with known "
              "and unknown association on the same data, against references, with FastSLAM 1.0 and with FastSLAM "
              "2.0 and tentative landmarks; 6 environments × 25 and 75 landmarks × 5 scenarios, 10 seeds, N = 100, "
              "3 laps, the 12 layouts the independent units."),
    answer_figure="answer.png",
)

