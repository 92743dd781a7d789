"""Corner reaches: headland rings that drive into their corners and turn there on the spot.

A ring smoothed to the turning radius R (:func:`.headland.smooth_region`) rounds every bend
sharper than R, so its deck keeps off the corners: a convex corner of the boundary by an arc
of R, a keep-out's convex corner by the disc of R cut round it.  When the vehicle may turn
on the spot (``vehicle.pivot_turns``), ring k follows its exact offset instead, with mitred
joins (:func:`region`): straight into each corner, a pivot, straight on.  What the smoothing
removed that is no corner (a neck narrower than 2R, which the opening cut off) stays
removed, so a ring only differs from the smooth one near its corners.

At a corner the deck's flat ends leave the ground outside the bend unmown (a square of
(w/2)² at a right angle).  Where the machine fits, the corner is *reached*
(:func:`corner_loop`): the pass goes on beyond the corner by e = w/2 sin(min(|turn|, 90°))
to E, pivots towards F (e along the next edge), drives E-F with the deck on and pivots onto
the next edge: the deck then covers the outside of the bend too.  Where it does not fit
(ring 0 at the boundary's corners: its centre is at the drivable region's corner) the
machine pivots at the corner itself.

Every point and chord of a loop is checked against the drivable region, and every stretch
between two pivots must bend with radius >= R as the upload check recomputes it from the
points; a loop that fails is smoothed as before (the caller falls back).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.planning.coverage.cells import polygons
from daemon.planning.coverage.region import FieldModel

MITRE_LIMIT = 10.0  # corners sharper than about 11 degrees are bevelled (two corners)
CORNER_SIZE_R = 2.5  # x R: a piece the smoothing removed is a corner if this small
CORNER_MIN_M2 = 0.05  # ... and this large (a bend of 35 degrees with R = 2 m: 0.04 m²)
RUN_CHORD_M = 0.5  # sharp vertices this close together are one rounded corner
MIN_STRETCH_M = 0.1  # the shortest straight between two pivots
CURVATURE_SLACK = 1.02  # a stretch bends with at most this times 1/R


@dataclass(frozen=True)
class CornerLoop:
    """A closed loop (first point repeated last), the vertices where the machine pivots,
    and whether the machine fits along all of it."""

    xy: np.ndarray
    pivots: tuple[int, ...]
    fits: bool


def region(base: BaseGeometry, offset: float, smooth: BaseGeometry, radius: float,
           avoid: BaseGeometry | None = None) -> BaseGeometry:
    """Ring region with corners: ``base`` eroded by ``offset`` with mitred joins, less what
    of it the smooth region ``smooth`` lacks that is not a corner (larger than
    CORNER_SIZE_R R across) or that touches ``avoid`` (loops that did not work out)."""
    exact = base.buffer(-offset, join_style="mitre", mitre_limit=MITRE_LIMIT)
    drop = []
    for piece in polygons(exact.difference(smooth)):
        corner = piece.area >= CORNER_MIN_M2 and \
            shapely.minimum_bounding_radius(piece) <= CORNER_SIZE_R * radius
        if not corner or (avoid is not None and piece.intersects(avoid)):
            drop.append(piece)
    return exact.difference(shapely.union_all(drop)) if drop else exact


def ring(model: FieldModel, base: BaseGeometry, offset: float, smooth: BaseGeometry,
         step_m: float, min_length: float) -> tuple[BaseGeometry, list[CornerLoop]] | None:
    """Ring region and loops with corners (:func:`region`, :func:`corner_loop`), or None
    where they do not work out: a loop that bends sharper than R between its corners, or
    does not fit, is given back its smooth form near it (the corner pieces it touches
    dropped) and tried again; a loop that still does not fit is kept only without
    corners (the planner drives the parts of it that fit)."""
    avoid: BaseGeometry | None = None
    for attempt in range(2):
        g = region(base, offset, smooth, model.machine.radius_m, avoid)
        out, failed = [], []
        for c in loop_rings(g, min_length):
            lp = corner_loop(model, c, step_m)
            if lp is None or (not lp.fits and (lp.pivots or not attempt)):
                failed.append(shapely.LineString(c).buffer(1e-3))
            else:
                out.append(lp)
        if not failed:
            return g, out
        avoid = shapely.union_all(failed)
    return None


def loop_rings(g: BaseGeometry, min_length: float) -> list[np.ndarray]:
    """The region's boundary loops, exteriors anticlockwise, holes clockwise (closed)."""
    out = []
    for poly in polygons(g):
        poly = shapely.geometry.polygon.orient(poly, sign=1.0)
        for ring in (poly.exterior, *poly.interiors):
            if ring.length >= min_length:
                out.append(np.asarray(ring.coords))
    return out


