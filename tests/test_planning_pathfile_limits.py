"""Path files: work limits, geometry recomputed from the points, numbers beyond a float."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
from typing import Any

import numpy as np
import pytest
from helpers import json_edited, json_locations, mission_path
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.config import Config, parse_config
from daemon.paths.codec import PathFileError, _canonical, dump_path, load_path
from daemon.paths.model import ReferencePath
from daemon.paths.store import path_validator
from drivers.gnss.enu import GeoOrigin

LIMITS = {"max_curvature": 0.5, "max_speed": 1.0}
ORIGIN = GeoOrigin(52.0, 5.0, 3.0)


def sealed(doc: dict[str, Any]) -> bytes:
    """A document with a valid checksum, written compactly (as an attacker would)."""
    doc = dict(doc)
    doc["checksum"] = "sha256:" + hashlib.sha256(_canonical(doc)).hexdigest()
    return json.dumps(doc, separators=(",", ":")).encode()


def points_doc(x: Any, y: Any, heading: Any, curvature: Any, s: Any, speed: Any = None,
               kind: Any = None) -> dict[str, Any]:
    n = len(x)
    return {"format": "mowerd-path", "version": 1, "path_id": "t",
            "frame": {"type": "local-enu", "units": "m", "origin": None},
            "planner": {"name": "test"},
            "points": {"x": x, "y": y, "heading": heading, "curvature": curvature, "s": s,
                       "speed": speed if speed is not None else [0.5] * n,
                       "kind": kind if kind is not None else ["line"] * n}}


def corner(step: float = 0.1, leg: float = 5.0) -> ReferencePath:
    """East for ``leg`` metres, then north: a 90-degree corner declared with curvature 0."""
    a = np.arange(0.0, leg + step / 2, step)
    x = np.concatenate((a, np.full(len(a) - 1, leg)))
    y = np.concatenate((np.zeros(len(a)), a[1:]))
    n = len(x)
    heading = np.concatenate((np.zeros(len(a) - 1), np.full(len(a), math.pi / 2)))
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    return ReferencePath(x, y, heading, np.zeros(n), s, np.full(n, 0.5), ("line",) * n, ORIGIN)


def straight(n: int = 101, step: float = 0.1) -> ReferencePath:
    s = np.arange(n) * step
    z = np.zeros(n)
    return ReferencePath(s, z, z, z, s.copy(), np.full(n, 0.5), ("line",) * n, ORIGIN)


# ---------------------------------------------------------------- limits that bound the work


def test_the_coincident_points_file_of_issue_10_is_refused() -> None:
    """290,000 points on one spot, s advancing 1 um per point: 69 s of loop before."""
    n = 290_000
    zeros = [0] * n
    data = sealed(points_doc(zeros, zeros, zeros, zeros, [round(i * 1e-6, 6) for i in range(n)],
                             zeros))
    assert 6_000_000 < len(data) < Config().files.max_upload_bytes  # a legal size
    with pytest.raises(PathFileError, match=r"290000 points exceed the limit of 200000 "
                                            r"\(files.max_path_points\)"):
        path_validator(Config())(data)


def test_coincident_points_are_refused_by_the_spacing_limit() -> None:
    n = 1000
    zeros = [0] * n
    data = sealed(points_doc(zeros, zeros, zeros, zeros, [i * 1e-6 for i in range(n)]))
    with pytest.raises(PathFileError, match=r"points\[1\]: 0 m from point 0, closer than "
                                            r"files.min_point_spacing_m = 0.01 m"):
        path_validator(Config())(data)


def test_byte_limit_names_its_key() -> None:
    data = dump_path(straight())
    with pytest.raises(PathFileError, match=r"the limit is 1000 \(files.max_upload_bytes\)"):
        load_path(data, **LIMITS, max_bytes=1000)


def test_points_outside_the_working_area_of_the_origin_are_refused() -> None:
    far = straight(61, step=10.0)  # 600 m long
    with pytest.raises(PathFileError, match=r"points\[51\]: 510 m from the path origin, outside "
                                            r"the working area \(files.working_radius_m = 500 m\)"):
        load_path(dump_path(far), **LIMITS, working_radius_m=500.0)
    assert len(load_path(dump_path(far), **LIMITS, working_radius_m=600.0)) == 61


# ---------------------------------------------------------------- geometry from the points


def test_corner_declared_with_zero_curvature_is_refused_at_its_index() -> None:
    """Issue 10: a 90-degree corner declared with curvature 0 passed."""
    data = dump_path(corner())
    with pytest.raises(PathFileError, match=r"points\[50\]: the points turn with curvature "
                                            r"15.71 1/m .*beyond the vehicle limit 0.5 1/m"):
        load_path(data, **LIMITS)
    # A machine that can turn on the spot still may not be told the corner is straight.
    with pytest.raises(PathFileError, match=r"points.curvature\[50\]: declared 0 1/m but the "
                                            r"points turn with 15.71 1/m"):
        load_path(data, max_curvature=math.inf, max_speed=1.0)


def test_coarse_corner_declared_straight_is_refused_even_within_the_vehicle_limit() -> None:
    data = dump_path(corner(step=5.0, leg=10.0))  # 0.31 1/m by the points: within 0.5
    with pytest.raises(PathFileError, match=r"points.curvature\[2\]: declared 0 1/m"):
        load_path(data, **LIMITS)


def test_declared_heading_must_follow_the_points() -> None:
    p = straight()
    heading = p.heading.copy()
    heading[30] = 0.5
    bad = ReferencePath(p.x, p.y, heading, p.curvature, p.s, p.speed, p.kind, ORIGIN)
    with pytest.raises(PathFileError, match=r"points.heading\[30\]: declared 0.5 rad but the "
                                            r"points run at 0 rad"):
        load_path(dump_path(bad), **LIMITS)
    reverse = ReferencePath(p.x, p.y, p.heading + math.pi, p.curvature, p.s, p.speed, p.kind)
    with pytest.raises(PathFileError, match=r"points.heading\[0\]"):
        load_path(dump_path(reverse), **LIMITS)


def test_s_must_be_the_arc_length_not_longer() -> None:
    p = straight()
    bad = ReferencePath(p.x, p.y, p.heading, p.curvature, p.s * 1.5, p.speed, p.kind)
    with pytest.raises(PathFileError, match=r"points.s\[1\]: s advances 0.15 m but the points "
                                            r"are 0.1 m apart"):
        load_path(dump_path(bad), **LIMITS)


def test_a_circle_within_the_limits_passes_and_a_tighter_one_does_not() -> None:
    def arc(radius: float, declared: float) -> bytes:
        t = np.arange(0.0, math.pi, 0.1 / radius)
        x, y = radius * np.sin(t), radius - radius * np.cos(t)
        s = t * radius
        n = len(t)
        return dump_path(ReferencePath(x, y, t, np.full(n, declared), s, np.full(n, 0.3),
                                       ("curve",) * n))

    assert len(load_path(arc(2.0, 0.5), **LIMITS)) > 10
    with pytest.raises(PathFileError, match=r"points.curvature\[1\]: declared 0.5 1/m but the "
                                            r"points turn with 0.2 1/m"):
        load_path(arc(5.0, 0.5), **LIMITS)
    with pytest.raises(PathFileError, match=r"points\[1\]: the points turn with curvature 0.6"):
        load_path(arc(1 / 0.6, 0.5), **LIMITS)


# ---------------------------------------------------------------- numbers and structure


@pytest.mark.parametrize("token", ["1" + "0" * 400, "-" + "9" * 400, "9" * 309])
def test_integers_beyond_a_float_are_a_clean_refusal(token: str) -> None:
    """Issue 10: ``10**400`` with a valid checksum was 'internal error: OverflowError'."""
    p = straight()
    doc = json.loads(dump_path(p))
    doc["points"]["x"][3] = int(token)
    del doc["checksum"]
    text = sealed(doc)
    with pytest.raises(PathFileError, match="out of range"):
        load_path(text, **LIMITS)


def test_integer_too_long_for_python_is_a_clean_refusal() -> None:
    """Python refuses to convert more than 4300 digits (ValueError): refused before."""
    text = dump_path(straight()).decode().replace('"version": 1', '"version": ' + "1" * 5000)
    with pytest.raises(PathFileError, match="5000 digits"):
        load_path(text.encode(), **LIMITS)


def test_duplicate_keys_are_refused() -> None:
    text = dump_path(straight()).decode()
    text = text.replace('"path_id":', '"path_id": "other", "path_id":', 1)
    with pytest.raises(PathFileError, match="duplicate key 'path_id'"):
        load_path(text.encode(), **LIMITS)


@pytest.mark.parametrize(("where", "value", "needle"), [
    (("points", "kind", 4), ["line"], r"points.kind\[4\]: \['line'\] is not one of"),
    (("points", "kind", 4), {"a": 1}, r"points.kind\[4\]"),
    (("points", "x", 4), True, r"points.x\[4\]: expected a number"),
    (("planner",), {"a": [[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]}, "planner: nested deeper"),
    (("planner",), {"name": "\ud800"}, "lone surrogate"),
    (("path_id",), "a\nb", "path_id: at most 200 printable"),
    (("path_id",), "x" * 201, "path_id: at most 200 printable"),
])
def test_structure_refusals(where: tuple[Any, ...], value: Any, needle: str) -> None:
    doc = json.loads(dump_path(straight()))
    target = doc
    for key in where[:-1]:
        target = target[key]
    target[where[-1]] = value
    del doc["checksum"]
    with pytest.raises(PathFileError, match=needle):
        load_path(sealed(doc), **LIMITS)


# ---------------------------------------------------------------- properties

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**420, 10**420)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=12)


BASE = json.loads(dump_path(ReferencePath(
    *(lambda s: (s, np.zeros(20), np.zeros(20), np.zeros(20), s, np.full(20, 0.5)))(
        np.arange(20) * 0.1), ("line",) * 20, ORIGIN, {"name": "iastar", "p": [1, 2]}, "base")))
LOCATIONS = json_locations(BASE)


def edited(base: dict[str, Any], edits: list[tuple[tuple[Any, ...], Any, bool]],
           reseal: bool) -> bytes:
    """``base`` with parts replaced or deleted, resealed (a valid checksum) or not."""
    doc = json_edited(base, edits)
    if reseal and isinstance(doc, dict):
        with contextlib.suppress(ValueError, TypeError):
            doc.pop("checksum", None)
            doc["checksum"] = "sha256:" + hashlib.sha256(_canonical(doc)).hexdigest()
    return json.dumps(doc).encode()


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(LOCATIONS), JSON_VALUES, st.booleans()),
                min_size=1, max_size=3), st.booleans())
def test_near_valid_documents_only_raise_path_file_error(
        edits: list[tuple[tuple[Any, ...], Any, bool]], reseal: bool) -> None:
    """Replace or delete parts of a valid document, reseal it: only PathFileError."""
    try:
        path = load_path(edited(BASE, edits, reseal), **LIMITS)
    except PathFileError as exc:
        assert exc.reason
    else:
        assert len(path) >= 2


MISSIONS = {turn: json.loads(dump_path(mission_path(turn))) for turn in ("u", "cusp", "pivot")}
MISSION_EDITS = st.sampled_from(sorted(MISSIONS)).flatmap(lambda turn: st.tuples(
    st.just(turn), st.lists(st.tuples(st.sampled_from(json_locations(MISSIONS[turn])), JSON_VALUES,
                                      st.booleans()), min_size=1, max_size=3)))
UPLOAD_CHECK = path_validator(parse_config({"vehicle": {"reverse_turns": True,
                                                        "pivot_turns": True}}))


@settings(max_examples=300, deadline=None)
@given(MISSION_EDITS, st.booleans())
def test_near_valid_missions_only_raise_path_file_error(
        case: tuple[str, list[tuple[tuple[Any, ...], Any, bool]]], reseal: bool) -> None:
    """A mission (version 2: segments, cusps, pivots) with parts replaced or deleted, through
    the daemon's whole upload check (load_path, then prepare_path): only PathFileError."""
    turn, edits = case
    try:
        path = UPLOAD_CHECK(edited(MISSIONS[turn], edits, reseal))
    except PathFileError as exc:
        assert exc.reason
    else:
        assert len(path) >= 2


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["1e400", "-1e999", "1" * 400, "1" * 5000, "[" * 3000 + "]" * 3000,
                        "{\"a\":" * 2000 + "1" + "}" * 2000, "\"\\ud800\"", "1E+309", "0.0e0",
                        "-0", "NaN", "Infinity"]),
       st.integers(0, 5))
def test_hostile_literals_in_any_value_only_raise_path_file_error(literal: str, slot: int) -> None:
    text = dump_path(straight(10)).decode()
    doc = json.loads(text)
    placeholder = "__SLOT__"
    targets = [("path_id",), ("planner", "name"), ("points", "x"), ("frame", "origin"),
               ("version",), ("points", "kind")]
    target = doc
    for key in targets[slot][:-1]:
        target = target[key]
    target[targets[slot][-1]] = placeholder
    raw = json.dumps(doc).replace(f'"{placeholder}"', literal)
    with contextlib.suppress(PathFileError):
        load_path(raw.encode(), **LIMITS)
