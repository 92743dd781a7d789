"""Tracked-vehicle kinematics with track instantaneous centres of rotation (ICR).

Martinez et al. 2005, "Approximating kinematics for tracked mobile robots": each
track touches the ground about its own ICR; in the body frame (x forward, y left)
the left track's ICR is at (x_v, y_l), the right track's at (x_v, y_r).  A body
point p moves at (vx - omega*p_y, vy + omega*p_x); the belt of a track moving at
speed v relative to the body has zero ground velocity at that track's ICR, so

    v_l = vx - omega*y_l,   v_r = vx - omega*y_r,   0 = vy + omega*x_v

which gives

    vx    = (v_r*y_l - v_l*y_r) / (y_l - y_r)
    vy    = (v_l - v_r) * x_v / (y_l - y_r)
    omega = -(v_l - v_r) / (y_l - y_r)           (counter-clockwise positive)

Ideal differential drive is y_l = B/2, y_r = -B/2, x_v = 0:
vx = (v_l + v_r)/2, omega = (v_r - v_l)/B.  ICRs further out than the track
centre lines (|y| > B/2) model skid: the same speed difference turns less.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hil.plant.noise import NormalStream


@dataclass(frozen=True)
class MotorControllerParams:
    """The track motor controller's own behaviour (see ``motor_controller``)."""

    cmd_timeout_s: float = 0.2  # no valid TRACK_CMD for this long -> tracks brought to rest
    # > 0: the timeout is also at least this many of the sender's measured command periods
    # (p90 of the recent intervals); for SIL on a machine much slower than the mower
    cmd_timeout_periods: float = 0.0
    feedback_rate_hz: float = 50.0
    speed_noise_mps: float = 0.005  # 1-sigma noise of the measured track speeds
    max_speed_mps: float = 1.5  # commands are clamped to this
    drive_accel_mps2: float = 0.8  # slew limit while following commands (speeding up)
    drive_decel_mps2: float = 3.0  # slew limit while following commands (slowing down)
    stop_decel_mps2: float = 1.5  # DriveMode STOP / command timeout / motor fault
    estop_decel_mps2: float = 6.0  # DriveMode ESTOP


@dataclass(frozen=True)
class PlantParams:
    """Machine, terrain and disturbance parameters of the SIL plant."""

    track_length_m: float = 1.04  # L1, ground contact length
    track_gauge_m: float = 0.68  # L2, distance between track centre lines
    mass_kg: float = 180.0
    y_icr_left_m: float = 0.34  # left track ICR, body y (left positive)
    y_icr_right_m: float = -0.34
    x_icr_m: float = 0.0  # longitudinal ICR offset (causes lateral body velocity when turning)
    track_tau_s: float = 0.08  # first-order lag of each track's speed
    max_track_accel_mps2: float = 2.0  # traction limit of a track (|v| growing)
    max_track_decel_mps2: float = 8.0  # braking limit of a track (|v| shrinking)
    max_track_speed_mps: float = 1.6  # physical saturation of a track
    slip_left: float = 0.0  # longitudinal slip ratio: ground speed = belt speed * (1 - slip)
    slip_right: float = 0.0
    slip_turn_gain: float = 0.0  # extra slip * |v_l - v_r| / (|v_l| + |v_r|)
    lateral_disturbance_mps: float = 0.0  # constant lateral drift (e.g. side slope), body y
    yaw_disturbance_rps: float = 0.0  # constant yaw-rate disturbance
    lateral_walk_mps: float = 0.0  # stationary 1-sigma of the random lateral drift
    yaw_walk_rps: float = 0.0  # stationary 1-sigma of the random yaw-rate drift
    disturbance_tau_s: float = 20.0  # correlation time of the random drifts
    push_mps: float = 0.25  # sideways velocity (body y, left) while a "lateral-push" acts
    rolling_resistance: float = 0.08  # track rolling resistance coefficient
    turn_resistance: float = 0.5  # lateral friction coefficient resisting skid steering
    physics_rate_hz: float = 200.0
    motor: MotorControllerParams = field(default_factory=MotorControllerParams)

    def __post_init__(self) -> None:
        if not self.y_icr_left_m > self.y_icr_right_m:
            raise ValueError("PlantParams: y_icr_left_m must be greater than y_icr_right_m")
        if self.physics_rate_hz < 200.0:
            raise ValueError("PlantParams: physics_rate_hz must be >= 200")
        if self.track_tau_s <= 0.0:
            raise ValueError("PlantParams: track_tau_s must be > 0")

    @classmethod
    def paper_sim(cls) -> PlantParams:
        """Table 2 machine (L1 1.04 m, L2 0.68 m), ideal and undisturbed like the MATLAB study."""
        return cls()

    @classmethod
    def g33(cls) -> PlantParams:
        """Table 4 field machine (G33: L1 0.60 m, L2 0.75 m) on orchard grass: skid, slip, drift."""
        return cls(
            track_length_m=0.60, track_gauge_m=0.75, mass_kg=220.0,
            y_icr_left_m=0.45, y_icr_right_m=-0.45, x_icr_m=0.03,
            slip_left=0.03, slip_right=0.03, slip_turn_gain=0.06,
            lateral_disturbance_mps=0.005, yaw_disturbance_rps=0.0,
            lateral_walk_mps=0.02, yaw_walk_rps=0.01, rolling_resistance=0.12,
        )


