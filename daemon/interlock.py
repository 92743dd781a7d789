"""Cutter deck interlock: the deck (IMPLEMENT_CMD) runs only while following on a good fix."""

from __future__ import annotations

from daemon.states import MachineState


def deck_allowed(state: MachineState, rtk_fix_held: bool, fault_present: bool) -> bool:
    """True only in FOLLOWING, with RTK fixed held for the debounce time and no fault condition.

    Everything else (IDLE, ARMED, PAUSED, FINISHED, FAULT, ESTOP, creeping on a
    float fix, or a fault detected this very tick) switches the deck off at once.
    """
    return state is MachineState.FOLLOWING and rtk_fix_held and not fault_present
