"""The daemon's operating state: who may move, and what an operator or a fault changes.

::

    IDLE ──start──► ARMED ──engage (inputs ready)──► FOLLOWING ◄──pause/resume──► PAUSED
      ▲  FINISHED ◄────────────── finished ───────────┘
      └── stop (from ARMED/FOLLOWING/PAUSED/FINISHED)

    IDLE ──align (single antenna, no heading)──► ALIGNING ──heading found──► ARMED

    any state that can move ──fault(code)──► FAULT   (latched; reset -> IDLE once the cause is gone)
    any state ──estop──► ESTOP                         (latched; reset -> IDLE once e-stop released)

Only FOLLOWING and ALIGNING (a short, slow, straight creep that finds the heading of a
single-antenna machine, :mod:`daemon.core.alignment`) command motion.  The initial state
is IDLE, so a (re)started daemon never moves without an operator ``start``, and a reset
always lands in IDLE, so every fault or e-stop needs a fresh ``start`` as well.

``start`` is the operator's command (ARMED = "accepted, waiting for the inputs");
``engage`` is the loop's automatic ARMED -> FOLLOWING step, taken on the first
tick the safety supervisor reports the inputs ready (RTK fix held for the
debounce time, estimator valid, no fault).  Every method returns either a
:class:`Transition` or a :class:`Refusal`; both carry a human-readable reason.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

from daemon.commands import OperatorCommand as Op
from daemon.core.safety import FAULTS, ResetRule, SafetyAction, SafetyVerdict
from drivers.values import RUN_STATES, STOP_STATES, FaultCode, MachineState

S = MachineState


@dataclass(frozen=True, slots=True)
class Transition:
    from_state: MachineState
    to_state: MachineState
    reason: str
    fault: FaultCode | None = None  # the latched fault when to_state is FAULT or ESTOP

    @property
    def accepted(self) -> bool:
        return True


@dataclass(frozen=True, slots=True)
class Refusal:
    state: MachineState
    event: str  # an operator command's value (OperatorCommand) or a loop event ("engage", ...)
    reason: str  # e.g. "start refused: no active path"

    @property
    def accepted(self) -> bool:
        return False


Outcome = Transition | Refusal


def _names(codes: Collection[FaultCode]) -> str:
    return ", ".join(c.name for c in codes)


class StateMachine:
    """The latched operating state.  Pure: no clock, no I/O; events are method calls."""

    def __init__(self) -> None:
        self._state = S.IDLE
        self._fault: FaultCode | None = None

    @property
    def state(self) -> MachineState:
        return self._state

    @property
    def fault_code(self) -> FaultCode | None:
        """The latched fault (FAULT: its code; ESTOP: FaultCode.ESTOP; otherwise None)."""
        return self._fault

    @property
    def moving_allowed(self) -> bool:
        return self._state in (S.FOLLOWING, S.ALIGNING)

    # ------------------------------------------------------------------ helpers

    def _go(self, to: MachineState, reason: str, fault: FaultCode | None = None) -> Transition:
        t = Transition(self._state, to, reason, fault)
        self._state = to
        self._fault = fault
        return t

    def _refuse(self, event: str, why: str) -> Refusal:
        return Refusal(self._state, str(event), f"{event} refused: {why}")

    def _follow(self, event: str, src: MachineState, ready: bool, why_not: str,
                reason: str) -> Outcome:
        if self._state is not src:
            return self._refuse(event, f"state {self._state.name}")
        if not ready:
            return self._refuse(event, why_not or "inputs not ready")
        return self._go(S.FOLLOWING, reason)

    # ------------------------------------------------------------------ operator events

    def start(self, has_path: bool, active: Collection[FaultCode] = (),
              unfit: Collection[str] = ()) -> Outcome:
        """Operator start: IDLE/FINISHED with an active path, no fault condition and a pose
        fit to engage (``unfit`` lists why not: distance, heading) -> ARMED."""
        return self._begin(Op.START, S.ARMED, has_path, active, unfit)

    def align(self, has_path: bool, active: Collection[FaultCode] = (),
              unfit: Collection[str] = ()) -> Outcome:
        """Operator start with the alignment creep: as :meth:`start`, ``unfit`` listing why
        the creep may not run here (:func:`daemon.core.alignment.alignment_problems`)
        -> ALIGNING."""
        return self._begin(Op.ALIGN, S.ALIGNING, has_path, active, unfit)

    def _begin(self, event: Op, to: MachineState, has_path: bool,
               active: Collection[FaultCode], unfit: Collection[str]) -> Outcome:
        if self._state not in (S.IDLE, S.FINISHED):
            return self._refuse(event, f"state {self._state.name}")
        if not has_path:
            return self._refuse(event, "no active path")
        if active:
            return self._refuse(event, f"{_names(active)} active")
        if unfit:
            return self._refuse(event, "; ".join(unfit))
        return self._go(to, f"operator {event.value}")

    def aligned(self, heading_deg: float) -> Outcome:
        """The creep found a heading that agrees with the path: ALIGNING -> ARMED (the
        engagement checks decide from here)."""
        if self._state is not S.ALIGNING:
            return self._refuse("aligned", f"state {self._state.name}")
        return self._go(S.ARMED, f"aligned: heading {heading_deg:.1f} deg")

    def pause(self) -> Outcome:
        if self._state is not S.FOLLOWING:
            return self._refuse(Op.PAUSE, f"state {self._state.name}")
        return self._go(S.PAUSED, "operator pause")

    def resume(self, ready: bool, why_not: str = "inputs not ready") -> Outcome:
        """PAUSED -> FOLLOWING, only when the supervisor reports the inputs ready."""
        return self._follow(Op.RESUME, S.PAUSED, ready, why_not, "operator resume")

    def stop(self) -> Outcome:
        """Operator stop: end the run with a controlled stop, back to IDLE."""
        if self._state not in STOP_STATES:
            hint = " (use reset)" if self._state in (S.FAULT, S.ESTOP) else ""
            return self._refuse(Op.STOP, f"state {self._state.name}{hint}")
        return self._go(S.IDLE, "operator stop")

    def reset(self, active: Collection[FaultCode]) -> Outcome:
        """FAULT/ESTOP -> IDLE, refused while the latched cause is still present in ``active``."""
        if self._state not in (S.FAULT, S.ESTOP):
            return self._refuse(Op.RESET, f"state {self._state.name}")
        cause = self._fault if self._state is S.FAULT else FaultCode.ESTOP
        assert cause is not None, "FAULT is only entered with a fault code"
        if cause in active:
            released = FAULTS[cause].reset is ResetRule.ESTOP_RELEASED
            return self._refuse(Op.RESET, "e-stop still engaged" if released
                                else f"{cause.name} persists")
        return self._go(S.IDLE, f"operator reset of {cause.name}")

    # ------------------------------------------------------------------ loop events

    def engage(self, ready: bool, why_not: str = "inputs not ready") -> Outcome:
        """ARMED -> FOLLOWING on the first tick the inputs are ready."""
        return self._follow("engage", S.ARMED, ready, why_not, "inputs ready")

    def finished(self) -> Outcome:
        """The end of the path was reached."""
        if self._state is not S.FOLLOWING:
            return self._refuse("finished", f"state {self._state.name}")
        return self._go(S.FINISHED, "end of path")

    def fault(self, code: FaultCode, detail: str = "") -> Outcome:
        """Latch ``code`` if a run is active; in IDLE/FINISHED it is only a warning."""
        if code in (FaultCode.NONE, FaultCode.ESTOP):
            return self._refuse("fault", f"{code.name} is not a fault code (use estop)")
        if self._state not in RUN_STATES:
            held = f" (latched {self._fault.name})" if self._fault else ""
            return self._refuse("fault", f"{code.name} is a warning in state "
                                         f"{self._state.name}{held}")
        return self._go(S.FAULT, f"fault {code.name}{': ' + detail if detail else ''}", code)

    def estop(self, detail: str = "") -> Outcome:
        """E-stop from every state; latched until released and reset."""
        if self._state is S.ESTOP:
            return self._refuse("estop", "already in ESTOP")
        return self._go(S.ESTOP, f"e-stop{': ' + detail if detail else ''}", FaultCode.ESTOP)

    def apply(self, verdict: SafetyVerdict) -> Outcome | None:
        """The loop's one call per tick: latch e-stop/fault, or engage when ARMED and ready."""
        if verdict.action is SafetyAction.ESTOP and self._state is not S.ESTOP:
            return self.estop("; ".join(verdict.reasons))
        if verdict.fault is not None and self._state in RUN_STATES:
            return self.fault(verdict.fault, "; ".join(verdict.reasons))
        if self._state is S.ARMED and verdict.ready:
            return self.engage(True)
        return None
