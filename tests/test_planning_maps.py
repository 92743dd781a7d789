"""Map loaders: conventions, error messages naming file and line/feature, garbage input."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from daemon.planning import MapError, load_map
from daemon.planning.maps import (
    parse_geojson_field,
    parse_movingai_map,
    parse_scen,
    rasterise,
)

GOOD_MAP = "type octile\nheight 2\nwidth 3\nmap\n.G@\nS.T\n"


def test_movingai_conventions() -> None:
    grid = parse_movingai_map(GOOD_MAP, "m.map", resolution_m=2.0)
    assert grid.blocked.tolist() == [[False, False, True], [False, False, True]]
    # row 0 is the north edge: cell (x=0, y=0) is the top-left, y up in metres
    assert grid.cell_centre_m(0, 0) == (1.0, 3.0)
    assert grid.cell_of_m(1.0, 3.0) == (0, 0)
    assert grid.cell_centre_m(1, 2) == (5.0, 1.0)


@pytest.mark.parametrize(("text", "needle"), [
    ("type octile\nheight 2\nwidth 3\n", "m.map:3: missing 'map'"),
    ("type hex\nheight 2\nwidth 3\nmap\n...\n...\n", "type 'hex'"),
    ("type octile\nheight x\nwidth 3\nmap\n...\n...\n", "height 'x'"),
    ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", "m.map:6: row has 2 cells"),
    ("type octile\nheight 3\nwidth 3\nmap\n...\n...\n", "grid ends after 2 of 3"),
    ("type octile\nwidth 3\nmap\n...\n", "no 'height'"),
    ("hello\n", "m.map:1: expected"),
    ("type octile\nheight 1\nheight 1\n", "m.map:3: duplicate"),
])
def test_movingai_errors_name_file_and_line(text: str, needle: str) -> None:
    with pytest.raises(MapError, match=needle):
        parse_movingai_map(text, "m.map")


@pytest.mark.parametrize(("text", "needle"), [
    ("", "s.scen:1: expected 'version 1'"),
    ("version 2\n", "s.scen:1"),
    ("version 1\n0\tm.map\t3\t2\t0\t0\t1\n", "s.scen:2: expected 9"),
    ("version 1\n0\tm.map\t3\t2\t0\t0\t1\t1\tx\n", "s.scen:2"),
    ("version 1\n\n0\tm.map\t3\t2\t0\t-1\t1\t1\t1.0\n", "s.scen:3: negative"),
])
def test_scen_errors(text: str, needle: str) -> None:
    with pytest.raises(MapError, match=needle):
        parse_scen(text, "s.scen")


def test_image_loader_dark_is_blocked(tmp_path: Path) -> None:
    pixels = np.full((4, 5), 255, dtype=np.uint8)
    pixels[0, 1] = 0
    pixels[3, 4] = 100
    for suffix in ("png", "pgm"):
        p = tmp_path / f"m.{suffix}"
        Image.fromarray(pixels).save(p)
        grid = load_map(p, resolution_m=0.5).grid
        assert grid.blocked.shape == (4, 5) and grid.resolution_m == 0.5
        assert grid.blocked[0, 1] and grid.blocked[3, 4] and grid.blocked.sum() == 2
        assert load_map(p, threshold=50).grid.blocked.sum() == 1


def test_image_garbage_names_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.png"
    p.write_bytes(b"\x89PNG not really")
    with pytest.raises(MapError, match=r"bad\.png"):
        load_map(p)


def _field(features: list[dict], **props: object) -> str:
    base = {"frame": "local"}
    base.update(props)
    return json.dumps({"type": "FeatureCollection", "properties": base, "features": features})


BOUNDARY = {"type": "Feature", "properties": {"role": "boundary"},
            "geometry": {"type": "Polygon",
                         "coordinates": [[[0, 0], [10, 0], [10, 6], [0, 6], [0, 0]]]}}


def test_geojson_rasterises_boundary_and_obstacles() -> None:
    tree = {"type": "Feature", "id": "t1", "properties": {"role": "obstacle", "radius_m": 0.4},
            "geometry": {"type": "Point", "coordinates": [5.0, 3.0]}}
    f = parse_geojson_field(_field([BOUNDARY, tree], start=[1, 1], goal=[9, 5],
                                   vias=[[2, 5]]), "f.geojson", resolution_m=0.5)
    g = f.grid
    assert g.blocked.shape == (12, 20)
    assert g.blocked[g.cell_of_m(5.0, 3.0)] and g.blocked[g.cell_of_m(5.3, 3.0)]
    assert not g.blocked[g.cell_of_m(6.0, 3.0)]
    assert f.start == (1.0, 1.0) and f.goal == (9.0, 5.0) and f.vias == ((2.0, 5.0),)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-1.0, 11.0), st.floats(-1.0, 7.0), st.floats(0.01, 2.0)),
                min_size=1, max_size=6),
       st.sampled_from([0.1, 0.25, 0.5, 1.0]))
def test_rasterise_blocks_exactly_the_cells_whose_squares_touch_an_obstacle(
        discs: list[tuple[float, float, float]], res: float) -> None:
    """Only the cells near an obstacle get a square to test (planning time): the grid is the
    one that tests every cell's square."""
    boundary = shapely.box(0.0, 0.0, 10.0, 6.0)
    obstacles = [shapely.Point(x, y).buffer(r) for x, y, r in discs]
    g = rasterise(boundary, obstacles, res, None, "f")
    x0, y0 = np.meshgrid(np.arange(g.cols) * res,
                         g.rows * res - (np.arange(g.rows) + 1) * res)  # as rasterise's
    inside = shapely.contains_xy(boundary, x0 + 0.5 * res, y0 + 0.5 * res)
    touch = shapely.intersects(shapely.union_all(obstacles),
                               shapely.box(x0, y0, x0 + res, y0 + res))
    assert np.array_equal(g.blocked, ~inside | touch)


