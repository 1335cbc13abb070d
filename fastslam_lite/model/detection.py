"""The detection probability a filter assumes: ``Pd(x, m)``, the chance that landmark m is detected
from pose x, with an edge buffer at the border of the field of view.

Three models (``kind``):

``constant``
    ``Pd = pd``, the sensor's detection probability, anywhere in the field of view.
``range``
    ``Pd = pd (1 - r / r_max)``: falls linearly with the range r to 0 at the range limit (the
    detection model of PHD-SLAM 3.0).
``table``
    ``Pd = table[i, k]`` on a grid of range bins i and relative-bearing bins k (fitted to real data),
    piecewise constant; 0 outside the grid.

**The edge buffer.**  A particle only "expects" a landmark that its map places inside the field of
view, and a hard border turns pose noise there into noise in the weight: a landmark the particle
only just expects, and that the sensor did not report, would cost it the full miss factor.  So
every model is multiplied by a taper that falls smoothly from 1 to 0 over the last ``edge`` metres
before the border::

    d    = min(r_max - r, distance to the nearest bearing edge)     (metres, inside the view)
    u    = d / edge
    Pd  *= 3 u^2 - 2 u^3   for 0 <= u < 1;   0 for d <= 0;   unchanged for u >= 1

The distance to a bearing edge at half-angle ``alpha`` of a landmark at ``(along, lateral)`` in the
sensor frame is ``sin(alpha) along - cos(alpha) |lateral|`` (``along`` for the front half-disc), or
the range r where the nearest point of the edge is the sensor itself.  The buffer is in metres, not
radians, because what moves a landmark across the border is the particle's position and heading
error times the range, a distance.  The smoothstep is continuous with its first derivative, so a
small pose change never changes the weight by a jump.  A full-circle sensor (alpha = pi) has no
bearing edge.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fastslam_lite.errors import ConfigError
from fastslam_lite.model.sensor import SensorParams

DETECTION_MODELS = ("constant", "range", "table")
#: The kernel's codes of :data:`DETECTION_MODELS`.
CONSTANT, RANGE, TABLE = 0, 1, 2
TABLE_COLUMNS = ("range_lo", "range_hi", "bearing_lo", "bearing_hi", "pd")


def inscribed_radius(sensor: SensorParams) -> float:
    """The radius of the largest disc inside the field of view: an edge buffer at least this wide
    would leave no point of the view at full ``Pd``.

    A sector of radius ``R`` and half-angle ``alpha``: ``R sin(alpha) / (1 + sin(alpha))`` for
    ``alpha <= pi/2`` (``R / 2`` for the front half-disc), ``R / 2`` up to the full circle, whose
    inscribed disc is the whole view (``R``)."""
    alpha = sensor.fov_half_angle
    if alpha >= math.pi:
        return float(sensor.max_range)
    s = math.sin(min(alpha, math.pi / 2))
    return float(sensor.max_range * s / (1.0 + s))


@dataclass(frozen=True)
class DetectionModel:
    """``Pd(x, m)`` as the filter assumes it (module docstring).

    Attributes
    ----------
    kind : {'constant', 'range', 'table'}
    pd : float
        ``Pd`` of the constant model, ``Pd`` at range 0 of the range model (unused by the table).
    edge : float
        Width of the edge buffer in metres (0: a hard border).
    range_edges : tuple of float, (Br + 1,)
        The table's range bins (increasing, metres).
    bearing_edges : tuple of float, (Bb + 1,)
        The table's relative-bearing bins (increasing, radians in [-pi, pi]).
    table : tuple of tuples, (Br, Bb)
        ``Pd`` per bin, in [0, 1].  Tuples (any array is converted), so that the model is hashable
        and compares by value; :meth:`arrays` gives them as arrays.
    """

    kind: str = "constant"
    pd: float = 1.0
    edge: float = 0.0
    range_edges: tuple = (0.0, 1.0)
    bearing_edges: tuple = (-math.pi, math.pi)
    table: tuple = ((1.0,),)

    def __post_init__(self):
        if self.kind not in DETECTION_MODELS:
            raise ConfigError(f"detection_model: unknown {self.kind!r}; allowed: {', '.join(DETECTION_MODELS)}")
        if isinstance(self.pd, bool) or not isinstance(self.pd, (int, float)) or not 0.0 <= self.pd <= 1.0:
            raise ConfigError(f"detection_pd: must be in [0, 1], got {self.pd!r}")
        if isinstance(self.edge, bool) or not isinstance(self.edge, (int, float)) or not (
                math.isfinite(self.edge) and self.edge >= 0):
            raise ConfigError(f"detection_edge: must be a finite number >= 0, got {self.edge!r}")
        r, b, t = (np.asarray(a, dtype=float) for a in (self.range_edges, self.bearing_edges, self.table))
        if r.ndim != 1 or b.ndim != 1 or t.shape != (len(r) - 1, len(b) - 1) or t.size == 0:
            raise ConfigError(f"detection_table: a ({len(r) - 1}, {len(b) - 1}) table for its bins, got {t.shape}")
        if np.any(np.diff(r) <= 0) or np.any(np.diff(b) <= 0) or r[0] < 0 or b[0] < -math.pi or b[-1] > math.pi:
            raise ConfigError("detection_table: bins must increase, ranges from >= 0, bearings within [-pi, pi]")
        if not np.all((t >= 0) & (t <= 1)):
            raise ConfigError("detection_table: every Pd must be in [0, 1]")
        object.__setattr__(self, "range_edges", tuple(r.tolist()))
        object.__setattr__(self, "bearing_edges", tuple(b.tolist()))
        object.__setattr__(self, "table", tuple(tuple(row) for row in t.tolist()))

    def arrays(self):
        """``(range_edges, bearing_edges, table)`` as float arrays, (Br + 1,), (Bb + 1,), (Br, Bb)."""
        return (np.array(self.range_edges, dtype=float), np.array(self.bearing_edges, dtype=float),
                np.array(self.table, dtype=float))

    @property
    def code(self) -> int:
        """The kernel's code of ``kind``."""
        return DETECTION_MODELS.index(self.kind)

    def check(self, sensor: SensorParams) -> "DetectionModel":
        """Refuse a buffer at least as wide as the field of view's inscribed disc (nowhere would the
        model's ``Pd`` hold); return the model."""
        limit = inscribed_radius(sensor)
        if self.edge >= limit:
            raise ConfigError(f"detection_edge: {self.edge:g} m is as wide as the field of view allows "
                              f"(its inscribed radius is {limit:g} m); use less")
        return self

    def probability(self, offsets: np.ndarray, sensor: SensorParams) -> np.ndarray:
        """``Pd`` of landmarks at ``offsets`` (..., 2) in the sensor frame (along the heading,
        to its left), (...,): the model times the edge taper; 0 outside the field of view."""
        offsets = np.asarray(offsets, dtype=float)
        along, lateral = offsets[..., 0], offsets[..., 1]
        r = np.hypot(along, lateral)
        if self.kind == "constant":
            pd = np.full(r.shape, float(self.pd))
        elif self.kind == "range":
            pd = self.pd * (1.0 - r / sensor.max_range)
        else:
            edges_r, edges_b, table = self.arrays()
            bearing = np.arctan2(lateral, along)
            i = np.searchsorted(edges_r, r, side="right") - 1
            k = np.searchsorted(edges_b, bearing, side="right") - 1
            inside = (i >= 0) & (i < table.shape[0]) & (k >= 0) & (k < table.shape[1])
            pd = np.where(inside, table[np.clip(i, 0, table.shape[0] - 1), np.clip(k, 0, table.shape[1] - 1)], 0.0)
        d = edge_distance(along, lateral, sensor)
        taper = np.ones_like(r) if self.edge == 0 else smoothstep(d / self.edge)
        return np.where(d > 0, np.clip(pd, 0.0, 1.0) * taper, 0.0)

    @classmethod
    def from_csv(cls, path, edge: float = 0.0) -> "DetectionModel":
        """A ``table`` model from a CSV with the header ``range_lo,range_hi,bearing_lo,bearing_hi,pd``
        whose rows tile a rectangular grid of bins (any order); errors name the file and line."""
        path = Path(path)
        try:
            rows = list(csv.reader(path.read_text(encoding="utf-8-sig").splitlines()))
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"detection_table: cannot read {path} ({e})") from None
        if not rows or [c.strip() for c in rows[0]] != list(TABLE_COLUMNS):
            raise ConfigError(f"detection_table: {path}, line 1: the header must be {','.join(TABLE_COLUMNS)}")
        cells = []
        for lineno, row in enumerate(rows[1:], start=2):
            if not any(c.strip() for c in row):
                continue
            try:
                values = [float(c) for c in row]
            except ValueError:
                raise ConfigError(f"detection_table: {path}, line {lineno}: cells must be numbers, got {row}") from None
            if len(values) != 5 or not all(math.isfinite(x) for x in values):
                raise ConfigError(f"detection_table: {path}, line {lineno}: expected 5 finite numbers, got {row}")
            cells.append(values)
        if not cells:
            raise ConfigError(f"detection_table: {path} has no bins")
        a = np.array(cells)
        r = np.unique(np.r_[a[:, 0], a[:, 1]])
        b = np.unique(np.r_[a[:, 2], a[:, 3]])
        table = np.full((len(r) - 1, len(b) - 1), np.nan)
        for lineno, (r0, r1, b0, b1, p) in enumerate(a, start=2):
            i, k = np.searchsorted(r, r0), np.searchsorted(b, b0)
            if r[i + 1] != r1 or b[k + 1] != b1 or not np.isnan(table[i, k]):
                raise ConfigError(f"detection_table: {path}: the bin [{r0:g}, {r1:g}) x [{b0:g}, {b1:g}) "
                                  "overlaps another or spans several; the rows must tile a grid")
            table[i, k] = p
        if np.isnan(table).any():
            raise ConfigError(f"detection_table: {path}: the rows do not fill the grid of their bins "
                              f"({int(np.isnan(table).sum())} bins missing)")
        return cls(kind="table", edge=edge, range_edges=r, bearing_edges=b, table=table)

    def to_csv(self, path) -> None:
        """Write a ``table`` model in the format :meth:`from_csv` reads."""
        edges_r, edges_b, table = self.arrays()
        lines = [",".join(TABLE_COLUMNS)]
        for i in range(table.shape[0]):
            for k in range(table.shape[1]):
                lines.append(",".join(repr(float(x)) for x in (edges_r[i], edges_r[i + 1], edges_b[k],
                                                              edges_b[k + 1], table[i, k])))
        Path(path).write_text("\n".join(lines) + "\n")


def smoothstep(u):
    """``3 u^2 - 2 u^3`` on [0, 1], 0 below, 1 above: the edge taper."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def edge_distance(along, lateral, sensor: SensorParams):
    """Distance (m) of sensor-frame points from the border of the field of view: positive inside,
    ``<= 0`` outside (module docstring)."""
    along, lateral = np.asarray(along, dtype=float), np.asarray(lateral, dtype=float)
    r = np.hypot(along, lateral)
    margin = sensor.max_range - r
    alpha = sensor.fov_half_angle
    if alpha >= math.pi:
        return margin
    sa, ca = math.sin(alpha), math.cos(alpha)
    side = sa * along - ca * np.abs(lateral)
    # Past the edge's perpendicular (only for alpha > pi/2) the nearest point of the edge is the sensor.
    side = np.where(ca * along + sa * np.abs(lateral) < 0, r, side)
    return np.minimum(margin, side)
