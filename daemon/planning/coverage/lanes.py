"""Lanes: parallel passes of the deck across a cell, and the objective that picks their angle.

A cell's lanes are spaced evenly across its height in the lane frame, at most ``spacing``
apart, the outer ones with the deck's edge on the cell's edge.  A lane runs over the whole
extent of its deck strip within the cell (not only of its centre line), so the flat end of
the deck reaches the cell's edge even where that edge is oblique.

The angle objective (:func:`estimate_s`) is the estimated time to mow a region at one
angle: the lanes' length at the mowing speed, plus one turn per lane end pair at the
time of the turn the lane order needs, plus two turns more for every lane end that has no
room for a turn (it ends against an obstacle and needs a detour).  The lanes' length is
what they are driven: over the whole extent of the deck strip, so where lanes meet the
edges obliquely (and overshoot them with one corner of the deck), or run slanted along an
edge (the outer lane then mows a wedge), the extra length is the overlap they cause, and
the objective counts it.  It is computed from scan lines (numpy, no geometry library calls)
so that a brute-force search over angles is cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.planning.coverage.cells import decompose, polygons, to_lane_frame
from daemon.planning.coverage.region import FieldModel, Machine

WALL_TURNS = 2.0  # extra turns a lane end against an obstacle is charged
STRIP_EDGE_M = 0.01  # the deck strip's edges are scanned this far inside it
SHORTLIST = 3  # angles of the brute force compared by the lanes as laid
ANGLE_TIE = 0.005  # estimated times this close are a tie (see angle_candidates)
LAY_WITHIN = 0.05  # edge directions scanned this close to the best are laid (angle_candidates)
SLIVER_M = 0.05  # parts of a cell thinner than twice this get no lane of their own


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
    """The lanes of one cell at ``angle`` (rad), ordered across the cell.  Parts of the
    cell thinner than 2 SLIVER_M get none of their own: the decomposition can cut a strip
    of centimetres off the edge of a neighbouring cell and join it to a blob, and the
    blob's lane then ran the strip's whole length (over the headland beside it)."""
    r = to_lane_frame(cell, angle).buffer(-SLIVER_M).buffer(SLIVER_M)
    if r.is_empty:
        return []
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


class Layouts:
    """The cells (:func:`~.cells.decompose`) of a region and the lanes (:func:`cell_lanes`)
    of a cell at an angle, each worked out once: the angle search, the cells' own axes and
    the candidate angles of ``auto`` lay most of them again and again.  Keyed by the
    geometry's exact coordinates (WKB) and the angle; the lists returned are shared (not to
    be changed)."""

    def __init__(self, machine: Machine):
        self.machine = machine
        self._cells: dict[tuple[bytes, float], list[BaseGeometry]] = {}
        self._lanes: dict[tuple[bytes, float], list[Lane]] = {}

    def cells(self, region: BaseGeometry, angle: float) -> list[BaseGeometry]:
        key = (region.wkb, angle)
        if key not in self._cells:
            self._cells[key] = decompose(region, angle)
        return self._cells[key]

    def lanes(self, cell: BaseGeometry, angle: float) -> list[Lane]:
        key = (cell.wkb, angle)
        if key not in self._lanes:
            self._lanes[key] = cell_lanes(cell, angle, self.machine)
        return self._lanes[key]


# --------------------------------------------------------------------------- objective


def _edges(region_rot: BaseGeometry) -> np.ndarray:
    rows = []
    for poly in polygons(region_rot):
        for ring in (poly.exterior, *poly.interiors):
            c = np.asarray(ring.coords)
            rows.append(np.column_stack((c[:-1], c[1:])))
    return np.concatenate(rows) if rows else np.zeros((0, 4))


def _stretches(e: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per line y in ``ys``: where it is inside the region of edges ``e``, all lines at
    once: (starts, ends, valid), each (lines, most stretches of a line), in order along
    each line (padding where not valid)."""
    x1, y1, x2, y2 = e[:, 0], e[:, 1], e[:, 2], e[:, 3]
    y = ys[:, None]
    hit = (y1[None, :] <= y) != (y2[None, :] <= y)
    dy = np.where(y2 != y1, y2 - y1, 1.0)
    x = np.where(hit, x1 + (y - y1) * (x2 - x1) / dy, np.inf)
    x.sort(axis=1)
    count = hit.sum(axis=1) // 2
    most = int(count.max()) if len(count) else 0
    return x[:, 0:2 * most:2], x[:, 1:2 * most:2], np.arange(most)[None, :] < count[:, None]


