"""Fifth-order Bezier smoothing: straight segments joined by G2 quintic corner blends.

Each interior key point V (turn from unit direction a to b) is replaced by a
quintic Bezier with control points::

    V - d a,  V - 0.8 d a,  V - 0.4 d a,  V + 0.4 d b,  V + 0.8 d b,  V + d b

Three collinear control points at each end make the tangent continuous and the
curvature zero where the blend meets the straight segments, so position,
tangent and curvature are continuous along the whole path (G2).  The blend's
peak curvature scales as k1(theta) / d, so the smallest tangent length meeting
the turning radius is d = k1(theta) * R_min (0.8/0.4 minimise k1 for a right
angle: d = 1.09 R_min).  Blends get as much of the adjacent segments as they can
share, are shrunk where they collide with the inflated grid, and are limited
near via points so the curve passes within ``via_tolerance_m``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from math import comb

import numpy as np

from daemon.planning.sight import first_collision

_L1, _L2 = 0.8, 0.4
_BINOM5 = np.array([comb(5, i) for i in range(6)], dtype=float)
_FINE = np.linspace(0.0, 1.0, 1025)  # arc length by chords: relative error ~1e-7
_SHRINK = 0.8  # collision re-fit: shrink the blend by this factor per attempt
_MAX_SHRINKS = 25


@dataclass(frozen=True)
class SampledCurve:
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    s: np.ndarray
    kind: tuple[str, ...]
    turning_points: int  # corners: Bezier blends, or pivots of an unsmoothed polyline
    curvature_ok: bool  # every corner meets the minimum turning radius
    collision_free: bool
    pivots: int  # corners left sharp (turn on the spot): unbounded curvature


def _bernstein(u: np.ndarray, n: int) -> np.ndarray:
    binom = np.array([comb(n, i) for i in range(n + 1)], dtype=float)
    i = np.arange(n + 1)
    return binom * u[:, None] ** i * (1 - u[:, None]) ** (n - i)


_B0 = _bernstein(_FINE, 5)
_B1 = _bernstein(_FINE, 4)
_B2 = _bernstein(_FINE, 3)


def bezier5(ctrl: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, first and second derivative of a quintic Bezier at parameters ``u``."""
    d1 = 5 * np.diff(ctrl, axis=0)
    d2 = 4 * np.diff(d1, axis=0)
    if u is _FINE:
        return _B0 @ ctrl, _B1 @ d1, _B2 @ d2
    return _bernstein(u, 5) @ ctrl, _bernstein(u, 4) @ d1, _bernstein(u, 3) @ d2