def test_geojson_wgs84_frame_uses_origin() -> None:
    lat0, lon0 = 52.0, 5.0
    deg = 1e-4  # ~11 m north, ~7 m east
    ring = [[lon0, lat0], [lon0 + deg, lat0], [lon0 + deg, lat0 + deg], [lon0, lat0 + deg],
            [lon0, lat0]]
    text = json.dumps({"type": "FeatureCollection",
                       "properties": {"origin": {"lat_deg": lat0, "lon_deg": lon0}},
                       "features": [{"type": "Feature", "properties": {"role": "boundary"},
                                     "geometry": {"type": "Polygon", "coordinates": [ring]}}]})
    g = parse_geojson_field(text, "w.geojson", resolution_m=1.0).grid
    assert g.geo_origin is not None and g.geo_origin.lat_deg == lat0
    assert g.cols == 7 and g.rows == 12


@pytest.mark.parametrize(("features", "needle"), [
    ([], "no feature with role 'boundary'"),
    ([BOUNDARY, BOUNDARY], "feature 1: a second boundary"),
    ([BOUNDARY, {"type": "Feature", "id": "x", "properties": {"role": "lake"},
                 "geometry": {"type": "Point", "coordinates": [1, 1]}}],
     r"feature 1 \(id 'x'\): properties.role"),
    ([BOUNDARY, {"type": "Feature", "properties": {"role": "obstacle", "radius_m": 0},
                 "geometry": {"type": "Point", "coordinates": [1, 1]}}],
     "feature 1: a Point obstacle needs radius_m > 0"),
    ([BOUNDARY, {"type": "Feature", "properties": {"role": "obstacle"},
                 "geometry": {"type": "Polygon",
                              "coordinates": [[[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]]}}],
     "feature 1: invalid geometry: Self-intersection"),
    ([BOUNDARY, {"type": "Feature", "properties": {"role": "obstacle"},
                 "geometry": {"type": "Circle", "coordinates": [1, 1]}}],
     "feature 1: geometry type 'Circle'"),
    ([{"type": "Feature", "properties": {"role": "boundary"},
       "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, "a"], [0, 0]]]}}],
     "feature 0: Polygon"),
])
def test_geojson_errors_name_feature(features: list[dict], needle: str) -> None:
    with pytest.raises(MapError, match=needle):
        parse_geojson_field(_field(features), "f.geojson", resolution_m=1.0)


def test_geojson_json_error_names_line() -> None:
    with pytest.raises(MapError, match=r"f.geojson:2: invalid JSON"):
        parse_geojson_field('{"type":\n nope}', "f.geojson")


def test_unknown_suffix_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="unknown map type"):
        load_map(tmp_path / "m.txt")
    with pytest.raises(MapError, match="cannot read file"):
        load_map(tmp_path / "absent.map")


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=300))
def test_movingai_and_scen_garbage_only_raise_map_error(text: str) -> None:
    for parse in (parse_movingai_map, parse_scen):
        with contextlib.suppress(MapError):
            parse(text, "g")


@settings(max_examples=100, deadline=None)
@given(st.text(alphabet=".@GSTW\n", max_size=200))
def test_movingai_grid_garbage(body: str) -> None:
    with contextlib.suppress(MapError):
        parse_movingai_map("type octile\nheight 3\nwidth 4\nmap\n" + body, "g")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(
        st.sampled_from(["type", "features", "properties", "geometry", "coordinates", "role",
                         "radius_m", "frame", "origin", "start", "vias", "id"]), kids,
        max_size=5), max_leaves=30)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(json_values)
def test_geojson_garbage_only_raises_map_error(doc: object) -> None:
    with contextlib.suppress(MapError):
        parse_geojson_field(json.dumps(doc), "g.geojson", resolution_m=1.0)


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=200))
def test_image_garbage_only_raises_map_error(tmp_path_factory: pytest.TempPathFactory,
                                             data: bytes) -> None:
    p = tmp_path_factory.mktemp("img") / "g.png"
    p.write_bytes(data)
    with contextlib.suppress(MapError):
        load_map(p)
