"""Fields as people draw them: a GeoJSON boundary, keep-out areas, trees and tree rows.

One reader for every GeoJSON field mowerd takes, in local east/north metres:

- **plain WGS-84 GeoJSON** as geojson.io or QGIS write it (RFC 7946, lon/lat degrees, no
  custom properties needed): the largest polygon is the boundary (its holes are keep-out
  areas), every other polygon a keep-out area, points are trees and lines tree rows, with
  ``properties.radius_m`` or else the default tree radius; the local frame's origin is the
  mean of the boundary's vertices (:func:`~drivers.gnss.enu.origin_amid`: across the
  antimeridian too) unless the top-level ``properties.origin`` gives one;
- **the local-frame format** of ``daemon/scenes/demo-orchard.geojson`` (top-level
  ``properties.frame = "local"``, ``origin``, features with ``properties.role``).

``properties.role`` refines any feature: ``boundary``, ``keep-out`` (alias ``keepout``),
``tree``, ``tree-row`` (alias ``row``) or ``obstacle`` (the older name: a polygon is a
keep-out, a point a tree, a line a tree row).  Every error is a :class:`FieldError` whose
message names the file and the feature (index, id, kind) and what is wrong with it.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.paths.codec import PathFileError, json_constant, json_int
from daemon.planning.grid import MapError
from drivers.gnss.enu import GeoOrigin, origin_amid

DEFAULT_TREE_RADIUS_M = 0.5  # a tree (or row) without radius_m: trunk plus the skirt not mown
MAX_EXTENT_M = 5000.0  # a field wider than this is not one (and the flat ENU frame would bend)
MIN_AREA_M2 = 1.0
ROLES = {"boundary": "boundary", "keep-out": "keep-out", "keepout": "keep-out",
         "tree": "tree", "tree-row": "tree-row", "row": "tree-row", "obstacle": "obstacle"}
WGS84_CRS = ("urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:OGC::CRS84",
             "urn:ogc:def:crs:EPSG::4326", "EPSG:4326", "urn:ogc:def:crs:EPSG::4979",
             "EPSG:4979", "CRS84", "OGC:CRS84")
_POINTS = ("Point", "MultiPoint")
_LINES = ("LineString", "MultiLineString")
_POLYGONS = ("Polygon", "MultiPolygon")

Point = tuple[float, float]


class FieldError(MapError):
    """A field file that cannot be used; the message names the file and the feature."""


@dataclass(frozen=True)
class Obstacle:
    """A keep-out area, a tree or a tree row, in local metres."""

    kind: str  # "keep-out" | "tree" | "tree-row"
    geometry: BaseGeometry  # Polygon for keep-outs, Point for trees, LineString for rows
    radius_m: float  # trees and rows: trunk/canopy radius; keep-outs: grown by this
    where: str  # "feature 3 (id 'pond')", for messages

    @property
    def area(self) -> BaseGeometry:
        """What the mower may not enter (before any safety margin)."""
        if self.radius_m > 0:
            return self.geometry.buffer(self.radius_m)
        return self.geometry


@dataclass(frozen=True)
class Field:
    boundary: shapely.Polygon  # exterior only; its holes are keep-outs in ``obstacles``
    obstacles: tuple[Obstacle, ...]
    origin: GeoOrigin | None
    source: str
    sha256: str  # of the file's text
    name: str = ""
    resolution_m: float | None = None  # the file's grid resolution suggestion (point planner)
    start: Point | None = None
    goal: Point | None = None
    vias: tuple[Point, ...] = ()

    def of_kind(self, *kinds: str) -> tuple[Obstacle, ...]:
        return tuple(o for o in self.obstacles if o.kind in kinds)

    @property
    def area_m2(self) -> float:
        return float(self.boundary.area)


def load_field(path: str | Path, tree_radius_m: float = DEFAULT_TREE_RADIUS_M) -> Field:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise FieldError(f"{p}: cannot read file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise FieldError(f"{p}: not UTF-8 text") from exc
    return parse_field(text, str(p), tree_radius_m)


def parse_field(text: str, source: str, tree_radius_m: float = DEFAULT_TREE_RADIUS_M) -> Field:
    """Read a GeoJSON field (see the module docstring); raises :class:`FieldError`."""
    try:
        doc = json.loads(text, parse_int=json_int, parse_constant=json_constant)
    except json.JSONDecodeError as exc:
        raise FieldError(f"{source}:{exc.lineno}: invalid JSON: {exc.msg}") from exc
    except RecursionError as exc:
        raise FieldError(f"{source}: invalid JSON: nested too deeply") from exc
    except PathFileError as exc:  # the path file's rules for numbers: a float must hold them
        raise FieldError(f"{source}: invalid JSON: {exc.reason}") from None
    if not isinstance(doc, dict):
        raise FieldError(f"{source}: top level must be a GeoJSON FeatureCollection")
    features = _features(doc, source)
    props = doc.get("properties") or {}
    if not isinstance(props, dict):
        raise FieldError(f"{source}: properties: expected an object")
    _check_crs(doc.get("crs"), source)
    frame = props.get("frame", "wgs84")
    if frame not in ("local", "wgs84"):
        raise FieldError(f"{source}: properties.frame: {frame!r} is not 'local' or 'wgs84'")
    origin = _origin(props.get("origin"), f"{source}: properties.origin")
    default_radius = _number(props.get("tree_radius_m", tree_radius_m),
                             f"{source}: properties.tree_radius_m", 0.01, 100.0)
    resolution = None
    if "resolution_m" in props:
        resolution = _number(props["resolution_m"], f"{source}: properties.resolution_m",
                             0.01, 10.0)
    raw = [_feature(k, f, source, frame == "wgs84") for k, f in enumerate(features)]
    boundary_at = _choose_boundary(raw, source)
    if frame == "wgs84" and origin is None:
        first = raw[boundary_at].geometry
        assert isinstance(first, shapely.Polygon)
        ring = np.asarray(first.exterior.coords)[:-1]
        origin = origin_amid(ring[:, 1], ring[:, 0])
    convert = _to_local(origin) if frame == "wgs84" else None

    def local(g: BaseGeometry, where: str) -> BaseGeometry:
        out = g if convert is None else shapely.transform(g, convert)
        if not out.is_valid:
            raise FieldError(f"{where}: invalid geometry: {shapely.is_valid_reason(out)}")
        return out

    b = raw[boundary_at]
    boundary_full = local(b.geometry, b.where)
    assert isinstance(boundary_full, shapely.Polygon)
    boundary = shapely.Polygon(boundary_full.exterior)
    _check_boundary(boundary, b.where)
    obstacles = [Obstacle("keep-out", shapely.Polygon(hole), 0.0, f"{b.where} hole {i + 1}")
                 for i, hole in enumerate(boundary_full.interiors)]
    for k, r in enumerate(raw):
        if k == boundary_at:
            continue
        geom = local(r.geometry, r.where)
        radius = default_radius if r.radius_m is None else r.radius_m
        parts = list(getattr(geom, "geoms", [geom]))
        for part in parts:
            kind = _kind(r.role, part.geom_type)
            if kind == "keep-out":
                obstacle = Obstacle(kind, part, r.radius_m or 0.0, r.where)
            else:
                if radius <= 0:
                    raise FieldError(f"{r.where}: a {r.geometry.geom_type} obstacle needs "
                                     "radius_m > 0")
                obstacle = Obstacle(kind, part, radius, r.where)
            if not obstacle.area.intersects(boundary):
                raise FieldError(f"{r.where} ({kind} {part.geom_type}): lies outside the "
                                 "field boundary")
            obstacles.append(obstacle)
    if obstacles and boundary.difference(
            shapely.union_all([o.area for o in obstacles])).area < MIN_AREA_M2:
        raise FieldError(f"{source}: the keep-out areas, trees and rows cover the whole field")
    to_xy = (lambda c: c) if convert is None else _point_converter(convert)
    start = to_xy(_point(props["start"], f"{source}: properties.start")) \
        if "start" in props else None
    goal = to_xy(_point(props["goal"], f"{source}: properties.goal")) if "goal" in props else None
    vias_raw = props.get("vias", [])
    if not isinstance(vias_raw, list):
        raise FieldError(f"{source}: properties.vias: expected a list of [x, y]")
    vias = tuple(to_xy(_point(v, f"{source}: properties.vias[{i}]"))
                 for i, v in enumerate(vias_raw))
    name = props.get("name", "")
    return Field(boundary, tuple(obstacles), origin, source,
                 hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest(),
                 name if isinstance(name, str) else "", resolution, start, goal, vias)


# --------------------------------------------------------------------------- pieces


@dataclass(frozen=True)
class _Raw:
    where: str
    role: str | None  # canonical role or None (plain GeoJSON)
    geometry: BaseGeometry  # in the file's coordinates
    radius_m: float | None  # None: not given


def _features(doc: dict[str, Any], source: str) -> list[Any]:
    kind = doc.get("type")
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise FieldError(f"{source}: features: expected a list")
        return features
    if kind == "Feature":
        return [doc]
    if kind in _POLYGONS:
        return [{"type": "Feature", "properties": {}, "geometry": doc}]
    raise FieldError(f"{source}: top level must be a GeoJSON FeatureCollection")


def _check_crs(crs: Any, source: str) -> None:
    """The 2008 GeoJSON ``crs`` member (QGIS still writes it): only WGS-84 lon/lat."""
    if crs is None:
        return
    name = crs.get("properties", {}).get("name") if isinstance(crs, dict) else None
    if not isinstance(name, str) or name not in WGS84_CRS:
        raise FieldError(f"{source}: crs {str(name if name is not None else crs)[:60]!r}: only "
                         "WGS-84 longitude/latitude is read (export as EPSG:4326)")


def _feature(k: int, feat: Any, source: str, lonlat: bool) -> _Raw:
    where = f"{source}: feature {k}"
    if not isinstance(feat, dict) or feat.get("type") != "Feature":
        raise FieldError(f"{where}: expected a GeoJSON Feature")
    fid = feat.get("id")
    if isinstance(fid, str | int) and not isinstance(fid, bool):
        where += f" (id {fid!r})"
    fprops = feat.get("properties") or {}
    if not isinstance(fprops, dict):
        raise FieldError(f"{where}: properties: expected an object")
    role_text = fprops.get("role")
    role = None
    if role_text is not None:
        if not isinstance(role_text, str) or role_text not in ROLES:
            raise FieldError(f"{where}: properties.role must be one of "
                             f"{', '.join(sorted(set(ROLES)))}, got {str(role_text)[:40]!r}")
        role = ROLES[role_text]
    radius = None
    if "radius_m" in fprops:
        radius = _number(fprops["radius_m"], f"{where}: radius_m", 0.0, 1000.0)
    geom = _geometry(feat.get("geometry"), where, lonlat)
    gtype = geom.geom_type
    if role == "boundary" and gtype not in _POLYGONS:
        raise FieldError(f"{where}: boundary must be a Polygon, got {gtype}")
    if role == "boundary" and isinstance(geom, shapely.MultiPolygon):
        if len(geom.geoms) != 1:
            raise FieldError(f"{where}: boundary must be a Polygon, got a MultiPolygon of "
                             f"{len(geom.geoms)} parts")
        geom = geom.geoms[0]
    if role in ("tree", "tree-row") and gtype in _POLYGONS:
        raise FieldError(f"{where}: a {role} is a Point or LineString, got {gtype}")
    if role == "keep-out" and gtype not in _POLYGONS and not radius:
        raise FieldError(f"{where}: a {gtype} keep-out needs radius_m > 0")
    return _Raw(where, role, geom, radius)


def _kind(role: str | None, gtype: str) -> str:
    if gtype in _POLYGONS:
        return "keep-out"
    if role == "keep-out":
        return "keep-out"
    return "tree" if gtype in _POINTS else "tree-row"


def _choose_boundary(raw: list[_Raw], source: str) -> int:
    explicit = [k for k, r in enumerate(raw) if r.role == "boundary"]
    if len(explicit) > 1:
        raise FieldError(f"{raw[explicit[1]].where}: a second boundary (only one allowed)")
    if explicit:
        return explicit[0]
    candidates = [(k, r) for k, r in enumerate(raw)
                  if r.role is None and r.geometry.geom_type in _POLYGONS]
    if not candidates:
        raise FieldError(f"{source}: no boundary: no feature with role 'boundary' and no "
                         "polygon (the largest polygon is taken as the boundary)")
    k, r = max(candidates, key=lambda kr: kr[1].geometry.area)
    if isinstance(r.geometry, shapely.MultiPolygon):  # the largest part is the boundary
        parts = sorted(r.geometry.geoms, key=lambda g: g.area, reverse=True)
        if len(parts) > 1:
            raise FieldError(f"{r.where}: the largest polygon is a MultiPolygon of "
                             f"{len(parts)} parts: draw the boundary as one Polygon, or give it "
                             "properties.role 'boundary'")
        raw[k] = _Raw(r.where, r.role, parts[0], r.radius_m)
    return k


def _check_boundary(boundary: shapely.Polygon, where: str) -> None:
    if boundary.area < MIN_AREA_M2:
        raise FieldError(f"{where} (boundary): area {boundary.area:.3g} m² is below "
                         f"{MIN_AREA_M2:g} m²")
    minx, miny, maxx, maxy = boundary.bounds
    if max(maxx - minx, maxy - miny) > MAX_EXTENT_M:
        raise FieldError(f"{where} (boundary): {maxx - minx:.0f} m x {maxy - miny:.0f} m is "
                         f"larger than {MAX_EXTENT_M:.0f} m: not one field (or not in the "
                         "frame the file says)")


def _number(value: Any, where: str, lo: float, hi: float) -> float:
    if (not isinstance(value, int | float) or isinstance(value, bool)
            or not math.isfinite(value) or not lo <= value <= hi):
        raise FieldError(f"{where}: expected a number {lo:g}..{hi:g}, got {str(value)[:40]}")
    return float(value)


def _point(value: Any, where: str, lonlat: bool = False) -> Point:
    if (not isinstance(value, list) or len(value) not in (2, 3)
            or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in value)
            or not all(math.isfinite(c) for c in value)):
        raise FieldError(f"{where}: expected a coordinate [x, y], got {str(value)[:60]}")
    x, y = float(value[0]), float(value[1])
    if lonlat and not (-180.0 <= x <= 180.0 and -90.0 <= y <= 90.0):
        raise FieldError(f"{where}: [{x:g}, {y:g}] is not [longitude, latitude] in degrees "
                         "(a local-metres file needs properties.frame 'local')")
    return x, y


def _origin(value: Any, where: str) -> GeoOrigin | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise FieldError(f"{where}: expected {{lat_deg, lon_deg, alt_m}}")
    nums = {}
    for key, lo, hi in (("lat_deg", -90, 90), ("lon_deg", -180, 180), ("alt_m", -500, 9000)):
        v = value.get(key, 0.0 if key == "alt_m" else None)
        if (not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v)
                or not lo <= v <= hi):
            raise FieldError(f"{where}.{key}: expected a number in [{lo}, {hi}], got {v!r}")
        nums[key] = float(v)
    return GeoOrigin(**nums)


def _geometry(value: Any, where: str, lonlat: bool) -> BaseGeometry:
    if value is None:
        raise FieldError(f"{where}: geometry is null (a field feature needs a location)")
    if not isinstance(value, dict):
        raise FieldError(f"{where}: geometry: expected an object")
    gtype, coords = value.get("type"), value.get("coordinates")

    def positions(c: Any, name: str, least: int) -> list[Point]:
        if not isinstance(c, list) or len(c) < least:
            raise FieldError(f"{where}: {name}: expected at least {least} positions")
        return [_point(p, f"{where}: {name}", lonlat) for p in c]

    def polygon(c: Any, name: str) -> shapely.Polygon:
        if not isinstance(c, list) or not c:
            raise FieldError(f"{where}: {name}: expected a list of rings")
        rings = [positions(r, name if i == 0 else f"{name} hole", 4) for i, r in enumerate(c)]
        return shapely.Polygon(rings[0], rings[1:])

    def listed(c: Any, name: str) -> list[Any]:
        if not isinstance(c, list) or not c:
            raise FieldError(f"{where}: {name}: expected a non-empty list")
        return c

    geom: BaseGeometry
    try:
        if gtype == "Polygon":
            geom = polygon(coords, "Polygon")
        elif gtype == "MultiPolygon":
            geom = shapely.MultiPolygon([polygon(c, f"MultiPolygon[{i}]")
                                         for i, c in enumerate(listed(coords, gtype))])
        elif gtype == "Point":
            geom = shapely.Point(_point(coords, f"{where}: Point", lonlat))
        elif gtype == "MultiPoint":
            geom = shapely.MultiPoint(positions(coords, gtype, 1))
        elif gtype == "LineString":
            geom = shapely.LineString(positions(coords, gtype, 2))
        elif gtype == "MultiLineString":
            geom = shapely.MultiLineString([positions(c, f"{gtype}[{i}]", 2)
                                            for i, c in enumerate(listed(coords, gtype))])
        else:
            raise FieldError(f"{where}: geometry type {str(gtype)[:40]!r} is not supported "
                             "(Polygon, MultiPolygon, Point, MultiPoint, LineString, "
                             "MultiLineString)")
    except (shapely.errors.ShapelyError, ValueError) as exc:
        if isinstance(exc, FieldError):
            raise
        raise FieldError(f"{where}: invalid geometry: {exc}") from exc
    if lonlat:
        geom = _unwrapped(geom)
    if not geom.is_valid:
        raise FieldError(f"{where}: invalid geometry: {shapely.is_valid_reason(geom)}")
    if geom.geom_type in _LINES and geom.length <= 0:
        raise FieldError(f"{where}: {geom.geom_type} has zero length")
    return geom


def _unwrapped(g: BaseGeometry) -> BaseGeometry:
    """Longitudes taken within 180 degrees of the first one's (the conversion to the local
    frame does not mind 180.0002): a feature that crosses the antimeridian is then one
    shape, not one 360 degrees wide or crossing itself."""
    xy = shapely.get_coordinates(g)
    if not len(xy) or np.all(np.abs(xy[:, 0] - xy[0, 0]) <= 180.0):
        return g  # (most fields: left exactly as written)
    ref = xy[0, 0]
    return shapely.transform(g, lambda c: np.column_stack(
        (ref + (c[:, 0] - ref + 180.0) % 360.0 - 180.0, c[:, 1])))


def _to_local(origin: GeoOrigin | None) -> Any:
    assert origin is not None

    def convert(lonlat: np.ndarray) -> np.ndarray:
        e, n, _ = pymap3d.geodetic2enu(lonlat[:, 1], lonlat[:, 0], origin.alt_m,
                                       origin.lat_deg, origin.lon_deg, origin.alt_m)
        return np.column_stack((e, n))
    return convert


def _point_converter(convert: Any) -> Any:
    def one(p: Point) -> Point:
        _point([p[0], p[1]], "position", lonlat=True)
        e, n = convert(np.array([p]))[0]
        return float(e), float(n)
    return one


# --------------------------------------------------------------------------- writing


def to_lonlat(origin: GeoOrigin, coords: np.ndarray) -> np.ndarray:
    """Local (e, n) metres -> [lon, lat] degrees, rounded to 1e-8 degrees (~1 mm)."""
    lat, lon, _ = pymap3d.enu2geodetic(coords[:, 0], coords[:, 1], 0.0, origin.lat_deg,
                                       origin.lon_deg, origin.alt_m)
    return np.round(np.column_stack((lon, lat)), 8)


def dump_boundary(boundary: shapely.Polygon, origin: GeoOrigin, name: str,
                  properties: dict[str, Any] | None = None) -> bytes:
    """A plain RFC 7946 field file (opens in geojson.io / QGIS) with this boundary."""
    ring = shapely.Polygon(boundary.exterior)
    ring = shapely.geometry.polygon.orient(ring, sign=1.0)  # RFC 7946: exterior anticlockwise
    coords = to_lonlat(origin, np.asarray(ring.exterior.coords))
    doc = {
        "type": "FeatureCollection",
        "properties": {"name": name,
                       "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg,
                                  "alt_m": origin.alt_m}, **(properties or {})},
        "features": [{"type": "Feature", "id": "boundary", "properties": {"role": "boundary"},
                      "geometry": {"type": "Polygon", "coordinates": [coords.tolist()]}}],
    }
    return json.dumps(doc, indent=1).encode("ascii") + b"\n"
