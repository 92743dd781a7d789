"""Map loaders: MovingAI ``.map`` / ``.scen``, PGM/PNG images, GeoJSON field descriptions.

Every loader raises :class:`MapError` with a message that names the file and the
line (text formats) or feature (GeoJSON) at fault.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import shapely
from PIL import Image, UnidentifiedImageError
from shapely.geometry.base import BaseGeometry

from daemon.planning.grid import MapError, OccupancyGrid
from drivers.gnss.enu import GeoOrigin

PASSABLE = frozenset(".GS")  # MovingAI: '.', 'G', 'S' passable; '@', 'O', 'T', 'W', ... blocked
IMAGE_SUFFIXES = (".pgm", ".png")


def _read_text(path: Path) -> str:
    try:
        return path.read_bytes().decode("ascii")
    except OSError as exc:
        raise MapError(f"{path}: cannot read file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[: exc.start].count(b"\n") + 1
        raise MapError(f"{path}:{line}: not ASCII text") from exc


# --------------------------------------------------------------------------- MovingAI .map


def parse_movingai_map(text: str, source: str, resolution_m: float = 1.0) -> OccupancyGrid:
    lines = text.splitlines()
    header: dict[str, str] = {}
    i = 0
    while True:
        if i >= len(lines):
            raise MapError(f"{source}:{i}: missing 'map' line before the grid")
        words = lines[i].split()
        i += 1
        if words == ["map"]:
            break
        if len(words) != 2 or words[0] not in ("type", "height", "width"):
            raise MapError(f"{source}:{i}: expected 'type', 'height', 'width' or 'map', "
                           f"got {lines[i - 1][:40]!r}")
        if words[0] in header:
            raise MapError(f"{source}:{i}: duplicate '{words[0]}' line")
        header[words[0]] = words[1]
    for key in ("type", "height", "width"):
        if key not in header:
            raise MapError(f"{source}: header has no '{key}' line")
    if header["type"] != "octile":
        raise MapError(f"{source}: type {header['type']!r} is not supported (only 'octile')")
    dims = {}
    for key in ("height", "width"):
        value = header[key]
        if not value.isdigit() or int(value) == 0 or int(value) > 100_000:
            raise MapError(f"{source}: {key} {value!r} is not a positive integer")
        dims[key] = int(value)
    height, width = dims["height"], dims["width"]
    if len(lines) - i < height:
        raise MapError(f"{source}:{len(lines) + 1}: grid ends after {len(lines) - i} of "
                       f"{height} rows")
    rows = lines[i: i + height]
    for k, row in enumerate(rows):
        if len(row) != width:
            raise MapError(f"{source}:{i + k + 1}: row has {len(row)} cells, expected {width}")
    codes = np.frombuffer("".join(rows).encode("ascii"), dtype=np.uint8).reshape(height, width)
    passable = np.zeros(256, dtype=bool)
    passable[[ord(c) for c in PASSABLE]] = True
    bad = (codes < 32) | (codes > 126)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise MapError(f"{source}:{i + r + 1}: column {c + 1}: control character in the grid")
    return OccupancyGrid(~passable[codes], resolution_m, source=source)


def load_movingai_map(path: str | Path, resolution_m: float = 1.0) -> OccupancyGrid:
    p = Path(path)
    return parse_movingai_map(_read_text(p), str(p), resolution_m)


@dataclass(frozen=True)
class ScenarioEntry:
    bucket: int
    map_name: str
    width: int
    height: int
    start: tuple[int, int]  # (x = column, y = row)
    goal: tuple[int, int]
    optimal_length: float


def parse_scen(text: str, source: str) -> list[ScenarioEntry]:
    """MovingAI ``.scen``: ``version 1``, then rows of 9 tab-separated columns.

    Columns: bucket, map, width, height, start x, start y, goal x, goal y, optimal length.
    """
    lines = text.splitlines()
    if not lines or lines[0].split() not in (["version", "1"], ["version", "1.0"]):
        raise MapError(f"{source}:1: expected 'version 1' header")
    entries = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cols = line.split("\t")
        if len(cols) != 9:
            cols = line.split()
        if len(cols) != 9:
            raise MapError(f"{source}:{n}: expected 9 tab-separated columns, got {len(cols)}")
        try:
            ints = [int(c) for c in (cols[0], *cols[2:8])]
            optimal = float(cols[8])
        except ValueError as exc:
            raise MapError(f"{source}:{n}: {exc}") from exc
        if not math.isfinite(optimal) or optimal < 0 or min(ints) < 0:
            raise MapError(f"{source}:{n}: negative or non-finite value")
        b, w, h, sx, sy, gx, gy = ints
        entries.append(ScenarioEntry(b, cols[1], w, h, (sx, sy), (gx, gy), optimal))
    return entries


def load_scen(path: str | Path) -> list[ScenarioEntry]:
    p = Path(path)
    return parse_scen(_read_text(p), str(p))


# --------------------------------------------------------------------------- images


def load_image_map(path: str | Path, resolution_m: float = 1.0,
                   threshold: int = 128) -> OccupancyGrid:
    """PGM/PNG: pixels darker than ``threshold`` (0..255 grey) are blocked; top row = north."""
    p = Path(path)
    try:
        with Image.open(p) as img:
            grey = np.asarray(img.convert("L"))
    except OSError as exc:  # includes UnidentifiedImageError and truncated files
        kind = "not a readable image" if isinstance(exc, UnidentifiedImageError) else "cannot read"
        raise MapError(f"{p}: {kind}: {exc}") from exc
    except (ValueError, SyntaxError) as exc:  # Pillow raises these on some corrupt headers
        raise MapError(f"{p}: corrupt image: {exc}") from exc
    if grey.ndim != 2 or grey.size == 0:
        raise MapError(f"{p}: image has no pixels")
    return OccupancyGrid(grey < threshold, resolution_m, source=str(p))


# --------------------------------------------------------------------------- GeoJSON fields


@dataclass(frozen=True)
class FieldMap:
    """A rasterised field plus the suggestions stored in the file (local metres)."""

    grid: OccupancyGrid
    start: tuple[float, float] | None
    goal: tuple[float, float] | None
    vias: tuple[tuple[float, float], ...]


def _point(value: Any, where: str) -> tuple[float, float]:
    if (not isinstance(value, list) or len(value) not in (2, 3)
            or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in value)
            or not all(math.isfinite(c) for c in value)):
        raise MapError(f"{where}: expected a coordinate [x, y], got {str(value)[:60]}")
    return float(value[0]), float(value[1])


def parse_geojson_field(text: str, source: str, resolution_m: float | None = None) -> FieldMap:
    """A FeatureCollection with one ``role: boundary`` polygon and ``role: obstacle`` features.

    Top-level ``properties`` (a foreign member): ``frame`` ("local": coordinates are
    east/north metres from ``origin``; "wgs84", the RFC 7946 default: lon/lat degrees),
    ``origin`` {lat_deg, lon_deg, alt_m}, ``resolution_m``, ``start``, ``goal``, ``vias``.
    Obstacles may be polygons, or points/lines with ``properties.radius_m`` (buffered).
    """
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MapError(f"{source}:{exc.lineno}: invalid JSON: {exc.msg}") from exc
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise MapError(f"{source}: top level must be a GeoJSON FeatureCollection")
    props = doc.get("properties") or {}
    if not isinstance(props, dict):
        raise MapError(f"{source}: properties: expected an object")
    frame = props.get("frame", "wgs84")
    if frame not in ("local", "wgs84"):
        raise MapError(f"{source}: properties.frame: {frame!r} is not 'local' or 'wgs84'")
    origin = _origin(props.get("origin"), f"{source}: properties.origin")
    if frame == "wgs84" and origin is None:
        raise MapError(f"{source}: properties.origin: required for wgs84 coordinates")
    if resolution_m is None:
        resolution_m = props.get("resolution_m", 0.25)
        if (not isinstance(resolution_m, int | float) or isinstance(resolution_m, bool)
                or not math.isfinite(resolution_m) or not 0.01 <= resolution_m <= 10):
            raise MapError(f"{source}: properties.resolution_m: expected 0.01..10 m")

    def to_local(coord: tuple[float, float]) -> tuple[float, float]:
        if frame == "local":
            return coord
        assert origin is not None
        e, n, _ = pymap3d.geodetic2enu(coord[1], coord[0], origin.alt_m, origin.lat_deg,
                                       origin.lon_deg, origin.alt_m)
        return float(e), float(n)

    features = doc.get("features")
    if not isinstance(features, list):
        raise MapError(f"{source}: features: expected a list")
    boundary: shapely.Polygon | None = None
    obstacles: list[BaseGeometry] = []
    for k, feat in enumerate(features):
        where = f"{source}: feature {k}"
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            raise MapError(f"{where}: expected a GeoJSON Feature")
        if feat.get("id") is not None:
            where += f" (id {feat['id']!r})"
        fprops = feat.get("properties") or {}
        if not isinstance(fprops, dict):
            raise MapError(f"{where}: properties: expected an object")
        geom = _geometry(feat.get("geometry"), to_local, where)
        role = fprops.get("role")
        if role == "boundary":
            if boundary is not None:
                raise MapError(f"{where}: a second boundary (only one allowed)")
            if not isinstance(geom, shapely.Polygon):
                raise MapError(f"{where}: boundary must be a Polygon, got {geom.geom_type}")
            boundary = geom
        elif role == "obstacle":
            radius = fprops.get("radius_m", 0.0)
            if (not isinstance(radius, int | float) or isinstance(radius, bool)
                    or not math.isfinite(radius) or radius < 0 or radius > 1000):
                raise MapError(f"{where}: radius_m: expected a number 0..1000")
            if geom.geom_type in ("Point", "MultiPoint", "LineString", "MultiLineString"):
                if radius <= 0:
                    raise MapError(f"{where}: a {geom.geom_type} obstacle needs radius_m > 0")
                geom = geom.buffer(radius)
            elif radius > 0:
                geom = geom.buffer(radius)
            obstacles.append(geom)
        else:
            raise MapError(f"{where}: properties.role must be 'boundary' or 'obstacle', "
                           f"got {role!r}")
    if boundary is None:
        raise MapError(f"{source}: no feature with role 'boundary'")
    grid = _rasterise(boundary, obstacles, float(resolution_m), origin, source)
    start = to_local(_point(props["start"], f"{source}: properties.start")) \
        if "start" in props else None
    goal = to_local(_point(props["goal"], f"{source}: properties.goal")) \
        if "goal" in props else None
    vias_raw = props.get("vias", [])
    if not isinstance(vias_raw, list):
        raise MapError(f"{source}: properties.vias: expected a list of [x, y]")
    vias = tuple(to_local(_point(v, f"{source}: properties.vias[{i}]"))
                 for i, v in enumerate(vias_raw))
    return FieldMap(grid, start, goal, vias)


def _origin(value: Any, where: str) -> GeoOrigin | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise MapError(f"{where}: expected {{lat_deg, lon_deg, alt_m}}")
    nums = {}
    for key, lo, hi in (("lat_deg", -90, 90), ("lon_deg", -180, 180), ("alt_m", -500, 9000)):
        v = value.get(key, 0.0 if key == "alt_m" else None)
        if (not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v)
                or not lo <= v <= hi):
            raise MapError(f"{where}.{key}: expected a number in [{lo}, {hi}], got {v!r}")
        nums[key] = float(v)
    return GeoOrigin(**nums)


def _geometry(value: Any, to_local: Any, where: str) -> BaseGeometry:
    if not isinstance(value, dict):
        raise MapError(f"{where}: geometry: expected an object")
    gtype, coords = value.get("type"), value.get("coordinates")

    def ring(r: Any, name: str) -> list[tuple[float, float]]:
        if not isinstance(r, list) or len(r) < 4:
            raise MapError(f"{where}: {name}: a linear ring needs at least 4 positions")
        return [to_local(_point(c, f"{where}: {name}")) for c in r]

    def polygon(c: Any, name: str) -> shapely.Polygon:
        if not isinstance(c, list) or not c:
            raise MapError(f"{where}: {name}: expected a list of rings")
        return shapely.Polygon(ring(c[0], name), [ring(h, f"{name} hole") for h in c[1:]])

    geom: BaseGeometry
    try:
        if gtype == "Polygon":
            geom = polygon(coords, "Polygon")
        elif gtype == "MultiPolygon" and isinstance(coords, list):
            geom = shapely.MultiPolygon([polygon(c, f"MultiPolygon[{i}]")
                                         for i, c in enumerate(coords)])
        elif gtype == "Point":
            geom = shapely.Point(to_local(_point(coords, f"{where}: Point")))
        elif gtype in ("LineString", "MultiPoint") and isinstance(coords, list):
            pts = [to_local(_point(c, f"{where}: {gtype}")) for c in coords]
            if not pts or (gtype == "LineString" and len(pts) < 2):
                raise MapError(f"{where}: {gtype}: too few positions")
            geom = shapely.LineString(pts) if gtype == "LineString" else shapely.MultiPoint(pts)
        else:
            raise MapError(f"{where}: geometry type {gtype!r} is not supported")
    except shapely.errors.ShapelyError as exc:
        raise MapError(f"{where}: invalid geometry: {exc}") from exc
    if not geom.is_valid:
        raise MapError(f"{where}: invalid geometry: {shapely.is_valid_reason(geom)}")
    return geom


def _rasterise(boundary: shapely.Polygon, obstacles: list[BaseGeometry], res: float,
               origin: GeoOrigin | None, source: str) -> OccupancyGrid:
    """Free = cell centre inside the boundary and cell square touching no obstacle."""
    minx, miny, maxx, maxy = boundary.bounds
    cols = max(1, math.ceil((maxx - minx) / res))
    rows = max(1, math.ceil((maxy - miny) / res))
    if rows * cols > 25_000_000:
        raise MapError(f"{source}: {cols} x {rows} cells at {res} m is too large")
    x0 = minx + (np.arange(cols) * res)
    y_top = miny + rows * res
    y0 = y_top - (np.arange(rows) + 1) * res  # south edge of each row, row 0 = north
    gx, gy = np.meshgrid(x0, y0)
    inside = shapely.contains_xy(boundary, gx + 0.5 * res, gy + 0.5 * res)
    blocked = ~inside
    if obstacles:
        union = shapely.union_all(obstacles)
        shapely.prepare(union)
        cand = ~blocked
        boxes = shapely.box(gx[cand], gy[cand], gx[cand] + res, gy[cand] + res)
        hit = shapely.intersects(union, boxes)
        blocked[cand] = hit
    return OccupancyGrid(blocked, res, float(minx), float(miny), origin, source)


def load_geojson_field(path: str | Path, resolution_m: float | None = None) -> FieldMap:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapError(f"{p}: cannot read file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MapError(f"{p}: not UTF-8 text") from exc
    return parse_geojson_field(text, str(p), resolution_m)


def load_map(path: str | Path, resolution_m: float | None = None,
             threshold: int = 128) -> FieldMap:
    """Any supported map by file suffix (.map, .pgm/.png, .geojson/.json)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".map":
        return FieldMap(load_movingai_map(p, resolution_m or 1.0), None, None, ())
    if suffix in IMAGE_SUFFIXES:
        return FieldMap(load_image_map(p, resolution_m or 1.0, threshold), None, None, ())
    if suffix in (".geojson", ".json"):
        return load_geojson_field(p, resolution_m)
    raise MapError(f"{p}: unknown map type {suffix!r} (expected .map, .pgm, .png, .geojson)")
