"""Map loaders: MovingAI ``.map`` / ``.scen``, PGM/PNG images, GeoJSON field descriptions.

Every loader raises :class:`MapError` with a message that names the file and the
line (text formats) or feature (GeoJSON) at fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from PIL import Image, UnidentifiedImageError
from shapely.geometry.base import BaseGeometry

from daemon.planning.fields import Field, load_field, parse_field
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


def parse_geojson_field(text: str, source: str, resolution_m: float | None = None) -> FieldMap:
    """A GeoJSON field (:mod:`daemon.planning.fields`) rasterised: boundary, keep-outs, trees.

    ``resolution_m``: the cell size; default the file's ``properties.resolution_m``, else
    0.25 m.  Trees and rows are buffered by their radius, keep-outs taken as drawn.
    """
    return field_map(parse_field(text, source), resolution_m)


def field_map(field: Field, resolution_m: float | None = None) -> FieldMap:
    res = resolution_m if resolution_m is not None else (field.resolution_m or 0.25)
    grid = rasterise(field.boundary, [o.area for o in field.obstacles], float(res),
                      field.origin, field.source)
    return FieldMap(grid, field.start, field.goal, field.vias)


def rasterise(boundary: shapely.Polygon, obstacles: list[BaseGeometry], res: float,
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
        # a cell square that touches the union has its centre within res / sqrt(2) of it:
        # only the cells whose centres are that near get a square to test
        near = union.buffer(res)
        shapely.prepare(near)
        cand = ~blocked
        cand[cand] = shapely.intersects_xy(near, gx[cand] + 0.5 * res, gy[cand] + 0.5 * res)
        boxes = shapely.box(gx[cand], gy[cand], gx[cand] + res, gy[cand] + res)
        hit = shapely.intersects(union, boxes)
        blocked[cand] = hit
    return OccupancyGrid(blocked, res, float(minx), float(miny), origin, source)


def load_geojson_field(path: str | Path, resolution_m: float | None = None) -> FieldMap:
    return field_map(load_field(path), resolution_m)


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
