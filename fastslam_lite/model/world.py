"""The world: a closed loop of waypoints and a landmark map (plain data).

A world is what the simulator drives through and what the filter never sees directly.  It can be
built from arrays, from one of the study's generated environments (:mod:`fastslam_lite.model.environments`)
or from a user's CSV map in the protocol's ``kind,x,y`` format::

    kind,x,y
    waypoint,0.0,0.0
    waypoint,20.0,0.0
    landmark,10.0,2.5
    ...

Waypoints are driven in row order and the loop closes from the last back to the first; landmark ids
are their row order among the landmark rows.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fastslam_lite.errors import MapFormatError
from fastslam_lite.files import atomic_target

#: Landmarks farther than this from every waypoint are refused as a probable unit error (m).
MAX_LANDMARK_DISTANCE = 1000.0


@dataclass(frozen=True, eq=False)
class World:
    """A closed waypoint loop and the true landmark positions.

    Compared and hashed by identity (its arrays are read-only), so that simulations of a world can
    be cached.

    Attributes
    ----------
    waypoints : (W, 2) ndarray
        Loop vertices in driving order, W >= 3; the vehicle starts on ``waypoints[0]``.
    landmarks : (M, 2) ndarray
        True landmark positions; the landmark id is the row index.
    name : str
        Label written into every run record (``environment`` column).
    """

    waypoints: np.ndarray
    landmarks: np.ndarray
    name: str = "custom"

    def __post_init__(self):
        wp = np.array(self.waypoints, dtype=float)
        lm = np.array(self.landmarks, dtype=float).reshape(-1, 2)
        if wp.ndim != 2 or wp.shape[1] != 2:
            raise ValueError(f"waypoints: expected an array of shape (W, 2), got {wp.shape}")
        if len(wp) < 3:
            raise ValueError(f"waypoints: a closed loop needs at least 3 waypoints, got {len(wp)}")
        if not (np.all(np.isfinite(wp)) and np.all(np.isfinite(lm))):
            raise ValueError("waypoints/landmarks: every coordinate must be a finite number")
        step = np.linalg.norm(np.diff(np.vstack([wp, wp[:1]]), axis=0), axis=1)
        if np.any(step == 0):
            i = int(np.argmax(step == 0))
            raise ValueError(f"waypoints: waypoint {i} and the next one coincide")
        wp.setflags(write=False)
        lm.setflags(write=False)
        object.__setattr__(self, "waypoints", wp)
        object.__setattr__(self, "landmarks", lm)

    @property
    def n_landmarks(self) -> int:
        return len(self.landmarks)

    @property
    def loop_length(self) -> float:
        """Length of the closed waypoint polygon (m)."""
        closed = np.vstack([self.waypoints, self.waypoints[:1]])
        return float(np.sum(np.linalg.norm(np.diff(closed, axis=0), axis=1)))

    def to_csv(self, path: str | os.PathLike) -> None:
        """Write the world in the ``kind,x,y`` map format (atomically: temp file, then rename)."""
        with atomic_target(path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["kind", "x", "y"])
            for x, y in self.waypoints:
                w.writerow(["waypoint", repr(float(x)), repr(float(y))])
            for x, y in self.landmarks:
                w.writerow(["landmark", repr(float(x)), repr(float(y))])

    @classmethod
    def from_csv(cls, path: str | os.PathLike, name: str | None = None) -> "World":
        """Read a ``kind,x,y`` map file (UTF-8, with or without a byte-order mark); malformed files
        raise :class:`MapFormatError`.

        The message names the file, the line and the problem: an empty file, a wrong header, a row
        without three cells, an unknown kind, a non-numeric or non-finite cell, fewer than three
        waypoints, two consecutive equal waypoints, or a landmark farther than
        ``MAX_LANDMARK_DISTANCE`` from every waypoint.
        """
        path = Path(path)
        try:
            # utf-8-sig: Excel (and Notepad) start a UTF-8 CSV with a byte-order mark, which would
            # otherwise become part of the first header cell.
            text = path.read_text(encoding="utf-8-sig")
        except OSError as e:
            raise MapFormatError(f"{path}: cannot read map file ({e.strerror})") from None
        except UnicodeDecodeError as e:
            raise MapFormatError(f"{path}: not a UTF-8 text file (byte {e.start}: {e.reason})") from None
        rows = list(csv.reader(text.splitlines()))
        if not rows or all(not r for r in rows):
            raise MapFormatError(f"{path}: the map file is empty; expected a header 'kind,x,y'")
        header = [c.strip().lower() for c in rows[0]]
        if header != ["kind", "x", "y"]:
            raise MapFormatError(f"{path}, line 1: header must be 'kind,x,y', got {','.join(rows[0])!r}")
        waypoints, landmarks, wp_lines, lm_lines = [], [], [], []
        for lineno, row in enumerate(rows[1:], start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != 3:
                raise MapFormatError(f"{path}, line {lineno}: expected 3 cells kind,x,y, got {len(row)}")
            kind = row[0].strip().lower()
            if kind not in ("waypoint", "landmark"):
                raise MapFormatError(
                    f"{path}, line {lineno}: unknown kind {row[0]!r}; allowed: 'waypoint', 'landmark'"
                )
            try:
                xy = (float(row[1]), float(row[2]))
            except ValueError:
                raise MapFormatError(
                    f"{path}, line {lineno}: x and y must be numbers, got {row[1]!r}, {row[2]!r}"
                ) from None
            if not all(math.isfinite(v) for v in xy):
                raise MapFormatError(f"{path}, line {lineno}: x and y must be finite, got {row[1]}, {row[2]}")
            (waypoints if kind == "waypoint" else landmarks).append(xy)
            (wp_lines if kind == "waypoint" else lm_lines).append(lineno)
        if len(waypoints) < 3:
            raise MapFormatError(f"{path}: a closed loop needs at least 3 waypoints, found {len(waypoints)}")
        wp = np.array(waypoints)
        for i in range(len(wp)):
            j = (i + 1) % len(wp)
            if np.array_equal(wp[i], wp[j]):
                raise MapFormatError(
                    f"{path}, line {wp_lines[j]}: waypoint repeats the one on line {wp_lines[i]}; "
                    "consecutive waypoints must differ"
                )
        lm = np.array(landmarks, dtype=float).reshape(-1, 2)
        if len(lm):
            d = np.min(np.linalg.norm(lm[:, None, :] - wp[None, :, :], axis=2), axis=1)
            far = np.flatnonzero(d > MAX_LANDMARK_DISTANCE)
            if len(far):
                k = int(far[0])
                raise MapFormatError(
                    f"{path}, line {lm_lines[k]}: landmark is {d[k]:.0f} m from the nearest waypoint; "
                    f"at most {MAX_LANDMARK_DISTANCE:.0f} m is allowed"
                )
        return cls(wp, lm, name=name if name is not None else path.stem)
