"""Boustrophedon cell decomposition (Choset): cells that parallel lanes fill without a break.

In the lane frame (lanes along x) the region is cut into horizontal bands at every y where a
boundary vertex is a local extremum in y (where the number of pieces a horizontal line cuts
can change); the pieces of neighbouring bands that touch are joined into one cell as long as
the joint is one-to-one (no split, no merge).  Every cell is then monotone along y: each
lane crosses it in one piece.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry.base import BaseGeometry

MIN_BAND_M = 0.01  # critical y values closer than this are one
MIN_PIECE_M2 = 1e-6


def to_lane_frame(g: BaseGeometry, angle: float) -> BaseGeometry:
    """Rotate so that lanes at ``angle`` (rad, ENU) run along +x."""
    return affinity.rotate(g, -angle, origin=(0.0, 0.0), use_radians=True)


def from_lane_frame(g: BaseGeometry, angle: float) -> BaseGeometry:
    return affinity.rotate(g, angle, origin=(0.0, 0.0), use_radians=True)


def polygons(g: BaseGeometry) -> list[shapely.Polygon]:
    return [p for p in getattr(g, "geoms", [g])
            if isinstance(p, shapely.Polygon) and not p.is_empty]


def _critical_y(region: BaseGeometry) -> np.ndarray:
    ys = []
    for poly in polygons(region):
        for ring in (poly.exterior, *poly.interiors):
            y = np.asarray(ring.coords)[:-1, 1]
            if len(y) < 3:
                continue
            before = y - np.roll(y, 1)
            after = np.roll(y, -1) - y
            ys.append(y[before * after <= 0])
    _, miny, _, maxy = region.bounds
    allys = np.sort(np.concatenate([*ys, [miny, maxy]]))
    keep = np.concatenate([[True], np.diff(allys) > MIN_BAND_M])
    out = allys[keep]
    out[-1] = maxy
    return out


def decompose(region: BaseGeometry, angle: float) -> list[BaseGeometry]:
    """Cells of ``region`` for lanes at ``angle``, in the world frame."""
    if region.is_empty:
        return []
    r = to_lane_frame(region, angle)
    minx, _, maxx, _ = r.bounds
    ys = _critical_y(r)
    if len(ys) < 2:
        return []
    n = len(ys) - 1
    boxes = shapely.box(np.full(n, minx - 1.0), ys[:-1], np.full(n, maxx + 1.0), ys[1:])
    shapely.prepare(r)
    bands = [[p for p in polygons(piece) if p.area > MIN_PIECE_M2]
             for piece in shapely.intersection(r, boxes)]
    parent: dict[tuple[int, int], tuple[int, int]] = {}

    def find(k: tuple[int, int]) -> tuple[int, int]:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for i, band in enumerate(bands):
        for j in range(len(band)):
            parent[(i, j)] = (i, j)
    for i in range(len(bands) - 1):
        lower, upper = bands[i], bands[i + 1]
        if not lower or not upper:
            continue
        y = ys[i + 1]
        seam = shapely.LineString([(minx - 1.0, y), (maxx + 1.0, y)])
        tops = [p.intersection(seam) for p in lower]
        bottoms = [p.intersection(seam) for p in upper]
        succ: dict[int, list[int]] = {a: [] for a in range(len(lower))}
        pred: dict[int, list[int]] = {b: [] for b in range(len(upper))}
        for a, ta in enumerate(tops):
            if ta.length <= 0:
                continue
            for b, tb in enumerate(bottoms):
                if tb.length > 0 and ta.intersection(tb).length > 1e-6:
                    succ[a].append(b)
                    pred[b].append(a)
        for a, bs in succ.items():
            if len(bs) == 1 and len(pred[bs[0]]) == 1:
                parent[find((i + 1, bs[0]))] = find((i, a))
    groups: dict[tuple[int, int], list[shapely.Polygon]] = {}
    for i, band in enumerate(bands):
        for j, p in enumerate(band):
            groups.setdefault(find((i, j)), []).append(p)
    cells = []
    for members in groups.values():
        cell = shapely.union_all(members).buffer(0)
        for p in polygons(cell):
            if p.area > 1e-4:
                cells.append(from_lane_frame(p, angle))
    cells.sort(key=lambda c: (round(c.centroid.y, 3), round(c.centroid.x, 3)))
    return cells


def long_axis(g: BaseGeometry) -> float:
    """Direction (rad, [0, pi)) of the long side of the minimum rotated rectangle."""
    rect_geom = shapely.minimum_rotated_rectangle(g)
    if not isinstance(rect_geom, shapely.Polygon):
        c = np.asarray(rect_geom.coords)
        d = c[-1] - c[0] if len(c) > 1 else np.zeros(2)
        return math.atan2(d[1], d[0]) % math.pi
    rect = np.asarray(rect_geom.exterior.coords)
    e1, e2 = rect[1] - rect[0], rect[2] - rect[1]
    e = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
    return math.atan2(e[1], e[0]) % math.pi


def longest_edge(poly: shapely.Polygon) -> float:
    """Direction (rad, [0, pi)) of the longest edge of the polygon's exterior."""
    c = np.asarray(poly.exterior.coords)
    d = np.diff(c, axis=0)
    i = int(np.argmax(np.hypot(d[:, 0], d[:, 1])))
    return math.atan2(d[i, 1], d[i, 0]) % math.pi