def corner_loop(model: FieldModel, coords: np.ndarray, step_m: float) -> CornerLoop | None:
    """The loop through ``coords`` (closed) driven with pivots at its corners, reached
    where the machine fits, every stretch resampled every ``step_m``; None where a
    stretch bends sharper than R."""
    m = model.machine
    c = _sharpened(_distinct(coords[:-1]), step_m, m.radius_m)
    if c is None or len(c) < 3:
        return None
    turn = _turns(c)
    corners = np.flatnonzero(_sharp(c, turn, step_m, m.radius_m))
    if len(corners) == 0:
        xy = _resample(np.vstack((c, c[:1])), step_m)
        if _too_sharp(np.vstack((xy[-2:-1], xy)), m.radius_m):
            return None
        return CornerLoop(xy, (), model.all_inside(xy[:, 0], xy[:, 1]))
    c = np.roll(c, -int(corners[0]), axis=0)  # start at a corner
    corners = corners - corners[0]
    bounds = [*corners.tolist(), len(c)]
    stretches = [np.vstack((c[a:b], c[b % len(c)][None, :]))
                 for a, b in itertools.pairwise(bounds)]
    half = 0.5 * m.width_m
    # each stretch from its corner's exit (F) to the next corner's entry (E)
    starts: list[np.ndarray | None] = [None] * len(stretches)
    ends: list[np.ndarray | None] = [None] * len(stretches)
    for i, s in enumerate(stretches):
        nxt = stretches[(i + 1) % len(stretches)]
        p, a, b = s[-1], _unit(s[-1] - s[-2]), _unit(nxt[1] - nxt[0])
        e = half * math.sin(min(abs(_angle(a, b)), 0.5 * math.pi))
        if e * math.hypot(*(a - b)) < MIN_STRETCH_M or _length(nxt) < e + 2 * MIN_STRETCH_M:
            continue  # (a bend so slight that the reach is shorter than a stretch)
        reach = np.array([p, p + e * a, p + e * b])
        line = shapely.segmentize(shapely.LineString(reach), 0.1)
        xy = np.asarray(line.coords)
        if model.all_inside(xy[:, 0], xy[:, 1]):
            ends[i] = reach[1]
            starts[(i + 1) % len(stretches)] = reach[2]
    pieces = []
    for i, s in enumerate(stretches):
        start, end = starts[i], ends[i]
        if start is not None:
            s = _from(s, start)
        if end is not None:
            s = np.vstack((s, end[None, :]))
        if _length(s) < MIN_STRETCH_M:
            return None
        pieces.append(_resample(s, step_m))
    xy_parts, pivots = [], []
    n = 0
    for i, s in enumerate(pieces):
        pivots.append(n)
        xy_parts.append(s[:-1])
        n += len(s) - 1
        if ends[i] is not None:  # the reach: E to F, a straight of its own
            xy_parts.append(s[-1:])
            pivots.append(n)
            n += 1
    xy = np.vstack((*xy_parts, xy_parts[0][:1]))
    if any(_too_sharp(s, m.radius_m) for s in pieces):
        return None
    return CornerLoop(xy, tuple(pivots), model.all_inside(xy[:, 0], xy[:, 1]))


