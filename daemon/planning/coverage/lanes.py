"""Lanes: parallel passes of the deck across a cell, and the objective that picks their angle.

A cell's lanes are spaced evenly across its height in the lane frame, at most ``spacing``
apart, the outer ones with the deck's edge on the cell's edge.  A lane runs over the whole
extent of its deck strip within the cell (not only of its centre line), so the flat end of
the deck reaches the cell's edge even where that edge is oblique.

The angle objective (:func:`estimate_s`) is the estimated time to mow a region at one
angle: the centre lines' length at the mowing speed, plus one turn per lane end pair at the
time of the turn the lane order needs, plus two turns more for every lane end that has no
room for a turn (it ends against an obstacle and needs a detour).  It is computed from scan
lines (numpy, no geometry library calls) so that a brute-force search over angles is cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.planning.coverage.cells import polygons, to_lane_frame
from daemon.planning.coverage.region import FieldModel, Machine

WALL_TURNS = 2.0  # extra turns a lane end against an obstacle is charged


@dataclass(frozen=True)
class Lane:
    """A lane in the world frame: from ``a`` to ``b`` when driven in the +x lane direction."""

    a: tuple[float, float]
    b: tuple[float, float]
    offset: float  # lane-frame y (orders the lanes across the cell)
    angle: float  # rad: direction from a to b

    @property
    def length(self) -> float:
        return math.hypot(self.b[0] - self.a[0], self.b[1] - self.a[1])


def lane_offsets(miny: float, maxy: float, m: Machine) -> np.ndarray:
    height = maxy - miny
    w = m.width_m
    if height <= w:
        return np.array([0.5 * (miny + maxy)])
    n = math.ceil((height - w) / m.spacing_m - 1e-9) + 1
    return miny + 0.5 * w + np.arange(n) * ((height - w) / (n - 1))


def cell_lanes(cell: BaseGeometry, angle: float, m: Machine) -> list[Lane]:
    """The lanes of one cell at ``angle`` (rad), ordered across the cell."""
    r = to_lane_frame(cell, angle)
    minx, miny, maxx, maxy = r.bounds
    ys = lane_offsets(miny, maxy, m)
    h = 0.5 * m.width_m
    strips = shapely.box(np.full(len(ys), minx - 1.0), ys - h, np.full(len(ys), maxx + 1.0),
                         ys + h)
    c, s = math.cos(angle), math.sin(angle)
    lanes = []
    for y, piece in zip(ys, shapely.intersection(r, strips), strict=True):
        for p in polygons(piece):
            x0, _, x1, _ = p.bounds
            if x1 - x0 < 0.05:
                continue
            a = (x0 * c - y * s, x0 * s + y * c)
            b = (x1 * c - y * s, x1 * s + y * c)
            lanes.append(Lane(a, b, float(y), angle))
    return lanes


# --------------------------------------------------------------------------- objective


def _edges(region_rot: BaseGeometry) -> np.ndarray:
    rows = []
    for poly in polygons(region_rot):
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords)
            rows.append(np.column_stack((c[:-1], c[1:])))
    return np.concatenate(rows) if rows else np.zeros((0, 4))


def scan(region_rot: BaseGeometry, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intervals of horizontal lines y = ys inside the region: (y, x_start, x_end) arrays."""
    e = _edges(region_rot)
    out_y, out_a, out_b = [], [], []
    if len(e) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    x1, y1, x2, y2 = e[:, 0], e[:, 1], e[:, 2], e[:, 3]
    dy = np.where(y2 != y1, y2 - y1, 1.0)
    for y in ys:
        hit = (y1 <= y) != (y2 <= y)
        if not hit.any():
            continue
        x = np.sort(x1[hit] + (y - y1[hit]) * (x2[hit] - x1[hit]) / dy[hit])
        n = len(x) // 2 * 2
        out_y.append(np.full(n // 2, y))
        out_a.append(x[0:n:2])
        out_b.append(x[1:n:2])
    if not out_y:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return np.concatenate(out_y), np.concatenate(out_a), np.concatenate(out_b)


def estimate_s(region: BaseGeometry, angle: float, model: FieldModel, speed: float,
               turn_s: float) -> float:
    """Estimated time to mow ``region`` with lanes at ``angle`` (see the module docstring)."""
    m = model.machine
    r = to_lane_frame(region, angle)
    if r.is_empty:
        return 0.0
    _, miny, _, maxy = r.bounds
    y, a, b = scan(r, lane_offsets(miny, maxy, m))
    keep = b - a > 0.05
    y, a, b = y[keep], a[keep], b[keep]
    if len(y) == 0:
        return math.inf
    rad = m.radius_m
    c, s = math.cos(angle), math.sin(angle)
    blocked = np.zeros(2 * len(y), dtype=bool)
    for side in (-rad, 0.0, rad):  # the turn's room: ahead by R, and R to either side of that
        ends_x = np.concatenate((b + rad, a - rad))
        ends_y = np.concatenate((y + side, y + side))
        blocked |= ~model.inside(ends_x * c - ends_y * s, ends_x * s + ends_y * c)
    return float((b - a).sum() / speed + len(y) * turn_s
                 + WALL_TURNS * turn_s * blocked.sum())


def best_angle(region: BaseGeometry, model: FieldModel, speed: float, turn_s: float,
               coarse_deg: float = 5.0) -> float:
    """Brute force over [0, 180) degrees: every ``coarse_deg``, then 1-degree steps around
    the three best; the angle (rad) of the least estimated time."""
    def cost(deg: float) -> float:
        return estimate_s(region, math.radians(deg), model, speed, turn_s)

    coarse = {float(d): cost(float(d)) for d in np.arange(0.0, 180.0, coarse_deg)}
    fine = dict(coarse)
    for d0 in sorted(coarse, key=coarse.__getitem__)[:3]:
        for d in np.arange(d0 - coarse_deg + 1, d0 + coarse_deg, 1.0):
            key = float(d % 180.0)
            if key not in fine:
                fine[key] = cost(key)
    return math.radians(min(fine, key=lambda k: (fine[k], k)))
