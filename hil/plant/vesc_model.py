"""Two VESCs as the SIL plant's track motor controller (the VESC CAN protocol).

Packets after the VESC firmware's published source (vedderb/bldc ``comm/comm_can.c``;
the layout table is ``drivers.vesc.PACKETS``, checked against that source by tests):
extended ids ``packet << 8 | controller id``; ``SET_RPM`` makes the controller follow an
ERPM (at the drive's slew limits), ``SET_CURRENT_BRAKE`` brakes (at the e-stop
deceleration); every ``SET_*`` packet resets the app timeout, and when it expires the
controller brakes with its timeout brake current (at the stop deceleration) until the
next command -- the device-side stop.  ``STATUS`` (ERPM, total current, duty) goes out at
``status_rate_hz``; ``STATUS_4`` (FET and motor temperature, input current) and
``STATUS_5`` (tachometer, input voltage) at ``status4_rate_hz``.  An injected
over-current or stall shows as ``fault_current_a`` (the VESC cuts the motor: braked as on
a timeout), an over-temperature as ``overtemp_c`` in STATUS_4 (the VESC derates to zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.values import DriveMode, MotorFaults
from drivers.vesc import PACKETS, SET_CURRENT_BRAKE, SET_RPM, STATUS, STATUS_4, STATUS_5, vesc_id
from hil.plant.drive_models import CAN_EFF_FLAG, VescModelParams
from hil.plant.noise import NormalStream
from hil.plant.vehicle import MotorControllerParams

COMMANDS = (SET_RPM, SET_CURRENT_BRAKE)


@dataclass
class ControllerModel:
    cid: int
    sign: int
    erpm: float = 0.0  # the SET_RPM target
    braking: bool = False  # SET_CURRENT_BRAKE is the last command
    last_t: float = 0.0  # the app timeout's last reset (power-up counts)
    timed_out: bool = False
    tacho: int = 0
    v_prev: float = 0.0


@dataclass
class VescStats:
    frames: int = 0
    bad_frames: int = 0
    timeouts: int = 0


class VescModel:
    def __init__(self, motor: MotorControllerParams, p: VescModelParams, normal: NormalStream,
                 physics_rate_hz: float) -> None:
        self.motor, self.p, self._normal = motor, p, normal
        self.left = ControllerModel(p.left_id, p.left_sign)
        self.right = ControllerModel(p.right_id, p.right_sign)
        self._by_id = {p.left_id: self.left, p.right_id: self.right}
        self._dt = 1.0 / physics_rate_hz
        self._n_status = round(physics_rate_hz / p.status_rate_hz)
        self._n_status4 = round(physics_rate_hz / p.status4_rate_hz)
        self.injected = MotorFaults.NONE
        self.cmd_left = self.cmd_right = 0.0
        self.stats = VescStats()

    @property
    def mode(self) -> DriveMode:
        c = (self.left, self.right)
        if any(x.braking for x in c):
            return DriveMode.ESTOP
        return DriveMode.STOP if any(x.timed_out for x in c) or self._cut else DriveMode.DRIVE

    @property
    def _cut(self) -> bool:
        return bool(self.injected)

    def accepts(self, fid: int) -> bool:
        if not fid & CAN_EFF_FLAG:
            return False
        raw = fid & ~CAN_EFF_FLAG
        return raw >> 8 in COMMANDS and raw & 0xFF in self._by_id

    def receive(self, fid: int, data: bytes, t: float) -> None:
        raw = fid & ~CAN_EFF_FLAG
        ctrl, packet = self._by_id[raw & 0xFF], raw >> 8
        layout = PACKETS[packet]
        self.stats.frames += 1
        try:
            values = layout.unpack(data)
        except Exception:  # struct.error: wrong length
            self.stats.bad_frames += 1
            return
        ctrl.last_t, ctrl.timed_out = t, False
        if packet == SET_RPM:
            ctrl.erpm, ctrl.braking = values["erpm"], False
        else:
            ctrl.erpm, ctrl.braking = 0.0, True

    def targets(self, t: float) -> tuple[float, float, float, float]:
        for c in (self.left, self.right):
            if not c.timed_out and t - c.last_t > self.p.app_timeout_s:
                c.timed_out = True
                self.stats.timeouts += 1
        m = self.motor

        def target(c: ControllerModel) -> float:
            if c.braking or c.timed_out or self._cut:
                return 0.0
            return max(-m.max_speed_mps, min(m.max_speed_mps,
                                             c.erpm * c.sign / self.p.erpm_per_mps))

        self.cmd_left, self.cmd_right = target(self.left), target(self.right)
        if any(c.braking for c in (self.left, self.right)):
            return 0.0, 0.0, m.estop_decel_mps2, m.estop_decel_mps2
        if any(c.timed_out for c in (self.left, self.right)) or self._cut:
            return 0.0, 0.0, m.stop_decel_mps2, m.stop_decel_mps2
        return self.cmd_left, self.cmd_right, m.drive_accel_mps2, m.drive_decel_mps2

    def emit(self, k: int, v_left: float, v_right: float) -> list[tuple[int, bytes]]:
        p, out = self.p, []
        for c, v in ((self.left, v_left), (self.right, v_right)):
            c.tacho += round(abs(v) * p.erpm_per_mps * self._dt / 60.0 * 6)  # 6 steps / e-rev
            if k % self._n_status == 0:
                accel = (v - c.v_prev) / (self._n_status * self._dt)
                c.v_prev = v
                current = p.rolling_current_a * math.copysign(min(abs(v), 1.0), v) \
                    + p.current_per_mps2_a * accel
                if self.injected & (MotorFaults.OVERCURRENT | MotorFaults.STALL):
                    current = p.fault_current_a
                noisy = v + self.motor.speed_noise_mps * self._normal()
                duty = max(-0.95, min(0.95, v / max(self.motor.max_speed_mps, 1e-9) * 0.9))
                out.append((vesc_id(STATUS, c.cid) | CAN_EFF_FLAG, PACKETS[STATUS].pack(
                    erpm=noisy * c.sign * p.erpm_per_mps, current_a=current,
                    duty=duty * c.sign)))
            if k % self._n_status4 == 0:
                hot = bool(self.injected & MotorFaults.OVERTEMP)
                out.append((vesc_id(STATUS_4, c.cid) | CAN_EFF_FLAG, PACKETS[STATUS_4].pack(
                    temp_fet_c=p.overtemp_c if hot else p.fet_temp_c,
                    temp_motor_c=p.overtemp_c if hot else p.motor_temp_c,
                    current_in_a=0.0, pid_pos_deg=0.0)))
                out.append((vesc_id(STATUS_5, c.cid) | CAN_EFF_FLAG, PACKETS[STATUS_5].pack(
                    tacho=c.tacho, v_in=p.v_in, reserved=0)))
        return out