def body_velocity(v_left: float, v_right: float, y_l: float, y_r: float,
                  x_v: float) -> tuple[float, float, float]:
    """(vx, vy, omega) from track ground speeds and the track ICRs (module docstring)."""
    d = y_l - y_r
    return (v_right * y_l - v_left * y_r) / d, (v_left - v_right) * x_v / d, \
        -(v_left - v_right) / d


class TrackedVehicle:
    """State e, n (ENU m), heading (rad, 0 = east, CCW+), track belt speeds; fixed-step RK2."""

    def __init__(self, params: PlantParams, normal: NormalStream,
                 e: float = 0.0, n: float = 0.0, heading: float = 0.0):
        self.p = params
        self.dt = 1.0 / params.physics_rate_hz
        self.e, self.n, self.heading = e, n, heading
        self.v_left = self.v_right = 0.0  # belt speeds
        self.vx = self.vy = self.omega = 0.0
        self.drift_lat = self.drift_yaw = 0.0  # random part of the disturbances
        self.push_mps = 0.0  # an injected sideways push (body y), acting while set
        self._normal = normal
        self._lag = 1.0 - math.exp(-self.dt / params.track_tau_s)
        a = math.exp(-self.dt / params.disturbance_tau_s)
        self._ou_a = a
        self._ou_b = math.sqrt(1.0 - a * a)

    def step(self, target_left: float, target_right: float, rate_limit: float,
             brake_limit: float | None = None) -> None:
        """Advance one physics step towards the target belt speeds: slew ``rate_limit`` m/s^2
        while a track speeds up, ``brake_limit`` (default: the same) while it slows down."""
        p, dt = self.p, self.dt
        brake = rate_limit if brake_limit is None else brake_limit
        vl = self._track_step(self.v_left, target_left, rate_limit, brake)
        vr = self._track_step(self.v_right, target_right, rate_limit, brake)
        self.v_left, self.v_right = vl, vr

        speed_sum = abs(vl) + abs(vr)
        turn = abs(vl - vr) / speed_sum if speed_sum > 1e-9 else 0.0
        gl = vl * (1.0 - p.slip_left - p.slip_turn_gain * turn)
        gr = vr * (1.0 - p.slip_right - p.slip_turn_gain * turn)
        vx, vy, omega = body_velocity(gl, gr, p.y_icr_left_m, p.y_icr_right_m, p.x_icr_m)

        if p.lateral_walk_mps or p.yaw_walk_rps:
            self.drift_lat = self._ou_a * self.drift_lat + self._ou_b * p.lateral_walk_mps \
                * self._normal()
            self.drift_yaw = self._ou_a * self.drift_yaw + self._ou_b * p.yaw_walk_rps \
                * self._normal()
        # Disturbances act through the moving tracks: a parked machine does not drift.
        motion = min(1.0, 2.5 * speed_sum)
        vy += motion * (p.lateral_disturbance_mps + self.drift_lat)
        omega += motion * (p.yaw_disturbance_rps + self.drift_yaw)
        vy += self.push_mps  # an external push moves a parked machine too
        self.vx, self.vy, self.omega = vx, vy, omega

        h_mid = self.heading + 0.5 * omega * dt
        c, s = math.cos(h_mid), math.sin(h_mid)
        self.e += (vx * c - vy * s) * dt
        self.n += (vx * s + vy * c) * dt
        h = self.heading + omega * dt
        self.heading = (h + math.pi) % (2.0 * math.pi) - math.pi

    def _track_step(self, v: float, target: float, rate_limit: float, brake_limit: float) -> float:
        """First-order lag towards ``target``, slew- and traction/brake-limited, saturated."""
        p = self.p
        dv = (target - v) * self._lag
        braking = v * dv < 0.0
        max_dv = (min(brake_limit, p.max_track_decel_mps2) if braking
                  else min(rate_limit, p.max_track_accel_mps2)) * self.dt
        v += max_dv if dv > max_dv else -max_dv if dv < -max_dv else dv
        vmax = p.max_track_speed_mps
        return vmax if v > vmax else -vmax if v < -vmax else v

    @property
    def velocity_enu(self) -> tuple[float, float]:
        c, s = math.cos(self.heading), math.sin(self.heading)
        return self.vx * c - self.vy * s, self.vx * s + self.vy * c

    def traction_power_w(self, accel_left: float, accel_right: float) -> float:
        """Mechanical power at the sprockets: rolling + inertial + skid-steer turning resistance."""
        p = self.p
        half_w = 0.5 * p.mass_kg * 9.81
        f_l = p.rolling_resistance * half_w * _sign(self.v_left) + 0.5 * p.mass_kg * accel_left
        f_r = p.rolling_resistance * half_w * _sign(self.v_right) + 0.5 * p.mass_kg * accel_right
        # Lateral friction moment of two uniformly loaded tracks of length L: mu*m*g*L/4.
        turn = p.turn_resistance * p.mass_kg * 9.81 * p.track_length_m / 4.0 * abs(self.omega)
        return max(0.0, f_l * self.v_left) + max(0.0, f_r * self.v_right) + turn


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0
