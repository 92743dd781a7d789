"""What the map draws, as plain JSON: the field (boundary, keep-outs, trees, rows) and paths.

Coordinates are local east/north metres, as mowerd's status gives the pose.  A field with
a geodetic origin is moved into the daemon's frame when that has one too (the config's
``gnss.origin_*``); else its own local frame is taken as the daemon's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pymap3d
import shapely

from daemon.planning.fields import Field, load_field
from drivers.gnss.enu import GeoOrigin

MAX_PREVIEW_POINTS = 4000


def _ring(coords: Any, dx: float, dy: float) -> list[list[float]]:
    return [[round(x + dx, 3), round(y + dy, 3)] for x, y, *_ in coords]


def field_json(path: Path, daemon_origin: GeoOrigin | None) -> dict[str, Any]:
    field: Field = load_field(path)
    dx = dy = 0.0
    if field.origin is not None and daemon_origin is not None:
        dx, dy, _ = pymap3d.geodetic2enu(field.origin.lat_deg, field.origin.lon_deg,
                                         field.origin.alt_m, daemon_origin.lat_deg,
                                         daemon_origin.lon_deg, daemon_origin.alt_m)
    keepouts, trees, rows = [], [], []
    for hole in field.boundary.interiors:
        keepouts.append(_ring(hole.coords, dx, dy))
    for o in field.obstacles:
        if o.kind == "tree":
            c = o.geometry.centroid
            trees.append({"x": round(c.x + dx, 3), "y": round(c.y + dy, 3), "r": o.radius_m})
        elif o.kind == "tree-row":
            rows.append({"points": _ring(o.geometry.coords, dx, dy), "r": o.radius_m})
        else:
            polys = getattr(o.area, "geoms", [o.area])
            keepouts.extend(_ring(p.exterior.coords, dx, dy) for p in polys
                            if isinstance(p, shapely.Polygon))
    return {"name": field.name or path.stem, "boundary": _ring(field.boundary.exterior.coords,
                                                               dx, dy),
            "keepouts": keepouts, "trees": trees, "rows": rows}


def path_json(data: bytes) -> dict[str, Any]:
    """The points of a path file (already validated), thinned for drawing; a mission's
    (version 2) segments too, as indices into the thinned points."""
    doc = json.loads(data)
    x, y = doc["points"]["x"], doc["points"]["y"]
    return xy_json(x, y, doc.get("path_id"), doc.get("segments") or [])


def xy_json(x: list[float], y: list[float], name: str | None = None,
            segments: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Every ``step``-th point, the last, and every segment's ends (so that each segment
    keeps its shape and a pivot its point); each segment as ``kind``, ``deck``,
    ``direction``, ``start``, ``end`` (inclusive indices into the points drawn)."""
    segments = segments or []
    step = max(1, math.ceil(len(x) / MAX_PREVIEW_POINTS))
    keep = sorted({*range(0, len(x), step), len(x) - 1,
                   *(int(g[end]) for g in segments for end in ("start", "end"))})
    at = {i: k for k, i in enumerate(keep)}
    return {"name": name, "points": [[round(x[i], 3), round(y[i], 3)] for i in keep],
            "segments": [{"kind": g["kind"], "deck": bool(g["deck"]),
                          "direction": g["direction"], "start": at[int(g["start"])],
                          "end": at[int(g["end"])]} for g in segments]}
