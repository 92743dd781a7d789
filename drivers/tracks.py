"""TRACK_FB -> TrackFeedback, and TrackCommander: the last safety net before TRACK_CMD.

Every command passes, in this order: a NaN/Inf guard (a non-finite request
becomes a request for zero, counted in ``guard_trips``), a clamp to
:attr:`TrackLimits.max_speed_mps` (``clamps``), a slew limit
(:attr:`TrackLimits.accel_mps2` when a track speeds up, ``decel_mps2`` when it
slows down; a sign change first decelerates to zero), the rolling counter and a
strict cantools encode with CRC.

Modes: DRIVE follows the request.  STOP also applies the request as given --
the runtime/supervisor produce the decelerating ramp -- but may never speed a
track up: its magnitude is capped at the previous command's.  ESTOP sends zero
at once, bypassing the slew limit (the motor controller brakes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
from cantools.database.can import Database

from dbc import load_database
from drivers.e2e import DecodedFrame, E2ECodec, FrameEncoder, signal_range
from drivers.values import DriveMode, MotorFaults, TrackCommand, TrackFeedback

_FAULT_BITS = (
    ("FaultOvercurrent", MotorFaults.OVERCURRENT),
    ("FaultStall", MotorFaults.STALL),
    ("FaultOverTemp", MotorFaults.OVERTEMP),
    ("FaultCmdTimeout", MotorFaults.CMD_TIMEOUT),
)


def track_feedback(frame: DecodedFrame, t_rx: float) -> TrackFeedback:
    s = frame.signals
    faults = MotorFaults.NONE
    for signal, bit in _FAULT_BITS:
        if s[signal]:
            faults |= bit
    return TrackFeedback(t_rx=t_rx, left_mps=float(s["LeftSpeed"]),
                         right_mps=float(s["RightSpeed"]), faults=faults,
                         mode=DriveMode(int(s["ActualMode"])))


def slew(previous: float, target: float, dt: float, accel: float, decel: float) -> float:
    """Move ``previous`` towards ``target`` by at most accel*dt (speeding up) or decel*dt
    (slowing down).  Crossing zero is a deceleration that stops at zero this step."""
    if target == previous:
        return target
    if previous != 0.0 and (target * previous < 0.0 or abs(target) < abs(previous)):
        goal = 0.0 if target * previous < 0.0 else target
        step = decel * dt
        return max(previous - step, goal) if previous > 0 else min(previous + step, goal)
    step = accel * dt
    return min(previous + step, target) if target > previous else max(previous - step, target)


@dataclass(frozen=True, slots=True)
class TrackLimits:
    """What a track may be commanded: the vehicle's track speed and acceleration limits."""

    max_speed_mps: float  # |speed| of either track (also capped by the DBC's signal range)
    accel_mps2: float  # slew limit while a track speeds up
    decel_mps2: float  # ... and while it slows down


class TrackCommander:
    """``command(left, right, mode, dt)`` -> the next TRACK_CMD frame, or None on an encode
    error (counted in ``encode_errors``; the motor controller's 200 ms timeout stops it).

    ``dt`` is the time since the previous command; it is clamped to [0, max_dt_s] so
    a long gap never opens the slew limit wide.
    """

    def __init__(self, limits: TrackLimits, db: Database | None = None,
                 max_dt_s: float = 0.1):
        codec = E2ECodec(db or load_database())
        self._encoder = FrameEncoder(codec, "TRACK_CMD")
        lo, hi = signal_range(codec.message("TRACK_CMD"), "LeftSpeed")
        self.limit_mps = min(limits.max_speed_mps, hi, -lo)
        self.accel = limits.accel_mps2
        self.decel = limits.decel_mps2
        self.max_dt_s = max_dt_s
        self.last = TrackCommand(0.0, 0.0, DriveMode.STOP)
        self.guard_trips = 0
        self.clamps = 0

    @property
    def encode_errors(self) -> int:
        return self._encoder.encode_errors

    @property
    def last_error(self) -> str | None:
        return self._encoder.last_error

    def _limit(self, request: float, previous: float, mode: DriveMode, dt: float) -> float:
        if not math.isfinite(request):
            self.guard_trips += 1
            request = 0.0
        if abs(request) > self.limit_mps:
            self.clamps += 1
            request = math.copysign(self.limit_mps, request)
        if mode is DriveMode.STOP and (request * previous < 0 or abs(request) > abs(previous)):
            request = 0.0 if request * previous < 0 else math.copysign(abs(previous), request)
        return slew(previous, request, dt, self.accel, self.decel)

    def command(self, left_mps: float, right_mps: float, mode: DriveMode,
                dt: float) -> can.Message | None:
        mode = DriveMode(mode)
        if mode is DriveMode.ESTOP:
            left = right = 0.0
        else:
            dt = min(max(dt, 0.0), self.max_dt_s) if math.isfinite(dt) else 0.0
            left = self._limit(left_mps, self.last.left_mps, mode, dt)
            right = self._limit(right_mps, self.last.right_mps, mode, dt)
        msg = self._encoder.encode({"LeftSpeed": left, "RightSpeed": right,
                                    "DriveMode": int(mode)})
        if msg is not None:
            self.last = TrackCommand(left, right, mode)
        return msg

    def reset(self) -> None:
        """Forget the slew state (the tracks are known to be at rest)."""
        self.last = TrackCommand(0.0, 0.0, DriveMode.STOP)
