"""A field's boundary from a recorded lap: GNSS positions -> a simplified, closed, valid polygon.

The operator drives (or walks the antenna) once around the field; the track, in local
metres, is closed from its last point back to its first, noded where it crosses itself
(a lap that overshoots its start, a wobble at standstill) and polygonised; the largest face
is the field.  It is simplified (Douglas-Peucker, ``simplify_m``), optionally grown or shrunk
by ``offset_m`` (the track is the antenna's: + = the boundary lies outside it), and checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.planning.fields import FieldError

MIN_POINTS = 10
MIN_AREA_M2 = 10.0


@dataclass(frozen=True)
class TrackBoundary:
    boundary: shapely.Polygon
    points_used: int
    closing_gap_m: float  # closest return of the track's last quarter to its first position
    vertices: int


def boundary_from_track(e: np.ndarray, n: np.ndarray, *, simplify_m: float = 0.1,
                        close_within_m: float = 5.0, offset_m: float = 0.0,
                        source: str = "track") -> TrackBoundary:
    """The field boundary of a lap; raises FieldError when the track is no usable lap."""
    pts = np.column_stack((e, n)).astype(float)
    if len(pts) < MIN_POINTS:
        raise FieldError(f"{source}: {len(pts)} positions: a boundary lap needs at least "
                         f"{MIN_POINTS}")
    keep = np.concatenate(([True], np.hypot(*np.diff(pts, axis=0).T) > 1e-3))
    pts = pts[keep]
    if len(pts) < MIN_POINTS:
        raise FieldError(f"{source}: the track hardly moves ({len(pts)} distinct positions)")
    # the lap's end may stop short of its start or run past it: the closest the last quarter
    # of the track comes back to the first position
    tail = pts[3 * len(pts) // 4:]
    gap = float(np.hypot(tail[:, 0] - pts[0, 0], tail[:, 1] - pts[0, 1]).min())
    if gap > close_within_m:
        raise FieldError(f"{source}: the track does not return to its start: it ends "
                         f"{gap:.1f} m from it (at most {close_within_m:g} m; drive the whole "
                         "lap, or give --close-within)")
    ring = shapely.LineString(np.vstack((pts, pts[:1])))
    faces = list(shapely.polygonize([shapely.union_all([ring])]).geoms)
    if not faces:
        raise FieldError(f"{source}: the track encloses no area")
    face = max(faces, key=lambda f: f.area)
    assert isinstance(face, shapely.Polygon)
    poly: BaseGeometry = shapely.Polygon(face.exterior).simplify(simplify_m,
                                                                  preserve_topology=True)
    if offset_m:
        grown: BaseGeometry = poly.buffer(offset_m, join_style="mitre")
        parts = list(getattr(grown, "geoms", [grown]))
        poly = max(parts, key=lambda g: g.area)
    if not isinstance(poly, shapely.Polygon) or not poly.is_valid or poly.area < MIN_AREA_M2:
        raise FieldError(f"{source}: the lap gives no valid field of at least {MIN_AREA_M2:g} "
                         f"m² (area {getattr(poly, 'area', 0.0):.1f} m²)")
    return TrackBoundary(poly, len(pts), gap, len(poly.exterior.coords) - 1)