def scan(region_rot: BaseGeometry, ys: np.ndarray, half: float
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lanes at ``ys`` as :func:`cell_lanes` extends them, by scan lines: each stretch
    of the line inside the region, widened to the stretches of the deck strip's edges
    (``half`` either side) that overlap it, those that then overlap merged (on a line
    with any strip-edge stretch).  (y, x_start, x_end) arrays, line by line, along each."""
    e = _edges(region_rot)
    if len(e) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    n = len(ys)  # the centre lines and the strips' edges in one go
    s0, s1, ok = _stretches(e, np.concatenate((ys, ys - half, ys + half)))
    a, b, valid = s0[:n], s1[:n], ok[:n]
    sa = np.concatenate((s0[n:2 * n], s0[2 * n:]), axis=1)
    sb = np.concatenate((s1[n:2 * n], s1[2 * n:]), axis=1)
    strip = np.concatenate((ok[n:2 * n], ok[2 * n:]), axis=1)
    over = strip[:, None, :] & (sa[:, None, :] < b[:, :, None]) & (sb[:, None, :] > a[:, :, None])
    a = np.minimum(a, np.where(over, sa[:, None, :], np.inf).min(axis=2, initial=np.inf))
    b = np.maximum(b, np.where(over, sb[:, None, :], -np.inf).max(axis=2, initial=-np.inf))
    has = np.asarray(strip.any(axis=1))[:, None]
    # the widened stretches' union, line by line: sorted by start, a new one where a start
    # passes the farthest end before it
    a = np.where(valid, a, np.inf)
    order = np.argsort(a, axis=1, kind="stable")
    a_s, b_s = np.take_along_axis(a, order, 1), np.take_along_axis(b, order, 1)
    valid_s = np.take_along_axis(valid, order, 1)
    reach = np.maximum.accumulate(np.where(valid_s, b_s, np.inf), axis=1)
    first = np.ones(a.shape, dtype=bool)
    first[:, 1:] = a_s[:, 1:] > reach[:, :-1]
    last = np.ones(a.shape, dtype=bool)
    last[:, :-1] = first[:, 1:]
    merged, kept = valid_s & has, valid & ~has  # lines without a strip-edge stretch as they are
    rows = np.concatenate((np.nonzero(merged & first)[0], np.nonzero(kept)[0]))
    starts = np.concatenate((a_s[merged & first], a[kept]))
    ends = np.concatenate((reach[merged & last], b[kept]))
    by_line = np.argsort(rows, kind="stable")
    return ys[rows[by_line]], starts[by_line], ends[by_line]


def _blocked_ends(model: FieldModel, angle: float, y: np.ndarray, a: np.ndarray,
                  b: np.ndarray) -> np.ndarray:
    """Per lane end (lane frame: lanes at ``y`` from ``a`` to ``b``; the ``b`` ends, then the
    ``a`` ends): no room for a turn there, ahead by R, and R to either side of that, outside
    the drivable region."""
    rad = model.machine.radius_m
    c, s = math.cos(angle), math.sin(angle)
    blocked = np.zeros(2 * len(y), dtype=bool)
    for side in (-rad, 0.0, rad):
        ends_x = np.concatenate((b + rad, a - rad))
        ends_y = np.concatenate((y + side, y + side))
        blocked |= ~model.inside(ends_x * c - ends_y * s, ends_x * s + ends_y * c)
    return blocked


def _blocked(model: FieldModel, angle: float, y: np.ndarray, a: np.ndarray, b: np.ndarray
             ) -> int:
    """How many lane ends have no room for a turn (:func:`_blocked_ends`)."""
    return int(_blocked_ends(model, angle, y, a, b).sum())


def boxed_in(model: FieldModel, lanes: list[Lane]) -> np.ndarray:
    """Per lane: neither end has room for a turn (a lane across a corridor between
    headland rings, or between obstacles)."""
    if not lanes:
        return np.zeros(0, dtype=bool)
    angle = lanes[0].angle
    c, s = math.cos(angle), math.sin(angle)
    a = np.array([ln.a[0] * c + ln.a[1] * s for ln in lanes])
    b = np.array([ln.b[0] * c + ln.b[1] * s for ln in lanes])
    y = np.array([ln.offset for ln in lanes])
    ends = _blocked_ends(model, angle, y, a, b)
    return ends[:len(lanes)] & ends[len(lanes):]


def estimate_s(region: BaseGeometry, angle: float, model: FieldModel, speed: float,
               turn_s: float) -> float:
    """Estimated time to mow ``region`` with lanes at ``angle`` (see the module docstring),
    from scan lines across the whole region: cheap, for the brute force."""
    m = model.machine
    r = to_lane_frame(region, angle)
    if r.is_empty:
        return 0.0
    _, miny, _, maxy = r.bounds
    y, a, b = scan(r, lane_offsets(miny, maxy, m), 0.5 * m.width_m - STRIP_EDGE_M)
    keep = b - a > 0.05
    y, a, b = y[keep], a[keep], b[keep]
    if len(y) == 0:
        return math.inf
    return float((b - a).sum() / speed + len(y) * turn_s
                 + WALL_TURNS * turn_s * _blocked(model, angle, y, a, b))


def lanes_s(region: BaseGeometry, angle: float, model: FieldModel, speed: float,
            turn_s: float, laid: Layouts) -> float:
    """The same estimate from the lanes as the planner lays them (``laid``): the region cut
    into cells at ``angle``, each with its own lanes (the scan's single set of lanes across
    the whole region misses what the cells' edges add)."""
    y, a, b = [], [], []
    for cell in laid.cells(region, angle):
        for ln in laid.lanes(cell, angle):
            ax = ln.a[0] * math.cos(angle) + ln.a[1] * math.sin(angle)
            y.append(ln.offset)
            a.append(ax)
            b.append(ax + ln.length)
    if not y:
        return math.inf
    ya, aa, ba = np.array(y), np.array(a), np.array(b)
    return float((ba - aa).sum() / speed + len(ya) * turn_s
                 + WALL_TURNS * turn_s * _blocked(model, angle, ya, aa, ba))


def angle_candidates(region: BaseGeometry, model: FieldModel, speed: float, turn_s: float,
                     laid: Layouts, coarse_deg: float = 5.0) -> list[tuple[float, float]]:
    """Brute force over [0, 180) degrees against :func:`estimate_s`: every ``coarse_deg``,
    then 1-degree steps around the three best; then the three best of those and the
    directions of the field's longest edges against :func:`lanes_s`.  The angles (rad)
    and that time, ranked by it, the least first; an edge's direction first where it is within
    ANGLE_TIE of the least (the estimate does not see the wedge a lane slanting along a
    headland's straight mows, the rest of its deck going over the headland again)."""
    def cost(deg: float) -> float:
        return estimate_s(region, math.radians(deg), model, speed, turn_s)

    coarse = {float(d): cost(float(d)) for d in np.arange(0.0, 180.0, coarse_deg)}
    fine = dict(coarse)
    for d0 in sorted(coarse, key=coarse.__getitem__)[:3]:
        for d in np.arange(d0 - coarse_deg + 1, d0 + coarse_deg, 1.0):
            key = float(d % 180.0)
            if key not in fine:
                fine[key] = cost(key)
    shortlist: list[float] = []
    for deg in sorted(fine, key=lambda k: (fine[k], k)):
        if all(abs(math.remainder(deg - other, 180.0)) >= coarse_deg for other in shortlist):
            shortlist.append(deg)
        if len(shortlist) == SHORTLIST:
            break
    # (an edge whose scan estimate is well off the best is not laid: it would not win)
    scanned = min(fine.values())
    edges = [a for a in edge_directions(model.boundary)
             if estimate_s(region, a, model, speed, turn_s) <= scanned * (1.0 + LAY_WITHIN)]
    times = {a: lanes_s(region, a, model, speed, turn_s, laid)
             for a in [math.radians(d) for d in shortlist] + edges}
    best = min(times.values())
    ranked = sorted(times, key=lambda a: (times[a], a))
    # within ANGLE_TIE of the best the estimate cannot tell them apart: lanes along an edge
    # then (the longest first), which meet its headland's straights squarely
    tied = [a for a in edges if times[a] <= best * (1.0 + ANGLE_TIE)][:1]
    return [(a, times[a]) for a in tied + [a for a in ranked if a not in tied]]


def edge_directions(poly: shapely.Polygon, count: int = 4) -> list[float]:
    """Directions (rad, [0, pi)) of the ``count`` longest edges of the exterior, each
    direction once."""
    c = np.asarray(poly.exterior.coords)
    d = np.diff(c, axis=0)
    out: list[float] = []
    for i in np.argsort(-np.hypot(d[:, 0], d[:, 1])):
        a = math.atan2(d[i, 1], d[i, 0]) % math.pi
        if all(abs(math.remainder(a - b, math.pi)) > math.radians(1.0) for b in out):
            out.append(a)
        if len(out) == count:
            break
    return out
