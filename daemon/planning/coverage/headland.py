"""Headland rings: passes of the deck along the boundary and around keep-outs larger than it.

Ring k's centre line lies ``first + k * spacing`` inside the boundary (and outside every
ringed keep-out's buffer and every block of tree rows), where ``first`` puts the deck's
outer edge on the boundary (or as close as the tracks allow).  A ring must be drivable
with the turning radius R:

- convex bends are rounded by R: the morphological opening (erode by R, grow by R);
- concave bends sharper than R (a notch in the boundary, the corner of a keep-out, a keep-out
  smaller than the turning circle) are found as what the closing by R adds, and each such
  place is cut out of the ring's region with the disc of radius R through its tip, centred
  towards the outside (:func:`_corner_disc`), so the ring bulges around the notch instead of
  cutting into it; the opening then rounds the disc's junctions.

Both steps only ever remove area, so a ring never leaves the region it was offset from.  The
ring loops are the boundaries of the result, resampled every LOOP_STEP_M (:func:`_clean`);
exteriors run anticlockwise, holes clockwise.  A loop that does not fit the drivable region
whole is driven as the open passes that do (:func:`open_passes`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.planning.coverage import corners
from daemon.planning.coverage.region import FieldModel

QUAD_SEGS = 32  # arcs of the offsets: 32 chords per quarter circle
MIN_LOOP_M = 1.0  # shorter loops are dropped
LOOP_STEP_M = 0.2  # loops are resampled this often
EDGE_TOLERANCE_M = 0.005  # rings lie this much further in than the exact offsets
REST_SIMPLIFY_M = 0.005  # what the rings leave to the lanes is simplified by this
DEPTH_TOLERANCE_M = 0.001  # concave bends shallower than this are the offsets' rounding


def smooth_region(region: BaseGeometry, radius: float) -> BaseGeometry:
    """The largest-ish part of ``region`` whose boundary bends with radius >= ``radius``."""
    if region.is_empty or radius <= 0:
        return region
    closed = region.buffer(radius, quad_segs=QUAD_SEGS).buffer(-radius, quad_segs=QUAD_SEGS)
    # what the closing adds, without the threads (thinner than 2 DEPTH_TOLERANCE_M) that
    # the offsets' rounding leaves along straight edges and that would join corners
    added = closed.difference(region).buffer(-DEPTH_TOLERANCE_M).buffer(DEPTH_TOLERANCE_M)
    frame = shapely.box(*region.buffer(2.0 * radius + 1.0).bounds)
    solid_open = frame.difference(closed)  # the outside, opened: where R-discs outside reach
    discs = []
    for part in getattr(added, "geoms", [added]):
        if part.is_empty or part.geom_type != "Polygon":
            continue
        c = np.asarray(part.exterior.coords)
        depth = np.asarray(shapely.distance(shapely.points(c), solid_open))
        if depth.max() < DEPTH_TOLERANCE_M:
            continue  # the buffers' rounding, not a bend
        tip = c[int(np.argmax(depth))]
        discs.append(_corner_disc(part, tip, solid_open, radius)
                     or _bounding_disc(part, radius))
    if discs:
        region = region.difference(shapely.union_all(discs))
    return region.buffer(-radius, quad_segs=QUAD_SEGS).buffer(radius, quad_segs=QUAD_SEGS)


def _corner_disc(part: shapely.Polygon, tip: np.ndarray, solid_open: BaseGeometry,
                 radius: float) -> BaseGeometry | None:
    """A disc of ``radius`` that covers ``part`` (a concave bend of the region sharper than
    the radius: a corner of the outside that no disc of the radius outside reaches) from as
    far outside as it can: through the corner's ``tip``, centred towards the outside.  It
    cuts R (1 - sin(a / 2)) into the region at a corner of angle a (0.59 R at 90 degrees,
    mm at the vertices of a polygon drawn round).  None where it does not cover the part
    (corners sharper than about 60 degrees)."""
    near = np.asarray(shapely.shortest_line(shapely.Point(tip), solid_open).coords)[-1]
    u = (near - tip) / float(np.hypot(*(near - tip)))
    disc = shapely.Point(*(tip + radius * u)).buffer(radius + 0.005, quad_segs=QUAD_SEGS)
    return disc if part.difference(disc).area < 1e-6 else None


def _bounding_disc(part: BaseGeometry, radius: float) -> BaseGeometry:
    """A disc of radius >= ``radius`` around the part's smallest enclosing circle."""
    centre = shapely.minimum_bounding_circle(part).centroid
    r = max(radius, float(shapely.minimum_bounding_radius(part))) + 0.01
    return centre.buffer(r, quad_segs=QUAD_SEGS)


def loops(region: BaseGeometry) -> list[np.ndarray]:
    """Closed boundary rings of ``region`` as (n, 2) arrays (first point repeated last)."""
    out = []
    for poly in getattr(region, "geoms", [region]):
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        poly = shapely.geometry.polygon.orient(poly, sign=1.0)
        for ring in (poly.exterior, *poly.interiors):
            if ring.length < MIN_LOOP_M:
                continue
            out.append(_clean(np.asarray(ring.coords)))
    return out


@dataclass(frozen=True)
class Ring:
    """Ring k's loops, and the region inside its outer loops and outside its hole loops;
    per loop the vertices where the machine turns on the spot (:mod:`.corners`)."""

    k: int
    loops: tuple[np.ndarray, ...]
    inside: BaseGeometry
    pivots: tuple[tuple[int, ...], ...] = ()


