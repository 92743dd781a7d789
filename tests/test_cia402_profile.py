"""CiA 402 as values (drivers/cia402.py) against canopen's own profile tables, and the
frame parsers (statusword, EMCY) against garbage."""

from __future__ import annotations

from canopen.emcy import EMCY_STRUCT
from canopen.profiles.p402 import State402
from hypothesis import given
from hypothesis import strategies as st

from drivers.cia402 import (
    CW_FAULT_RESET,
    STATUSWORD_CODING,
    DriveState,
    controlword_towards,
    decode_emcy,
    decode_statusword,
    emcy_fault,
)
from drivers.values import MotorFaults


def test_the_statusword_coding_is_canopens() -> None:
    assert {s.value: coding for s, coding in STATUSWORD_CODING.items()} == State402.SW_MASK


def test_the_controlword_towards_operation_enabled_is_canopens_transition() -> None:
    """For every state, the command canopen's BaseNode402 sends on its way to OPERATION
    ENABLED (its next_state_indirect and transition table)."""
    for state in DriveState:
        nxt = State402.next_state_indirect(state.value)
        if nxt is None or state is DriveState.OPERATION_ENABLED:
            continue
        expected = State402.TRANSITIONTABLE.get((state.value, nxt))
        if expected is None:
            continue  # automatic transitions (NOT READY, FAULT REACTION ACTIVE)
        assert controlword_towards(state, enable=True) == expected, state


def test_the_way_down_is_a_quick_stop_then_disable_voltage() -> None:
    t = State402.TRANSITIONTABLE
    assert controlword_towards(DriveState.OPERATION_ENABLED, enable=False) == \
        t[("OPERATION ENABLED", "QUICK STOP ACTIVE")]
    for state in ("READY TO SWITCH ON", "SWITCHED ON", "QUICK STOP ACTIVE"):
        assert controlword_towards(DriveState(state), enable=False) == \
            t[(state, "SWITCH ON DISABLED")]
    assert controlword_towards(DriveState.FAULT, enable=False) == CW_FAULT_RESET == \
        t[("FAULT", "SWITCH ON DISABLED")]


@given(st.integers(min_value=-(2**40), max_value=2**40))
def test_any_statusword_decodes_as_canopens_table_says(word: int) -> None:
    state = decode_statusword(word)
    if not 0 <= word <= 0xFFFF:
        assert state is None
        return
    matches = [name for name, (mask, value) in State402.SW_MASK.items() if word & mask == value]
    if state is None:
        assert matches == []
    else:
        assert state.value in matches


@given(st.binary(max_size=12))
def test_any_emcy_payload_decodes_or_is_refused(data: bytes) -> None:
    emcy = decode_emcy(data)
    if len(data) != 8:
        assert emcy is None
        return
    assert emcy is not None
    code, register, _ = EMCY_STRUCT.unpack(data)
    assert (emcy.code, emcy.register) == (code, register)
    assert emcy.name.startswith(f"0x{code:04X} ")
    assert emcy.is_reset == (code & 0xFF00 == 0)


def test_emcy_codes_name_the_fault_the_core_reacts_to() -> None:
    assert emcy_fault(0x2310) is MotorFaults.OVERCURRENT
    assert emcy_fault(0x3210) is MotorFaults.OVERCURRENT  # DC link: power stage off
    assert emcy_fault(0x4310) is MotorFaults.OVERTEMP
    assert emcy_fault(0x7121) is MotorFaults.STALL
    assert emcy_fault(0x8611) is MotorFaults.STALL
    assert emcy_fault(0x8130) is MotorFaults.CMD_TIMEOUT  # the drive saw mowerd go silent
    assert emcy_fault(0x0000) is MotorFaults.NONE
    assert emcy_fault(0x5000) is MotorFaults.NONE  # still a FAULT: TRACK_DRIVE names it
    assert decode_emcy(bytes.fromhex("1023010000000000")).name == \
        "0x2310 continuous over-current"