def _curvature(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    return cross / np.maximum(np.hypot(d1[:, 0], d1[:, 1]), 1e-12) ** 3


def blend_controls(v: np.ndarray, a: np.ndarray, b: np.ndarray, d: float) -> np.ndarray:
    return np.array([v - d * a, v - _L1 * d * a, v - _L2 * d * a,
                     v + _L2 * d * b, v + _L1 * d * b, v + d * b])


def _unit_blend(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(peak |curvature|, distance of the curve from the corner) of the blend with d = 1."""
    ctrl = blend_controls(np.zeros(2), a, b, 1.0)
    p, d1, d2 = bezier5(ctrl, _FINE)
    return float(np.abs(_curvature(d1, d2)).max()), float(np.hypot(*p[len(_FINE) // 2]))


def smooth(points: np.ndarray, is_via: np.ndarray, blocked_uv: object, min_radius_m: float,
           via_tolerance_m: float, step_m: float) -> SampledCurve:
    """Smooth a collision-free key-point polyline (metres, [m, 2]) into a sampled G2 curve.

    ``blocked_uv`` is ``(blocked, to_grid_units)``: the inflated grid and the metres ->
    grid-units transform used for the collision checks of each blend.
    """
    blocked, to_uv = blocked_uv
    pts = _drop_collinear(points, is_via)
    pts, via = pts[0], pts[1]
    m = len(pts)
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    dirs = seg / seg_len[:, None]
    demand = np.zeros(m)
    peak = np.zeros(m)
    dev = np.zeros(m)
    for i in range(1, m - 1):
        peak[i], dev[i] = _unit_blend(dirs[i - 1], dirs[i])
        demand[i] = peak[i] * min_radius_m
    # room: each segment is shared between its two corners in proportion to their demand
    d = np.zeros(m)
    for i in range(1, m - 1):
        rooms = []
        for k, other in ((i - 1, i - 1), (i, i + 1)):
            share = 1.0 if other in (0, m - 1) else (
                demand[i] / (demand[i] + demand[other]) if demand[i] + demand[other] > 0
                else 0.5)
            rooms.append(seg_len[k] * share)
        d[i] = min(rooms)
        if via[i] and dev[i] > 0:
            d[i] = min(d[i], via_tolerance_m / dev[i])
    curvature_ok = True
    collision_free = True
    pieces: list[np.ndarray | None] = []
    for i in range(1, m - 1):
        if dirs[i - 1] @ dirs[i] < -1 + 1e-9:  # a reversal cannot be blended: pivot
            pieces.append(None)
            curvature_ok = False
            continue
        ctrl = None
        for _ in range(_MAX_SHRINKS):
            ctrl = blend_controls(pts[i], dirs[i - 1], dirs[i], d[i])
            p, _, _ = bezier5(ctrl, _FINE)
            u, v = to_uv(p[:, 0], p[:, 1])
            if first_collision(blocked, np.ascontiguousarray(u), np.ascontiguousarray(v)) < 0:
                break
            d[i] *= _SHRINK
        else:
            collision_free = False
        if min_radius_m > 0 and peak[i] * min_radius_m > d[i] * (1 + 1e-9):
            curvature_ok = False
        pieces.append(ctrl)
    return _sample(pts, dirs, pieces, step_m, curvature_ok, collision_free)


def _drop_collinear(points: np.ndarray, is_via: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keep = [0]
    for i in range(1, len(points)):
        if np.hypot(*(points[i] - points[keep[-1]])) < 1e-9:
            continue
        keep.append(i)
    pts, via = points[keep], np.asarray(is_via)[keep]
    out, out_via = [pts[0]], [bool(via[0])]
    for i in range(1, len(pts) - 1):
        a, b = pts[i] - out[-1], pts[i + 1] - pts[i]
        cross = a[0] * b[1] - a[1] * b[0]
        if abs(cross) <= 1e-9 * np.hypot(*a) * np.hypot(*b) and a @ b > 0:
            continue
        out.append(pts[i])
        out_via.append(bool(via[i]))
    out.append(pts[-1])
    out_via.append(bool(via[-1]))
    return np.array(out), np.array(out_via)


class _Sampler:
    """Concatenates lines and blends, sampled every ``step`` metres of arc length."""

    def __init__(self, step: float):
        self.step = step
        self.s0 = 0.0
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.kinds: list[str] = []

    def line(self, p0: np.ndarray, p1: np.ndarray) -> None:
        length = float(np.hypot(*(p1 - p0)))
        if length <= 1e-9:
            return
        n = max(1, int(np.ceil(length / self.step)))
        t = np.arange(n) / n
        heading = np.full(n, np.arctan2(p1[1] - p0[1], p1[0] - p0[0]))
        self.parts.append((p0[0] + t * (p1[0] - p0[0]), p0[1] + t * (p1[1] - p0[1]), heading,
                           np.zeros(n), self.s0 + t * length))
        self.kinds.extend(["line"] * n)
        self.s0 += length

    def blend(self, ctrl: np.ndarray) -> None:
        p, _, _ = bezier5(ctrl, _FINE)
        chord = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))))
        length = float(chord[-1])
        n = max(2, int(np.ceil(length / self.step)))
        target = np.arange(n) / n * length
        q, d1, d2 = bezier5(ctrl, np.interp(target, chord, _FINE))
        self.parts.append((q[:, 0], q[:, 1], np.arctan2(d1[:, 1], d1[:, 0]),
                           _curvature(d1, d2), self.s0 + target))
        self.kinds.extend(["curve"] * n)
        self.s0 += length

    def finish(self, end: np.ndarray, heading: float, turning_points: int, curvature_ok: bool,
               collision_free: bool, pivots: int) -> SampledCurve:
        self.parts.append((end[:1], end[1:], np.array([heading]), np.zeros(1),
                           np.array([self.s0])))
        self.kinds.append("line")
        x, y, h, k, s = (np.concatenate(a) for a in zip(*self.parts, strict=True))
        return SampledCurve(x, y, np.unwrap(h), k, s, tuple(self.kinds), turning_points,
                            curvature_ok, collision_free, pivots)


def _sample(pts: np.ndarray, dirs: np.ndarray, blends: list[np.ndarray | None],
            step_m: float, curvature_ok: bool, collision_free: bool) -> SampledCurve:
    out = _Sampler(step_m)
    start = pts[0]
    for i, ctrl in enumerate(blends, start=1):
        if ctrl is None:
            out.line(start, pts[i])
            start = pts[i]
            continue
        out.line(start, ctrl[0])
        out.blend(ctrl)
        start = ctrl[-1]
    out.line(start, pts[-1])
    pivots = sum(ctrl is None for ctrl in blends)
    return out.finish(pts[-1], float(np.arctan2(dirs[-1][1], dirs[-1][0])), len(blends),
                      curvature_ok, collision_free, pivots)


def polyline_samples(points: np.ndarray, step_m: float) -> SampledCurve:
    """A key-point polyline sampled as straight segments (no smoothing; corners are pivots)."""
    seg = np.diff(points, axis=0)
    pts = points[np.concatenate(([True], np.hypot(seg[:, 0], seg[:, 1]) > 1e-9))]
    out = _Sampler(step_m)
    for p0, p1 in itertools.pairwise(pts):
        out.line(p0, p1)
    last = pts[-1] - pts[-2]
    return out.finish(pts[-1], float(np.arctan2(last[1], last[0])), len(pts) - 2,
                      len(pts) == 2, True, len(pts) - 2)
