"""The CAN database is the contract: it loads strictly, dumps, names its values, and matches
the enums."""

from __future__ import annotations

import subprocess
import sys
from enum import IntEnum
from pathlib import Path

import cantools
import pytest
from cantools.database.namedsignalvalue import NamedSignalValue

import dbc
from drivers.e2e import E2ECodec
from drivers.status import StatusBroadcaster
from drivers.tracks import FAULT_BITS
from drivers.values import (
    FIX_QUALITY_NAMES,
    FIX_QUALITY_ORDER,
    DriveMode,
    FaultCode,
    FixQuality,
    MachineState,
    MotorFaults,
)

EXPECTED_FRAMES = {
    "REMOTE_CMD": 0x50,
    "TRACK_CMD": 0x100,
    "TRACK_FB": 0x101,
    "IMU_ACCEL": 0x110,
    "IMU_GYRO": 0x111,
    "IMU_ATTITUDE": 0x112,
    "FUEL": 0x120,
    "MOWERD_STATUS": 0x130,
    "IMPLEMENT_CMD": 0x140,
}
EXPECTED_CYCLE_MS = {
    "TRACK_CMD": 20, "TRACK_FB": 20, "IMU_ACCEL": 10, "IMU_GYRO": 10, "IMU_ATTITUDE": 10,
    "FUEL": 1000, "MOWERD_STATUS": 100, "IMPLEMENT_CMD": 100,
}
# (frame, signal, the Python enum of its value table)
ENUMERATED: list[tuple[str, str, type[IntEnum]]] = [
    ("TRACK_CMD", "DriveMode", DriveMode),
    ("TRACK_FB", "ActualMode", DriveMode),
    ("MOWERD_STATUS", "State", MachineState),
    ("MOWERD_STATUS", "FaultCode", FaultCode),
    ("MOWERD_STATUS", "FixQuality", FixQuality),
]
PROTECTED = {"REMOTE_CMD", "TRACK_CMD", "TRACK_FB", "IMU_ACCEL", "IMU_GYRO", "IMU_ATTITUDE",
             "IMPLEMENT_CMD"}


def test_loads_strict_with_expected_frames() -> None:
    db = cantools.database.load_file(str(dbc.DBC_PATH), strict=True)
    assert {m.name: m.frame_id for m in db.messages} == EXPECTED_FRAMES
    assert all(m.length == 8 and not m.is_extended_frame for m in db.messages)


def test_cantools_dump_lists_every_frame() -> None:
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(dbc.DBC_PATH)],
                         capture_output=True, text=True, check=True).stdout
    for name in EXPECTED_FRAMES:
        assert f"Name:           {name}" in out


def test_every_signal_and_message_is_documented_and_timed() -> None:
    db = dbc.load_database()
    for msg in db.messages:
        assert msg.comment, msg.name
        assert msg.cycle_time and msg.cycle_time > 0, msg.name
        assert "GenMsgCycleTime" in msg.dbc.attributes, msg.name
        for sig in msg.signals:
            assert sig.comment, f"{msg.name}.{sig.name}"
    for name, ms in EXPECTED_CYCLE_MS.items():
        assert db.get_message_by_name(name).cycle_time == ms


def test_safety_frames_carry_e2e_layout() -> None:
    db = dbc.load_database()
    data_ids = set()
    for name in PROTECTED:
        msg = db.get_message_by_name(name)
        crc, counter = msg.get_signal_by_name("CRC"), msg.get_signal_by_name("Counter")
        assert (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 4), name
        data_ids.add(msg.dbc.attributes["E2EDataID"].value)
    assert len(data_ids) == len(PROTECTED)  # a frame copied onto another ID is detected


def test_track_speed_resolution_and_range() -> None:
    db = dbc.load_database()
    for frame in ("TRACK_CMD", "TRACK_FB"):
        for side in ("LeftSpeed", "RightSpeed"):
            sig = db.get_message_by_name(frame).get_signal_by_name(side)
            assert sig.is_signed and sig.scale <= 0.001 and sig.unit == "m/s"
            assert sig.minimum <= -2.0 and sig.maximum >= 2.0


def _choices(frame: str, signal: str) -> dict[int, str]:
    sig = dbc.load_database().get_message_by_name(frame).get_signal_by_name(signal)
    return {int(k): str(v) for k, v in (sig.choices or {}).items()}


@pytest.mark.parametrize(("frame", "signal", "enum"), ENUMERATED,
                         ids=[f"{f}.{s}" for f, s, _ in ENUMERATED])
