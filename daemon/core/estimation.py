"""Pose estimation: track odometry + IMU yaw rate between fixes, RTK-GNSS corrections.

:class:`PoseEstimator` dead-reckons at every loop tick (odometry speed = mean of
the two track speeds, yaw rate from the IMU gyro z, or the track differential
over the effective gauge when there is no IMU) and corrects on every GNSS
epoch:

* position: a Kalman filter with an isotropic position variance ``P`` (one
  scalar: the odometry and fix errors are modelled as isotropic, which makes
  the 2x2 filter diagonal and identical per axis; the heading uncertainty adds
  to ``P`` as ``(distance * std_heading)^2``).  Measurement noise by fix
  quality, so float/single fixes leave a larger uncertainty;
* lever arm: the antenna sits ``antenna_forward_m`` ahead of and
  ``antenna_left_m`` left of the rotation centre; the estimate is the centre;
* latency: a fix is valid at ``t_rx - gnss.latency_s``.  The innovation is
  formed against the state at that time (now minus the odometry displacement
  since then, from a short history) and applied to the current state.  For a
  position-only correction this equals correcting the past state and
  re-propagating, without re-running the history;
* GNSS jumps: an innovation beyond ``safety.gnss_jump_m + jump_sigma*sqrt(P+R)``
  is rejected and counted; after ``jump_reinit_count`` consecutive rejections
  the filter re-initialises on the fix (counted), so a real relocation wins;
* heading: a scalar Kalman filter, predicted with the yaw rate, corrected by
  dual-antenna heading (HDT) when present and by the course over ground while
  moving above ``cog_min_speed_mps`` (the antenna's course is predicted with
  its lever arm and the yaw rate, so turning does not bias it).

The pose is ``valid`` once a position fix and a heading have been received.
Non-finite or unusable input is ignored and counted, never raised.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

from daemon.config import Config, EstimationConfig, GnssConfig
from daemon.core.control.mixing import effective_gauge_m
from daemon.core.guidance import wrap_angle
from drivers.values import GnssHeading, GnssVelocity, ImuSample, TrackFeedback

QUALITY_RTK_FIXED = 4
QUALITY_RTK_FLOAT = 5
QUALITY_DGPS = 2
QUALITY_SINGLE = 1
QUALITY_PPS = 3


@dataclass(frozen=True, slots=True)
class GnssPositionENU:
    """One GGA epoch converted to local ENU by the caller (antenna position)."""

    t_rx: float  # monotonic receive time, s
    e: float  # east, m
    n: float  # north, m
    quality: int  # GGA fix quality (4 RTK fixed, 5 float, 2 DGPS, 1 single)
    age_s: float | None = None  # age of differential corrections
    std_m: float | None = None  # horizontal std from GST, if any (never lowers the default)


@dataclass(frozen=True, slots=True)
class Pose:
    """Estimated pose of the rotation centre (ENU metres, heading CCW from east)."""

    t: float
    e: float
    n: float
    heading: float  # rad, wrapped to [-pi, pi)
    speed: float  # m/s, odometry, positive forward
    yaw_rate: float  # rad/s, CCW positive
    std_pos_m: float
    std_heading_rad: float
    valid: bool  # a position fix and a heading have been received


@dataclass(frozen=True, slots=True)
class EstimatorCounters:
    fixes_accepted: int = 0
    fixes_ignored: int = 0  # no position, quality 0/6/7/8, non-finite
    jumps_rejected: int = 0
    reinitialisations: int = 0
    heading_updates: int = 0
    inputs_rejected: int = 0  # non-finite odometry / IMU / heading values
    predictions_skipped: int = 0  # time step <= 0 or > max_predict_dt_s


class FixResult(Enum):
    INITIALISED = "initialised"
    ACCEPTED = "accepted"
    REJECTED_JUMP = "rejected_jump"
    REINITIALISED = "reinitialised"
    IGNORED = "ignored"


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class PoseEstimator:
    """Dead reckoning between fixes + Kalman corrections.  Feed it in time order."""

    def __init__(self, cfg: EstimationConfig, gnss: GnssConfig, jump_m: float,
                 gauge_m: float, max_correction_age_s: float = math.inf) -> None:
        self._cfg = cfg
        self._max_age = max_correction_age_s
        self._fwd = gnss.antenna_forward_m
        self._left = gnss.antenna_left_m
        self._latency = gnss.latency_s
        self._jump_m = jump_m
        self._gauge = gauge_m
        self._quality_std = {
            QUALITY_RTK_FIXED: cfg.std_rtk_fixed_m,
            QUALITY_RTK_FLOAT: cfg.std_rtk_float_m,
            QUALITY_DGPS: cfg.std_dgps_m,
            QUALITY_SINGLE: cfg.std_single_m,
            QUALITY_PPS: cfg.std_single_m,
        }
        self.reset()

    @classmethod
    def from_config(cls, cfg: Config) -> PoseEstimator:
        return cls(cfg.estimation, cfg.gnss, cfg.safety.gnss_jump_m,
                   effective_gauge_m(cfg.vehicle, cfg.control), cfg.rtk.max_correction_age_s)

    def reset(self) -> None:
        """Back to uninitialised (counters are kept)."""
        self._t: float | None = None
        self._e = self._n = self._h = 0.0
        self._v = self._w = 0.0
        self._P = 0.0  # position variance, m^2 (isotropic)
        self._H = math.pi ** 2  # heading variance, rad^2
        self._pos_ok = False
        self._hdg_ok = False
        self._consecutive_jumps = 0
        # dead-reckoned increments only (never corrected): (t, e, n, heading-integral)
        self._dr_e = self._dr_n = self._dr_h = 0.0
        self._history: deque[tuple[float, float, float, float]] = deque()
        if not hasattr(self, "_counts"):
            self._counts = dict.fromkeys(EstimatorCounters.__dataclass_fields__, 0)

    # ------------------------------------------------------------------ outputs

    @property
    def pose(self) -> Pose:
        return Pose(
            t=self._t if self._t is not None else math.nan,
            e=self._e,
            n=self._n,
            heading=wrap_angle(self._h),
            speed=self._v,
            yaw_rate=self._w,
            std_pos_m=math.sqrt(self._P) if self._pos_ok else math.inf,
            std_heading_rad=math.sqrt(self._H) if self._hdg_ok else math.inf,
            valid=self._pos_ok and self._hdg_ok,
        )

    @property
    def jump_streak(self) -> int:
        """Consecutive GNSS fixes rejected as jumps (0 after an accepted fix)."""
        return self._consecutive_jumps

    @property
    def counters(self) -> EstimatorCounters:
        return EstimatorCounters(**self._counts)

    # ------------------------------------------------------------------ prediction

    def predict(self, t: float, track: TrackFeedback | None, imu: ImuSample | None) -> Pose:
        """Propagate to time ``t`` with the latest track feedback and IMU sample.

        ``None`` means the source is unavailable: no track feedback counts as
        standing still, no IMU falls back to the track differential.
        """
        v = w = 0.0
        if track is not None:
            if _finite(track.left_mps, track.right_mps):
                v = 0.5 * (track.left_mps + track.right_mps)
                w = (track.right_mps - track.left_mps) / self._gauge
            else:
                self._counts["inputs_rejected"] += 1
        q_heading = self._cfg.track_yaw_std_per_sqrt_s
        if imu is not None:
            if _finite(imu.gyro[2]):
                w = imu.gyro[2]
                q_heading = self._cfg.gyro_std_per_sqrt_s
            else:
                self._counts["inputs_rejected"] += 1
        self._v, self._w = v, w
        if not _finite(t):
            self._counts["inputs_rejected"] += 1
            return self.pose
        if self._t is None:
            self._t = t
            self._history.append((t, self._dr_e, self._dr_n, self._dr_h))
            return self.pose
        dt = t - self._t
        if not 0.0 < dt <= self._cfg.max_predict_dt_s:
            self._counts["predictions_skipped"] += 1
            if dt > 0.0:
                self._t = t
            return self.pose
        ds = v * dt
        h_mid = self._h + 0.5 * w * dt
        dx = ds * math.cos(h_mid)
        dy = ds * math.sin(h_mid)
        if self._hdg_ok:
            self._e += dx
            self._n += dy
            self._P += self._cfg.odometry_std_per_sqrt_m ** 2 * abs(ds) + ds * ds * self._H
        else:
            self._P += ds * ds  # position cannot be propagated without a heading
        self._h = wrap_angle(self._h + w * dt)
        self._H += q_heading * q_heading * dt
        self._dr_e += dx
        self._dr_n += dy
        self._dr_h += w * dt
        self._t = t
        hist = self._history
        hist.append((t, self._dr_e, self._dr_n, self._dr_h))
        horizon = t - self._cfg.history_s
        while len(hist) > 2 and hist[1][0] <= horizon:
            hist.popleft()
        return self.pose

    def _displacement_since(self, t_meas: float) -> tuple[float, float, float]:
        """Dead-reckoned (de, dn, dheading) from ``t_meas`` to now (history interpolated)."""
        hist = self._history
        if not hist or t_meas >= hist[-1][0]:
            return 0.0, 0.0, 0.0
        now = hist[-1]
        i = len(hist) - 1
        while i > 0 and hist[i - 1][0] > t_meas:
            i -= 1
        if i == 0:
            past = hist[0]  # older than the history: the oldest entry is the best we have
        else:
            a, b = hist[i - 1], hist[i]
            f = (t_meas - a[0]) / (b[0] - a[0])
            past = (t_meas, a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]),
                    a[3] + f * (b[3] - a[3]))
        return now[1] - past[1], now[2] - past[2], now[3] - past[3]

    def _antenna_offset(self, heading: float) -> tuple[float, float]:
        c, s = math.cos(heading), math.sin(heading)
        return self._fwd * c - self._left * s, self._fwd * s + self._left * c

    # ------------------------------------------------------------------ corrections

    def correct_position(self, fix: GnssPositionENU) -> FixResult:
        """Fuse one antenna position; returns what was done with it."""
        quality = fix.quality
        stale = fix.age_s is not None and not fix.age_s <= self._max_age
        if quality == QUALITY_RTK_FIXED and stale:
            quality = QUALITY_RTK_FLOAT  # stale corrections: a fixed solution is only float-good
        std = self._quality_std.get(quality)
        if std is None or not _finite(fix.t_rx, fix.e, fix.n):
            self._counts["fixes_ignored"] += 1
            return FixResult.IGNORED
        if fix.std_m is not None and math.isfinite(fix.std_m):
            std = max(std, fix.std_m)
        r = std * std
        de, dn, dh = self._displacement_since(fix.t_rx - self._latency)
        h_meas = self._h - dh
        if not self._hdg_ok:
            # without a heading the lever arm is unknown: take the antenna, widen by its length
            self._e, self._n = fix.e + de, fix.n + dn
            self._P = r + self._fwd ** 2 + self._left ** 2
            self._pos_ok = True
            self._counts["fixes_accepted"] += 1
            return FixResult.INITIALISED
        off_e, off_n = self._antenna_offset(h_meas)
        if not self._pos_ok:
            self._set_position(fix.e - off_e + de, fix.n - off_n + dn, r)
            self._counts["fixes_accepted"] += 1
            return FixResult.INITIALISED
        inn_e = fix.e - (self._e - de + off_e)
        inn_n = fix.n - (self._n - dn + off_n)
        gate = self._jump_m + self._cfg.jump_sigma * math.sqrt(self._P + r)
        if math.hypot(inn_e, inn_n) > gate:
            self._consecutive_jumps += 1
            if self._consecutive_jumps >= self._cfg.jump_reinit_count:
                self._set_position(fix.e - off_e + de, fix.n - off_n + dn, r)
                self._counts["reinitialisations"] += 1
                return FixResult.REINITIALISED
            self._counts["jumps_rejected"] += 1
            return FixResult.REJECTED_JUMP
        self._consecutive_jumps = 0
        k = self._P / (self._P + r)
        self._e += k * inn_e
        self._n += k * inn_n
        self._P *= 1.0 - k
        self._counts["fixes_accepted"] += 1
        return FixResult.ACCEPTED

    def _set_position(self, e: float, n: float, var: float) -> None:
        self._e, self._n, self._P = e, n, var
        self._pos_ok = True
        self._consecutive_jumps = 0

    def _fuse_heading(self, measured: float, predicted_offset: float, dh: float,
                      var: float) -> None:
        """Heading KF update: ``measured = heading_then + predicted_offset``."""
        if not self._hdg_ok:
            self._h = wrap_angle(measured - predicted_offset + dh)
            self._H = var
            self._hdg_ok = True
        else:
            innovation = wrap_angle(measured - predicted_offset - (self._h - dh))
            k = self._H / (self._H + var)
            self._h = wrap_angle(self._h + k * innovation)
            self._H *= 1.0 - k
        self._counts["heading_updates"] += 1

    def correct_heading(self, hdg: GnssHeading) -> bool:
        """Fuse a dual-antenna heading (HDT/THS); False if unusable."""
        if not hdg.valid or not _finite(hdg.t_rx, hdg.heading_deg):
            self._counts["inputs_rejected"] += 1
            return False
        measured = math.pi / 2.0 - math.radians(hdg.heading_deg - self._cfg.hdt_offset_deg)
        _, _, dh = self._displacement_since(hdg.t_rx - self._latency)
        self._fuse_heading(measured, 0.0, dh, self._cfg.hdt_std_rad ** 2)
        return True

    def correct_course(self, vel: GnssVelocity) -> bool:
        """Fuse course over ground while moving fast enough; False if not used."""
        if (not vel.valid or vel.course_deg is None or vel.speed_mps is None
                or not _finite(vel.t_rx, vel.course_deg, vel.speed_mps)):
            return False
        if vel.speed_mps < self._cfg.cog_min_speed_mps:
            return False
        # forward/backward from odometry; without odometry assume forward
        v = self._v if abs(self._v) >= 0.5 * self._cfg.cog_min_speed_mps else vel.speed_mps
        w = self._w
        # course of the antenna relative to the body: its velocity is (v - w*left, w*fwd)
        offset = math.atan2(w * self._fwd, v - w * self._left)
        measured = math.pi / 2.0 - math.radians(vel.course_deg)
        _, _, dh = self._displacement_since(vel.t_rx - self._latency)
        self._fuse_heading(measured, offset, dh, self._cfg.cog_std_rad ** 2)
        return True
