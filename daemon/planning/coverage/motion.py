"""Driven motions: lines, arcs and turns on the spot, and the turns built from them.

A :class:`Motion` is one primitive driven from a pose: a straight or an arc of constant
curvature over a distance, forward or in reverse, or a pivot (a turn on the spot by an
angle).  :func:`sample` integrates a list of them exactly (arcs in closed form) into
:class:`Run` s: maximal stretches of one direction, sampled so that every point carries its
position, the machine's heading, the curvature and the distance travelled.

Turns from one pose to another:

- :func:`dubins` — the six Dubins words (forward only, radius R), shortest first.  Written
  here rather than taken from the ``dubins`` package (its last release is from 2018, a
  Cython build without wheels for current Pythons): the formulas are Shkel & Lumelsky's
  (as in A. Walker's ``dubins.c``), and every word is checked by integrating it in the tests.
  LSL/RSR with a straight part are U-turns; RLR/LRL ("omega", a bulb) the turn where the
  lanes are closer than 2R.
- :func:`fishtail` — the K-turn between two antiparallel lanes closer than 2R: a quarter arc,
  straight back (reverse) by 2R minus the lane offset, a quarter arc.
- :func:`pivot_link` — turn on the spot towards the target, straight, turn on the spot.
- :func:`bump` — a lane's detour around a small obstacle: S-curve aside, straight, S-curve back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

TWO_PI = 2.0 * math.pi
LINE_STEP_M = 0.5  # sample spacing on straights (the geometry is exact between samples)
ARC_STEP_M = 0.1  # on arcs (as the point planner samples its curves)
PIVOT_STEP_RAD = 0.1  # heading samples of a turn on the spot
MIN_STEP_M = 0.01  # samples closer than this along a run are one (see _join)


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    heading: float  # rad, ENU: 0 = east, anticlockwise positive (where the machine faces)


@dataclass(frozen=True)
class Motion:
    length: float  # metres travelled (>= 0); 0 for a pivot
    curvature: float = 0.0  # 1/m, + = left, along the direction of travel
    reverse: bool = False
    pivot: float = 0.0  # rad, a turn on the spot (+ = anticlockwise); length must be 0

    @property
    def direction(self) -> str:
        if self.pivot:
            return "pivot"
        return "reverse" if self.reverse else "forward"


@dataclass(frozen=True)
class Run:
    """Samples of one direction: x, y, heading (rad), curvature (1/m), s (m from its start)."""

    direction: str  # "forward" | "reverse" | "pivot"
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    s: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def turned(self) -> float:
        """|heading change| (a pivot's measure of progress)."""
        return float(abs(self.heading[-1] - self.heading[0]))

    @property
    def end(self) -> Pose:
        return Pose(float(self.x[-1]), float(self.y[-1]), float(self.heading[-1]))

    @property
    def start(self) -> Pose:
        return Pose(float(self.x[0]), float(self.y[0]), float(self.heading[0]))


def mod2pi(a: float) -> float:
    return a % TWO_PI


def wrap(a: float) -> float:
    """To (-pi, pi]."""
    return math.pi - (math.pi - a) % TWO_PI


def advance(p: Pose, m: Motion) -> Pose:
    """The pose after one motion."""
    if m.pivot:
        return Pose(p.x, p.y, p.heading + m.pivot)
    travel = p.heading + (math.pi if m.reverse else 0.0)
    k, s = m.curvature, m.length
    if abs(k) < 1e-12:
        return Pose(p.x + s * math.cos(travel), p.y + s * math.sin(travel), p.heading)
    return Pose(p.x + (math.sin(travel + k * s) - math.sin(travel)) / k,
                p.y - (math.cos(travel + k * s) - math.cos(travel)) / k, p.heading + k * s)


def advance_all(p: Pose, motions: list[Motion]) -> Pose:
    """The pose after the motions."""
    for m in motions:
        p = advance(p, m)
    return p


def _samples(p: Pose, m: Motion) -> tuple[np.ndarray, ...]:
    if m.pivot:
        n = max(2, math.ceil(abs(m.pivot) / PIVOT_STEP_RAD) + 1)
        h = p.heading + np.linspace(0.0, m.pivot, n)
        return np.full(n, p.x), np.full(n, p.y), h, np.zeros(n), np.zeros(n)
    k = m.curvature
    n = _count(m)
    s = np.arange(n, dtype=float) * (m.length / (n - 1))  # = np.linspace(0, length, n),
    s[-1] = m.length  # value for value, without its overhead
    travel = p.heading + (math.pi if m.reverse else 0.0)
    if abs(k) < 1e-12:
        x = p.x + s * math.cos(travel)
        y = p.y + s * math.sin(travel)
        h = np.full(n, p.heading)
    else:
        x = p.x + (np.sin(travel + k * s) - math.sin(travel)) / k
        y = p.y - (np.cos(travel + k * s) - math.cos(travel)) / k
        h = p.heading + k * s
    return x, y, h, np.full(n, k), s


def _skipped(m: Motion) -> bool:
    """A motion of no length (or no turn) that :func:`sample` leaves out."""
    return (m.pivot == 0 and m.length <= 1e-9) or bool(m.pivot and abs(m.pivot) < 1e-9)


def _count(m: Motion) -> int:
    """How many samples a line or an arc gets."""
    step = LINE_STEP_M if abs(m.curvature) < 1e-12 else ARC_STEP_M
    return max(2, math.ceil(m.length / step) + 1)


@dataclass(frozen=True)
class Shapes:
    """Candidates' motions as arrays (candidates x most motions) for :func:`probe`; a
    motion :func:`sample` leaves out, and the padding, is a straight of no length."""

    length: np.ndarray
    curvature: np.ndarray
    reverse: np.ndarray  # 1.0 where reversing
    pivot: np.ndarray
    half: np.ndarray  # distance to the middle sample
    probed: np.ndarray  # bool, (candidates, 2 x most motions): middle and last sample kept


def shapes(candidates: list[list[Motion]]) -> Shapes:
    width = max((len(c) for c in candidates), default=0)
    rows: list[list[tuple[float, float, float, float, bool]]] = []
    for c in candidates:
        row = [(0.0, 0.0, 0.0, 0.0, True)] * width
        before: tuple[int, Motion] | None = None
        for j, m in enumerate(c):
            if _skipped(m):
                continue
            row[j] = (0.0, 0.0, 0.0, m.pivot, True) if m.pivot else \
                (m.length, m.curvature, float(m.reverse), 0.0, True)
            # a motion shorter than MIN_STEP_M may end its run: _join then drops the
            # sample before its end, the end of the motion before
            if before is not None and m.direction == before[1].direction and \
                    m.length < 2.0 * MIN_STEP_M:
                row[before[0]] = (*row[before[0]][:4], False)
            before = (j, m)
        rows.append(row)
    table = np.array(rows, dtype=float).reshape(len(candidates), width, 5)
    length, k, rev, turn = (table[:, :, i] for i in range(4))
    end_kept = table[:, :, 4] > 0.5
    step = np.where(np.abs(k) < 1e-12, LINE_STEP_M, ARC_STEP_M)
    n = np.maximum(2, np.ceil(length / step) + 1)
    probed = (turn == 0) & (length >= 2.0 * MIN_STEP_M)
    # (with two samples the middle one is the end)
    return Shapes(length, k, rev, turn, (n // 2) * (length / (n - 1)),
                  np.concatenate((probed & (n > 2), probed & end_kept), axis=1))


def probe(starts: list[Pose], sh: Shapes) -> tuple[np.ndarray, np.ndarray]:
    """A few of the points :func:`sample` would give for each candidate from its start: the
    middle and the last sample of every motion long enough that :func:`_join` keeps all its
    samples, without sampling (numpy, all candidates at once): where the machine must fit
    for the whole candidate to fit.  (x, y), each (candidates, 2 x most motions); NaN where
    there is no such point."""
    k, length = sh.curvature, sh.length
    # the heading at each motion's start: the start's, plus the turns before (as advance())
    heading = np.cumsum(np.column_stack(([p.heading for p in starts], k * length + sh.pivot)),
                        axis=1)[:, :-1]
    travel = heading + np.pi * sh.reverse
    arc = np.abs(k) >= 1e-12
    kk = np.where(arc, k, 1.0)
    sin_t, cos_t = np.sin(travel), np.cos(travel)

    def moved(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx = np.where(arc, (np.sin(travel + k * s) - sin_t) / kk, s * cos_t)
        dy = np.where(arc, -(np.cos(travel + k * s) - cos_t) / kk, s * sin_t)
        return dx, dy

    ex, ey = moved(length)
    x0 = np.cumsum(np.column_stack(([p.x for p in starts], ex)), axis=1)
    y0 = np.cumsum(np.column_stack(([p.y for p in starts], ey)), axis=1)
    mx, my = moved(sh.half)
    x = np.concatenate((x0[:, :-1] + mx, x0[:, 1:]), axis=1)
    y = np.concatenate((y0[:, :-1] + my, y0[:, 1:]), axis=1)
    return np.where(sh.probed, x, np.nan), np.where(sh.probed, y, np.nan)


def sample(start: Pose, motions: list[Motion]) -> list[Run]:
    """Integrate ``motions`` from ``start``; consecutive motions of one direction form a Run.

    Zero-length motions are skipped.  Where an arc meets a straight the shared point keeps
    the curvature of the piece it ends (a step in curvature, as a Dubins path has).
    """
    runs: list[Run] = []
    parts: list[tuple[np.ndarray, ...]] = []
    direction = None
    p = start
    for m in motions:
        if _skipped(m):
            continue
        if direction is not None and m.direction != direction:
            runs.append(_join(direction, parts))
            parts = []
        direction = m.direction
        parts.append(_samples(p, m))
        p = advance(p, m)
    if direction is not None:
        runs.append(_join(direction, parts))
    return runs


def _join(direction: str, parts: list[tuple[np.ndarray, ...]]) -> Run:
    x, y, h, k, s = (list(col) for col in zip(*parts, strict=True))
    offset = 0.0
    for i in range(len(s)):
        s[i] = s[i] + offset
        offset = float(s[i][-1])
    if len(parts) > 1:  # drop each later part's first sample: it repeats the previous end
        for col in (x, y, h, k, s):
            col[1:] = [c[1:] for c in col[1:]]
    cols = [np.concatenate(col) for col in (x, y, h, k, s)]
    if direction != "pivot" and len(cols[4]) > 2:
        # a sample closer than MIN_STEP_M to the one before goes (before the end: its
        # neighbour): a Dubins word's vanishing arc, whose chord the mission file's rounding
        # would turn at will (on an arc the turn between chords over their mean length is
        # the curvature whatever their lengths: leaving samples out of one changes nothing)
        step = np.diff(cols[4]) >= MIN_STEP_M
        keep = np.concatenate(([True], step))
        if not step[-1]:
            keep[-2:] = (False, True)
        cols = [c[keep] for c in cols]
    return Run(direction, *cols)


def cost_s(motions: list[Motion], speed: float, reverse_speed: float, yaw_rate: float,
           change_s: float) -> float:
    """Time to drive ``motions``: each at its speed, pivots at ``yaw_rate``, plus
    ``change_s`` for every change of direction (stop, shift, start)."""
    t = 0.0
    last = None
    for m in motions:
        if m.pivot:
            t += abs(m.pivot) / yaw_rate
        elif m.length > 1e-9:
            t += m.length / (reverse_speed if m.reverse else speed)
        else:
            continue
        if last is not None and m.direction != last:
            t += change_s
        last = m.direction
    return t


def polyline_run(x: np.ndarray, y: np.ndarray) -> Run:
    """A forward run along a polyline: headings from the neighbouring chords, curvature from
    the turn between chords over their mean length (as the path file's check recomputes it)."""
    pts = shapely.segmentize(shapely.LineString(np.column_stack((x, y))), 0.5)
    c = np.asarray(pts.coords)
    d = np.diff(c, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    keep = np.concatenate(([True], seg > 1e-6))
    c = c[keep]
    d = np.diff(c, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading = np.empty(len(c))
    heading[0], heading[-1] = ang[0], ang[-1]
    heading[1:-1] = 0.5 * (ang[:-1] + ang[1:])
    k = np.zeros(len(c))
    k[1:-1] = np.diff(ang) / (0.5 * (seg[:-1] + seg[1:]))
    s = np.concatenate(([0.0], np.cumsum(seg)))
    return Run("forward", c[:, 0], c[:, 1], heading, k, s)


# --------------------------------------------------------------------------- Dubins


@dataclass(frozen=True)
class Turn:
    shape: str  # "u" (LSL/RSR/LSR/RSL), "omega" (RLR/LRL), "fishtail", "pivot", "bump"
    word: str  # e.g. "RSR"; "" for constructions
    motions: list[Motion]

    @property
    def length(self) -> float:
        return sum(m.length for m in self.motions)


def _word(t: float, p: float, q: float, word: str, r: float) -> list[Motion]:
    out = []
    for seg, u in zip(word, (t, p, q), strict=True):
        k = 0.0 if seg == "S" else (1.0 / r if seg == "L" else -1.0 / r)
        out.append(Motion(u * r, k))
    return out


def dubins(a: Pose, b: Pose, r: float) -> list[Turn]:
    """Every feasible Dubins word from ``a`` to ``b`` with radius ``r``, shortest first."""
    dx, dy = b.x - a.x, b.y - a.y
    d = math.hypot(dx, dy) / r
    th = mod2pi(math.atan2(dy, dx)) if d > 1e-12 else 0.0
    al, be = mod2pi(a.heading - th), mod2pi(b.heading - th)
    sa, sb, ca, cb = math.sin(al), math.sin(be), math.cos(al), math.cos(be)
    cab = math.cos(al - be)
    found: list[tuple[float, str, tuple[float, float, float]]] = []

    tmp = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if tmp >= 0:
        at = math.atan2(cb - ca, d + sa - sb)
        found.append((0, "LSL", (mod2pi(-al + at), math.sqrt(tmp), mod2pi(be - at))))
    tmp = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if tmp >= 0:
        at = math.atan2(ca - cb, d - sa + sb)
        found.append((0, "RSR", (mod2pi(al - at), math.sqrt(tmp), mod2pi(-be + at))))
    tmp = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if tmp >= 0:
        p = math.sqrt(tmp)
        at = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        found.append((0, "LSR", (mod2pi(-al + at), p, mod2pi(-be + at))))
    tmp = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
    if tmp >= 0:
        p = math.sqrt(tmp)
        at = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        found.append((0, "RSL", (mod2pi(al - at), p, mod2pi(be - at))))
    tmp = (6.0 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8.0
    if abs(tmp) <= 1:
        p = mod2pi(TWO_PI - math.acos(tmp))
        t = mod2pi(al - math.atan2(ca - cb, d - sa + sb) + p / 2)
        found.append((0, "RLR", (t, p, mod2pi(al - be - t + p))))
    tmp = (6.0 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8.0
    if abs(tmp) <= 1:
        p = mod2pi(TWO_PI - math.acos(tmp))
        t = mod2pi(-al - math.atan2(ca - cb, d + sa - sb) + p / 2)
        found.append((0, "LRL", (t, p, mod2pi(be - al - t + p))))
    turns = []
    for _, word, (t, p, q) in found:
        shape = "omega" if word in ("RLR", "LRL") else "u"
        turns.append(Turn(shape, word, _word(t, p, q, word, r)))
    turns.sort(key=lambda tr: tr.length)
    return turns


# --------------------------------------------------------------------------- constructions


def _in_frame(a: Pose, b: Pose) -> tuple[float, float, float]:
    """b relative to a: (forward, left, heading difference)."""
    dx, dy = b.x - a.x, b.y - a.y
    c, s = math.cos(a.heading), math.sin(a.heading)
    return dx * c + dy * s, -dx * s + dy * c, wrap(b.heading - a.heading)


def fishtail(a: Pose, b: Pose, r: float) -> Turn | None:
    """K-turn between antiparallel lanes with lateral offset below 2r (None otherwise).

    Forward quarter arc towards b's side, reverse straight by 2r - offset, forward quarter
    arc; a straight first or last takes up the lanes' ends not lining up.
    """
    fwd, left, dh = _in_frame(a, b)
    if abs(abs(dh) - math.pi) > 1e-6 or abs(left) < 1e-6:
        return None
    back = 2.0 * r - abs(left)
    if back < 0:
        return None
    k = math.copysign(1.0 / r, left)
    quarter = 0.5 * math.pi * r
    return Turn("fishtail", "", [Motion(max(fwd, 0.0)), Motion(quarter, k),
                                 Motion(back, reverse=True), Motion(quarter, k),
                                 Motion(max(-fwd, 0.0))])


def pivot_link(a: Pose, b: Pose) -> Turn:
    """Turn on the spot to face b, drive straight to it, turn on the spot to b's heading."""
    dist = math.hypot(b.x - a.x, b.y - a.y)
    if dist < 1e-9:
        return Turn("pivot", "", [Motion(0.0, pivot=wrap(b.heading - a.heading))])
    toward = math.atan2(b.y - a.y, b.x - a.x)
    return Turn("pivot", "", [Motion(0.0, pivot=wrap(toward - a.heading)), Motion(dist),
                              Motion(0.0, pivot=wrap(b.heading - toward))])


def s_curve(shift: float, r: float) -> tuple[float, float]:
    """(arc angle, forward distance) of an S-curve of two arcs of radius r moving ``shift``
    sideways (|shift| <= 2r)."""
    phi = math.acos(max(-1.0, 1.0 - abs(shift) / (2.0 * r)))
    return phi, 2.0 * r * math.sin(phi)


def bump(a: Pose, length: float, shift: float, r: float) -> Turn | None:
    """From ``a``, cover ``length`` metres along its heading while stepping ``shift`` metres
    aside (+ = left) and back: S-curve, straight, S-curve.  None when it does not fit."""
    if abs(shift) > 2.0 * r or abs(shift) < 1e-6:
        return None
    phi, run = s_curve(shift, r)
    hold = length - 2.0 * run
    if hold < 0:
        return None
    k = math.copysign(1.0 / r, shift)
    arc = phi * r
    return Turn("bump", "", [Motion(arc, k), Motion(arc, -k), Motion(hold), Motion(arc, -k),
                             Motion(arc, k)])
