"""Two ODrive axes (CANSimple, firmware v0.5.6) as the SIL plant's track motor controller.

Frames are decoded and encoded by cantools from the published CANSimple DBC
(``dbc/odrive-cansimple.dbc``).  As the firmware does (``can_simple.cpp``, ``axis.cpp``):
every frame addressed to an axis's node id feeds its watchdog; ``Set_Axis_State``
CLOSED_LOOP_CONTROL arms an axis without an error, IDLE disarms it; ``Set_Input_Vel``
sets its velocity (motor rev/s); ``Clear_Errors`` clears its errors.  A watchdog that
expires sets WATCHDOG_TIMER_EXPIRED and the axis goes IDLE (the device-side stop); an
injected motor fault sets MOTOR_FAILED / OVER_TEMP / CONTROLLER_FAILED likewise, and
stays while the fault is injected.  An armed axis follows its velocity at the drive's
slew limits; an idle one is braked to rest at the stop deceleration (mixed: the drive's
limits for both).  Heartbeats (axis error and state) and encoder estimates go out at
their configured rates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cantools.database.can import Database

from drivers.odrive import (
    CLEAR_ERRORS,
    CLOSED_LOOP_CONTROL,
    CMD_BITS,
    ENCODER_ESTIMATES,
    HEARTBEAT,
    IDLE,
    SET_AXIS_STATE,
    SET_INPUT_VEL,
    WATCHDOG_TIMER_EXPIRED,
    frame_id,
    load_odrive_database,
)
from drivers.values import DriveMode, MotorFaults
from hil.plant.drive_models import ODriveModelParams
from hil.plant.noise import NormalStream
from hil.plant.vehicle import MotorControllerParams

# injected plant faults -> Axis_Error bits (MOTOR_FAILED, OVER_TEMP, CONTROLLER_FAILED)
INJECTED_ERRORS = ((MotorFaults.OVERCURRENT, 0x40), (MotorFaults.OVERTEMP, 0x40000),
                   (MotorFaults.STALL, 0x200))


@dataclass
class AxisModel:
    node: int
    sign: int
    state: int = IDLE
    error: int = 0
    input_vel: float = 0.0  # motor rev/s
    fed_t: float = 0.0  # the watchdog's last feed (power-up counts)
    frames: int = 0


@dataclass
class ODriveStats:
    frames: int = 0
    bad_frames: int = 0
    watchdog_expiries: int = 0
    arm_refused: int = 0  # CLOSED_LOOP_CONTROL requested with an error set
    counts: dict[str, int] = field(default_factory=dict)


class ODriveModel:
    def __init__(self, motor: MotorControllerParams, p: ODriveModelParams, normal: NormalStream,
                 physics_rate_hz: float, db: Database | None = None) -> None:
        self.motor, self.p, self._normal = motor, p, normal
        self._db = db or load_odrive_database()
        self.axes = {p.left_node: AxisModel(p.left_node, p.left_sign),
                     p.right_node: AxisModel(p.right_node, p.right_sign)}
        self.left, self.right = self.axes[p.left_node], self.axes[p.right_node]
        self._n_hb = round(physics_rate_hz / p.heartbeat_rate_hz)
        self._n_enc = round(physics_rate_hz / p.encoder_rate_hz)
        self.injected = MotorFaults.NONE
        self.cmd_left = self.cmd_right = 0.0
        self.stats = ODriveStats()

    @property
    def mode(self) -> DriveMode:
        armed = self.left.state == self.right.state == CLOSED_LOOP_CONTROL
        return DriveMode.DRIVE if armed else DriveMode.STOP

    def accepts(self, fid: int) -> bool:
        return fid >> CMD_BITS in self.axes and fid < 1 << 11

    def receive(self, fid: int, data: bytes, t: float) -> None:
        axis = self.axes[fid >> CMD_BITS]
        axis.fed_t = t  # any frame to the node feeds the watchdog (CANSimple::do_command)
        cmd = fid & ((1 << CMD_BITS) - 1)
        self.stats.frames += 1
        if cmd not in (SET_AXIS_STATE, SET_INPUT_VEL, CLEAR_ERRORS):
            return
        try:
            decoded = self._db.decode_message(fid, data, decode_choices=False)
        except Exception:  # cantools raises several types for a bad frame
            self.stats.bad_frames += 1
            return
        assert isinstance(decoded, dict)
        signals = {k: float(v) for k, v in decoded.items() if isinstance(v, int | float)}
        name = self._db.get_message_by_frame_id(fid).name.split("_", 1)[1]
        self.stats.counts[name] = self.stats.counts.get(name, 0) + 1
        if cmd == SET_INPUT_VEL:
            axis.input_vel = float(signals["Input_Vel"])
        elif cmd == CLEAR_ERRORS:
            axis.error = 0
        elif int(signals["Axis_Requested_State"]) == CLOSED_LOOP_CONTROL:
            if axis.error:
                self.stats.arm_refused += 1
            else:
                axis.state = CLOSED_LOOP_CONTROL
        elif int(signals["Axis_Requested_State"]) == IDLE:
            axis.state = IDLE

    def _track_target(self, axis: AxisModel) -> float:
        if axis.state != CLOSED_LOOP_CONTROL:
            return 0.0
        vmax = self.motor.max_speed_mps
        return max(-vmax, min(vmax, axis.input_vel * axis.sign / self.p.turns_per_m))

    def targets(self, t: float) -> tuple[float, float, float, float]:
        for axis in (self.left, self.right):
            if t - axis.fed_t > self.p.watchdog_timeout_s and not axis.error & \
                    WATCHDOG_TIMER_EXPIRED:
                self.stats.watchdog_expiries += 1
                axis.error |= WATCHDOG_TIMER_EXPIRED
            for fault, bit in INJECTED_ERRORS:
                if self.injected & fault:
                    axis.error |= bit
            if axis.error:
                axis.state = IDLE
        self.cmd_left, self.cmd_right = self._track_target(self.left), \
            self._track_target(self.right)
        m = self.motor
        if CLOSED_LOOP_CONTROL in (self.left.state, self.right.state):
            return self.cmd_left, self.cmd_right, m.drive_accel_mps2, m.drive_decel_mps2
        return 0.0, 0.0, m.stop_decel_mps2, m.stop_decel_mps2

    def emit(self, k: int, v_left: float, v_right: float) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        for axis, v in ((self.left, v_left), (self.right, v_right)):
            if k % self._n_hb == 0:
                out.append((frame_id(axis.node, HEARTBEAT), self._db.encode_message(
                    frame_id(axis.node, HEARTBEAT),
                    {"Axis_Error": axis.error, "Axis_State": axis.state,
                     "Motor_Error_Flag": int(bool(axis.error & 0x40)), "Encoder_Error_Flag": 0,
                     "Controller_Error_Flag": int(bool(axis.error & 0x200)),
                     "Trajectory_Done_Flag": 0}, strict=True)))
            if k % self._n_enc == 0:
                noisy = v + self.motor.speed_noise_mps * self._normal()
                out.append((frame_id(axis.node, ENCODER_ESTIMATES), self._db.encode_message(
                    frame_id(axis.node, ENCODER_ESTIMATES),
                    {"Pos_Estimate": 0.0, "Vel_Estimate": noisy * axis.sign * self.p.turns_per_m},
                    strict=True)))
        return out
