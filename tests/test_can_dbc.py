"""The CAN database is the contract: it loads strictly, dumps, and matches the enums."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools

import dbc
from drivers.values import FaultCode, MachineState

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


def test_value_tables_equal_enums() -> None:
    status = dbc.load_database().get_message_by_name("MOWERD_STATUS")
    faults = {int(k): str(v) for k, v in status.get_signal_by_name("FaultCode").choices.items()}
    states = {int(k): str(v) for k, v in status.get_signal_by_name("State").choices.items()}
    assert faults == {f.value: f.name for f in FaultCode}
    assert states == {s.value: s.name for s in MachineState}
    assert status.get_signal_by_name("State").maximum >= max(MachineState)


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
