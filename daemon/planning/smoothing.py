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
near via points so the curve passes within ``via_tolerance_m``; a corner left too
sharp is re-planned locally by moving its key point outwards (see :func:`smooth`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from math import comb

import numpy as np

from daemon.planning.sight import first_collision, segment_free

_L1, _L2 = 0.8, 0.4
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
    """Position, first and second derivative of a quintic Bezier at parameters ``u``.

    For the fine table ``_FINE`` the Bernstein bases are precomputed.
    """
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


@dataclass(frozen=True)
class _Fit:
    blends: list[np.ndarray | None]  # per interior corner: control points, None = pivot
    sharp: np.ndarray  # per key point: the corner breaks the turning radius
    collides: np.ndarray  # per key point: no blend size found that is collision-free
    dirs: np.ndarray
    peak: np.ndarray  # per key point: the unit blend's (d = 1) peak curvature ...
    dev: np.ndarray  # ... and its distance from the corner


def _fit(pts: np.ndarray, via: np.ndarray, blocked: np.ndarray, to_uv: Callable,
         min_radius_m: float, via_tolerance_m: float, prev: _Fit | None = None,
         moved: int = 0) -> _Fit:
    """Size every corner blend: share the segments by demand, shrink where it collides.

    With ``prev``, only key point ``moved`` changed: blends of corners further than two
    away depend on nothing that changed and are reused.
    """
    m = len(pts)
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    dirs = seg / seg_len[:, None]
    if prev is None:
        peak, dev = np.zeros(m), np.zeros(m)
        redo = range(1, m - 1)
    else:
        peak, dev = prev.peak.copy(), prev.dev.copy()
        redo = range(max(1, moved - 2), min(m - 1, moved + 3))
    for i in range(max(1, moved - 1), min(m - 1, moved + 2)) if prev is not None else redo:
        peak[i], dev[i] = _unit_blend(dirs[i - 1], dirs[i])
    demand = peak * min_radius_m
    # room: each segment is shared between its two corners in proportion to their demand
    corner = np.arange(1, m - 1)

    def share(other: np.ndarray) -> np.ndarray:
        total = demand[corner] + demand[other]
        part = np.where(total > 0, demand[corner] / np.where(total > 0, total, 1.0), 0.5)
        return np.where((other == 0) | (other == m - 1), 1.0, part)

    d = np.zeros(m)
    d[corner] = np.minimum(seg_len[corner - 1] * share(corner - 1),
                           seg_len[corner] * share(corner + 1))
    capped = corner[via[corner] & (dev[corner] > 0)]
    d[capped] = np.minimum(d[capped], via_tolerance_m / dev[capped])
    if prev is None:
        sharp = np.zeros(m, dtype=bool)
        collides = np.zeros(m, dtype=bool)
        blends: list[np.ndarray | None] = [None] * (m - 2)
    else:
        sharp, collides, blends = prev.sharp.copy(), prev.collides.copy(), list(prev.blends)
    for i in redo:
        collides[i] = False
        if dirs[i - 1] @ dirs[i] < -1 + 1e-9:  # a reversal cannot be blended: pivot
            blends[i - 1] = None
            sharp[i] = True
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
            collides[i] = True
        sharp[i] = min_radius_m > 0 and peak[i] * min_radius_m > d[i] * (1 + 1e-9)
        blends[i - 1] = ctrl
    return _Fit(blends, sharp, collides, dirs, peak, dev)


def _segment_clear(blocked: np.ndarray, to_uv: Callable, p0: np.ndarray, p1: np.ndarray) -> bool:
    u, v = to_uv(np.array([p0[0], p1[0]]), np.array([p0[1], p1[1]]))
    return bool(segment_free(blocked, u[0], v[0], u[1], v[1]))


def smooth(points: np.ndarray, is_via: np.ndarray, blocked_uv: tuple[np.ndarray, Callable],
           min_radius_m: float, via_tolerance_m: float, step_m: float,
           push_steps_m: tuple[float, ...] = ()) -> SampledCurve:
    """Smooth a collision-free key-point polyline (metres, [m, 2]) into a sampled G2 curve.

    ``blocked_uv`` is ``(blocked, to_grid_units)``: the inflated grid and the metres ->
    grid-units transform used for the collision checks.  A corner that stays too
    sharp (its blend had to shrink, or the segments are short) is re-planned
    locally: its key point is pushed outwards along the corner's bisector by each of
    ``push_steps_m`` in turn, and the first position whose two new segments are free
    and which leaves fewer sharp corners is kept.  Vias are never moved.
    """
    blocked, to_uv = blocked_uv
    pts, via = _drop_collinear(points, is_via)
    fit = _fit(pts, via, blocked, to_uv, min_radius_m, via_tolerance_m)
    for i in range(1, len(pts) - 1):
        if not fit.sharp[i] or via[i] or fit.blends[i - 1] is None:
            continue
        outward = fit.dirs[i - 1] - fit.dirs[i]
        outward /= np.hypot(*outward)
        for push in push_steps_m:
            cand = pts.copy()
            cand[i] = pts[i] + push * outward
            if not (_segment_clear(blocked, to_uv, cand[i - 1], cand[i])
                    and _segment_clear(blocked, to_uv, cand[i], cand[i + 1])):
                continue
            trial = _fit(cand, via, blocked, to_uv, min_radius_m, via_tolerance_m, fit, i)
            if (trial.collides.sum() <= fit.collides.sum()
                    and trial.sharp.sum() < fit.sharp.sum()):
                pts, fit = cand, trial
                break
    return _sample(pts, fit.dirs, fit.blends, step_m, not fit.sharp.any(),
                   not fit.collides.any())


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
