"""Fields as people draw them: plain WGS-84 GeoJSON, the local-frame format, recorded laps."""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from helpers import json_edited, json_locations
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from daemon.cli import main
from daemon.planning.fields import FieldError, load_field, parse_field
from daemon.planning.fieldtrack import boundary_from_track
from drivers.gnss.framer import nmea_checksum
from drivers.recording import GnssRecorder

SCENES = Path(__file__).resolve().parents[1] / "daemon" / "scenes"
LAT0, LON0 = 52.0, 5.0


def lonlat(points: list[tuple[float, float]], lon0: float = LON0) -> list[list[float]]:
    out = []
    for e, n in points:
        lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, LAT0, lon0, 0.0)
        out.append([float(lon), float(lat)])
    return out


def feature(geometry: dict, **props: object) -> dict:
    return {"type": "Feature", "properties": props, "geometry": geometry}


def polygon(points: list[tuple[float, float]], lon0: float = LON0) -> dict:
    ring = lonlat(points, lon0)
    return {"type": "Polygon", "coordinates": [ring + ring[:1]]}


def collection(*features: dict, **props: object) -> str:
    doc: dict = {"type": "FeatureCollection", "features": list(features)}
    if props:
        doc["properties"] = props
    return json.dumps(doc)


FIELD = [(0, 0), (60, 0), (60, 40), (0, 40)]


def test_plain_geojson_largest_polygon_is_the_boundary() -> None:
    pond = [(20, 10), (30, 10), (30, 20), (20, 20)]
    text = collection(feature(polygon(pond)), feature(polygon(FIELD)),
                      feature({"type": "Point", "coordinates": lonlat([(45, 30)])[0]}),
                      feature({"type": "LineString", "coordinates": lonlat([(5, 5), (5, 35)])},
                              radius_m=0.8))
    f = parse_field(text, "drawn.geojson", tree_radius_m=0.4)
    assert f.boundary.area == pytest.approx(2400, rel=1e-4)
    assert f.origin is not None and abs(f.origin.lat_deg - LAT0) < 1e-3  # vertex mean
    kinds = sorted(o.kind for o in f.obstacles)
    assert kinds == ["keep-out", "tree", "tree-row"]
    tree = next(o for o in f.obstacles if o.kind == "tree")
    row = next(o for o in f.obstacles if o.kind == "tree-row")
    assert tree.radius_m == 0.4 and row.radius_m == 0.8  # the default, and properties.radius_m
    pond_area = next(o for o in f.obstacles if o.kind == "keep-out").area.area
    assert pond_area == pytest.approx(100, rel=1e-3)


def test_a_field_across_the_antimeridian_is_framed_where_it_lies() -> None:
    """Fiji's Taveuni is farmed across 180 degrees: its longitudes run 179.9997 .. -179.9997.
    A plain mean of them put the frame's origin at longitude 0, 20 000 km away, and the
    field came out 5 % too small."""
    west = [(-30, 0), (30, 0), (30, 40), (-30, 40)]  # the antimeridian through its middle
    pond = [(-5, 10), (5, 10), (5, 20), (-5, 20)]
    text = collection(feature(polygon(pond, 180.0)), feature(polygon(west, 180.0)))
    f = parse_field(text, "taveuni.geojson", tree_radius_m=0.4)
    assert f.origin is not None and abs(abs(f.origin.lon_deg) - 180.0) < 1e-6
    assert f.boundary.area == pytest.approx(2400, rel=1e-4)
    assert [o.kind for o in f.obstacles] == ["keep-out"]
    assert f.obstacles[0].area.area == pytest.approx(100, rel=1e-3)


def test_boundary_holes_are_keep_outs_and_local_frame_still_loads() -> None:
    ring, hole = lonlat(FIELD), lonlat([(20, 10), (20, 20), (30, 20), (30, 10)])
    geom = {"type": "Polygon", "coordinates": [ring + ring[:1], hole + hole[:1]]}
    f = parse_field(collection(feature(geom)), "h.geojson")
    assert [o.kind for o in f.obstacles] == ["keep-out"]
    demo = load_field(SCENES / "demo-orchard.geojson")
    assert demo.boundary.area == 1600 and len(demo.of_kind("tree-row")) == 4
    assert len(demo.of_kind("keep-out")) == 1 and demo.start == (11.5, 5.0)


@pytest.mark.parametrize(("features", "props", "needle"), [
    ([feature({"type": "Polygon", "coordinates": [lonlat([(0, 0), (10, 10), (10, 0), (0, 10),
                                                         (0, 0)])]})],
     {}, r"feature 0: invalid geometry: Self-intersection"),
    ([feature(polygon(FIELD)), feature(polygon([(100, 100), (110, 100), (110, 110)]),
                                       role="keep-out")],
     {}, r"feature 1 \(keep-out Polygon\): lies outside the field boundary"),
    ([feature({"type": "Polygon", "coordinates": [[[0, 0], [500, 0], [500, 300], [0, 0]]]})],
     {}, r"feature 0: Polygon: \[500, 0\] is not \[longitude, latitude\]"),
    ([feature(polygon(FIELD)), feature({"type": "Point", "coordinates": lonlat([(5, 5)])[0]},
                                       role="lake")],
     {}, r"feature 1: properties.role must be one of"),
    ([feature(polygon(FIELD), role="tree")], {}, r"feature 0: a tree is a Point or LineString"),
    ([feature({"type": "Point", "coordinates": [5.0, 52.0]})], {}, "no boundary"),
    ([feature(polygon(FIELD))], {"crs": None}, None),
])
def test_errors_name_the_feature(features: list[dict], props: dict, needle: str | None
                                 ) -> None:
    text = collection(*features)
    if needle is None:
        parse_field(text, "f.geojson")
        return
    with pytest.raises(FieldError, match=needle):
        parse_field(text, "f.geojson")


