"""Safety supervisor: one pure evaluation per control tick, every rule of the safety table.

The loop fills a :class:`SafetyInputs` from the drivers and the estimator,
calls :meth:`SafetySupervisor.evaluate` and obeys the :class:`SafetyVerdict`
(stop ramp, creep cap, deck off) and hands it to
:meth:`daemon.statemachine.StateMachine.apply`, which latches the fault.

A *condition* (stale IMU, motor fault bits, ...) is found in every state and
listed in ``verdict.active``; it becomes a latched ``verdict.fault`` only in a
state with an active run (ARMED / FOLLOWING / PAUSED).  In IDLE and FINISHED it
is a warning that blocks ``start``; in FAULT it blocks ``reset``.

Each condition's action (stop or e-stop) comes from the fault reaction table,
:data:`daemon.fault_table.FAULT_TABLE`.

The only memory here is the RTK debounce: the time the fix last became good.
:meth:`SafetySupervisor.evaluate` (once per tick) updates it;
:meth:`SafetySupervisor.check` (operator requests) reads it and changes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

from daemon.config import Config
from daemon.fault_table import SafetyAction, action_of
from daemon.faults import FaultCode
from daemon.interlock import deck_allowed
from daemon.states import MachineState
from drivers.freshness import LinkStatus
from drivers.records import MotorFaults

RTK_FIXED = 4  # GGA fix quality "RTK fixed"; every other value counts as degraded


@dataclass(frozen=True, slots=True)
class SafetyInputs:
    state: MachineState
    gnss_t_rx: float | None  # receive time of the last GGA *with a position*; None: never
    fix_quality: int  # quality of the latest GGA (0 none, 1 single, 2 DGPS, 4 fixed, 5 float)
    correction_age_s: float | None  # None: the receiver does not report it
    imu: LinkStatus  # CanInputs.imu_status(now)
    track_fb: LinkStatus
    remote: LinkStatus
    motor_faults: MotorFaults  # from the latest TRACK_FB
    remote_estop: bool  # any REMOTE_CMD frame of this period asked for it, or the last one does
    can_bus_fault: bool  # bus error / bus-off / send failure
    estimator_valid: bool
    gnss_jump_streak: int  # consecutive GNSS epochs the estimator rejected as jumps
    overrun_streak: int  # RateKeeper.overrun_streak
    xte_m: float | None = None  # cross-track error while FOLLOWING, None otherwise
    past_end_m: float | None = None  # FOLLOWING: distance beyond the path's end (< 0: before)
    no_progress: str | None = None  # ProgressMonitor's finding while FOLLOWING, None: fine
    engage_problems: tuple[str, ...] = ()  # why the pose is unfit to engage / resume here
    loop_gap_s: float = 0.0  # time since the previous iteration started (a stall shows here)
    motor_mode_mismatch_s: float = 0.0  # DRIVE commanded, TRACK_FB ActualMode not DRIVE, for
    motor_mode: str = "DRIVE"  # ... with this ActualMode
    gnss_stale: str | None = None  # drivers.gnss.freshness.UtcMonitor.stale(now): why, or None


@dataclass(frozen=True, slots=True)
class SafetyVerdict:
    action: SafetyAction
    speed_limit_mps: float  # max forward speed: vehicle limit, creep speed, or 0
    fault: FaultCode | None  # the fault to latch now (only in ARMED/FOLLOWING/PAUSED)
    deck_allowed: bool
    ready: bool  # inputs fit to engage (ARMED -> FOLLOWING) or resume
    rtk_fix_held: bool  # RTK fixed, corrections fresh, held for >= rtk.debounce_s
    active: tuple[FaultCode, ...]  # every condition present now, highest priority first
    reasons: tuple[str, ...]  # one line per condition / limitation, empty when all is well


_S = MachineState
_RUN_STATES = frozenset({_S.ARMED, _S.FOLLOWING, _S.PAUSED})
_MOTOR_FAULTS = (
    (MotorFaults.OVERCURRENT, FaultCode.MOTOR_OVERCURRENT),
    (MotorFaults.STALL, FaultCode.MOTOR_STALL),
    (MotorFaults.OVERTEMP, FaultCode.MOTOR_OVERTEMP),
    (MotorFaults.CMD_TIMEOUT, FaultCode.MOTOR_CMD_TIMEOUT),
)
_LINK_FAULTS = {
    "IMU": {LinkStatus.STALE: FaultCode.IMU_TIMEOUT, LinkStatus.NEVER: FaultCode.IMU_TIMEOUT,
            LinkStatus.CRC: FaultCode.IMU_CRC, LinkStatus.COUNTER: FaultCode.IMU_COUNTER},
    "TRACK_FB": {LinkStatus.STALE: FaultCode.TRACK_FB_TIMEOUT,
                 LinkStatus.NEVER: FaultCode.TRACK_FB_TIMEOUT,
                 LinkStatus.CRC: FaultCode.TRACK_FB_CRC,
                 LinkStatus.COUNTER: FaultCode.TRACK_FB_COUNTER},
}


class SafetySupervisor:
    """Evaluates the safety table each tick; see the module docstring and docs/safety.md."""

    def __init__(self, cfg: Config):
        self._cfg = cfg
        self._good_since: float | None = None  # when the current good-fix spell began

    def evaluate(self, inputs: SafetyInputs, now: float) -> SafetyVerdict:
        """The loop's evaluation of this tick (updates the RTK debounce)."""
        verdict, self._good_since = self._verdict(inputs, now)
        return verdict

    def check(self, inputs: SafetyInputs, now: float) -> SafetyVerdict:
        """The same evaluation for an operator request: reads the debounce, changes nothing."""
        return self._verdict(inputs, now)[0]

    def _verdict(self, inputs: SafetyInputs, now: float) -> tuple[SafetyVerdict, float | None]:
        cfg = self._cfg
        state = inputs.state
        conditions = self._conditions(inputs, now)
        active = tuple(code for code, _ in conditions)
        reasons = [why for _, why in conditions]

        gnss_fresh = (inputs.gnss_t_rx is not None
                      and now - inputs.gnss_t_rx <= cfg.timeouts.gnss_s)
        fixed = inputs.fix_quality == RTK_FIXED
        age_ok = (inputs.correction_age_s is None
                  or inputs.correction_age_s <= cfg.rtk.max_correction_age_s)
        good_since = self._good_since
        if gnss_fresh and fixed and age_ok:
            if good_since is None:
                good_since = now
        else:
            good_since = None
        held = good_since is not None and now - good_since >= cfg.rtk.debounce_s

        if state in (_S.FOLLOWING, _S.PAUSED) and not inputs.estimator_valid:
            active += (FaultCode.INTERNAL,)
            reasons.append("estimator invalid")
        if state is _S.FOLLOWING and not held and cfg.rtk.policy == "stop" and gnss_fresh:
            if not fixed:
                active += (FaultCode.RTK_LOST,)
                reasons.append(f"RTK fix lost (quality {inputs.fix_quality}, policy stop)")
            elif not age_ok:
                active += (FaultCode.CORRECTION_AGE,)
                reasons.append(f"correction age {inputs.correction_age_s:.1f} s > "
                               f"{cfg.rtk.max_correction_age_s:g} s (policy stop)")

        strongest = action_of(active)
        if strongest is SafetyAction.ESTOP or state is _S.ESTOP:
            action, limit = SafetyAction.ESTOP, 0.0
        elif active or state is not _S.FOLLOWING:
            action, limit = SafetyAction.STOP, 0.0
        elif held:
            action, limit = SafetyAction.NONE, cfg.vehicle.max_speed_mps
        elif cfg.rtk.policy == "creep":
            action, limit = SafetyAction.CREEP, cfg.rtk.creep_speed_mps
            reasons.append(self._degraded_reason(inputs, fixed, age_ok))
        else:  # policy stop, fix good again but not yet held: hold still, nothing to latch
            action, limit = SafetyAction.STOP, 0.0
            reasons.append(f"RTK fix not yet held {cfg.rtk.debounce_s:g} s")

        latch = state in _RUN_STATES and strongest is SafetyAction.STOP
        fault = active[0] if active and latch else None
        engage_ok = not inputs.engage_problems
        not_ready = bool(active) or not inputs.estimator_valid or not held or not engage_ok
        if state in (_S.ARMED, _S.PAUSED) and not_ready and not active:
            reasons.append("waiting: " + ("estimator invalid" if not inputs.estimator_valid
                                          else f"RTK fix not yet held {cfg.rtk.debounce_s:g} s"
                                          if not held else "; ".join(inputs.engage_problems)))
        return SafetyVerdict(
            action=action,
            speed_limit_mps=limit,
            fault=fault,
            deck_allowed=deck_allowed(state, held, bool(active)),
            ready=not not_ready,
            rtk_fix_held=held,
            active=active,
            reasons=tuple(reasons),
        ), good_since

    # ------------------------------------------------------------------ rules

    def _conditions(self, i: SafetyInputs, now: float) -> list[tuple[FaultCode, str]]:
        """Every fault condition present now, in priority order (the first one is latched)."""
        cfg = self._cfg
        found: list[tuple[FaultCode, str]] = []
        remote_required = cfg.timeouts.remote_s > 0
        if i.remote_estop:
            found.append((FaultCode.ESTOP, "REMOTE_CMD e-stop"))
        elif remote_required and i.remote in (LinkStatus.STALE, LinkStatus.NEVER):
            found.append((FaultCode.ESTOP, f"REMOTE_CMD link {i.remote.value} (remote required)"))
        if i.can_bus_fault:
            found.append((FaultCode.CAN_BUS, "CAN bus fault"))
        for bit, code in _MOTOR_FAULTS:
            if i.motor_faults & bit:
                found.append((code, f"motor controller reports {bit.name}"))
        for name, health in (("TRACK_FB", i.track_fb), ("IMU", i.imu)):
            if health is not LinkStatus.OK:
                found.append((_LINK_FAULTS[name][health], f"{name} link {health.value}"))
        if i.remote is LinkStatus.CRC:
            found.append((FaultCode.REMOTE_CRC, "REMOTE_CMD bad CRC"))
        elif i.remote is LinkStatus.COUNTER:
            found.append((FaultCode.REMOTE_COUNTER, "REMOTE_CMD counter jump"))
        if i.gnss_t_rx is None:
            found.append((FaultCode.GNSS_TIMEOUT, "no GNSS position epoch yet"))
        elif now - i.gnss_t_rx > cfg.timeouts.gnss_s:
            found.append((FaultCode.GNSS_TIMEOUT, f"no GNSS position epoch for "
                          f"{now - i.gnss_t_rx:.2f} s > {cfg.timeouts.gnss_s:g} s"))
        if i.gnss_stale is not None:
            found.append((FaultCode.GNSS_STALE, i.gnss_stale))
        if i.gnss_jump_streak >= cfg.safety.max_gnss_jumps:
            found.append((FaultCode.GNSS_JUMP, f"{i.gnss_jump_streak} GNSS jumps in a row"))
        if i.overrun_streak >= cfg.loop.overrun_streak_limit:
            found.append((FaultCode.LOOP_OVERRUN, f"{i.overrun_streak} loop overruns in a row"))
        if i.loop_gap_s > cfg.loop.max_stall_s:
            found.append((FaultCode.LOOP_OVERRUN, f"loop stalled {i.loop_gap_s:.2f} s > "
                          f"{cfg.loop.max_stall_s:g} s"))
        if i.state is _S.FOLLOWING and i.xte_m is not None and not (
                abs(i.xte_m) <= cfg.safety.max_xte_m):  # NaN counts as off path
            found.append((FaultCode.OFF_PATH, f"cross-track error {i.xte_m:.2f} m > "
                          f"{cfg.safety.max_xte_m:g} m"))
        if i.state is _S.FOLLOWING and i.past_end_m is not None and not (
                i.past_end_m <= cfg.safety.past_end_margin_m):  # NaN counts as past the end
            found.append((FaultCode.PAST_PATH_END, f"{i.past_end_m:.2f} m beyond the path's end "
                          f"> {cfg.safety.past_end_margin_m:g} m"))
        if i.state is _S.FOLLOWING and i.motor_mode_mismatch_s > cfg.safety.motor_mode_grace_s:
            found.append((FaultCode.NO_PROGRESS, f"no progress: motor controller in "
                          f"{i.motor_mode} for {i.motor_mode_mismatch_s:.2f} s while DRIVE is "
                          "commanded"))
        if i.state is _S.FOLLOWING and i.no_progress is not None:
            found.append((FaultCode.NO_PROGRESS, f"no progress: {i.no_progress}"))
        return found

    def _degraded_reason(self, i: SafetyInputs, fixed: bool, age_ok: bool) -> str:
        rtk = self._cfg.rtk
        if not fixed:
            why = f"fix quality {i.fix_quality}"
        elif not age_ok:
            why = f"correction age {i.correction_age_s:.1f} s"
        else:
            why = f"RTK fix not yet held {rtk.debounce_s:g} s"
        return f"creep at {rtk.creep_speed_mps:g} m/s: {why}"
