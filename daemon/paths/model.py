"""The reference path the daemon follows: densely sampled, in local ENU metres.

This is the in-memory form of a path file (:mod:`daemon.paths.codec` reads
and writes the JSON document).  Arrays are read-only numpy float64 arrays of
equal length N >= 2; ``s`` is strictly increasing from 0.

A version-2 path file (a coverage mission) also has :class:`PathSegment` s: consecutive
stretches of the points, each with what it is for (``mow``, ``headland``, ``turn``,
``transit``), the deck state, a speed limit and how it is driven (``forward``,
``reverse``, or ``pivot``: on the spot at one point).  A version-1 path has none: it is
driven forward, the deck allowed throughout.

A :class:`PreparedPath` is the same path with every per-path table the tracker
(:class:`daemon.core.guidance.PathTracker`) needs for one configuration, computed
once by :func:`prepare_path` before the path reaches the loop.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from daemon.config import GuidanceConfig, VehicleConfig
from drivers.gnss.enu import GeoOrigin

SEGMENT_KINDS = ("mow", "headland", "turn", "transit")
DECK_KINDS = frozenset({"mow", "headland"})  # the only segments the deck may run on
DIRECTIONS = ("forward", "reverse", "pivot")


@dataclass(frozen=True, slots=True)
class PathSegment:
    """Points ``start`` .. ``end`` (indices, inclusive; consecutive segments share their
    boundary point) driven one way with one deck state.  ``heading`` in the points is the
    direction of travel: on a ``reverse`` segment the machine faces the other way.  A
    ``pivot`` stands at one point (``start == end``) and turns by ``turn_rad`` (+ = left)
    at up to ``yaw_rate_rps``; its progress is heading, not distance."""

    kind: str
    deck: bool
    direction: str
    speed_mps: float  # limit on |travel speed| (a pivot: 0)
    start: int
    end: int
    turn_rad: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True, eq=False)
class ReferencePath:
    x: np.ndarray  # east, m
    y: np.ndarray  # north, m
    heading: np.ndarray  # rad, ENU convention: 0 = east, counter-clockwise positive
    curvature: np.ndarray  # 1/m, positive = turning left
    s: np.ndarray  # cumulative distance, m
    speed: np.ndarray  # target speed, m/s
    kind: tuple[str, ...]  # per point segment kind, e.g. "line", "curve", "turn"
    origin: GeoOrigin | None = None
    planner: dict[str, Any] = field(default_factory=dict)  # name, parameters, map checksum
    # loaded from a file: its content id (daemon.paths.codec.content_id); else a name in memory
    path_id: str = ""
    segments: tuple[PathSegment, ...] = ()  # version 2 (a mission); () for version 1

    def __post_init__(self) -> None:
        n = len(self.x)
        for name in ("y", "heading", "curvature", "s", "speed"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: length {len(getattr(self, name))} != {n}")
        if len(self.kind) != n:
            raise ValueError(f"kind: length {len(self.kind)} != {n}")
        if n < 2:
            raise ValueError("a path needs at least two points")

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickled arrays are read-only again (pickle restores them writeable)."""
        for value in state.values():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
        self.__dict__.update(state)

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def __len__(self) -> int:
        return len(self.x)


@dataclass(frozen=True, eq=False, kw_only=True)
class PreparedPath(ReferencePath):
    """A :class:`ReferencePath` with the tracker's tables for one configuration.

    Only numpy arrays and frozen plain values, so it pickles cheaply (a validating
    process hands it to the loop) and :meth:`PathTracker.for_prepared` is O(1).
    """

    ux: np.ndarray  # unit direction of each segment (N - 1)
    uy: np.ndarray
    seg_len: np.ndarray  # segment lengths, m (zero-length segments: 1e-12)
    preview: np.ndarray  # max |curvature| over [s_i, s_i + curvature_preview_m] (N)
    speed_profile: np.ndarray  # target speed per point before the end approach, m/s (N)
    # the segments, per chord (N - 1): the driven segment's index in ``segments`` (0 for a
    # version-1 path), and the last chord before the next stop (a cusp, a pivot, the end)
    segment_of: np.ndarray
    stretch_end: np.ndarray
    stop_s: np.ndarray  # per chord: s of that stop, m
    guidance: GuidanceConfig
    vehicle: VehicleConfig
    nominal_speed_mps: float

    def prepared_for(self, cfg: GuidanceConfig, vehicle: VehicleConfig,
                     nominal_speed_mps: float) -> bool:
        """True when the tables were computed for exactly this configuration."""
        return (self.guidance == cfg and self.vehicle == vehicle
                and self.nominal_speed_mps == nominal_speed_mps)


