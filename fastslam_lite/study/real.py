"""The real-data study as data: FastSLAM on real robots, one configuration per recording (the five
robots of MRCLAM data set 6 and Victoria Park) through ``notebooks/50_real_configuration.ipynb``,
and its report step, ``notebooks/60_real.ipynb`` (:data:`REAL`)."""

from __future__ import annotations

from types import MappingProxyType

from fastslam_lite.experiment.parameters import neutral_values
from fastslam_lite.experiment.real_config import RECORDINGS, RealConfig, check_real_configurations
from fastslam_lite.study.spec import NOTEBOOKS, Axis, ReportContext, ReportStep, Study

REAL_AXES = (Axis("recording", "recordings", RECORDINGS, str, "", "recordings"),)

#: Seeds per recording of the canonical study.
REAL_SEEDS = 10


def _real_parameters(ctx: ReportContext) -> dict:
    return {"run_set": ctx.name, "data_dir": ctx.relative(ctx.data_dir.parent),
            "reports_dir": ctx.relative(ctx.reports_dir.parent), "allow_mixed": bool(ctx.allow_mixed)}


#: On real robots, which use of negative information helps the pose and the map?  Every variant with
#: known (MRCLAM) and unknown association on each recording, with localisation on the true map and
#: dead reckoning for context.
REAL = Study(
    name="real",
    notebook=NOTEBOOKS / "50_real_configuration.ipynb",
    axes=REAL_AXES,
    configure=RealConfig.from_parameters,
    neutral=MappingProxyType(neutral_values(RealConfig)),
    defaults=MappingProxyType({"seeds": REAL_SEEDS}),
    reports=(
        ReportStep("real", NOTEBOOKS / "60_real.ipynb", "summary", _real_parameters, needs_every_configuration=True),
    ),
    front_page="real",
    check=check_real_configurations,
)
