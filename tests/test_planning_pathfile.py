"""Path files: round trip, every corrupted field rejected with a specific reason, garbage."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import re
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from helpers import mission_path
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.paths.codec import PathFileError, _canonical, content_id, dump_path, load_path
from daemon.paths.model import ReferencePath
from drivers.gnss.enu import GeoOrigin

LIMITS = {"max_curvature": 0.5, "max_speed": 1.0}


def sample_path() -> ReferencePath:
    t = np.linspace(0, np.pi / 2, 40)
    x = np.concatenate((np.linspace(0, 9.9, 100), 10 + 4 * np.sin(t)))
    y = np.concatenate((np.zeros(100), 4 - 4 * np.cos(t)))
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)) * 1.0001)))
    heading = np.concatenate((np.zeros(100), t))
    curvature = np.concatenate((np.zeros(100), np.full(40, 0.25)))
    speed = np.minimum(0.8, np.sqrt(0.3 / np.maximum(curvature, 1e-9)))
    kind = ("line",) * 100 + ("curve",) * 40
    return ReferencePath(x, y, heading, curvature, s, speed, kind, GeoOrigin(52.0, 5.0, 3.5),
                         {"name": "iastar", "parameters": {"gamma": 0.3}, "map_sha256": "ab"},
                         "demo")


def test_round_trip_is_exact() -> None:
    p = sample_path()
    data = dump_path(p)
    q = load_path(data, **LIMITS)
    for name in ("x", "y", "heading", "curvature", "s", "speed"):
        assert np.array_equal(getattr(p, name), getattr(q, name))
    assert q.kind == p.kind and q.origin == p.origin and q.planner == p.planner
    assert dump_path(dataclasses.replace(q, path_id=p.path_id)) == data


def test_the_id_is_the_content_id_whatever_the_label() -> None:
    """One id: the SHA-256 prefix of the file (what the store, status and telemetry show)."""
    p = sample_path()
    unlabelled = ReferencePath(p.x, p.y, p.heading, p.curvature, p.s, p.speed, p.kind)
    for path in (p, unlabelled):
        data = dump_path(path)
        q = load_path(data, **LIMITS)
        assert q.path_id == content_id(data) == hashlib.sha256(data).hexdigest()[:16]
    assert load_path(dump_path(unlabelled), **LIMITS).origin is None


def resealed(mutate: Callable[[dict[str, Any]], None]) -> bytes:
    """Apply a corruption and recompute the checksum, so the check under test is reached."""
    doc = json.loads(dump_path(sample_path()))
    mutate(doc)
    with contextlib.suppress(ValueError):
        doc["checksum"] = "sha256:" + hashlib.sha256(_canonical(doc)).hexdigest()
    return json.dumps(doc).encode()


def _set(path: tuple, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return mutate


def _delete(path: tuple) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        target = doc
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]
    return mutate


@pytest.mark.parametrize(("mutate", "needle"), [
    (_delete(("version",)), "version: missing"),
    (_set(("version",), 3), "version: 3 is not supported"),
    (_set(("version",), True), "version: True"),
    (_set(("format",), "other"), "format"),
    (_set(("extra",), 1), "unknown top-level keys: extra"),
    (_set(("path_id",), 5), "path_id"),
    (_set(("frame", "type"), "utm"), "frame: expected type"),
    (_set(("frame", "origin", "lat_deg"), 95.0), "frame.origin: latitude"),
    (_set(("frame", "origin", "lat_deg"), "52"), "frame.origin.lat_deg: expected a number"),
    (_set(("planner",), []), "planner: expected an object"),
    (_delete(("points", "speed")), r"points: missing \['speed'\]"),
    (_set(("points", "x"), [0.0]), "arrays of unequal length"),
    (_set(("points", "kind"), ["line"] * 139 + ["warp"]), r"points.kind\[139\]"),
    (_set(("points", "y"), [0.0] * 139 + ["1"]), r"points.y\[139\]: expected a number"),
    (_set(("points", "s"), [0.1] + [float(i) for i in range(1, 140)]), r"points.s\[0\]"),
    (_set(("points", "s"), [0.0, 1.0, 1.0] + [float(i) for i in range(3, 140)]),
     r"points.s\[2\]: s must be strictly increasing"),
    (_set(("points", "s"), [i * 1e-3 for i in range(140)]), r"points.s\[1\]: s advances"),
    (_set(("points", "curvature"), [0.0] * 139 + [0.6]), r"points.curvature\[139\]"),
    (_set(("points", "curvature"), [0.0] * 139 + [-0.6]), r"points.curvature\[139\]"),
    (_set(("points", "speed"), [0.5] * 139 + [1.2]), r"points.speed\[139\]: 1.2"),
    (_set(("points", "speed"), [-0.1] + [0.5] * 139), r"points.speed\[0\]: negative"),
    (_set(("points",), {"x": [], "y": [], "heading": [], "curvature": [], "s": [],
                        "speed": [], "kind": []}), "at least 2 points"),
])
def test_every_corrupted_field_is_rejected(mutate: Callable, needle: str) -> None:
    with pytest.raises(PathFileError, match=needle):
        load_path(resealed(mutate), **LIMITS)


def test_bad_checksum_and_tampering() -> None:
    data = dump_path(sample_path())
    doc = json.loads(data)
    doc["points"]["x"][5] += 0.01
    with pytest.raises(PathFileError, match="checksum: content does not match"):
        load_path(json.dumps(doc).encode(), **LIMITS)
    doc = json.loads(data)
    del doc["checksum"]
    with pytest.raises(PathFileError, match="checksum: missing"):
        load_path(json.dumps(doc).encode(), **LIMITS)


def _replace_first_heading(token: str) -> bytes:
    text = dump_path(sample_path()).decode()
    new, count = re.subn(r'("heading": \[\s*)[-0-9.e]+', rf"\g<1>{token}", text, count=1)
    assert count == 1
    return new.encode()


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_constants_rejected(token: str) -> None:
    with pytest.raises(PathFileError, match=f"non-finite number {token}"):
        load_path(_replace_first_heading(token), **LIMITS)


def test_overflowing_number_is_non_finite() -> None:
    with pytest.raises(PathFileError, match="non-finite number in the document"):
        load_path(_replace_first_heading("1e400"), **LIMITS)


def test_malformed_json_and_encoding() -> None:
    with pytest.raises(PathFileError, match="malformed JSON at line 1"):
        load_path(b"{nope", **LIMITS)
    with pytest.raises(PathFileError, match="not UTF-8"):
        load_path(b"\xff\xfe", **LIMITS)
    with pytest.raises(PathFileError, match="top level"):
        load_path(b"[]", **LIMITS)
    with pytest.raises(PathFileError, match="nested too deeply"):
        load_path(b"[" * 100000, **LIMITS)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_bytes_only_raise_path_file_error(data: bytes) -> None:
    with contextlib.suppress(PathFileError):
        load_path(data, **LIMITS)


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_mutated_documents_only_raise_path_file_error(data: st.DataObject) -> None:
    raw = bytearray(dump_path(sample_path()))
    for _ in range(data.draw(st.integers(1, 5))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    with contextlib.suppress(PathFileError):
        load_path(bytes(raw), **LIMITS)


# --------------------------------------------------------------------------- version 2

MISSION_LIMITS = {**LIMITS, "reverse": True, "pivot": True, "max_yaw_rate": 1.0}


@pytest.mark.parametrize("turn", ["u", "cusp", "pivot"])
def test_mission_round_trip(turn: str) -> None:
    p = mission_path(turn)
    data = dump_path(p)
    assert json.loads(data)["version"] == 2 and "kind" not in json.loads(data)["points"]
    q = load_path(data, **MISSION_LIMITS)
    assert q.segments == p.segments and q.kind == p.kind
    assert dump_path(dataclasses.replace(q, path_id="")) == data


def resealed_mission(mutate: Callable[[dict[str, Any]], None], turn: str = "u") -> bytes:
    doc = json.loads(dump_path(mission_path(turn)))
    mutate(doc)
    doc["checksum"] = "sha256:" + hashlib.sha256(_canonical(doc)).hexdigest()
    return json.dumps(doc).encode()


def _seg(i: int, key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        doc["segments"][i][key] = value
    return mutate


@pytest.mark.parametrize(("mutate", "turn", "limits", "reason"), [
    (_seg(1, "deck", True), "u", {}, r"segments\[1\]\.deck: the deck runs only on mow"),
    (_seg(0, "kind", "spray"), "u", {}, r"segments\[0\]\.kind: 'spray' is not one of"),
    (_seg(0, "direction", "sideways"), "u", {}, r"segments\[0\]\.direction"),
    (_seg(1, "start", 49), "u", {}, r"segments\[1\]\.start: 49, but the segments before"),
    (_seg(2, "end", 130), "u", {}, r"segments: end at point 130, the points at 131"),
    (_seg(0, "speed_mps", 0.4), "u", {}, r"points\.speed\[0\]: 0\.5 m/s exceeds its segment"),
    (_seg(0, "speed_mps", 2.0), "u", {}, r"segments\[0\]\.speed_mps: 2 must be in"),
    (_seg(0, "extra", 1), "u", {}, r"segments\[0\]: missing \[\] / unknown \['extra'\]"),
    (_seg(1, "direction", "forward"), "cusp", {},
     r"points\[50\]: the points turn with curvature"),
    (lambda doc: None, "cusp", {"reverse": False}, r"vehicle\.reverse_turns = false"),
    (lambda doc: None, "pivot", {"pivot": False}, r"vehicle\.pivot_turns = false"),
    (_seg(1, "turn_rad", 1.0), "pivot", {}, r"points\[50\]: the points turn -?3\.14"),
    (_seg(1, "yaw_rate_rps", 3.0), "pivot", {}, r"yaw_rate_rps: 3 must be in \(0, 1\]"),
    (lambda doc: doc.pop("segments"), "u", {}, r"segments: missing"),
    (lambda doc: doc["points"].__setitem__("kind", ["line"] * 132), "u", {},
     r"points: missing \[\] / unknown \['kind'\]"),
])
def test_mission_refusals(mutate: Callable[[dict[str, Any]], None], turn: str,
                          limits: dict[str, Any], reason: str) -> None:
    with pytest.raises(PathFileError, match=reason):
        load_path(resealed_mission(mutate, turn), **{**MISSION_LIMITS, **limits})


def test_a_mission_turn_is_checked_against_the_vehicle() -> None:
    """The radius-2 turn passes at radius 2; declared as straight, its points are refused
    for what they are."""
    load_path(dump_path(mission_path()), **MISSION_LIMITS)

    def straight(doc: dict[str, Any]) -> None:
        doc["points"]["curvature"] = [0.0] * 132
    with pytest.raises(PathFileError, match=r"points\.curvature\[51\]: declared 0 1/m but "
                                            r"the points turn with 0\.5"):
        load_path(resealed_mission(straight), **MISSION_LIMITS)
