"""What the simulated studies (thesis, dynamic) share: one configuration notebook, configured by
:class:`~fastslam_lite.experiment.config.ExperimentConfig`, whose grids are checked before any work."""

from __future__ import annotations

from types import MappingProxyType

from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.draws import check_configurations
from fastslam_lite.experiment.parameters import neutral_values
from fastslam_lite.study.spec import NOTEBOOKS

#: The :class:`~fastslam_lite.study.spec.Study` fields of a study run by ``10_configuration.ipynb``.
SIMULATED_CONFIGURATION = MappingProxyType({
    "notebook": NOTEBOOKS / "10_configuration.ipynb",
    "configure": ExperimentConfig.from_parameters,
    "neutral": MappingProxyType(neutral_values(ExperimentConfig)),
    "check": check_configurations,
})