def window_max(values: np.ndarray, end: np.ndarray) -> np.ndarray:
    """``out[i] = values[i:max(end[i], i + 1)].max()`` in O(N log W), vectorised.

    Doubling (a sparse table kept one level at a time): ``level`` holds the max over
    ``[i, i + 2**k)``; every window of length in ``[2**k, 2**(k+1))`` is two such
    overlapping blocks.  Needs ``end`` <= len(values).
    """
    n = len(values)
    length = np.maximum(end - np.arange(n), 1)
    k_of = np.frexp(length.astype(float))[1] - 1  # floor(log2(length)), exact
    out = np.empty(n, dtype=float)
    level = np.asarray(values, dtype=float)
    for k in range(int(k_of.max()) + 1):
        span = 1 << k
        sel = np.flatnonzero(k_of == k)
        out[sel] = np.maximum(level[sel], level[sel + length[sel] - span])
        if 2 * span <= n:
            level = np.maximum(level[:-span], level[span:])
    return out


def prepare_path(path: ReferencePath, cfg: GuidanceConfig, vehicle: VehicleConfig,
                 nominal_speed_mps: float) -> PreparedPath:
    """Every per-path table the tracker needs (O(N log N)); returns the path prepared."""
    if isinstance(path, PreparedPath) and path.prepared_for(cfg, vehicle, nominal_speed_mps):
        return path
    base = {f.name: getattr(path, f.name) for f in dataclasses.fields(ReferencePath)}
    for name in ("x", "y", "heading", "curvature", "s", "speed"):
        base[name] = _frozen(base[name])
    x, y, s, kappa = base["x"], base["y"], base["s"], base["curvature"]
    dx = np.diff(x)
    dy = np.diff(y)
    seg_len = np.hypot(dx, dy)
    seg_len[seg_len == 0.0] = 1e-12
    end = np.searchsorted(s, s + cfg.curvature_preview_m, side="right")
    preview = window_max(np.abs(kappa), end)
    v = np.minimum(base["speed"], min(nominal_speed_mps, vehicle.max_speed_mps))
    v_curve = np.sqrt(vehicle.max_lateral_accel_mps2 / np.maximum(preview, 1e-9))
    # the outer track of a curve runs at v*(1 + kappa*B/2): at most the track limit, so
    # the mixer is not what slows the machine on the path's own curves
    v_track = vehicle.max_track_speed_mps / (1.0 + 0.5 * vehicle.track_gauge_m * preview)
    profile = np.maximum(np.minimum(np.minimum(v, v_curve), v_track), 0.0)
    segment_of, stretch_end = stretches(path.segments, len(x))
    return PreparedPath(**base, ux=_frozen(dx / seg_len), uy=_frozen(dy / seg_len),
                        seg_len=_frozen(seg_len), preview=_frozen(preview),
                        speed_profile=_frozen(profile), segment_of=_frozen_int(segment_of),
                        stretch_end=_frozen_int(stretch_end),
                        stop_s=_frozen(s[stretch_end + 1]), guidance=cfg, vehicle=vehicle,
                        nominal_speed_mps=float(nominal_speed_mps))


def stretches(segments: tuple[PathSegment, ...], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per chord of an ``n``-point path: the index of its (driven) segment, and the last
    chord before the next stop: where the direction of travel changes, a pivot, the end."""
    segment_of = np.zeros(n - 1, dtype=np.int64)
    stretch_end = np.full(n - 1, n - 2, dtype=np.int64)
    last = None
    begin = 0
    for k, g in enumerate(segments):
        if g.direction == "pivot":
            stretch_end[begin:g.start] = g.start - 1
            begin, last = g.start, None
            continue
        if last is not None and last.direction != g.direction:
            stretch_end[begin:g.start] = g.start - 1
            begin = g.start
        segment_of[g.start:g.end] = k
        last = g
    return segment_of, stretch_end


def _frozen_int(values: np.ndarray) -> np.ndarray:
    values.setflags(write=False)
    return values


def _frozen(values: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(values, dtype=float)
    if arr.flags.writeable:
        arr = arr.copy() if arr is values else arr
        arr.setflags(write=False)
    return arr