def test_crs_other_than_wgs84_is_refused() -> None:
    doc = json.loads(collection(feature(polygon(FIELD))))
    doc["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::28992"}}
    with pytest.raises(FieldError, match=r"EPSG::28992.*only WGS-84"):
        parse_field(json.dumps(doc), "q.geojson")
    doc["crs"]["properties"]["name"] = "urn:ogc:def:crs:OGC:1.3:CRS84"
    parse_field(json.dumps(doc), "q.geojson")


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-1000, 1000) | st.floats(-200, 200)
    | st.text(max_size=6),
    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(
        st.sampled_from(["type", "features", "properties", "geometry", "coordinates", "role",
                         "radius_m", "frame", "origin", "crs", "name", "id"]), kids,
        max_size=5), max_leaves=40)
geometry_types = st.sampled_from(["Polygon", "MultiPolygon", "Point", "MultiPoint",
                                  "LineString", "MultiLineString", "GeometryCollection", "x"])


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(json_values)
def test_garbage_only_raises_field_error(doc: object) -> None:
    with contextlib.suppress(FieldError):
        parse_field(json.dumps(doc), "g.geojson")


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(geometry_types, json_values, st.sampled_from([None, "boundary",
                                                                         "keep-out", "tree"])),
                max_size=4))
def test_garbage_features_only_raise_field_error(parts: list) -> None:
    feats = [{"type": "Feature", "properties": {"role": r} if r else {},
              "geometry": {"type": t, "coordinates": c}} for t, c, r in parts]
    feats.insert(0, feature(polygon(FIELD)))
    with contextlib.suppress(FieldError):
        parse_field(collection(*feats), "g.geojson")


# --------------------------------------------------------------------------- from a lap


def lap(n: int = 400, overshoot: int = 20, noise: float = 0.02, seed: int = 1
        ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    t = np.concatenate((t, t[:overshoot] + 2 * math.pi))
    r = 30.0 + 5.0 * np.cos(3 * t)  # a concave, flower-like field
    return r * np.cos(t) + rng.normal(0, noise, len(t)), r * np.sin(t) + rng.normal(0, noise,
                                                                                    len(t))


def test_boundary_from_a_lap_that_overshoots_its_start() -> None:
    e, n = lap()
    b = boundary_from_track(e, n, simplify_m=0.1)
    exact = 0.5 * (30.0 ** 2 * 2 * math.pi + 25.0 * math.pi)  # integral of r^2/2 dt
    assert b.boundary.is_valid and b.boundary.area == pytest.approx(exact, rel=0.01)
    assert b.vertices < 400


def test_a_track_that_does_not_close_is_refused() -> None:
    e, n = lap(overshoot=0)
    with pytest.raises(FieldError, match=r"does not return to its start: it ends \d+\.\d m"):
        boundary_from_track(e[:300], n[:300])
    with pytest.raises(FieldError, match="at least 10"):
        boundary_from_track(e[:5], n[:5])


def _gga(lat: float, lon: float, quality: int, second: int) -> bytes:
    def dm(v: float, w: int) -> str:
        d = int(abs(v))
        return f"{d:0{w}d}{(abs(v) - d) * 60:07.4f}"
    body = (f"GPGGA,1200{second // 60 % 60:02d}.{second % 60:02d},{dm(lat, 2)},"
            f"{'N' if lat >= 0 else 'S'},{dm(lon, 3)},{'E' if lon >= 0 else 'W'},{quality},"
            "12,0.8,10.0,M,45.0,M,1.0,0000")
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


def _record(directory: Path, e: np.ndarray, n: np.ndarray, lon0: float = LON0) -> None:
    lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, LAT0, lon0, 0.0)
    rec = GnssRecorder(directory, "20260101T000000")
    for i, (la, lo) in enumerate(zip(lat, lon, strict=True)):
        rec.write(float(i), _gga(float(la), float(lo), 4 if i % 25 else 1, i))
    rec.close()


