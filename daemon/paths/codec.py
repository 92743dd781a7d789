"""The path file: a versioned, checksummed JSON document holding a ReferencePath.

Schemas (version 1, a path; version 2, a mission: the same points cut into segments,
:class:`daemon.paths.model.PathSegment`) are documented in docs/planning.md.
``load_path`` is strict: it is the gate between an uploaded file and the machine, so
anything unexpected is a :class:`PathFileError` with a specific reason.  An upload request of the
control socket carries the file's exact bytes in base64 (:func:`upload_bytes`).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import math
from typing import Any

import numpy as np

from daemon.config import FilesConfig
from daemon.paths.model import DECK_KINDS, DIRECTIONS, SEGMENT_KINDS, PathSegment, ReferencePath
from drivers.gnss.enu import GeoOrigin

FORMAT = "mowerd-path"
VERSION = 1  # a path: per point kinds
MISSION_VERSION = 2  # a mission: segments
KINDS = frozenset({"line", "curve", "turn"})  # planner writes line and curve
_KIND_OBJECTS = {k: k for k in (*KINDS, *SEGMENT_KINDS)}  # one object per kind: pickles small
_SEGMENT_KEYS = {"kind", "deck", "direction", "speed_mps", "start", "end"}
_PIVOT_KEYS = {"turn_rad", "yaw_rate_rps"}
_JOIN_TOL = 0.1  # rad: the chords' turn at a cusp or pivot vs what the segments declare
ARRAYS = ("x", "y", "heading", "curvature", "s", "speed")
_FILES = FilesConfig()  # the defaults of the limits (the daemon passes its configured ones)
_TOP_KEYS = {"format", "version", "path_id", "frame", "planner", "points", "checksum"}
_MISSION_KEYS = _TOP_KEYS | {"segments"}
_S_TOL = 1e-6  # s increments may not fall short of the chord by more than this + 1e-4 relative
_S_LONG = (1e-2, 1e-3)  # ... nor exceed it by more than 1 % + 1 mm (s is the arc length)
_HEADING_TOL = 0.05  # rad: declared heading vs the directions of the adjacent chords
_CURVATURE_TOL = (0.05, 0.1)  # 1/m + relative: recomputed vs declared curvature
_CURVATURE_LIMIT_TOL = (1e-3, 0.05)  # 1/m + relative: recomputed curvature vs the vehicle
_MAX_DIGITS = 309  # an integer literal with more digits overflows a float
_MAX_DEPTH = 16  # nesting of the planner object
_MAX_ID = 200  # characters of path_id
ID_LENGTH = 16  # hex digits of a path's id


def content_id(data: bytes) -> str:
    """A path file's id: the first 16 hex digits of the SHA-256 of its bytes.

    The one id of a path everywhere (the path store's file name, ``mowerctl paths`` and
    ``select``, the status reply, telemetry's ``runs.path_id``); ``sha256sum FILE | cut
    -c1-16`` predicts it.
    """
    return hashlib.sha256(data).hexdigest()[:ID_LENGTH]


class PathFileError(ValueError):
    """A path file that must not be used; ``reason`` says why."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


def upload_bytes(request: dict[str, Any]) -> bytes:
    """The path file carried by an upload request; ValueError naming the problem."""
    encoded = request.get("data_b64")
    if not isinstance(encoded, str):
        raise ValueError("upload: 'data_b64' must be the path file in base64")
    try:
        return base64.b64decode(encoded, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise ValueError(f"upload: 'data_b64' is not valid base64 ({exc})") from None


def _canonical(doc: dict[str, Any]) -> bytes:
    body = {k: v for k, v in doc.items() if k != "checksum"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")


def dump_path(path: ReferencePath) -> bytes:
    origin = None if path.origin is None else {
        "lat_deg": path.origin.lat_deg, "lon_deg": path.origin.lon_deg,
        "alt_m": path.origin.alt_m}
    doc: dict[str, Any] = {
        "format": FORMAT,
        "version": MISSION_VERSION if path.segments else VERSION,
        "path_id": path.path_id,
        "frame": {"type": "local-enu", "units": "m", "origin": origin},
        "planner": path.planner,
        "points": {name: [float(v) for v in getattr(path, name)] for name in ARRAYS},
    }
    if path.segments:
        doc["segments"] = [_segment_doc(g) for g in path.segments]
    else:
        doc["points"]["kind"] = list(path.kind)
    try:
        digest = hashlib.sha256(_canonical(doc)).hexdigest()
    except ValueError as exc:
        raise PathFileError(f"path cannot be serialised: {exc}") from exc
    doc["checksum"] = "sha256:" + digest
    return json.dumps(doc, sort_keys=True, indent=1, allow_nan=False).encode("ascii") + b"\n"


def _segment_doc(g: PathSegment) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": g.kind, "deck": g.deck, "direction": g.direction,
                           "speed_mps": float(g.speed_mps), "start": g.start, "end": g.end}
    if g.direction == "pivot":
        out.update(turn_rad=float(g.turn_rad), yaw_rate_rps=float(g.yaw_rate_rps))
    return out


def json_constant(name: str) -> Any:
    """``json.loads``'s parse_constant: NaN and Infinity are refused (PathFileError)."""
    raise PathFileError(f"non-finite number {name} in the document")


def json_int(text: str) -> int:
    """JSON integers: only those a float can hold (checked before converting: no slow bignums)."""
    if len(text.lstrip("-")) > _MAX_DIGITS:
        raise PathFileError(f"number {text[:12]}... ({len(text)} digits) is out of range")
    value = int(text)
    try:
        float(value)
    except OverflowError:
        raise PathFileError(f"number {text[:12]}... is out of range") from None
    return value


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # a literal such as 1e400 overflows to inf
        raise PathFileError(f"non-finite number in the document (the literal {text[:20]} "
                            "overflows)")
    return value


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """Objects without repeated keys (another reader might take the other value)."""
    obj: dict[str, Any] = {}
    for key, value in pairs:
        if key in obj:
            raise PathFileError(f"duplicate key {key[:40]!r} in the document")
        obj[key] = value
    return obj


def load_path(
    data: bytes,
    *,
    max_curvature: float,
    max_speed: float,
    max_bytes: int = _FILES.max_upload_bytes,
    max_points: int = _FILES.max_path_points,
    min_spacing_m: float = _FILES.min_point_spacing_m,
    working_radius_m: float = _FILES.working_radius_m,
    reverse: bool = False,
    pivot: bool = False,
    max_yaw_rate: float = math.inf,
) -> ReferencePath:
    """Parse and validate a path file; raise PathFileError(reason) on any problem.

    A mission (version 2) may have reversing segments only with ``reverse`` and pivots
    only with ``pivot`` (what the vehicle config allows), pivots no faster than
    ``max_yaw_rate``; its segments must tile the points, the deck run only on mow and
    headland segments, the points' speeds keep their segment's limit, and the geometry
    is checked per segment, the turn of the chords at each join against what the joined
    segments declare (none; a cusp of pi between forward and reverse; a pivot's turn).

    Beyond the schema, the geometry is recomputed from the points: the spacing,
    s as the arc length, the headings and the curvature must agree with what the
    file declares and with the vehicle (``max_curvature``); every point lies within
    ``working_radius_m`` of the path's origin.  The limits bound every later step's
    work: parsing (``max_bytes``), precomputation (``max_points``) and the tracker's
    per-period search (``min_spacing_m``).
    """
    doc = _document(data, max_bytes)
    planner, version = _header(doc)
    origin = _frame(doc.get("frame"))
    arrays, kind = _points(doc.get("points"), max_points, with_kind=version == VERSION)
    segments: tuple[PathSegment, ...] = ()
    if version == MISSION_VERSION:
        segments = _segments(doc.get("segments"), len(arrays["x"]), max_speed, reverse,
                             pivot, max_yaw_rate)
        kind = _kinds_of(segments, len(arrays["x"]))
        _check_segment_speeds(arrays["speed"], segments)
    _check_values(arrays, max_curvature, max_speed, min_spacing_m, working_radius_m,
                  segments)
    frozen = {}
    for name, values in arrays.items():
        values.setflags(write=False)
        frozen[name] = values
    return ReferencePath(kind=kind, origin=origin, planner=planner, path_id=content_id(data),
                         segments=segments, **frozen)


def _document(data: bytes, max_bytes: int) -> dict[str, Any]:
    """The file's JSON object: strict (no NaN, no duplicate keys, bounded numbers)."""
    if len(data) > max_bytes:
        raise PathFileError(f"path file is {len(data)} bytes, the limit is {max_bytes}"
                            " (files.max_upload_bytes)")
    try:
        doc = json.loads(data.decode("utf-8"), parse_constant=json_constant,
                         parse_int=json_int, parse_float=_parse_float,
                         object_pairs_hook=_unique_keys)
    except UnicodeDecodeError as exc:
        raise PathFileError(f"not UTF-8: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise PathFileError(f"malformed JSON at line {exc.lineno}: {exc.msg}") from exc
    except RecursionError as exc:
        raise PathFileError("malformed JSON: nested too deeply") from exc
    if not isinstance(doc, dict):
        raise PathFileError("top level must be a JSON object")
    return doc


def _header(doc: dict[str, Any]) -> tuple[dict[str, Any], int]:
    """Format, version, keys, checksum and path_id checked; the planner object, the version."""
    if doc.get("format") != FORMAT:
        raise PathFileError(f"format: expected {FORMAT!r}, got {_short(doc.get('format'))}")
    version = doc.get("version")
    if "version" not in doc:
        raise PathFileError("version: missing")
    if isinstance(version, bool) or version not in (VERSION, MISSION_VERSION):
        raise PathFileError(f"version: {_short(version)} is not supported (expected "
                            f"{VERSION} or {MISSION_VERSION})")
    unknown = set(doc) - (_MISSION_KEYS if version == MISSION_VERSION else _TOP_KEYS)
    if unknown:
        raise PathFileError(f"unknown top-level keys: {', '.join(sorted(unknown))[:80]}")
    planner = doc.get("planner")
    if not isinstance(planner, dict):
        raise PathFileError("planner: expected an object")
    _check_plain(planner, "planner", 1)  # before anything recurses into it
    checksum = doc.get("checksum")
    if not isinstance(checksum, str) or not checksum.startswith("sha256:"):
        raise PathFileError("checksum: missing or not 'sha256:<hex>'")
    digest = hashlib.sha256(_canonical(doc)).hexdigest()
    if checksum != "sha256:" + digest:
        raise PathFileError("checksum: content does not match (file corrupted or edited)")
    path_id = doc.get("path_id")
    if not isinstance(path_id, str):
        raise PathFileError("path_id: expected a string")
    if len(path_id) > _MAX_ID or not path_id.isprintable():
        raise PathFileError(f"path_id: at most {_MAX_ID} printable characters")
    if version == MISSION_VERSION and "segments" not in doc:
        raise PathFileError("segments: missing (a version 2 path is a mission)")
    return planner, int(version)


def _short(value: Any) -> str:
    return repr(value)[:40]


def _check_plain(value: Any, where: str, depth: int) -> None:
    """Free-form content: nested at most _MAX_DEPTH deep, strings encodable as UTF-8."""
    if depth > _MAX_DEPTH:
        raise PathFileError(f"{where}: nested deeper than {_MAX_DEPTH} levels")
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise PathFileError(f"{where}: a string is not valid Unicode (lone surrogate)") \
                from None
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_plain(k, where, depth)
            _check_plain(v, where, depth + 1)
    elif isinstance(value, list):
        for v in value:
            _check_plain(v, where, depth + 1)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PathFileError(f"{where}: expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise PathFileError(f"{where}: non-finite number")
    return float(value)


def _frame(frame: Any) -> GeoOrigin | None:
    if not isinstance(frame, dict):
        raise PathFileError("frame: expected an object")
    if frame.get("type") != "local-enu" or frame.get("units") != "m":
        raise PathFileError("frame: expected type 'local-enu' in units 'm'")
    if set(frame) - {"type", "units", "origin"}:
        raise PathFileError("frame: unknown keys")
    origin = frame.get("origin")
    if origin is None:
        return None
    if not isinstance(origin, dict) or set(origin) != {"lat_deg", "lon_deg", "alt_m"}:
        raise PathFileError("frame.origin: expected {lat_deg, lon_deg, alt_m} or null")
    lat = _number(origin["lat_deg"], "frame.origin.lat_deg")
    lon = _number(origin["lon_deg"], "frame.origin.lon_deg")
    alt = _number(origin["alt_m"], "frame.origin.alt_m")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -500 <= alt <= 9000):
        raise PathFileError("frame.origin: latitude, longitude or altitude out of range")
    return GeoOrigin(lat, lon, alt)


def _points(points: Any, max_points: int, with_kind: bool
            ) -> tuple[dict[str, np.ndarray], tuple[str, ...]]:
    """The point arrays, and the per point kinds (version 1; version 2: the segments')."""
    if not isinstance(points, dict):
        raise PathFileError("points: expected an object")
    names = (*ARRAYS, "kind") if with_kind else ARRAYS
    expected = set(names)
    if set(points) != expected:
        missing, extra = expected - set(points), set(points) - expected
        raise PathFileError(f"points: missing {sorted(missing)} / unknown "
                            f"{_short(sorted(extra))}")
    lengths = {}
    for name in names:
        if not isinstance(points[name], list):
            raise PathFileError(f"points.{name}: expected an array")
        lengths[name] = len(points[name])
    if len(set(lengths.values())) != 1:
        raise PathFileError("points: arrays of unequal length "
                            + ", ".join(f"{k}={v}" for k, v in lengths.items()))
    n = lengths["x"]
    if n < 2:
        raise PathFileError(f"points: a path needs at least 2 points, got {n}")
    if n > max_points:
        raise PathFileError(f"points: {n} points exceed the limit of {max_points}"
                            " (files.max_path_points)")
    arrays = {}
    for name in ARRAYS:
        values = points[name]
        if not set(map(type, values)) <= {int, float}:  # bool is not a number here
            i = next(i for i, v in enumerate(values) if type(v) not in (int, float))
            raise PathFileError(f"points.{name}[{i}]: expected a number")
        arrays[name] = np.array(values, dtype=float)  # finite: the parser refuses the rest
    if not with_kind:
        return arrays, ()
    kind = points["kind"]
    try:
        canonical = tuple(_KIND_OBJECTS[k] for k in kind)
    except (KeyError, TypeError):
        i, k = next((i, k) for i, k in enumerate(kind)
                    if not isinstance(k, str) or k not in KINDS)
        raise PathFileError(f"points.kind[{i}]: {_short(k)} is not one of "
                            f"{', '.join(sorted(KINDS))}") from None
    return arrays, canonical


def _segments(value: Any, n: int, max_speed: float, reverse: bool, pivot: bool,
              max_yaw_rate: float) -> tuple[PathSegment, ...]:
    """The segments of a mission: well formed, tiling points 0 .. n-1 in order."""
    if not isinstance(value, list) or not value:
        raise PathFileError("segments: expected a non-empty array")
    if len(value) > n:
        raise PathFileError(f"segments: {len(value)} segments for {n} points")
    out = []
    at = 0
    for i, g in enumerate(value):
        where = f"segments[{i}]"
        if not isinstance(g, dict):
            raise PathFileError(f"{where}: expected an object")
        direction = g.get("direction")
        if direction not in DIRECTIONS:
            raise PathFileError(f"{where}.direction: {_short(direction)} is not one of "
                                f"{', '.join(DIRECTIONS)}")
        keys = _SEGMENT_KEYS | (_PIVOT_KEYS if direction == "pivot" else set())
        if set(g) != keys:
            missing, extra = keys - set(g), set(g) - keys
            raise PathFileError(f"{where}: missing {sorted(missing)} / unknown "
                                f"{_short(sorted(extra))}")
        kind, deck = g["kind"], g["deck"]
        if kind not in SEGMENT_KINDS:
            raise PathFileError(f"{where}.kind: {_short(kind)} is not one of "
                                f"{', '.join(SEGMENT_KINDS)}")
        if not isinstance(deck, bool):
            raise PathFileError(f"{where}.deck: expected true or false")
        if deck and (kind not in DECK_KINDS or direction == "pivot"):
            raise PathFileError(f"{where}.deck: the deck runs only on mow and headland "
                                f"segments driven forward or in reverse, not on a {kind} "
                                f"{direction} segment")
        start, end = g["start"], g["end"]
        if type(start) is not int or type(end) is not int:
            raise PathFileError(f"{where}: start and end must be point indices")
        if start != at:
            raise PathFileError(f"{where}.start: {start}, but the segments before end at "
                                f"point {at} (segments tile the points in order)")
        speed = _number(g["speed_mps"], f"{where}.speed_mps")
        turn = yaw_rate = 0.0
        if direction == "pivot":
            if not pivot:
                raise PathFileError(f"{where}: a pivot, but the vehicle may not turn on the "
                                    "spot (vehicle.pivot_turns = false)")
            if end != start or speed != 0.0 or i in (0, len(value) - 1):
                raise PathFileError(f"{where}: a pivot stands at one point (end == start), "
                                    "with speed_mps 0, between two segments")
            turn = _number(g["turn_rad"], f"{where}.turn_rad")
            yaw_rate = _number(g["yaw_rate_rps"], f"{where}.yaw_rate_rps")
            if not 0.0 < abs(turn) <= 2.0 * math.pi:
                raise PathFileError(f"{where}.turn_rad: {turn:.4g} must be non-zero, at most "
                                    "a full turn")
            if not 0.0 < yaw_rate <= max_yaw_rate:
                raise PathFileError(f"{where}.yaw_rate_rps: {yaw_rate:.4g} must be in (0, "
                                    f"{max_yaw_rate:.4g}] (control.max_yaw_rate_rps)")
        else:
            if direction == "reverse" and not reverse:
                raise PathFileError(f"{where}: reverses, but the vehicle may not reverse "
                                    "(vehicle.reverse_turns = false)")
            if direction == "reverse" and i == 0:
                raise PathFileError(f"{where}: a mission engages forward (the first segment "
                                    "may not reverse)")
            if not start < end < n:
                raise PathFileError(f"{where}.end: {end} must lie after its start {start} "
                                    f"and within the {n} points")
            if not 0.0 < speed <= max_speed + 1e-9:
                raise PathFileError(f"{where}.speed_mps: {speed:.6g} must be in (0, "
                                    f"{max_speed:.6g}]")
        out.append(PathSegment(_KIND_OBJECTS[kind], deck, str(direction), speed, start, end,
                               turn, yaw_rate))
        at = end
    if at != n - 1:
        raise PathFileError(f"segments: end at point {at}, the points at {n - 1}")
    return tuple(out)


def _kinds_of(segments: tuple[PathSegment, ...], n: int) -> tuple[str, ...]:
    """Per point: the kind of the segment its chord to the next point belongs to."""
    kind: list[str] = []
    for g in segments:
        kind.extend([g.kind] * (g.end - g.start))
    return (*kind, kind[-1]) if len(kind) == n - 1 else tuple(kind)


def _check_segment_speeds(speed: np.ndarray, segments: tuple[PathSegment, ...]) -> None:
    """A point's speed keeps the limit of the segment that leaves it (the last point: the
    last segment's)."""
    for i, g in enumerate(segments):
        if g.direction == "pivot":
            continue
        hi = g.end + 1 if g.end == len(speed) - 1 else g.end
        fast = np.flatnonzero(speed[g.start:hi] > g.speed_mps + 1e-9)
        if len(fast):
            j = g.start + int(fast[0])
            raise PathFileError(f"points.speed[{j}]: {speed[j]:.6g} m/s exceeds its segment's "
                                f"limit (segments[{i}].speed_mps = {g.speed_mps:.6g})")


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _check_values(a: dict[str, np.ndarray], max_curvature: float, max_speed: float,
                  min_spacing_m: float, working_radius_m: float,
                  segments: tuple[PathSegment, ...]) -> None:
    x, y, s = a["x"], a["y"], a["s"]
    if s[0] != 0.0:
        raise PathFileError(f"points.s[0]: must be 0, got {s[0]!r}")
    ds = np.diff(s)
    bad = np.flatnonzero(ds <= 0)
    if len(bad):
        raise PathFileError(f"points.s[{bad[0] + 1}]: s must be strictly increasing")
    radius = np.hypot(x, y)
    far = np.flatnonzero(radius > working_radius_m)
    if len(far):
        i = far[0]
        raise PathFileError(f"points[{i}]: {radius[i]:.0f} m from the path origin, outside "
                            f"the working area (files.working_radius_m = {working_radius_m:g} m)")
    chord = np.hypot(np.diff(x), np.diff(y))
    close = np.flatnonzero(chord < min_spacing_m)
    if len(close):
        i = close[0] + 1
        raise PathFileError(f"points[{i}]: {chord[i - 1]:.3g} m from point {i - 1}, closer than "
                            f"files.min_point_spacing_m = {min_spacing_m:g} m")
    short = np.flatnonzero((ds < chord * (1 - 1e-4) - _S_TOL)
                           | (ds > chord * (1 + _S_LONG[0]) + _S_LONG[1]))
    if len(short):
        i = short[0] + 1
        raise PathFileError(f"points.s[{i}]: s advances {ds[i - 1]:.6g} m but the points are "
                            f"{chord[i - 1]:.6g} m apart")
    kappa = a["curvature"]
    over = np.flatnonzero(np.abs(kappa) > max_curvature + 1e-9)
    if len(over):
        i = over[0]
        raise PathFileError(f"points.curvature[{i}]: |{kappa[i]:.6g}| 1/m exceeds the "
                            f"vehicle limit {max_curvature:.6g} 1/m")
    speed = a["speed"]
    neg = np.flatnonzero(speed < 0)
    if len(neg):
        raise PathFileError(f"points.speed[{neg[0]}]: negative speed")
    fast = np.flatnonzero(speed > max_speed + 1e-9)
    if len(fast):
        i = fast[0]
        raise PathFileError(f"points.speed[{i}]: {speed[i]:.6g} m/s exceeds the limit "
                            f"{max_speed:.6g} m/s")
    if not segments:
        _check_geometry(x, y, a["heading"], kappa, chord, max_curvature)
        return
    driven = [g for g in segments if g.direction != "pivot"]
    for g in driven:
        lo, hi = g.start, g.end + 1
        _check_geometry(x[lo:hi], y[lo:hi], a["heading"][lo:hi], kappa[lo:hi],
                        chord[lo:hi - 1], max_curvature, offset=lo,
                        check_last=hi == len(x))
    _check_joins(x, y, chord, segments, max_curvature)


def _check_joins(x: np.ndarray, y: np.ndarray, chord: np.ndarray,
                 segments: tuple[PathSegment, ...], max_curvature: float) -> None:
    """At each point where one driven segment ends and the next begins, the chords turn by
    what lies between: nothing (within the vehicle's curvature), pi where the direction of
    travel changes (a cusp), and every pivot's turn."""
    theta = np.arctan2(np.diff(y), np.diff(x))
    prev: PathSegment | None = None
    turned = 0.0
    for g in segments:
        if g.direction == "pivot":
            turned += g.turn_rad
            continue
        if prev is not None:
            j = g.start  # the join: chords j-1 and j
            turn = float(_wrap(np.array(theta[j] - theta[j - 1])))
            expected = turned + (math.pi if g.direction != prev.direction else 0.0)
            if expected == 0.0:
                k = abs(turn) / (0.5 * (chord[j - 1] + chord[j]))
                abs_tol, rel_tol = _CURVATURE_LIMIT_TOL
                if k > max_curvature * (1 + rel_tol) + abs_tol:
                    raise PathFileError(f"points[{j}]: the points turn with curvature "
                                        f"{k:.4g} 1/m where two segments join, beyond the "
                                        f"vehicle limit {max_curvature:.6g} 1/m")
            elif abs(float(_wrap(np.array(turn - expected)))) > _JOIN_TOL:
                raise PathFileError(f"points[{j}]: the points turn {turn:.4g} rad where the "
                                    f"segments declare {float(_wrap(np.array(expected))):.4g}"
                                    " rad (a cusp, pivots)")
        prev, turned = g, 0.0


def _check_geometry(x: np.ndarray, y: np.ndarray, heading: np.ndarray, kappa: np.ndarray,
                    chord: np.ndarray, max_curvature: float, offset: int = 0,
                    check_last: bool = True) -> None:
    """Headings and curvature recomputed from the points, against the file and the vehicle.

    The chord directions between neighbours give the heading; the turn between two
    chords over their mean length gives the curvature at the shared point.  ``offset``:
    the index of the first point in the file; ``check_last`` False: the last point's
    heading belongs to the next segment (it is checked there).
    """
    theta = np.arctan2(np.diff(y), np.diff(x))  # chord directions (N - 1)
    turn = _wrap(np.diff(theta))  # at the interior points 1 .. N-2
    # A declared heading lies between its two chords' directions (within the tolerance);
    # at an end, within the next turn of its one chord.
    d_out = np.abs(_wrap(heading[:-1] - theta))
    d_in = np.abs(_wrap(heading[1:] - theta))
    excess = np.zeros(len(heading))
    end_turn = np.abs(turn[[0, -1]]) if len(turn) else np.zeros(2)
    excess[0] = d_out[0] - end_turn[0]
    excess[-1] = d_in[-1] - end_turn[1] if check_last else 0.0
    excess[1:-1] = (d_in[:-1] + d_out[1:] - np.abs(turn)) / 2
    wrong = np.flatnonzero(excess > _HEADING_TOL)
    if len(wrong):
        i = wrong[0]
        along = theta[min(i, len(theta) - 1)]
        raise PathFileError(f"points.heading[{i + offset}]: declared "
                            f"{_wrap(heading[i]):.4g} rad but "
                            f"the points run at {along:.4g} rad there")
    if not len(turn):
        return
    k = turn / ((chord[:-1] + chord[1:]) / 2)  # recomputed curvature at points 1 .. N-2
    abs_tol, rel_tol = _CURVATURE_LIMIT_TOL
    tight = np.flatnonzero(np.abs(k) > max_curvature * (1 + rel_tol) + abs_tol)
    if len(tight):
        i = tight[0] + 1
        raise PathFileError(f"points[{i + offset}]: the points turn with curvature "
                            f"{k[i - 1]:.4g} 1/m (radius {1 / abs(k[i - 1]):.3g} m), "
                            "beyond the vehicle limit "
                            f"{max_curvature:.6g} 1/m")
    near = np.stack((kappa[:-2], kappa[1:-1], kappa[2:]))
    lo, hi = near.min(axis=0), near.max(axis=0)
    abs_tol, rel_tol = _CURVATURE_TOL
    tol = abs_tol + rel_tol * np.maximum(np.abs(lo), np.abs(hi))
    lie = np.flatnonzero((k < lo - tol) | (k > hi + tol))
    if len(lie):
        i = lie[0] + 1
        raise PathFileError(f"points.curvature[{i + offset}]: declared {kappa[i]:.4g} 1/m but the "
                            f"points turn with {k[i - 1]:.4g} 1/m there")
