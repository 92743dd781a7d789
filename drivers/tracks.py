"""TRACK_FB -> TrackFeedback, and TrackCommander: the last safety net before TRACK_CMD.

Every command passes, in this order: a NaN/Inf guard (a non-finite request
becomes a request for zero, counted in ``guard_trips``), a clamp to
:attr:`TrackLimits.max_speed_mps` (``clamps``; both tracks scaled by the same
factor), the curvature-preserving :func:`ramp` (:attr:`TrackLimits.accel_mps2`
while a track speeds up, ``decel_mps2`` while it slows down; a sign change first
decelerates to zero), the rolling counter and a strict cantools encode with CRC.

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

FAULT_BITS = (  # TRACK_FB flag -> its MotorFaults bit
    ("FaultOvercurrent", MotorFaults.OVERCURRENT),
    ("FaultStall", MotorFaults.STALL),
    ("FaultOverTemp", MotorFaults.OVERTEMP),
    ("FaultCmdTimeout", MotorFaults.CMD_TIMEOUT),
)


def track_feedback(frame: DecodedFrame, t_rx: float) -> TrackFeedback:
    s = frame.signals
    faults = MotorFaults.NONE
    for signal, bit in FAULT_BITS:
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


def _reach(previous: float, target: float, dt: float, accel: float,
           decel: float) -> tuple[float, float]:
    """The speeds one track can reach in ``dt`` (:func:`slew`'s limits, never across zero
    in one step), no faster than the faster of ``previous`` and ``target``."""
    up, down = accel * dt, decel * dt
    if previous > 0.0:
        lo, hi = max(previous - down, 0.0), previous + up
    elif previous < 0.0:
        lo, hi = previous - up, min(previous + down, 0.0)
    else:
        lo, hi = -up, up
    cap = max(abs(previous), abs(target))
    return max(lo, -cap), min(hi, cap)


def ramp(previous: tuple[float, float], target: tuple[float, float], dt: float, accel: float,
         decel: float) -> tuple[float, float]:
    """Both track speeds one step towards ``target``, keeping the target's curvature.

    Each track may change by ``accel*dt`` while its magnitude grows (never beyond the
    target's) and ``decel*dt`` while it shrinks, and stops at zero before it reverses (the
    limits of :func:`slew`).  Within them the result is ``lam * target``, the same ratio
    of the two tracks and so the same curvature ``omega/v``, with ``lam`` as close to 1
    as the limits allow: speed and turn rate ramp together, and from standstill the
    machine turns as commanded from the first step.  A zero target keeps the previous
    ratio instead (the machine stops along its curve).  When no speed on the target's
    curvature is reachable in this step (a large change of curvature at speed), the
    result is the reachable point closest to that curvature (a corner of the reachable
    box: the curvature first, the speed catches up after); when the target points
    the other way (a reversal), each track slews towards its target.
    """
    tl, tr = target
    pl, pr = previous
    if tl == 0.0 and tr == 0.0:
        peak = max(abs(pl), abs(pr))
        scale = max(1.0 - decel * dt / peak, 0.0) if peak > 0.0 else 0.0
        return pl * scale, pr * scale
    box = (_reach(pl, tl, dt, accel, decel), _reach(pr, tr, dt, accel, decel))
    lam_lo, lam_hi = -math.inf, math.inf
    for (lo, hi), tgt in zip(box, target, strict=True):
        if tgt == 0.0:
            if not lo <= 0.0 <= hi:
                lam_lo = math.inf
            continue
        a, b = (lo / tgt, hi / tgt) if tgt > 0.0 else (hi / tgt, lo / tgt)
        lam_lo, lam_hi = max(lam_lo, a), min(lam_hi, b)
    lam = min(max(1.0, lam_lo), lam_hi)
    if lam_lo <= lam_hi and 0.0 <= lam < math.inf:  # inf: lo / tgt overflowed (subnormal tgt)
        return lam * tl, lam * tr
    norm = math.hypot(tl, tr)
    ux, uy = tl / norm, tr / norm
    ahead = [(abs(cl * uy - cr * ux), -(cl * ux + cr * uy), cl, cr)
             for cl in box[0] for cr in box[1] if cl * ux + cr * uy > 0.0]
    if ahead:
        _, _, cl, cr = min(ahead)
        return cl, cr
    return slew(pl, tl, dt, accel, decel), slew(pr, tr, dt, accel, decel)


@dataclass(frozen=True, slots=True)
class TrackLimits:
    """What a track may be commanded: the vehicle's track speed and acceleration limits."""

    max_speed_mps: float  # |speed| of either track (also capped by the DBC's signal range)
    accel_mps2: float  # slew limit while a track speeds up
    decel_mps2: float  # ... and while it slows down