def test_mowerctl_field_from_track_writes_a_field(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    e, n = lap(n=200, overshoot=10)
    _record(tmp_path / "lap", e, n)
    out = tmp_path / "lap.geojson"
    assert main(["field", "from-track", str(tmp_path / "lap"), "-o", str(out)]) == 0
    f = load_field(out)
    assert f.boundary.area == pytest.approx(0.5 * (900 * 2 * math.pi + 25 * math.pi), rel=0.02)
    assert "from 201 of 210 fixes" in capsys.readouterr().err
    _record(tmp_path / "half", e[:100], n[:100])
    assert main(["field", "from-track", str(tmp_path / "half")]) == 2
    assert "does not return to its start" in capsys.readouterr().err
    assert main(["field", "from-track", str(tmp_path / "nothing")]) == 2
    assert "no such recording" in capsys.readouterr().err


def test_a_lap_across_the_antimeridian_gives_its_own_field(tmp_path: Path) -> None:
    e, n = lap(n=200, overshoot=10)
    _record(tmp_path / "lap", e, n, lon0=180.0)
    out = tmp_path / "lap.geojson"
    assert main(["field", "from-track", str(tmp_path / "lap"), "-o", str(out)]) == 0
    f = load_field(out)
    assert f.origin is not None and abs(abs(f.origin.lon_deg) - 180.0) < 1e-3
    assert f.boundary.area == pytest.approx(0.5 * (900 * 2 * math.pi + 25 * math.pi), rel=0.02)


# --------------------------------------------------------------------------- near-valid files

FIELDS = {"local": json.loads((SCENES / "demo-orchard.geojson").read_text()),
          "wgs84": json.loads(collection(feature(polygon(FIELD)), feature(polygon(
              [(20, 10), (30, 10), (30, 20), (20, 20)]), role="keep-out"), feature(
              {"type": "Point", "coordinates": lonlat([(45, 30)])[0]}), name="f"))}
SLOT = "__SLOT__"
HOSTILE = ["NaN", "Infinity", "-Infinity", "1e400", "1" * 400, "1" * 5000, "-1e308", "1e308", "0",
           "-0.0",
           "[]", "{}", "null", '"x"', "[NaN, NaN]", "[1e308, -1e308]", "[[0, 0]]"]
field_edits = st.sampled_from(sorted(FIELDS)).flatmap(lambda frame: st.tuples(
    st.just(frame), st.lists(st.tuples(st.sampled_from(json_locations(FIELDS[frame])),
                                       json_values | st.sampled_from(HOSTILE), st.booleans()),
                             min_size=1, max_size=3)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(("local", [(("properties", "start", 0), "1" * 400, False)]))  # OverflowError
@example(("local", [(("properties", "resolution_m"), "1" * 400, False)]))
@example(("local", [(("properties", "origin", "lat_deg"), "1" * 400, False)]))
@example(("wgs84", [(("features", 0, "geometry", "coordinates", 0, 0, 0), "1" * 5000, False)]))
@given(field_edits)
def test_near_valid_fields_only_raise_field_error(case: tuple[str, list]) -> None:
    """A local-frame or WGS-84 field with parts replaced (by JSON values or by literals
    json.loads takes: NaN, Infinity, numbers beyond a float) or deleted: only FieldError."""
    frame, edits = case
    slots = [(where, f"{SLOT}{i}" if value in HOSTILE else value, delete)
             for i, (where, value, delete) in enumerate(edits)]
    text = json.dumps(json_edited(FIELDS[frame], slots))
    for i, (_, value, _) in enumerate(edits):
        if value in HOSTILE:
            text = text.replace(f'"{SLOT}{i}"', value)
    with contextlib.suppress(FieldError):
        f = parse_field(text, "near.geojson")
        assert f.boundary.is_valid and f.boundary.area > 0


# --------------------------------------------------------------------------- recorded laps

@st.composite
def recorded_laps(draw: st.DrawFn) -> bytes:
    """A raw NMEA capture: a (maybe broken) lap anywhere on Earth, garbage between fixes."""
    lat0, lon0 = draw(st.floats(-90, 90)), draw(st.floats(-180, 180))
    radius = draw(st.floats(0.0, 2000.0))
    n = draw(st.integers(0, 40))
    turns = draw(st.floats(0.0, 1.3))
    t = np.linspace(0.0, 2 * math.pi * turns, n)
    lat, lon, _ = pymap3d.enu2geodetic(radius * np.cos(t), radius * np.sin(t), 0.0, lat0, lon0,
                                       0.0)
    out = b""
    for i, (la, lo) in enumerate(zip(np.atleast_1d(lat), np.atleast_1d(lon), strict=True)):
        out += _gga(float(la), float(lo), draw(st.sampled_from([4, 4, 4, 5, 1, 0])), i)
        out += draw(st.sampled_from([b"", b"", b"$GPGGA,,,,*00\r\n", b"\x00\xff\r\n"]))
    return out + draw(st.binary(max_size=40))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.data_too_large])
@given(recorded_laps(), st.floats(-5.0, 5.0))
def test_any_recorded_lap_gives_a_loadable_field_or_exit_2(capture: bytes,
                                                           offset: float) -> None:
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        (tmp / "lap.nmea").write_bytes(capture)
        code = main(["field", "from-track", str(tmp / "lap.nmea"), "-o", str(tmp / "f.geojson"),
                     "--offset", str(offset)])
        assert code in (0, 2)
        if code == 0:
            f = load_field(tmp / "f.geojson")
            assert f.boundary.is_valid and f.boundary.area >= 10.0
