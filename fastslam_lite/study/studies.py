"""The registry of studies by name, which ``fastslam-lite sweep --study`` and ``status`` read."""

from __future__ import annotations

from fastslam_lite.errors import ConfigError
from fastslam_lite.study.dynamic import DYNAMIC
from fastslam_lite.study.real import REAL
from fastslam_lite.study.spec import Study
from fastslam_lite.study.thesis import THESIS

#: Every study the command line knows, by name.
STUDIES: dict[str, Study] = {THESIS.name: THESIS, DYNAMIC.name: DYNAMIC, REAL.name: REAL}


def get_study(name: str) -> Study:
    """The registered study called ``name`` (:class:`ConfigError` naming the known ones otherwise)."""
    try:
        return STUDIES[name]
    except KeyError:
        raise ConfigError(f"study: unknown study {name!r}; known studies: {', '.join(STUDIES)}") from None

