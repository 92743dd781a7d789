"""Guidance: where the vehicle is relative to the reference path, and how fast to go.

:class:`PathTracker` matches each pose to the path with a nearest-point search
that only moves forward (monotone progress) and only within a window ahead of
the previous match, so on a U-turn whose legs run side by side it never jumps
to the other leg.  It returns a :class:`TrackingError` that every controller
consumes.

The per-tick work is scalar, so it is done on plain Python floats (numpy costs
microseconds per call on scalars); numpy is used only at construction to
precompute the curvature preview and the speed profile.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

from daemon.config import GuidanceConfig, VehicleConfig
from daemon.refpath import ReferencePath

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % _TWO_PI - math.pi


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
    xte: float  # signed cross-track error, m, positive = vehicle LEFT of the path
    heading_error: float  # vehicle heading - path heading, wrapped to [-pi, pi)
    path_heading: float  # rad
    curvature: float  # 1/m at the nearest point, positive = path turns left
    curvature_preview: float  # max |curvature| over the preview distance ahead, 1/m
    target_speed: float  # m/s from the speed profile (0 when finished)
    remaining_m: float  # path length left
    finished: bool  # end of path reached (latched)
    lookahead_forward_m: float  # pure-pursuit lookahead point in the body frame: ahead
    lookahead_left_m: float  # ... and to the left
    lookahead_m: float  # distance along the path from the nearest point to the lookahead


class PathTracker:
    """Nearest-point matching with monotone progress along one :class:`ReferencePath`.

    ``pose`` may be any object with ``e``, ``n``, ``heading`` and ``speed``
    attributes (``daemon.estimation.Pose`` or :class:`PoseInput`).
    """

    def __init__(
        self,
        path: ReferencePath,
        cfg: GuidanceConfig,
        vehicle: VehicleConfig,
        nominal_speed_mps: float,
        start_s: float = 0.0,
    ) -> None:
        self.path = path
        self._cfg = cfg
        x = np.asarray(path.x, dtype=float)
        y = np.asarray(path.y, dtype=float)
        s = np.asarray(path.s, dtype=float)
        kappa = np.asarray(path.curvature, dtype=float)
        self._x = x.tolist()
        self._y = y.tolist()
        self._s = s.tolist()
        self._heading = np.asarray(path.heading, dtype=float).tolist()
        self._kappa = kappa.tolist()
        dx = np.diff(x)
        dy = np.diff(y)
        seg_len = np.hypot(dx, dy)
        seg_len[seg_len == 0.0] = 1e-12
        self._ux = (dx / seg_len).tolist()
        self._uy = (dy / seg_len).tolist()
        self._seg_len = seg_len.tolist()
        self._n_seg = len(self._ux)
        self._length = float(s[-1])
        # Max |kappa| over [s_i, s_i + preview] for every point (precomputed: O(1) per tick).
        abs_k = np.abs(kappa)
        end = np.searchsorted(s, s + cfg.curvature_preview_m, side="right")
        preview = np.array([abs_k[i:max(j, i + 1)].max() for i, j in enumerate(end)])
        self._preview = preview.tolist()
        v = np.minimum(np.asarray(path.speed, dtype=float), min(nominal_speed_mps,
                                                                  vehicle.max_speed_mps))
        with np.errstate(divide="ignore"):
            v_curve = np.sqrt(vehicle.max_lateral_accel_mps2 / np.maximum(preview, 1e-9))
        self._speed = np.maximum(np.minimum(v, v_curve), 0.0).tolist()
        self._index = 0
        self._start_s = start_s
        self._acquired = False
        self._finished = False

    @property
    def index(self) -> int:
        return self._index

    @property
    def finished(self) -> bool:
        return self._finished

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
        hi = bisect_right(self._s, self._start_s + self._cfg.acquire_window_m)
        hi = min(max(hi, lo + 1), self._n_seg)
        best, best_d = lo, math.inf
        for i in range(lo, hi):
            d, _ = self._project(i, e, n)
            if d < best_d:
                best, best_d = i, d
        return best

    def _advance(self, e: float, n: float) -> tuple[int, float]:
        """Hill-climb forward from the last match while the distance does not grow."""
        i = self._index
        d, t = self._project(i, e, n)
        limit_s = self._s[i] + self._cfg.search_window_m
        while i + 1 < self._n_seg and self._s[i + 1] <= limit_s:
            d2, t2 = self._project(i + 1, e, n)
            if d2 > d:
                break
            i, d, t = i + 1, d2, t2
        return i, t

    def _point_at(self, s_query: float) -> tuple[float, float]:
        """Path point at arc length s_query; beyond the end: extended along the last segment."""
        last = self._n_seg - 1
        if s_query >= self._length:
            extra = s_query - self._s[last]
            return self._x[last] + extra * self._ux[last], self._y[last] + extra * self._uy[last]
        j = max(0, min(bisect_right(self._s, s_query) - 1, last))
        t = s_query - self._s[j]
        return self._x[j] + t * self._ux[j], self._y[j] + t * self._uy[j]

    def update(self, pose: PoseInput) -> TrackingError:
        e, n, heading, speed = pose.e, pose.n, pose.heading, pose.speed
        if not self._acquired:
            self._index = self._acquire(e, n)
            self._acquired = True
        i, t = self._advance(e, n)
        self._index = i
        seg = self._seg_len[i]
        frac = t / seg
        ux, uy = self._ux[i], self._uy[i]
        rx, ry = e - self._x[i], n - self._y[i]
        xte = -rx * uy + ry * ux
        along = rx * ux + ry * uy  # unclamped: beyond the last point when > seg on the last seg
        h0 = self._heading[i]
        path_heading = wrap_angle(h0 + frac * wrap_angle(self._heading[i + 1] - h0))
        kappa = self._kappa[i] + frac * (self._kappa[i + 1] - self._kappa[i])
        s = self._s[i] + t
        remaining = max(self._length - s, 0.0)
        last = i == self._n_seg - 1
        cfg = self._cfg
        if not self._finished and (
            (last and along >= seg)
            or (remaining <= cfg.goal_tolerance_m and abs(speed) <= cfg.stopped_speed_mps)
        ):
            self._finished = True
        preview = max(self._preview[i], self._preview[i + 1])
        v = min(self._speed[i], self._speed[i + 1])
        v_approach = max(math.sqrt(2.0 * cfg.approach_decel_mps2 * remaining),
                         cfg.approach_min_speed_mps)
        target = 0.0 if self._finished else min(v, v_approach)
        ld = min(max(cfg.lookahead_time_s * abs(speed), cfg.lookahead_min_m),
                 cfg.lookahead_max_m)
        lx, ly = self._point_at(s + ld)
        dx, dy = lx - e, ly - n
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
        )
