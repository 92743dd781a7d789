"""Guidance: where the vehicle is relative to the reference path, and how fast to go.

:class:`PathTracker` matches each pose to the path with a nearest-point search
that only moves forward (monotone progress) and only within a window ahead of
the previous match, so on a U-turn whose legs run side by side it never jumps
to the other leg.  It returns a :class:`TrackingError` that every controller
consumes.

Everything that depends only on the path and the configuration (segment
directions, the curvature preview, the speed profile) is computed once by
:func:`daemon.paths.model.prepare_path` into a
:class:`~daemon.paths.model.PreparedPath`, vectorised (O(N log N)), so a
validator can do it before the path reaches the loop; binding a tracker to a
prepared path is O(1).  The per-tick work is scalar, so it reads the tables
through memoryviews (Python floats; numpy costs microseconds per call on
scalars) and is bounded by the search window in metres, which the validated
minimum point spacing turns into a bound in points.

A mission (a path with segments, :class:`daemon.paths.model.PathSegment`) is followed
segment by segment: the search never runs past the next **stop** (where the direction of
travel changes, or a pivot) until the machine has stopped there; a reversing segment is
tracked with the machine's heading turned by pi (the machine backs along it as a machine
facing the other way would drive it forward: the controllers' law is the same, the loop
negates the speed), and at a pivot the tracker reports the heading still to turn
(:attr:`TrackingError.pivot_rad`) until it is turned.  Each match says whether the deck may
run there.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from daemon.config import GuidanceConfig, VehicleConfig
from daemon.paths.model import PreparedPath, ReferencePath, prepare_path

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % _TWO_PI - math.pi


class TrackedPose(Protocol):
    """What :meth:`PathTracker.update` reads of a pose (``daemon.core.estimation.Pose``,
    :class:`PoseInput`)."""

    @property
    def e(self) -> float: ...
    @property
    def n(self) -> float: ...
    @property
    def heading(self) -> float: ...
    @property
    def speed(self) -> float: ...


@dataclass(frozen=True, slots=True)
class PoseInput:
    """The minimum a tracker needs: position (ENU m), heading (rad, CCW from east), speed."""

    e: float
    n: float
    heading: float
    speed: float


@dataclass(frozen=True, slots=True)
class TrackingError:
    """The vehicle relative to the path at its nearest point (ENU, radians, metres)."""

    index: int  # segment index of the nearest point (path point index <= match)
    s: float  # arc length of the nearest point, m
    progress: float  # s / path length, 0..1
    xte: float  # signed distance to the path polyline (ends included), m, positive = LEFT
    heading_error: float  # vehicle heading - path heading, wrapped to [-pi, pi)
    path_heading: float  # rad
    curvature: float  # 1/m at the nearest point, positive = path turns left
    curvature_preview: float  # max |curvature| over the preview distance ahead, 1/m
    target_speed: float  # m/s from the speed profile (0 when finished)
    remaining_m: float  # distance left to the next stop (a cusp, a pivot, the path's end)
    finished: bool  # end of path reached (latched)
    lookahead_forward_m: float  # pure-pursuit lookahead point in the body frame: ahead
    lookahead_left_m: float  # ... and to the left
    lookahead_m: float  # distance along the path from the nearest point to the lookahead
    reverse: bool = False  # the segment is driven in reverse (heading_error, lookahead: of
    # the machine turned by pi; the speed to command is -v)
    deck: bool = True  # the segment mows (a version-1 path: everywhere)
    pivot_rad: float | None = None  # pivoting: the heading still to turn (+ = left), rad
    pivot_rate_rps: float = 0.0  # ... at up to this yaw rate
    pivot_along_m: float = 0.0  # pivoting: the pose from the pivot point along the heading
    # the body has on the next leg (against the travel where that leg is driven in reverse)
    pivot_left_m: float = 0.0  # ... and to the left of it


PIVOT_DONE_RAD = 0.03  # a pivot is turned when this close to its heading change
PIVOT_GAIN = 4.0  # 1/s: the end of a pivot slows at this rate (2/s was a long, drifting tail)


def pivot_yaw_rate(remaining_rad: float, limit_rps: float) -> float:
    """The yaw rate that turns a pivot's remaining heading: proportional near the end
    (:data:`PIVOT_GAIN`), at least 0.1 rad/s, at most ``limit_rps``."""
    rate = min(limit_rps, max(PIVOT_GAIN * abs(remaining_rad), 0.1))
    return rate if remaining_rad >= 0.0 else -rate


PIVOT_HOLD_MAX_MPS = 0.25  # the point hold's forward/back speed at most
PIVOT_HOLD_STEPS = 12  # the rest of a pivot, predicted in this many steps of heading
PIVOT_HOLD_END_S = 1.0  # s: the offset left at the pivot's end weighs as this long a hold


def pivot_speed(err: TrackingError, lateral_mps: float,
                max_mps: float = PIVOT_HOLD_MAX_MPS) -> float:
    """The forward speed (+ ahead, m/s) that holds a pivoting machine at its pivot point,
    within ``max_mps`` (the loop's speed limit: a creep on a float fix) and
    :data:`PIVOT_HOLD_MAX_MPS`.

    A tracked machine moves along its body axis only; a drift across the body
    (``lateral_mps``, the estimator's drift state: a slope's slide, the ICR's offset) moves
    it sideways during the turn, and no speed along the body cancels that at the instant.
    But the body turns, so over the rest of the pivot its axis sweeps the directions the
    offset can be taken back in.  The rest of the turn is predicted in
    :data:`PIVOT_HOLD_STEPS` steps of heading at the rate :func:`pivot_yaw_rate` commands,
    the drift carried on; the speed plan is ``v(t) = f(t) . lam`` (``f`` the body axis; for
    ``lam`` in the plane, every correction the rest of the turn can make), and ``lam``
    minimises the squared offset from the point integrated over the rest of the turn plus
    the one left at its end (weighted as :data:`PIVOT_HOLD_END_S`): a 2 x 2 least-squares
    problem, solved again every tick; its first value is the command.  Early in a turn
    this moves the machine across the next leg's line while the body lies across it,
    ahead of the drift of the turn's end (the body then lies along the leg, and only the
    offset along it can still change).  A hold of the point along the body axis alone,
    ``v = -k r.f``, settles on an offset of ``v_y / omega sqrt(1 + k^2 / omega^2)`` from the
    point: more than no hold."""
    t0 = err.pivot_rad
    if t0 is None:
        return 0.0
    step = (t0 - math.copysign(PIVOT_DONE_RAD, t0)) / PIVOT_HOLD_STEPS
    # in the next leg's frame (along, left): the body axis f at heading -t from it, the
    # travel G lam of the plan so far (G = sum f f^T dt), the offset r with the drift to come
    g11 = g12 = g22 = 0.0
    ra, rl = err.pivot_along_m, err.pivot_left_m
    h11 = h12 = h22 = 1e-6  # (a ridge that keeps H invertible)
    b1 = b2 = 0.0
    for j in range(PIVOT_HOLD_STEPS):
        t = t0 - (j + 0.5) * step
        dt = abs(step) / abs(pivot_yaw_rate(t, err.pivot_rate_rps))
        c, s = math.cos(t), -math.sin(t)
        g11, g12, g22 = g11 + c * c * dt, g12 + c * s * dt, g22 + s * s * dt
        ra, rl = ra - lateral_mps * s * dt, rl + lateral_mps * c * dt
        w = dt + (PIVOT_HOLD_END_S if j == PIVOT_HOLD_STEPS - 1 else 0.0)
        # the cost's w |r + G lam|^2: its normal equations H lam = -b (G symmetric)
        h11 += w * (g11 * g11 + g12 * g12)
        h12 += w * (g11 * g12 + g12 * g22)
        h22 += w * (g12 * g12 + g22 * g22)
        b1 += w * (g11 * ra + g12 * rl)
        b2 += w * (g12 * ra + g22 * rl)
    det = h11 * h22 - h12 * h12
    lam_a = -(h22 * b1 - h12 * b2) / det
    lam_l = -(h11 * b2 - h12 * b1) / det
    v = math.cos(t0) * lam_a - math.sin(t0) * lam_l
    if not math.isfinite(v):  # (min() would pass a NaN on as the full speed)
        return 0.0
    cap = min(PIVOT_HOLD_MAX_MPS, max_mps)
    return max(-cap, min(cap, v))


class PathTracker:
    """Nearest-point matching with monotone progress along one :class:`ReferencePath`.

    ``pose`` may be any :class:`TrackedPose` (``daemon.core.estimation.Pose`` or
    :class:`PoseInput`).  A plain path is
    prepared here; :meth:`for_prepared` binds an already prepared one in O(1).
    ``examined`` counts the segments the last :meth:`update` projected onto.
    """

    def __init__(
        self,
        path: ReferencePath,
        cfg: GuidanceConfig,
        vehicle: VehicleConfig,
        nominal_speed_mps: float,
        start_s: float = 0.0,
    ) -> None:
        self._bind(prepare_path(path, cfg, vehicle, nominal_speed_mps), start_s)

    @classmethod
    def for_prepared(cls, path: PreparedPath, start_s: float = 0.0) -> PathTracker:
        """A tracker on ``path`` with the configuration it was prepared for (O(1))."""
        tracker = cls.__new__(cls)
        tracker._bind(path, start_s)
        return tracker

    def _bind(self, path: PreparedPath, start_s: float) -> None:
        self.path = path
        self._cfg = path.guidance
        self._xa, self._ya = path.x, path.y  # numpy: the vectorised first match
        self._x = path.x.data  # memoryviews: an index reads a Python float
        self._y = path.y.data
        self._s = path.s.data
        self._heading = path.heading.data
        self._kappa = path.curvature.data
        self._ux = path.ux.data
        self._uy = path.uy.data
        self._seg_len = path.seg_len.data
        self._preview = path.preview.data
        self._speed = path.speed_profile.data
        self._segment_of = path.segment_of.data
        self._stretch_end = path.stretch_end.data
        self._stop_s = path.stop_s.data
        self._segments = path.segments
        self._pivot: tuple[float, float] | None = None  # (turn left, yaw rate) at a stop
        self._pivot_heading = 0.0
        self._pivot_at = (math.nan, math.nan, math.nan)  # the last pivot's point: x, y, s
        self._pivot_dir = (1.0, 0.0)  # ... and the body's heading on the leg after it
        self._n_seg = len(path.ux)
        self._length = float(path.s[-1])
        self._index = 0
        self._start_s = start_s
        self._acquired = False
        self._finished = False
        self.examined = 0

    @property
    def index(self) -> int:
        return self._index

    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def pivot_point(self) -> tuple[float, float, float] | None:
        """Where (x, y, and s along the path) the machine turns on the spot while a pivot is
        under way (else None)."""
        return None if self._pivot is None else self._pivot_at

    def _project(self, i: int, e: float, n: float) -> tuple[float, float]:
        """(squared distance, clamped segment parameter in [0, len]) of point to segment i."""
        rx = e - self._x[i]
        ry = n - self._y[i]
        t = rx * self._ux[i] + ry * self._uy[i]
        if t < 0.0:
            t = 0.0
        elif t > self._seg_len[i]:
            t = self._seg_len[i]
        qx = rx - t * self._ux[i]
        qy = ry - t * self._uy[i]
        return qx * qx + qy * qy, t

    def _acquire(self, e: float, n: float) -> int:
        """First match: global nearest segment within the acquire window from start_s."""
        lo = max(0, min(bisect_right(self._s, self._start_s) - 1, self._n_seg - 1))
        hi = bisect_right(self._s, self._start_s + self._cfg.acquire_window_m, lo)
        hi = min(max(hi, lo + 1), self._n_seg, self._stretch_end[lo] + 1)  # not past a stop
        p = self.path
        ux, uy, seg = p.ux[lo:hi], p.uy[lo:hi], p.seg_len[lo:hi]
        rx = e - self._xa[lo:hi]
        ry = n - self._ya[lo:hi]
        t = np.clip(rx * ux + ry * uy, 0.0, seg)
        d = (rx - t * ux) ** 2 + (ry - t * uy) ** 2
        self.examined += hi - lo
        return lo + int(np.argmin(d))

    def _advance(self, e: float, n: float) -> tuple[int, float]:
        """Hill-climb forward from the last match while the distance does not grow."""
        i = self._index
        d, t = self._project(i, e, n)
        limit_s = self._s[i] + self._cfg.search_window_m
        last = self._stretch_end[i]  # never past the next stop
        examined = 1
        while i + 1 <= last and self._s[i + 1] <= limit_s:
            d2, t2 = self._project(i + 1, e, n)
            examined += 1
            if d2 > d:
                break
            i, d, t = i + 1, d2, t2
        self.examined += examined
        return i, t

    def _point_at(self, s_query: float, lo: int) -> tuple[float, float]:
        """Path point at arc length s_query (>= s at segment lo); beyond the next stop (the
        end, a cusp, a pivot): the stretch's last chord extended (never a point of the leg
        after a cusp, which may lie behind the machine)."""
        last = self._stretch_end[lo]
        if s_query >= self._stop_s[lo]:
            extra = s_query - self._s[last]
            return self._x[last] + extra * self._ux[last], self._y[last] + extra * self._uy[last]
        j = max(0, min(bisect_right(self._s, s_query, lo) - 1, last))
        t = s_query - self._s[j]
        return self._x[j] + t * self._ux[j], self._y[j] + t * self._uy[j]

    def _stopped_at_stop(self, i: int, t: float, along: float, speed: float) -> bool:
        """On the last chord before a stop, at it (reached or passed, or within the goal
        tolerance with the machine stopped)."""
        if i != self._stretch_end[i]:
            return False
        cfg = self._cfg
        return along >= self._seg_len[i] or (
            self._stop_s[i] - (self._s[i] + t) <= cfg.goal_tolerance_m
            and abs(speed) <= cfg.stopped_speed_mps)

    def _past_stop(self, i: int, heading: float) -> None:
        """Stopped at the stop that ends chord ``i``'s stretch: on to the next one, through
        the pivots at that point (their turns summed; the slowest rate)."""
        point = i + 1
        turn, rate = 0.0, math.inf
        segments, k = self._segments, self._segment_of[i] + 1
        while k < len(segments) and segments[k].direction == "pivot" \
                and segments[k].start == point:  # O(pivots here), never a copy of the list
            turn, rate = turn + segments[k].turn_rad, min(rate, segments[k].yaw_rate_rps)
            k += 1
        if turn != 0.0:
            self._pivot, self._pivot_heading = (turn, rate), heading
            self._pivot_at = (self._x[point], self._y[point], self._s[point])
            # the body's heading after the turn: the leg's direction, or against it where
            # the leg is driven in reverse
            back = k < len(segments) and segments[k].direction == "reverse"
            ux, uy = self._ux[point], self._uy[point]
            self._pivot_dir = (-ux, -uy) if back else (ux, uy)
        self._index = point

    def update(self, pose: TrackedPose) -> TrackingError:
        e, n, heading, speed = pose.e, pose.n, pose.heading, pose.speed
        self.examined = 0
        if not self._acquired:
            self._index = self._acquire(e, n)
            self._acquired = True
        if self._pivot is not None:
            turn, rate = self._pivot
            turn -= wrap_angle(heading - self._pivot_heading)
            self._pivot, self._pivot_heading = (turn, rate), heading
            if abs(turn) <= PIVOT_DONE_RAD:
                self._pivot = None
        i, t = self._advance(e, n)
        self._index = i
        seg = self._seg_len[i]
        frac = t / seg
        ux, uy = self._ux[i], self._uy[i]
        rx, ry = e - self._x[i], n - self._y[i]
        xte = -rx * uy + ry * ux  # lateral offset from the segment's line
        along = rx * ux + ry * uy  # unclamped: beyond the last point when > seg on the last seg
        if not 0.0 < t < seg:
            # The nearest point is a vertex (an end, or the outside of a corner): the
            # distance to it, signed by the side of the segment's line.
            dist = math.hypot(rx - t * ux, ry - t * uy)
            xte = dist if xte >= 0.0 else -dist
        h0 = self._heading[i]
        path_heading: float
        kappa: float
        if i == self._stretch_end[i] and i < self._n_seg - 1:
            # before a cusp or pivot: the stop point's heading and curvature are the next
            # leg's (a cusp's differs by pi): not interpolated towards
            path_heading, kappa = h0, self._kappa[i]
        else:
            path_heading = wrap_angle(h0 + frac * wrap_angle(self._heading[i + 1] - h0))
            kappa = self._kappa[i] + frac * (self._kappa[i + 1] - self._kappa[i])
        s = self._s[i] + t
        remaining = max(self._stop_s[i] - s, 0.0)  # to the next stop
        cfg = self._cfg
        if (self._pivot is None and not self._finished
                and self._stopped_at_stop(i, t, along, speed)):
            if i == self._n_seg - 1:
                self._finished = True
            else:
                self._past_stop(i, heading)
        preview = max(self._preview[i], self._preview[i + 1])
        v = min(self._speed[i], self._speed[i + 1])
        v_approach = max(math.sqrt(2.0 * cfg.approach_decel_mps2 * remaining),
                         cfg.approach_min_speed_mps)
        pivot = self._pivot
        along_p = left_p = 0.0
        if pivot is not None:
            px, py = e - self._pivot_at[0], n - self._pivot_at[1]
            qx, qy = self._pivot_dir
            along_p, left_p = px * qx + py * qy, -px * qy + py * qx
        target = 0.0 if self._finished or pivot is not None else min(v, v_approach)
        ld = min(max(cfg.lookahead_time_s * abs(speed), cfg.lookahead_min_m),
                 cfg.lookahead_max_m)
        lx, ly = self._point_at(s + ld, i)
        dx, dy = lx - e, ly - n
        g = self._segments[self._segment_of[i]] if self._segments else None
        reverse = g is not None and g.direction == "reverse"
        if reverse:
            heading += math.pi
        ch, sh = math.cos(heading), math.sin(heading)
        return TrackingError(
            index=i,
            s=s,
            progress=min(s / self._length, 1.0),
            xte=xte,
            heading_error=wrap_angle(heading - path_heading),
            path_heading=path_heading,
            curvature=kappa,
            curvature_preview=preview,
            target_speed=target,
            remaining_m=remaining,
            finished=self._finished,
            lookahead_forward_m=dx * ch + dy * sh,
            lookahead_left_m=-dx * sh + dy * ch,
            lookahead_m=ld,
            reverse=reverse,
            deck=pivot is None and (g is None or g.deck),
            pivot_rad=None if pivot is None else pivot[0],
            pivot_rate_rps=0.0 if pivot is None else pivot[1],
            pivot_along_m=along_p,
            pivot_left_m=left_p,
        )