class TrackShaper:
    """``shape(left, right, mode, dt)`` -> the next :class:`TrackCommand` every adapter sends:
    guarded, clamped, ramped, STOP-capped (the protocol-independent half of the safety net).

    ``limit_mps`` is the smaller of the vehicle's limit and what the protocol can carry.
    ``dt`` is the time since the previous command; it is clamped to [0, max_dt_s] so
    a long gap never opens the slew limit wide.  :meth:`commit` makes a command the
    ``last`` one (an adapter commits only what it could encode).
    """

    def __init__(self, limits: TrackLimits, protocol_limit_mps: float = math.inf,
                 max_dt_s: float = 0.1):
        self.limit_mps = min(limits.max_speed_mps, protocol_limit_mps)
        self.accel = limits.accel_mps2
        self.decel = limits.decel_mps2
        self.max_dt_s = max_dt_s
        self.last = TrackCommand(0.0, 0.0, DriveMode.STOP)
        self.guard_trips = 0
        self.clamps = 0

    @property
    def at_rest(self) -> bool:
        """The last command sent (after the slew limit) is zero with mode STOP or ESTOP."""
        last = self.last
        return (last.left_mps == 0.0 and last.right_mps == 0.0
                and last.mode in (DriveMode.STOP, DriveMode.ESTOP))

    def _guard(self, request: float) -> float:
        if math.isfinite(request):
            return request
        self.guard_trips += 1
        return 0.0

    def _request(self, left: float, right: float, mode: DriveMode) -> tuple[float, float]:
        """The request the ramp aims for: guarded, clamped (curvature kept), STOP-capped."""
        left, right = self._guard(left), self._guard(right)
        peak = max(abs(left), abs(right))
        if peak > self.limit_mps:
            self.clamps += (abs(left) > self.limit_mps) + (abs(right) > self.limit_mps)
            scale = self.limit_mps / peak
            left, right = left * scale, right * scale
        if mode is DriveMode.STOP:
            left, right = (_stop_cap(left, self.last.left_mps),
                           _stop_cap(right, self.last.right_mps))
        return left, right

    def shape(self, left_mps: float, right_mps: float, mode: DriveMode,
              dt: float) -> TrackCommand:
        """The command to send now (not yet :meth:`commit`-ed)."""
        mode = DriveMode(mode)
        if mode is DriveMode.ESTOP:
            return TrackCommand(0.0, 0.0, mode)
        dt = min(max(dt, 0.0), self.max_dt_s) if math.isfinite(dt) else 0.0
        left, right = ramp((self.last.left_mps, self.last.right_mps),
                           self._request(left_mps, right_mps, mode), dt, self.accel,
                           self.decel)
        return TrackCommand(left, right, mode)

    def commit(self, cmd: TrackCommand) -> None:
        self.last = cmd

    def reset(self) -> None:
        """Forget the slew state (the tracks are known to be at rest)."""
        self.last = TrackCommand(0.0, 0.0, DriveMode.STOP)


class TrackCommander(TrackShaper):
    """``command(left, right, mode, dt)`` -> the next TRACK_CMD frame, or None on an encode
    error (counted in ``encode_errors``; the motor controller's 200 ms timeout stops it)."""

    def __init__(self, limits: TrackLimits, db: Database | None = None,
                 max_dt_s: float = 0.1):
        codec = E2ECodec(db or load_database())
        self._encoder = FrameEncoder(codec, "TRACK_CMD")
        lo, hi = signal_range(codec.message("TRACK_CMD"), "LeftSpeed")
        super().__init__(limits, min(hi, -lo), max_dt_s)

    @property
    def encode_errors(self) -> int:
        return self._encoder.encode_errors

    @property
    def last_error(self) -> str | None:
        return self._encoder.last_error

    def command(self, left_mps: float, right_mps: float, mode: DriveMode,
                dt: float) -> can.Message | None:
        cmd = self.shape(left_mps, right_mps, mode, dt)
        msg = self._encoder.encode({"LeftSpeed": cmd.left_mps, "RightSpeed": cmd.right_mps,
                                    "DriveMode": int(cmd.mode)})
        if msg is not None:
            self.commit(cmd)
        return msg


def _stop_cap(request: float, previous: float) -> float:
    """In STOP a track never speeds up or reverses: ``request`` capped at ``previous``'s size."""
    if request * previous < 0:
        return 0.0
    return math.copysign(abs(previous), request) if abs(request) > abs(previous) else request
