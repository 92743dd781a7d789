"""MOWERD_STATUS and IMPLEMENT_CMD encoders."""

from __future__ import annotations

import math

from helpers import CODEC

from drivers.e2e import CounterCheck, CounterVerdict
from drivers.implement import ImplementCommander
from drivers.status import StatusBroadcaster
from drivers.values import FaultCode, MachineState


def test_status_fields_and_heartbeat() -> None:
    status = StatusBroadcaster()
    beats = []
    for _ in range(18):
        msg = status.encode(MachineState.FOLLOWING, FaultCode.NONE, -0.123, 42.5, 4)
        s = CODEC.decode(msg.arbitration_id, bytes(msg.data)).signals
        beats.append(s["Heartbeat"])
    assert msg.arbitration_id == 0x130
    assert s["State"] == MachineState.FOLLOWING and s["FaultCode"] == 0
    assert s["CrossTrackError"] == -0.123 and s["Progress"] == 42.5 and s["FixQuality"] == 4
    assert beats == [i & 0xF for i in range(18)]


def test_status_saturates_instead_of_failing() -> None:
    status = StatusBroadcaster()
    msg = status.encode(MachineState.FAULT, FaultCode.OFF_PATH, 1e6, math.nan, 12)
    s = CODEC.decode(msg.arbitration_id, bytes(msg.data)).signals
    assert s["FaultCode"] == FaultCode.OFF_PATH and s["State"] == MachineState.FAULT
    assert s["CrossTrackError"] == 32.0 and s["Progress"] == 0.0 and s["FixQuality"] == 9
    assert status.encode_errors == 0


def test_status_carries_the_telemetry_degraded_bit_beside_the_fault_code() -> None:
    status = StatusBroadcaster()
    frames = [status.encode(MachineState.FOLLOWING, FaultCode.NONE, 0.0, 10.0, 4, degraded)
              for degraded in (False, True)]
    ok, degraded = (CODEC.decode(m.arbitration_id, bytes(m.data)).signals for m in frames)
    assert ok["TelemetryDegraded"] == 0 and degraded["TelemetryDegraded"] == 1
    assert degraded["FaultCode"] == 0 and degraded["State"] == MachineState.FOLLOWING
    assert status.encode_errors == 0


def test_implement_command_counter_and_crc() -> None:
    deck = ImplementCommander()
    check = CounterCheck()
    for i in range(20):
        msg = deck.command(i % 3 == 0)
        f = CODEC.decode(msg.arbitration_id, bytes(msg.data))  # raises on a bad CRC
        assert f.name == "IMPLEMENT_CMD" and f.signals["DeckOn"] == int(i % 3 == 0)
        assert check.accept(f.counter) in (CounterVerdict.FIRST, CounterVerdict.OK)
    assert deck.encode_errors == 0