def _hole_loop(hole: shapely.Polygon, radius: float) -> list[shapely.Polygon]:
    """The smoothed loop around a hole: the hole grown where its corners are sharper than R."""
    frame = shapely.box(*hole.buffer(4.0 * radius + 1.0).bounds)
    smoothed = smooth_region(frame.difference(hole), radius)
    out = []
    for poly in getattr(smoothed, "geoms", [smoothed]):
        if poly.geom_type != "Polygon":
            continue
        for ring in poly.interiors:
            if shapely.Polygon(ring).intersects(hole):
                out.append(shapely.Polygon(ring))
    return [p for p in out if p.length >= MIN_LOOP_M]


def rings(model: FieldModel, passes: int, pivots: bool = False) -> list[Ring]:
    """The headland rings k = 0 .. passes-1.

    Ring k's exact offset is smoothed loop by loop: each outer loop on its own (so that a
    narrow straight passage, between a keep-out and the boundary say, is kept when the ring
    goes straight through it), each hole loop on its own.  ``pivots``: the machine may turn
    on the spot, and the rings go into their corners where that works out (:mod:`.corners`).
    """
    m = model.machine
    base = model.ring_base
    first = max(m.reach_m, 0.5 * m.width_m) + EDGE_TOLERANCE_M
    out = []
    for k in range(passes):
        eroded = base.buffer(-(first + k * m.spacing_m), quad_segs=QUAD_SEGS)
        outers: list[BaseGeometry] = []
        holes: list[shapely.Polygon] = []
        for poly in getattr(eroded, "geoms", [eroded]):
            if poly.is_empty or poly.geom_type != "Polygon":
                continue
            outers.append(smooth_region(shapely.Polygon(poly.exterior), m.radius_m))
            for interior in poly.interiors:
                holes += _hole_loop(shapely.Polygon(interior), m.radius_m)
        outer = shapely.union_all(outers) if outers else shapely.Polygon()
        inside = outer.difference(shapely.union_all(holes)) if holes else outer
        found = loops(outer) + [_oriented(h) for h in holes]
        sharp = corners.ring(model, base, first + k * m.spacing_m, inside, LOOP_STEP_M,
                             MIN_LOOP_M) if pivots and found else None
        if sharp is not None:
            region, with_corners = sharp
            out.append(Ring(k, tuple(lp.xy for lp in with_corners), region,
                            tuple(lp.pivots for lp in with_corners)))
        elif found:
            out.append(Ring(k, tuple(found), inside, tuple(() for _ in found)))
    return out


def _oriented(hole: shapely.Polygon) -> np.ndarray:
    """A hole's loop clockwise (the hole on the right)."""
    ring = shapely.geometry.polygon.orient(hole, sign=-1.0).exterior
    return _clean(np.asarray(ring.coords))


def _clean(c: np.ndarray) -> np.ndarray:
    """A closed loop resampled every LOOP_STEP_M of its length.  The offsets are polygons
    whose turning sits in their vertices, and where two offsets meet a short chord carries
    a whole vertex's turn: a path check that recomputes the curvature from the chords sees
    a kink there (and a millimetre zig-zag of the buffers is one).  Over chords of two
    buffer arc chords (QUAD_SEGS), the turn between chords is the curvature's over their
    length.  The chords cut an arc of radius R by LOOP_STEP_M² / 8R at most (2.5 mm at
    R = 2 m): the rings lie EDGE_TOLERANCE_M further in than the exact offsets for that."""
    line = shapely.LineString(c)
    n = max(8, math.ceil(line.length / LOOP_STEP_M))
    p = shapely.get_coordinates(shapely.line_interpolate_point(
        line, np.arange(n) * (line.length / n)))
    return np.vstack((p, p[:1]))


def open_passes(model: FieldModel, loop: np.ndarray, step_m: float = 0.1
                ) -> list[np.ndarray]:
    """The parts of a closed loop that the machine fits along, as open polylines (a loop
    squeezed between a keep-out and the boundary is driven in the pieces that fit)."""
    line = shapely.segmentize(shapely.LineString(loop), step_m)
    c = np.asarray(line.coords)[:-1]  # closed: the last point repeats the first
    ok = model.inside(c[:, 0], c[:, 1])
    if ok.all() or not ok.any():
        return []
    shift = int(np.argmin(ok))  # start at a point that does not fit: no piece wraps around
    c, ok = np.roll(c, -shift, axis=0), np.roll(ok, -shift)
    edges = np.flatnonzero(np.diff(ok.astype(np.int8)))
    out = []
    for a, b in zip(edges[::2] + 1, edges[1::2] + 1, strict=False):
        piece = c[a:b]
        if len(piece) >= 2 and model.all_inside(piece[:, 0], piece[:, 1]):
            out.append(piece)
    return out


def remainder(model: FieldModel, inside: BaseGeometry | None,
              ring_loops: list[np.ndarray]) -> BaseGeometry:
    """What the headland leaves to the lanes: the region inside ring 0 minus the decks of
    the loops driven, narrowed by the overlap so that lanes overlap them by that much."""
    m = model.machine
    base = model.ring_base
    if inside is None:
        return base
    half = 0.5 * m.width_m - m.overlap_m
    rest = base.intersection(inside)
    if ring_loops:
        rest = rest.difference(shapely.union_all(
            [shapely.LineString(c).buffer(half, quad_segs=QUAD_SEGS) for c in ring_loops]))
    # pieces where no deck-wide disc fits (slivers between rings at corners) are left
    keep = [p for p in getattr(rest, "geoms", [rest])
            if p.area >= m.width_m ** 2 and not p.buffer(-(0.5 * m.width_m - 0.01)).is_empty]
    # simplified by REST_SIMPLIFY_M (well inside the overlap): the loops' decks are buffers
    # of lines resampled every LOOP_STEP_M, thousands of vertices every cell and scan line
    # of the lanes would otherwise work through
    return shapely.union_all(keep).simplify(REST_SIMPLIFY_M) if keep else shapely.Polygon()