def test_value_tables_equal_the_enums_both_ways(frame: str, signal: str,
                                                enum: type[IntEnum]) -> None:
    """Every member in the DBC under its value and name, and every DBC value in the enum."""
    assert _choices(frame, signal) == {m.value: m.name for m in enum}
    sig = dbc.load_database().get_message_by_name(frame).get_signal_by_name(signal)
    assert sig.minimum == min(enum) and sig.maximum >= max(enum)


def test_every_enumeration_and_flag_has_a_value_table() -> None:
    """Each signal that is not a quantity (no unit) names its values, except the E2E and
    heartbeat counters; a flag names its 0 and its 1, every other table is an enum's."""
    enumerated = {(f, s) for f, s, _ in ENUMERATED}
    for msg in dbc.load_database().messages:
        for sig in msg.signals:
            where = f"{msg.name}.{sig.name}"
            if sig.unit or sig.name in ("CRC", "Counter", "Heartbeat"):
                assert not sig.choices, where
            elif sig.length == 1:
                assert set(_choices(msg.name, sig.name)) == {0, 1}, where
            else:
                assert (msg.name, sig.name) in enumerated, where


def test_fix_quality_names_and_order_cover_the_enum() -> None:
    assert set(FIX_QUALITY_NAMES) == set(FIX_QUALITY_ORDER) == set(FixQuality)
    assert len(FIX_QUALITY_ORDER) == len(FixQuality)


def test_track_fb_fault_flags_are_the_motor_fault_bits() -> None:
    fb = dbc.load_database().get_message_by_name("TRACK_FB")
    assert {name for name, _ in FAULT_BITS} == \
        {s.name for s in fb.signals if s.name.startswith("Fault")}
    assert sorted(bit for _, bit in FAULT_BITS) == sorted(MotorFaults)  # NONE is no bit


def test_cantools_decode_shows_the_names() -> None:
    """What an operator sees in ``cantools decode`` (and a candump viewer) of a frame mowerd
    sent: the names of the value tables, not their numbers."""
    msg = StatusBroadcaster().encode(MachineState.FOLLOWING, FaultCode.RTK_LOST, 0.1, 5.0,
                                     FixQuality.RTK_FLOAT, telemetry_degraded=True)
    assert msg is not None
    line = f"(0.000000) vcan0 {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}\n"
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                          str(dbc.DBC_PATH)], input=line, capture_output=True, text=True,
                         check=True).stdout
    for shown in ("State: FOLLOWING", "FaultCode: RTK_LOST", "FixQuality: RTK_FLOAT",
                  "TelemetryDegraded: DEGRADED", "Heartbeat: 0"):
        assert shown in out, out


def test_the_codec_decodes_numbers_where_cantools_would_name_them() -> None:
    """A real encoded frame of every message, all values 0: cantools' default decode gives a
    NamedSignalValue (truthy even for 0: ``bool()`` of a named "NOT_REQUESTED" EStop is
    True), the daemon's codec the plain number."""
    db = dbc.load_database()
    codec = E2ECodec(db)
    for msg in db.messages:
        values = {s.name: 0 for s in msg.signals if s.name not in ("CRC", "Counter")}
        data = codec.encode(msg.name, values, 0 if codec.is_protected(msg.name) else None)
        named = db.decode_message(msg.frame_id, data)
        plain = codec.decode(msg.frame_id, data).signals
        assert isinstance(named, dict)
        for sig in msg.signals:
            if sig.choices:
                value = named[sig.name]
                assert isinstance(value, NamedSignalValue) and bool(value)
                assert value.name == sig.choices[0]
                assert type(plain[sig.name]) is int and plain[sig.name] == 0, sig.name


def test_dbc_documents_counter_and_crc_rule() -> None:
    text = Path(dbc.DBC_PATH).read_text()
    for phrase in ("E2E Profile 2", "CRC-8H2F", "E2EDataID", "wraps 15 -> 0", "counter jump"):
        assert phrase in text


def test_docs_frame_tables_match_the_dbc() -> None:
    from dbc import reference

    assert reference.main(["--check"]) == 0, "run: python -m dbc.reference"
    doc = reference.DOC_PATH.read_text()
    for msg in dbc.load_database().messages:
        for sig in msg.signals:
            assert f"| `{msg.name}` | `{sig.name}` |" in doc
    for phrase in ("CRC-8H2F", "E2EDataID", "wraps 15 -> 0", "latched"):
        assert phrase in doc
