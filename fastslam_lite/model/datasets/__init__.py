"""Real data sets in the form the filter consumes: loaders, their motion models and calibration.

* :mod:`.recording` - :class:`Recording`, one robot's drive (control segments, scans, reference);
* :mod:`.mrclam` - :func:`load_mrclam`, UTIAS MRCLAM (indoor robots, Vicon truth, known barcodes);
* :mod:`.victoria_park` - :func:`load_victoria_park`, the ACFR car in Victoria Park (GPS only);
* :mod:`.motion` - the unicycle and the published Ackermann model, :func:`dead_reckoning`;
* :mod:`.calibration` - sensor and command noise, field of view and detection probability from the
  truth (:func:`calibrate`).

The data are never part of the repository: every loader takes the folder, and
:func:`default_folder` says where the project's copies live.
"""

from __future__ import annotations

import os
from pathlib import Path

from fastslam_lite.errors import DatasetError

#: Environment variable naming the folder that holds ``mrclam/`` and ``victoria-park/``.
DATASETS_ENV = "FASTSLAM_LITE_DATASETS"

#: Sub-folders of the data set root, by the names :func:`default_folder` accepts.
LAYOUT = {
    "mrclam": "mrclam",
    **{f"mrclam{n}": f"mrclam/MRCLAM_Dataset{n}" for n in range(1, 10)},
    "victoria-park": "victoria-park",
}


def default_folder(name: str) -> Path:
    """The folder of data set ``name`` (``"mrclam6"``, ``"victoria-park"``, ``"mrclam"``...).

    The root is ``$FASTSLAM_LITE_DATASETS`` if set, else ``../shared/datasets`` beside the repository
    (the folder that contains ``fastslam_lite/``).  The folder need not exist: a loader given it
    reports what is missing.

    Raises
    ------
    DatasetError
        For a name not in :data:`LAYOUT`.
    """
    if name not in LAYOUT:
        raise DatasetError(f"name: expected one of {sorted(LAYOUT)}, got {name!r}")
    root = os.environ.get(DATASETS_ENV)
    if root:
        base = Path(root)
    else:
        repository = Path(__file__).resolve().parents[3]
        base = repository.parent / "shared" / "datasets"
    return base / LAYOUT[name]


# The public names, importable from the package (after default_folder, which report.py imports).
from fastslam_lite.model.datasets.calibration import (  # noqa: E402
    Calibration,
    CalibrationSettings,
    DetectionTable,
    FieldOfView,
    NoiseEstimate,
    calibrate,
)
from fastslam_lite.model.datasets.gps import GpsRule  # noqa: E402
from fastslam_lite.model.datasets.motion import AckermannParams, ackermann, dead_reckoning, unicycle  # noqa: E402
from fastslam_lite.model.datasets.mrclam import DEFAULT_COMMAND_LAG, load_mrclam  # noqa: E402
from fastslam_lite.model.datasets.recording import Recording  # noqa: E402
from fastslam_lite.model.datasets.victoria_park import load_victoria_park  # noqa: E402

__all__ = ["DATASETS_ENV", "default_folder", "Recording", "AckermannParams", "ackermann", "dead_reckoning",
           "unicycle", "DEFAULT_COMMAND_LAG", "load_mrclam", "GpsRule", "load_victoria_park", "Calibration",
           "CalibrationSettings", "DetectionTable", "FieldOfView", "NoiseEstimate", "calibrate"]
