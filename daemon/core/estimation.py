"""Pose estimation: an EKF over odometry, the IMU gyro and RTK-GNSS (drift, slip, gyro bias).

:class:`PoseEstimator` is an extended Kalman filter with six states (docs/control.md,
"The EKF")::

    e, n      position of the rotation centre (ENU, m)
    h         heading (rad, CCW from east)
    b_g       gyro z bias (rad/s)
    slip      track slip ratio: ground speed = odometry speed * (1 - slip)
    v_y       lateral drift (crab) velocity, body y, left positive (m/s)

It predicts at every loop tick (odometry speed = mean of the two track speeds, yaw
rate = gyro z - b_g, or the track differential over the effective gauge without an
IMU) and corrects on every GNSS epoch:

* position of the antenna (lever arm ``antenna_forward_m`` / ``antenna_left_m``),
  measurement std by fix quality; float/single fixes leave a larger uncertainty;
* latency: a fix is valid at ``t_rx - gnss.latency_s``; the innovation is formed
  against the state then (now minus the filter's own increments since, from a short
  history) and applied now (the usual delayed-measurement approximation);
* unmodelled motion: an accepted innovation beyond ``innovation_sigma`` widens the
  position variance by the innovation itself, so a push or a slide is taken at once;
* a change of the drift (a push starting or ending, a slide, a change of slope): a
  two-sided CUSUM on the normalised lateral (body y) GNSS velocity innovation
  (reference ``drift_cusum_k``, threshold ``drift_cusum_h`` sigma) adds the change it
  found, squared, to the drift's variance (adaptive process noise), so the drift state
  follows a step within an epoch or a few instead of over its 20 s correlation time;
* GNSS jumps: an innovation beyond ``safety.gnss_jump_m + jump_sigma*std`` is
  rejected and counted; after ``jump_reinit_count`` consecutive rejections the filter
  re-initialises on the fix (counted), so a real relocation wins;
* heading: dual-antenna heading (HDT/THS) when present; the course over ground above
  ``cog_min_speed_mps`` (predicted with the lever arm, the yaw rate and the drift, so
  neither a turn nor the crab angle biases it); with a single antenna the first
  heading comes from the RTK displacement over ``heading_baseline_m`` at a low turn
  rate (:meth:`PoseEstimator.correct_position`), after which the position updates
  keep it through the filter's cross-covariance;
* standstill (both tracks below ``still_speed_mps``, gyro quiet): the drift does not
  move the position; once it has lasted ``still_settle_s`` (a reversal's zero crossing
  or the last ticks of a stop, while the body may still turn, is not a standstill) a
  zero-rate update calibrates b_g and the heading is held; ``bias_calibrated`` once
  standing still for ``bias_calibration_s``.

The pose is ``valid`` once a position fix and a heading have been received.
Non-finite or unusable input is ignored and counted, never raised.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np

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
    lateral_velocity: float = 0.0  # m/s, body y (left positive): the drift state while moving
    gyro_bias: float = 0.0  # rad/s, estimated gyro z bias (subtracted from the gyro)
    slip: float = 0.0  # estimated track slip ratio
    bias_calibrated: bool = False  # stood still for estimation.bias_calibration_s


@dataclass(frozen=True, slots=True)
class EstimatorCounters:
    fixes_accepted: int = 0
    fixes_ignored: int = 0  # no position, quality 0/6/7/8, non-finite
    jumps_rejected: int = 0
    reinitialisations: int = 0
    heading_updates: int = 0
    inputs_rejected: int = 0  # non-finite odometry / IMU / heading values
    predictions_skipped: int = 0  # time step <= 0 or > max_predict_dt_s
    displacement_headings: int = 0  # single antenna: headings set from the RTK displacement
    innovations_inflated: int = 0  # fixes beyond innovation_sigma: position variance widened
    drift_changes: int = 0  # drift changes the CUSUM found: drift variance widened


class FixResult(Enum):
    INITIALISED = "initialised"
    ACCEPTED = "accepted"
    REJECTED_JUMP = "rejected_jump"
    REINITIALISED = "reinitialised"
    IGNORED = "ignored"


_PLAUSIBLE = 100.0  # m/s or rad/s: larger track speeds or gyro rates are not measurements
_PLAUSIBLE_M = 1e7  # m: no local ENU fix is farther from its origin than the Earth is wide


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _plausible(*values: float) -> bool:
    return all(abs(v) < _PLAUSIBLE for v in values)  # also False for NaN


_E, _N, _H, _BG, _SLIP, _VY = range(6)
_EYE = np.eye(6)
_DIAG = np.arange(6)


@dataclass(slots=True)
class _Anchor:
    """Single antenna without a heading: where the antenna was when the baseline began."""

    e: float
    n: float
    dr_h: float  # the dead-reckoned heading integral then
    t: float
    max_turn: float = 0.0  # largest |yaw rate| since, rad/s


@dataclass(slots=True)
class _Cusum:
    """One side of a CUSUM on normalised innovations, with the raw innovations of its run."""

    g: float = 0.0
    total: float = 0.0  # sum of the raw innovations since g last left zero
    count: int = 0

    def add(self, z: float, raw: float, k: float) -> None:
        if self.g == 0.0:
            self.total, self.count = 0.0, 0
        self.g = max(0.0, self.g + z - k)
        if self.g > 0.0:
            self.total += raw
            self.count += 1

    @property
    def change(self) -> float:
        """The mean raw innovation of the run: the size of the change found."""
        return self.total / self.count if self.count else 0.0


class PoseEstimator:
    """The EKF of the module docstring.  Feed it in time order."""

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
        c = self._cfg
        self._t: float | None = None
        self._x = np.zeros(6)
        self._P = np.diag([0.0, 0.0, math.pi ** 2, c.gyro_bias_init_std_rps ** 2,
                           c.slip_init_std ** 2, c.drift_std_mps ** 2])
        self._v = self._w = 0.0
        self._moving = False
        self._pos_ok = False
        self._hdg_ok = False
        self._consecutive_jumps = 0
        self._still_s = 0.0
        self._bias_calibrated = False
        self._anchor: _Anchor | None = None
        self._drift_up, self._drift_down = _Cusum(), _Cusum()
        # the filter's own increments (never corrected): (t, e, n, heading-integral)
        self._dr_e = self._dr_n = self._dr_h = 0.0
        self._history: deque[tuple[float, float, float, float]] = deque()
        if not hasattr(self, "_counts"):
            self._counts = dict.fromkeys(EstimatorCounters.__dataclass_fields__, 0)

    # ------------------------------------------------------------------ outputs

    @property
    def pose(self) -> Pose:
        x, P = self._x, self._P
        return Pose(
            t=self._t if self._t is not None else math.nan,
            e=float(x[_E]),
            n=float(x[_N]),
            heading=wrap_angle(float(x[_H])),
            speed=self._v,
            yaw_rate=self._w,
            std_pos_m=math.sqrt(0.5 * (P[_E, _E] + P[_N, _N])) if self._pos_ok else math.inf,
            std_heading_rad=math.sqrt(P[_H, _H]) if self._hdg_ok else math.inf,
            valid=self._pos_ok and self._hdg_ok,
            lateral_velocity=float(x[_VY]) if self._moving else 0.0,
            gyro_bias=float(x[_BG]),
            slip=float(x[_SLIP]),
            bias_calibrated=self._bias_calibrated,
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
        cfg, x = self._cfg, self._x
        v = w = 0.0
        still = True
        if track is not None:
            if _plausible(track.left_mps, track.right_mps):
                v = 0.5 * (track.left_mps + track.right_mps)
                w = (track.right_mps - track.left_mps) / self._gauge
                still = max(abs(track.left_mps), abs(track.right_mps)) < cfg.still_speed_mps
            else:
                self._counts["inputs_rejected"] += 1
        gyro: float | None = None
        if imu is not None:
            if _plausible(imu.gyro[2]):
                gyro = imu.gyro[2]
                w = gyro - float(x[_BG])
                still = still and abs(w) < cfg.still_gyro_rps
            else:
                self._counts["inputs_rejected"] += 1
        # at rest: still for still_settle_s, the heading is held (and the gyro calibrated
        # below); the ticks before it (a reversal's zero crossing, the last of a stop,
        # while the body may still turn) integrate the gyro like motion
        rest = still and self._still_s >= cfg.still_settle_s
        if rest:
            w = 0.0
        self._v, self._w = v, w
        if not _finite(t):
            self._counts["inputs_rejected"] += 1
            return self.pose
        if self._t is None:
            self._t = t
            self._history.append((t, self._dr_e, self._dr_n, self._dr_h))
            return self.pose
        dt = t - self._t
        if not 0.0 < dt <= cfg.max_predict_dt_s:
            self._counts["predictions_skipped"] += 1
            if dt > 0.0:
                self._t = t
            return self.pose
        self._moving = not still
        self._propagate(dt, v, w, gyro is not None)
        if still:
            self._still_s += dt
            if rest and gyro is not None:
                self._zero_rate_update(gyro)
                if self._still_s >= cfg.bias_calibration_s:
                    self._bias_calibrated = True
        else:
            self._still_s = 0.0
        if self._anchor is not None:
            self._anchor.max_turn = max(self._anchor.max_turn, abs(w))
        self._t = t
        hist = self._history
        hist.append((t, self._dr_e, self._dr_n, self._dr_h))
        horizon = t - cfg.history_s
        while len(hist) > 2 and hist[1][0] <= horizon:
            hist.popleft()
        return self.pose

    def _propagate(self, dt: float, v: float, w: float, gyro: bool) -> None:
        """The motion model over ``dt`` (midpoint heading) and its covariance."""
        cfg, P = self._cfg, self._P
        before = self._x.copy()
        x = self._x
        slip, vy = float(x[_SLIP]), float(x[_VY]) if self._moving else 0.0
        u = v * (1.0 - slip)
        h_mid = float(x[_H]) + 0.5 * w * dt
        c, s = math.cos(h_mid), math.sin(h_mid)
        dx = (u * c - vy * s) * dt
        dy = (u * s + vy * c) * dt
        a = math.exp(-dt / cfg.drift_tau_s) if self._moving else 1.0
        F = _EYE.copy()
        q = np.zeros(6)
        ds = abs(u) * dt
        if self._hdg_ok:
            x[_E] += dx
            x[_N] += dy
            F[_E, _H], F[_N, _H] = -dy, dx
            F[_E, _SLIP], F[_N, _SLIP] = -v * c * dt, -v * s * dt
            if self._moving:
                F[_E, _VY], F[_N, _VY] = -s * dt, c * dt
            q[_E] = q[_N] = cfg.odometry_std_per_sqrt_m ** 2 * ds
        else:
            q[_E] = q[_N] = ds * ds  # position cannot be propagated without a heading
        x[_H] = wrap_angle(float(x[_H]) + w * dt)
        if gyro:
            F[_H, _BG] = -dt
            q[_H] = cfg.gyro_std_per_sqrt_s ** 2 * dt
        else:
            q[_H] = cfg.track_yaw_std_per_sqrt_s ** 2 * dt
        q[_BG] = cfg.gyro_bias_walk_rps ** 2 * dt
        if self._moving:
            q[_SLIP] = cfg.slip_std_per_sqrt_s ** 2 * dt
            x[_VY] *= a
            F[_VY, _VY] = a
            q[_VY] = cfg.drift_std_mps ** 2 * (1.0 - a * a)
        with np.errstate(all="ignore"):  # a non-finite result is undone below
            self._P = F @ P @ F.T
            self._P[_DIAG, _DIAG] += q
        if not self._check_finite(before, P):
            return
        self._dr_e += dx
        self._dr_n += dy
        self._dr_h += w * dt

    def _zero_rate_update(self, gyro: float) -> None:
        """Standing still: the gyro reads its bias (plus noise)."""
        hrow = np.zeros(6)
        hrow[_BG] = 1.0
        self._update_scalar(gyro - float(self._x[_BG]), hrow, self._cfg.gyro_noise_rps ** 2)

    def _displacement_since(self, t_meas: float) -> tuple[float, float, float]:
        """The filter's (de, dn, dheading) from ``t_meas`` to now (history interpolated)."""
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

    # ------------------------------------------------------------------ updates

    def _update(self, innovation: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        """EKF update (Joseph form, so P stays symmetric positive semi-definite)."""
        P = self._P
        PHt = P @ H.T
        S = H @ PHt + R
        x = self._x.copy()
        with np.errstate(all="ignore"):  # a non-finite result is undone below
            try:
                K = PHt @ np.linalg.inv(S)
            except np.linalg.LinAlgError:  # singular or non-finite S: no update
                K = PHt * math.nan
            self._x += K @ innovation
            self._x[_H] = wrap_angle(float(self._x[_H]))
            IKH = _EYE - K @ H
            self._P = IKH @ P @ IKH.T + K @ R @ K.T
        self._check_finite(x, P)

    def _check_finite(self, x: np.ndarray, P: np.ndarray) -> bool:
        """A step that left the state or covariance non-finite is undone (and counted)."""
        if np.isfinite(self._x).all() and np.isfinite(self._P).all():
            return True
        self._x, self._P = x, P
        self._counts["inputs_rejected"] += 1
        return False

    def _update_scalar(self, innovation: float, hrow: np.ndarray, var: float) -> None:
        self._update(np.array([innovation]), hrow[None, :], np.array([[var]]))

    # ------------------------------------------------------------------ corrections

    def correct_position(self, fix: GnssPositionENU) -> FixResult:
        """Fuse one antenna position; returns what was done with it."""
        quality = fix.quality
        stale = fix.age_s is not None and not fix.age_s <= self._max_age
        if quality == QUALITY_RTK_FIXED and stale:
            quality = QUALITY_RTK_FLOAT  # stale corrections: a fixed solution is only float-good
        std = self._quality_std.get(quality)
        if (std is None or not _finite(fix.t_rx) or not abs(fix.e) < _PLAUSIBLE_M
                or not abs(fix.n) < _PLAUSIBLE_M):
            self._counts["fixes_ignored"] += 1
            return FixResult.IGNORED
        if fix.std_m is not None and math.isfinite(fix.std_m):
            std = max(std, fix.std_m)
        r = std * std
        de, dn, dh = self._displacement_since(fix.t_rx - self._latency)
        x = self._x
        if not self._hdg_ok:
            self._displacement_heading(fix, de, dn, dh, r)
        if not self._hdg_ok:
            # without a heading the lever arm is unknown: take the antenna, widen by its length
            x[_E], x[_N] = fix.e + de, fix.n + dn
            self._set_position_var(r + self._fwd ** 2 + self._left ** 2)
            self._pos_ok = True
            self._counts["fixes_accepted"] += 1
            return FixResult.INITIALISED
        h_meas = float(x[_H]) - dh
        off_e, off_n = self._antenna_offset(h_meas)
        if not self._pos_ok:
            self._set_position(fix.e - off_e + de, fix.n - off_n + dn, r)
            self._counts["fixes_accepted"] += 1
            return FixResult.INITIALISED
        inn = np.array([fix.e - (x[_E] - de + off_e), fix.n - (x[_N] - dn + off_n)])
        H = np.zeros((2, 6))
        H[0, _E] = H[1, _N] = 1.0
        H[0, _H], H[1, _H] = dn - off_n, -de + off_e
        R = np.eye(2) * r
        S = H @ self._P @ H.T + R
        gate = self._jump_m + self._cfg.jump_sigma * math.sqrt(0.5 * (S[0, 0] + S[1, 1]))
        if math.hypot(inn[0], inn[1]) > gate:
            self._consecutive_jumps += 1
            if self._consecutive_jumps >= self._cfg.jump_reinit_count:
                self._set_position(fix.e - off_e + de, fix.n - off_n + dn, r)
                self._counts["reinitialisations"] += 1
                return FixResult.REINITIALISED
            self._counts["jumps_rejected"] += 1
            return FixResult.REJECTED_JUMP
        self._consecutive_jumps = 0
        nis = float(inn @ np.linalg.solve(S, inn))
        if nis > self._cfg.innovation_sigma ** 2:
            # motion the model does not have (a push, a slide): let it in at once
            self._P[_E, _E] += inn[0] * inn[0]
            self._P[_N, _N] += inn[1] * inn[1]
            self._counts["innovations_inflated"] += 1
        self._update(inn, H, R)
        self._counts["fixes_accepted"] += 1
        return FixResult.ACCEPTED

    def _displacement_heading(self, fix: GnssPositionENU, de: float, dn: float, dh: float,
                              r: float) -> None:
        """Single antenna, no heading yet: the heading from the RTK displacement.

        The antenna's chord over at least ``heading_baseline_m``, driven forward at no
        more than ``heading_max_turn_dps`` and at least ``heading_min_speed_mps``, is the
        course at its middle; the heading is that course less the crab angle of the drift
        state (:meth:`_init_heading`; the course's variance: both ends' noise over the
        baseline), and the gyro carries it to now.  Otherwise the baseline starts again
        here.
        """
        cfg = self._cfg
        t_meas = fix.t_rx - self._latency
        dr_h = self._dr_h - dh
        a = self._anchor
        if a is None or a.max_turn > math.radians(cfg.heading_max_turn_dps) or self._v <= 0.0:
            self._anchor = _Anchor(fix.e, fix.n, dr_h, t_meas)
            return
        baseline = math.hypot(fix.e - a.e, fix.n - a.n)
        if baseline < cfg.heading_baseline_m:
            return
        speed = baseline / max(t_meas - a.t, 1e-9)
        if speed < cfg.heading_min_speed_mps:
            self._anchor = _Anchor(fix.e, fix.n, dr_h, t_meas)
            return
        course_mid = math.atan2(fix.n - a.n, fix.e - a.e)
        crab = math.atan2(float(self._x[_VY]), speed)
        self._init_heading(course_mid - crab + (self._dr_h - 0.5 * (a.dr_h + dr_h)),
                           2.0 * r / baseline ** 2, 1.0 / speed)
        self._pos_ok = False  # re-initialised below with the lever arm now known
        self._counts["displacement_headings"] += 1
        self._counts["heading_updates"] += 1

    def _set_position_var(self, var: float) -> None:
        P = self._P
        P[[_E, _N], :] = 0.0
        P[:, [_E, _N]] = 0.0
        P[_E, _E] = P[_N, _N] = var

    def _set_position(self, e: float, n: float, var: float) -> None:
        self._x[_E], self._x[_N] = e, n
        self._set_position_var(var)
        self._pos_ok = True
        self._consecutive_jumps = 0

    def _init_heading(self, heading: float, var: float, crab_gain: float) -> None:
        """The first heading: ``heading`` from a measurement of variance ``var`` that was a
        course, less the crab angle of the drift state; ``crab_gain`` is d(crab)/d(v_y)
        (0 for a direct heading).  The drift's variance adds to the heading's, correlated
        (the course was measured, not the heading), so that a later speed change, which
        changes the crab angle but not the heading, splits the two."""
        P = self._P
        var_vy = float(P[_VY, _VY]) if crab_gain else 0.0
        self._x[_H] = wrap_angle(heading)
        P[_H, :] = 0.0
        P[:, _H] = 0.0
        P[_H, _H] = var + crab_gain * crab_gain * var_vy
        P[_H, _VY] = P[_VY, _H] = -crab_gain * var_vy
        self._hdg_ok = True
        self._anchor = None

    def _fuse_heading(self, measured: float, predicted_offset: float, dh: float,
                      var: float, hrow: np.ndarray | None = None, crab_gain: float = 0.0
                      ) -> None:
        """Heading update: ``measured = heading_then + predicted_offset`` (``hrow``: its
        Jacobian, default d/dh = 1; ``crab_gain``: d(predicted_offset)/d(v_y), used for the
        first heading, :meth:`_init_heading`)."""
        x = self._x
        if not self._hdg_ok:
            self._init_heading(measured - predicted_offset + dh, var, crab_gain)
        else:
            if hrow is None:
                hrow = np.zeros(6)
                hrow[_H] = 1.0
            innovation = wrap_angle(measured - predicted_offset - (float(x[_H]) - dh))
            self._update_scalar(innovation, hrow, var)
        self._counts["heading_updates"] += 1

    def _drift_change(self, innovation: float, var: float) -> None:
        """The CUSUM on the lateral velocity innovation (module docstring): on a change, the
        drift's variance grows by the change squared before this epoch's update."""
        cfg = self._cfg
        z = innovation / math.sqrt(var)
        up, down = self._drift_up, self._drift_down
        up.add(z, innovation, cfg.drift_cusum_k)
        down.add(-z, innovation, cfg.drift_cusum_k)
        for side in (up, down):
            if side.g > cfg.drift_cusum_h:
                self._P[_VY, _VY] += side.change ** 2
                self._drift_up, self._drift_down = _Cusum(), _Cusum()
                self._counts["drift_changes"] += 1
                return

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
        """Fuse the GNSS velocity (course and speed over ground) while moving fast enough;
        False if not used.

        Without a heading the first course gives it (the antenna's course offset by the
        lever arm in a turn).  After that the velocity is one 2-D measurement of the
        antenna's ground velocity, ``R(h) (u - w*left, v_y + w*fwd)`` with
        ``u = v (1 - slip)``: it carries the heading, the slip and the drift.
        """
        if (not vel.valid or vel.course_deg is None or vel.speed_mps is None
                or not _finite(vel.t_rx, vel.course_deg, vel.speed_mps)):
            return False
        if not self._cfg.cog_min_speed_mps <= vel.speed_mps < _PLAUSIBLE:
            return False
        x = self._x
        # forward/backward from odometry; without odometry assume forward
        v = self._v if abs(self._v) >= 0.5 * self._cfg.cog_min_speed_mps else vel.speed_mps
        w = self._w
        vy = float(x[_VY]) if self._moving else 0.0
        # the antenna's velocity in the body frame
        along = v * (1.0 - float(x[_SLIP])) - w * self._left
        across = vy + w * self._fwd
        course = math.pi / 2.0 - math.radians(vel.course_deg)
        _, _, dh = self._displacement_since(vel.t_rx - self._latency)
        if not self._hdg_ok:
            crab_gain = along / (along * along + across * across) if self._moving else 0.0
            self._fuse_heading(course, math.atan2(across, along), dh, self._cfg.cog_std_rad ** 2,
                               crab_gain=crab_gain)
            return True
        h = float(x[_H]) - dh
        c, s = math.cos(h), math.sin(h)
        ve, vn = along * c - across * s, along * s + across * c
        inn = np.array([vel.speed_mps * math.cos(course) - ve,
                        vel.speed_mps * math.sin(course) - vn])
        H = np.zeros((2, 6))
        H[0, _H], H[1, _H] = -vn, ve
        H[0, _SLIP], H[1, _SLIP] = -v * c, -v * s
        R = np.eye(2) * self._cfg.velocity_std_mps ** 2
        if self._moving:
            H[0, _VY], H[1, _VY] = -s, c
            if self._cfg.drift_std_mps > 0.0:  # 0: the drift state is pinned
                lateral = np.array([-s, c])
                self._drift_change(float(lateral @ inn),
                                   float(lateral @ (H @ self._P @ H.T + R) @ lateral))
        self._update(inn, H, R)
        self._counts["heading_updates"] += 1
        return True