def _turns(c: np.ndarray) -> np.ndarray:
    """The turn at each vertex of a closed polygon (rad, + = left)."""
    d_in = c - np.roll(c, 1, axis=0)
    d_out = np.roll(d_in, -1, axis=0)
    return np.arctan2(d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0],
                      (d_in * d_out).sum(axis=1))


def _sharp(c: np.ndarray, turn: np.ndarray, step_m: float, radius: float) -> np.ndarray:
    """Per vertex: it turns sharper than the radius allows once the loop is resampled
    every ``step_m`` (the turn over the mean of its chords, each at most ``step_m``)."""
    chord = np.minimum(np.hypot(*(c - np.roll(c, 1, axis=0)).T), step_m)
    mean = 0.5 * (chord + np.roll(chord, -1))
    return np.abs(turn) * radius > CURVATURE_SLACK * mean


def _sharpened(c: np.ndarray, step_m: float, radius: float) -> np.ndarray | None:
    """The polygon with every run of vertices that turns sharper than the radius (one
    way) replaced by its mitre: where the chords before and after it meet (a keep-out's
    corner rounded by its margin becomes a corner again); None where a run turns back
    on itself."""
    turn = _turns(c)
    sharp = _sharp(c, turn, step_m, radius)
    chord = np.hypot(*(c - np.roll(c, 1, axis=0)).T)  # into each vertex
    joined = sharp & np.roll(sharp, 1) & (chord < RUN_CHORD_M) & \
        (np.sign(turn) == np.roll(np.sign(turn), 1))  # continues the run before it
    if joined.all():
        return None
    shift = int(np.argmin(joined))  # start where no run continues
    c, turn, sharp, joined = (np.roll(v, -shift, axis=0) for v in (c, turn, sharp, joined))
    out: list[np.ndarray] = []
    i, n = 0, len(c)
    while i < n:
        if not sharp[i]:
            out.append(c[i])
            i += 1
            continue
        j = i
        while j + 1 < n and joined[j + 1]:
            j += 1
        if j == i:
            out.append(c[i])
        else:
            if abs(turn[i:j + 1].sum()) > math.pi - 0.2:
                return None
            d1, d2 = c[i] - c[i - 1], c[(j + 1) % n] - c[j]
            den = d1[0] * d2[1] - d1[1] * d2[0]
            q = c[(j + 1) % n] - c[i - 1]
            t = (q[0] * d2[1] - q[1] * d2[0]) / den
            u = (q[0] * d1[1] - q[1] * d1[0]) / den
            if t <= 0 or u >= 0:
                return None
            out.append(c[i - 1] + t * d1)
        i = j + 1
    return np.asarray(out)


def _distinct(c: np.ndarray) -> np.ndarray:
    keep = np.hypot(*(c - np.roll(c, 1, axis=0)).T) > 1e-6
    return c[keep]


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """The turn from direction a to direction b (rad, + = left)."""
    return math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / float(np.hypot(*v))


def _length(s: np.ndarray) -> float:
    return float(np.hypot(*np.diff(s, axis=0).T).sum())


def _from(s: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The polyline ``s`` from its point ``p`` (on its first chords) on."""
    line = shapely.LineString(s)
    at = line.project(shapely.Point(p))
    d = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(s, axis=0).T))))
    return np.vstack((p[None, :], s[d > at + 1e-9]))


def _resample(s: np.ndarray, step_m: float) -> np.ndarray:
    """An open polyline resampled every ``step_m`` of its length (ends kept)."""
    line = shapely.LineString(s)
    n = max(1, math.ceil(line.length / step_m))
    return shapely.get_coordinates(shapely.line_interpolate_point(
        line, np.linspace(0.0, line.length, n + 1)))


def _too_sharp(s: np.ndarray, radius: float) -> bool:
    """The stretch bends sharper than the radius (as the upload check recomputes it)."""
    if len(s) < 3 or radius <= 0:
        return False
    d = np.diff(s, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    k = np.diff(ang) / (0.5 * (seg[:-1] + seg[1:]))
    return bool(np.abs(k).max() > CURVATURE_SLACK / radius)
