"""The path file: a versioned, checksummed JSON document holding a ReferencePath.

Schema (version 1) is documented in docs/planning.md.  ``load_path`` is strict:
it is the gate between an uploaded file and the machine, so anything unexpected
is a :class:`PathFileError` with a specific reason.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

import numpy as np

from daemon.refpath import GeoOrigin, ReferencePath

FORMAT = "mowerd-path"
VERSION = 1
KINDS = frozenset({"line", "curve", "turn"})  # planner writes line and curve
ARRAYS = ("x", "y", "heading", "curvature", "s", "speed")
MAX_POINTS = 2_000_000
_TOP_KEYS = {"format", "version", "path_id", "frame", "planner", "points", "checksum"}
_S_TOL = 1e-6  # s increments may not fall short of the chord by more than this + 1e-4 relative


class PathFileError(ValueError):
    """A path file that must not be used; ``reason`` says why."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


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
        "version": VERSION,
        "path_id": path.path_id,
        "frame": {"type": "local-enu", "units": "m", "origin": origin},
        "planner": path.planner,
        "points": {name: [float(v) for v in getattr(path, name)] for name in ARRAYS},
    }
    doc["points"]["kind"] = list(path.kind)
    try:
        digest = hashlib.sha256(_canonical(doc)).hexdigest()
    except ValueError as exc:
        raise PathFileError(f"path cannot be serialised: {exc}") from exc
    doc["checksum"] = "sha256:" + digest
    return json.dumps(doc, sort_keys=True, indent=1, allow_nan=False).encode("ascii") + b"\n"


def _reject_constant(name: str) -> Any:
    raise PathFileError(f"non-finite number {name} in the document")


def load_path(data: bytes, *, max_curvature: float, max_speed: float) -> ReferencePath:
    """Parse and validate a path file; raise PathFileError(reason) on any problem."""
    try:
        doc = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except UnicodeDecodeError as exc:
        raise PathFileError(f"not UTF-8: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise PathFileError(f"malformed JSON at line {exc.lineno}: {exc.msg}") from exc
    except RecursionError as exc:
        raise PathFileError("malformed JSON: nested too deeply") from exc
    if not isinstance(doc, dict):
        raise PathFileError("top level must be a JSON object")
    if doc.get("format") != FORMAT:
        raise PathFileError(f"format: expected {FORMAT!r}, got {doc.get('format')!r}")
    version = doc.get("version")
    if "version" not in doc:
        raise PathFileError("version: missing")
    if isinstance(version, bool) or version != VERSION:
        raise PathFileError(f"version: {version!r} is not supported (expected {VERSION})")
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise PathFileError(f"unknown top-level keys: {', '.join(sorted(unknown))}")
    checksum = doc.get("checksum")
    if not isinstance(checksum, str) or not checksum.startswith("sha256:"):
        raise PathFileError("checksum: missing or not 'sha256:<hex>'")
    try:
        digest = hashlib.sha256(_canonical(doc)).hexdigest()
    except ValueError as exc:  # json.loads turns an overflowing literal such as 1e400 into inf
        raise PathFileError("non-finite number in the document (a literal overflows)") from exc
    if checksum != "sha256:" + digest:
        raise PathFileError("checksum: content does not match (file corrupted or edited)")
    path_id = doc.get("path_id")
    if not isinstance(path_id, str):
        raise PathFileError("path_id: expected a string")
    origin = _frame(doc.get("frame"))
    planner = doc.get("planner")
    if not isinstance(planner, dict):
        raise PathFileError("planner: expected an object")
    arrays, kind = _points(doc.get("points"))
    _check_values(arrays, max_curvature, max_speed)
    frozen = {}
    for name, values in arrays.items():
        values.setflags(write=False)
        frozen[name] = values
    return ReferencePath(kind=kind, origin=origin, planner=planner,
                         path_id=path_id or digest[:16], **frozen)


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


def _points(points: Any) -> tuple[dict[str, np.ndarray], tuple[str, ...]]:
    if not isinstance(points, dict):
        raise PathFileError("points: expected an object")
    expected = {*ARRAYS, "kind"}
    if set(points) != expected:
        missing, extra = expected - set(points), set(points) - expected
        raise PathFileError(f"points: missing {sorted(missing)} / unknown {sorted(extra)}")
    lengths = {}
    for name in (*ARRAYS, "kind"):
        if not isinstance(points[name], list):
            raise PathFileError(f"points.{name}: expected an array")
        lengths[name] = len(points[name])
    if len(set(lengths.values())) != 1:
        raise PathFileError("points: arrays of unequal length "
                            + ", ".join(f"{k}={v}" for k, v in lengths.items()))
    n = lengths["x"]
    if n < 2:
        raise PathFileError(f"points: a path needs at least 2 points, got {n}")
    if n > MAX_POINTS:
        raise PathFileError(f"points: {n} points exceed the limit of {MAX_POINTS}")
    arrays = {}
    for name in ARRAYS:
        values = points[name]
        for i, v in enumerate(values):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise PathFileError(f"points.{name}[{i}]: expected a number")
        arr = np.array(values, dtype=float)
        bad = np.flatnonzero(~np.isfinite(arr))
        if len(bad):
            raise PathFileError(f"points.{name}[{bad[0]}]: non-finite number")
        arrays[name] = arr
    kind = points["kind"]
    for i, k in enumerate(kind):
        if k not in KINDS:
            raise PathFileError(f"points.kind[{i}]: {str(k)[:20]!r} is not one of "
                                f"{', '.join(sorted(KINDS))}")
    return arrays, tuple(kind)


def _check_values(a: dict[str, np.ndarray], max_curvature: float, max_speed: float) -> None:
    s = a["s"]
    if s[0] != 0.0:
        raise PathFileError(f"points.s[0]: must be 0, got {s[0]!r}")
    ds = np.diff(s)
    bad = np.flatnonzero(ds <= 0)
    if len(bad):
        raise PathFileError(f"points.s[{bad[0] + 1}]: s must be strictly increasing")
    chord = np.hypot(np.diff(a["x"]), np.diff(a["y"]))
    short = np.flatnonzero(ds < chord * (1 - 1e-4) - _S_TOL)
    if len(short):
        i = short[0] + 1
        raise PathFileError(f"points.s[{i}]: s advances {ds[i - 1]:.6g} m but the points are "
                            f"{chord[i - 1]:.6g} m apart")
    over = np.flatnonzero(np.abs(a["curvature"]) > max_curvature + 1e-9)
    if len(over):
        i = over[0]
        raise PathFileError(f"points.curvature[{i}]: |{a['curvature'][i]:.6g}| 1/m exceeds the "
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
