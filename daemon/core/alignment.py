"""The alignment creep: how a single-antenna machine finds its heading before it engages.

One RTK antenna gives no heading at standstill.  ``align`` (``mowerctl start --align``)
makes the machine creep ``alignment.distance_m`` in all at ``alignment.speed_mps`` along
the line it stands on: ``alignment.reverse_m`` ahead, as far back, the rest ahead again;
stop, and take the heading the estimator found (``daemon.core.estimation``): first from
the RTK displacement of the first leg, then split from the crab angle at each reversal.
One antenna measures the course, heading + crab; the drift is a sideways velocity of
the body, the same whichever way the tracks run, so reversing flips the crab angle and
not the heading (the gyro carries it across the stop): heading and drift separate within
the creep, where at one speed they cannot.  Until the estimator has a heading the gyro
holds the creep straight; from then on each leg steers its course over ground (its
direction of travel) onto the line of the path's first point, so that the drift's crab
does not carry the machine off the line before it engages.  Three pure pieces:

* :func:`alignment_problems`: why the creep may not run here.  It needs a position, a
  heading that is not known yet, a calibrated gyro (standstill before moving), the
  machine within ``safety.engage_max_distance_m`` of the path's start, and the path's
  first stretch straight for longer than the creep, so that a heading anywhere inside
  the engage limit keeps the creep beside the path's first line;
* :class:`AlignmentCreep`: the command of each period until the distance is covered;
* :func:`alignment_failure`: at rest after the creep, why the heading found is not
  good enough (none, too uncertain, or off the path by more than
  ``safety.engage_max_heading_deg``); None: the run goes on to ARMED, where the
  engagement checks apply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.config import AlignmentConfig, Config, SafetyConfig
from daemon.core.engage import EngagePoint
from daemon.core.estimation import Pose
from daemon.core.guidance import wrap_angle

STRAIGHT_CURVATURE = 1e-3  # 1/m: a path point this little curved counts as straight
STRAIGHT_HEADING_RAD = math.radians(1.0)  # ... and within this of the first point's heading
HOLD_GAIN = 2.0  # rad/s per rad: the creep's yaw-rate command against the heading turned
LINE_LOOKAHEAD_M = 0.5  # the creep aims at the path's first line this far ahead
# ... turning at most this far from its start heading: a leg back turns by twice the crab
# angle from the leg ahead, the crab of a 3-sigma drift (estimation.drift_std_mps 0.02)
# at 0.2 m/s is 17 deg, and 10 cm beside the line the creep aims 11 deg back at it (at
# 20 deg, a 4-5 cm/s drift left the creep 14-16 cm beside the line)
STEER_LIMIT_RAD = math.radians(30.0)


def straight_lead_m(s: np.ndarray, heading: np.ndarray, curvature: np.ndarray) -> float:
    """How far the path runs straight from its first point (its whole length if it does)."""
    turned = np.abs((heading - heading[0] + math.pi) % (2.0 * math.pi) - math.pi)
    bent = (np.abs(curvature) > STRAIGHT_CURVATURE) | (turned > STRAIGHT_HEADING_RAD)
    return float(s[int(np.argmax(bent))] if bent.any() else s[-1])


def alignment_problems(pose: Pose, start_distance_m: float, straight_m: float,
                       cfg: Config) -> tuple[str, ...]:
    """Why the creep may not start (empty: it may).

    ``start_distance_m``: from the pose to the path's first point; ``straight_m``: the
    path's :func:`straight_lead_m`.
    """
    a, safety = cfg.alignment, cfg.safety
    out: list[str] = []
    if not math.isfinite(pose.std_pos_m):
        out.append("no position fix")
    if math.degrees(pose.std_heading_rad) <= safety.engage_max_heading_std_deg:
        out.append("the heading is known: use start")
    if not pose.bias_calibrated:
        out.append(f"gyro bias not calibrated: stand still "
                   f"{cfg.estimation.bias_calibration_s:g} s first")
    if not start_distance_m <= safety.engage_max_distance_m:  # NaN counts as too far
        out.append(f"{start_distance_m:.2f} m from the path's start (limit "
                   f"{safety.engage_max_distance_m:g} m)")
    if not straight_m > a.distance_m:
        out.append(f"the path's first {straight_m:.2f} m are straight, the creep needs more "
                   f"than {a.distance_m:g} m")
    return tuple(out)


@dataclass
class AlignmentCreep:
    """One creep, from ``t0``, beside the line through ``start`` (e, n, heading: the path's
    first point): the odometry distance covered and the gyro's heading turned."""

    cfg: AlignmentConfig
    t0: float
    start: tuple[float, float, float]
    travelled_m: float = 0.0
    turned_rad: float = 0.0

    @property
    def covered(self) -> bool:
        return self.travelled_m >= self.cfg.distance_m

    @property
    def ahead(self) -> bool:
        """The first and the last leg run ahead, the one between (``reverse_m``) back."""
        r = self.cfg.reverse_m
        return not r <= self.travelled_m < 2.0 * r

    def timed_out(self, now: float) -> bool:
        return now - self.t0 > self.cfg.timeout_s

    def command(self, dt: float, pose: Pose) -> tuple[float, float] | None:
        """(v, omega) for this period after ``dt`` at the estimated pose; None once the
        distance is covered (then the loop stops the machine).  v is
        ``alignment.speed_mps`` ahead, its negative on a leg back.

        Without a heading (``pose.valid`` false) omega holds the heading turned at zero.
        With one it turns the course over ground (the direction of travel: the heading
        plus the crab angle of the drift state, what one antenna measures best) towards
        the line, aiming ``LINE_LOOKAHEAD_M`` ahead along the leg:
        ``-HOLD_GAIN * (course - h0 +- atan(xte / lookahead))`` (``h0 + pi`` on a leg
        back), but turns at most ``STEER_LIMIT_RAD`` from the heading it started with:
        enough to take out the crab of the drift at creep speed, while the creep stays
        straight and a machine that started off the path's heading is still found off it.
        """
        self.travelled_m += abs(pose.speed) * dt
        self.turned_rad += pose.yaw_rate * dt
        if self.covered:
            return None
        sign = 1.0 if self.ahead else -1.0
        v = sign * self.cfg.speed_mps
        # the yaw rate scales with the speed reached: no turning on the spot at a reversal
        # (which the estimator, seeing the tracks at rest, would take for a still gyro)
        gain = HOLD_GAIN * min(abs(pose.speed) / self.cfg.speed_mps, 1.0)
        if not pose.valid:
            return v, -gain * self.turned_rad
        e0, n0, h0 = self.start
        c, s = math.cos(h0), math.sin(h0)
        xte = -(pose.e - e0) * s + (pose.n - n0) * c  # left of the line positive
        ground = max(abs(pose.speed) * (1.0 - pose.slip), self.cfg.speed_mps)
        course = pose.heading + math.atan2(pose.lateral_velocity, sign * ground)
        reference = h0 if sign > 0.0 else h0 + math.pi
        error = wrap_angle(course - reference) + sign * math.atan(xte / LINE_LOOKAHEAD_M)
        target = min(max(self.turned_rad - error, -STEER_LIMIT_RAD), STEER_LIMIT_RAD)
        return v, -gain * (self.turned_rad - target)


def alignment_failure(pose: Pose, point: EngagePoint, safety: SafetyConfig) -> str | None:
    """At rest after the creep: why its heading will not do (None: it will).  ``point`` is
    the path point nearest the pose (:func:`daemon.core.engage.engage_point`)."""
    if not pose.valid:
        return "no heading found by the creep"
    std = math.degrees(pose.std_heading_rad)
    if not std <= safety.engage_max_heading_std_deg:
        return (f"heading too uncertain after the creep ({std:.1f} deg 1-sigma, limit "
                f"{safety.engage_max_heading_std_deg:g} deg)")
    err = math.degrees(abs(point.heading_error_rad))
    if not err <= safety.engage_max_heading_deg:
        return (f"heading found {err:.1f} deg off the path (limit "
                f"{safety.engage_max_heading_deg:g} deg)")
    return None
