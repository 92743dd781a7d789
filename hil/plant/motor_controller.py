"""The track motor controller as the real one behaves on the bus.

It obeys ``TRACK_CMD`` (DriveMode STOP: brake both tracks to rest at the stop
deceleration; DRIVE: follow the commanded speeds at the drive slew limit; ESTOP:
hard stop), accepts only frames whose E2E CRC and counter are good (others are
ignored and counted), brings the tracks to rest when no valid command arrived for
``cmd_timeout_s`` (FaultCmdTimeout), and reports measured speeds, fault bits and
the mode it is in as ``TRACK_FB``.

Stops the controller initiates itself (command timeout, ESTOP, a motor fault)
latch: the controller stays stopped until it receives a valid STOP command, as
motor drives that need an explicit re-arm do; DRIVE commands while latched are
counted as ``rejected_latched``.

With ``cmd_timeout_periods`` > 0 (the SIL inside a slow VM) the timeout is at least
that many of the sender's *measured* command periods (:func:`command_timeout_s`):
"no command for N periods" keeps its meaning when the daemon's real period is
stretched by a slow machine, and a daemon that really stalls still times out.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.e2e import CounterCheck, CounterVerdict, E2ECodec, FrameError
from drivers.values import DriveMode, MotorFaults
from hil.plant.noise import NormalStream
from hil.plant.vehicle import MotorControllerParams

PERIOD_WINDOW = 32  # command intervals kept for the measured period


def command_timeout_s(base_s: float, periods: float, intervals: Sequence[float]) -> float:
    """The command timeout: ``base_s``, or ``periods`` x the p90 of the recent command
    intervals when that is longer (``periods`` <= 0: always ``base_s``)."""
    if periods <= 0.0 or not intervals:
        return base_s
    ordered = sorted(intervals)
    return max(base_s, periods * ordered[int(0.9 * (len(ordered) - 1))])


@dataclass
class MotorControllerStats:
    valid: int = 0
    bad_crc: int = 0
    bad_counter: int = 0  # repeats and jumps
    bad_frame: int = 0  # wrong length / undecodable / out-of-range mode
    rejected_latched: int = 0
    timeouts: int = 0


class MotorController:
    def __init__(self, params: MotorControllerParams, codec: E2ECodec, normal: NormalStream):
        self.p = params
        self._codec = codec
        self._cmd_id = codec.frame_id("TRACK_CMD")
        self._normal = normal
        self._counter_check = CounterCheck()
        self.stats = MotorControllerStats()
        self.mode = DriveMode.STOP
        self.cmd_left = self.cmd_right = 0.0
        self.last_valid_t = 0.0  # power-up counts as the last command: timeout after 200 ms
        self.latched = False  # a self-initiated stop waits for a STOP command
        self.cmd_timeout = False
        self.injected = MotorFaults.NONE
        self._intervals: deque[float] = deque(maxlen=PERIOD_WINDOW)
        self._seen_command = False
        self.timeout_s = params.cmd_timeout_s  # in force now (see command_timeout_s)

    def receive(self, data: bytes, t: float) -> None:
        """One TRACK_CMD frame from the bus at time ``t``."""
        try:
            frame = self._codec.decode(self._cmd_id, data)
        except FrameError as exc:
            if exc.reason == "crc":
                self.stats.bad_crc += 1
            else:
                self.stats.bad_frame += 1
            return
        assert frame.counter is not None
        verdict = self._counter_check.accept(frame.counter)
        if verdict in (CounterVerdict.REPEAT, CounterVerdict.JUMP):
            self.stats.bad_counter += 1
            return
        sig = frame.signals
        try:
            mode = DriveMode(int(sig["DriveMode"]))
        except ValueError:
            self.stats.bad_frame += 1
            return
        self.stats.valid += 1
        if self._seen_command:
            self._intervals.append(t - self.last_valid_t)
            self.timeout_s = command_timeout_s(self.p.cmd_timeout_s, self.p.cmd_timeout_periods,
                                               self._intervals)
        self._seen_command = True
        self.last_valid_t = t
        self.cmd_timeout = False
        if mode is DriveMode.STOP:
            self.latched = False
        if mode is DriveMode.ESTOP:
            self.latched = True
            self.mode = DriveMode.ESTOP
        elif self.latched:
            if mode is DriveMode.DRIVE:
                self.stats.rejected_latched += 1
        else:
            self.mode = mode
        vmax = self.p.max_speed_mps
        self.cmd_left = max(-vmax, min(vmax, float(sig["LeftSpeed"])))
        self.cmd_right = max(-vmax, min(vmax, float(sig["RightSpeed"])))

    def targets(self, t: float) -> tuple[float, float, float, float]:
        """(left, right, speed-up slew, slow-down slew) the drives aim for at time ``t``;
        runs the command timeout."""
        if not self.cmd_timeout and t - self.last_valid_t > self.timeout_s:
            self.stats.timeouts += 1
            self.cmd_timeout = True
            self.latched = True
            if self.mode is DriveMode.DRIVE:
                self.mode = DriveMode.STOP
        if self.injected and self.mode is DriveMode.DRIVE:
            self.latched = True
            self.mode = DriveMode.STOP
        if self.mode is DriveMode.DRIVE:
            return self.cmd_left, self.cmd_right, self.p.drive_accel_mps2, \
                self.p.drive_decel_mps2
        if self.mode is DriveMode.ESTOP:
            return 0.0, 0.0, self.p.estop_decel_mps2, self.p.estop_decel_mps2
        return 0.0, 0.0, self.p.stop_decel_mps2, self.p.stop_decel_mps2

    @property
    def faults(self) -> MotorFaults:
        return self.injected | (MotorFaults.CMD_TIMEOUT if self.cmd_timeout else MotorFaults.NONE)

    def feedback_signals(self, v_left: float, v_right: float) -> dict[str, float | int]:
        """TRACK_FB signal values for the true belt speeds (measurement noise added)."""
        noise = self.p.speed_noise_mps
        f = self.faults
        return {
            "FaultOvercurrent": int(bool(f & MotorFaults.OVERCURRENT)),
            "FaultStall": int(bool(f & MotorFaults.STALL)),
            "FaultOverTemp": int(bool(f & MotorFaults.OVERTEMP)),
            "FaultCmdTimeout": int(bool(f & MotorFaults.CMD_TIMEOUT)),
            "LeftSpeed": _clip3(v_left + noise * self._normal()),
            "RightSpeed": _clip3(v_right + noise * self._normal()),
            "ActualMode": int(self.mode),
        }


def _clip3(v: float) -> float:
    """Keep a value inside the DBC's +-3 m/s range, on the 1 mm/s grid."""
    return round(max(-3.0, min(3.0, v)), 3)
