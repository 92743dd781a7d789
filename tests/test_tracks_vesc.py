"""The VESC adapter against the packet layout of the VESC firmware's published source
(vedderb/bldc: datatypes.h CAN_PACKET_ID; comm_can.c comm_can_send_status1/4 and the
CAN_PACKET_SET_* handlers; buffer.c big-endian).  The expected bytes are written out by
hand from that source, not through the adapter's layout table."""

from __future__ import annotations

import math

import can
import pytest
from helpers import feed_garbage
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.config import parse_config
from daemon.core.tracks import make_track_drive
from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.freshness import LinkStatus
from drivers.values import DriveMode, FaultCode, MotorFaults
from drivers.vesc import VescDrive

CFG = parse_config({"tracks": {"adapter": "vesc",
                               "drivetrain": {"gear_ratio": 20.0, "sprocket_radius_m": 0.08}}})
VC, DT = CFG.tracks.vesc, CFG.tracks.drivetrain
ERPM_PER_MPS = 60 * VC.pole_pairs * DT.gear_ratio / (2 * math.pi * DT.sprocket_radius_m)


def drive() -> VescDrive:
    d = make_track_drive(CFG, CanInputs(InputTimeouts(0.05, 0.1, 0.0)))
    assert isinstance(d, VescDrive)
    return d


def status1(cid: int, erpm: int, current_x10: int, duty_x1000: int) -> can.Message:
    """comm_can_send_status1: int32 ERPM, int16 current*10, int16 duty*1000, big-endian,
    id = CAN_PACKET_STATUS (9) << 8 | controller id."""
    data = (erpm.to_bytes(4, "big", signed=True) + current_x10.to_bytes(2, "big", signed=True)
            + duty_x1000.to_bytes(2, "big", signed=True))
    return can.Message(arbitration_id=9 << 8 | cid, data=data, is_extended_id=True)


def test_set_rpm_is_an_extended_int32_erpm_per_controller() -> None:
    d = drive()
    frames = d.command(0.01, 0.01, DriveMode.DRIVE, 0.02)
    assert frames is not None
    assert [(f.arbitration_id, f.is_extended_id, len(f.data)) for f in frames] == [
        (3 << 8 | VC.left_id, True, 4), (3 << 8 | VC.right_id, True, 4)]  # CAN_PACKET_SET_RPM
    left = int.from_bytes(frames[0].data, "big", signed=True)
    right = int.from_bytes(frames[1].data, "big", signed=True)
    assert left == round(d.last.left_mps * ERPM_PER_MPS) and left > 0
    assert right == -round(d.last.right_mps * ERPM_PER_MPS)  # right_sign -1


def test_estop_is_set_current_brake_in_milliamps() -> None:
    frames = drive().command(0.5, 0.5, DriveMode.ESTOP, 0.02)
    assert frames is not None
    assert [f.arbitration_id for f in frames] == [2 << 8 | VC.left_id, 2 << 8 | VC.right_id]
    assert int.from_bytes(frames[0].data, "big", signed=True) == round(VC.brake_current_a * 1000)


def test_status_is_the_feedback_and_its_freshness() -> None:
    d = drive()
    assert d.status(0.0) is LinkStatus.NEVER
    erpm = round(0.8 * ERPM_PER_MPS)
    assert d.feed(status1(VC.left_id, erpm, 123, 456), 1.0)
    assert d.feed(status1(VC.right_id, -erpm, -50, -456), 1.0)
    fb = d.feedback
    assert fb is not None and fb.left_mps == pytest.approx(0.8, abs=1e-3)
    assert fb.right_mps == pytest.approx(0.8, abs=1e-3) and fb.faults == MotorFaults.NONE
    assert d.left.current_a == pytest.approx(12.3) and d.left.duty == pytest.approx(0.456)
    assert d.status(1.0 + VC.status_timeout_s - 0.01) is LinkStatus.OK
    assert d.status(1.0 + VC.status_timeout_s + 0.01) is LinkStatus.STALE


def test_status4_temperatures_and_status1_current_raise_motor_faults() -> None:
    d = drive()
    d.feed(status1(VC.left_id, 0, round(VC.current_limit_a * 10) + 10, 0), 0.0)
    d.feed(status1(VC.right_id, 0, 0, 0), 0.0)
    assert d.feedback is not None and d.feedback.faults == MotorFaults.OVERCURRENT
    # comm_can_send_status4: int16 FET temp*10, motor temp*10, input current*10, pid pos*50
    hot = round((VC.fet_temp_limit_c + 5) * 10).to_bytes(2, "big") + bytes(6)
    d.feed(can.Message(arbitration_id=16 << 8 | VC.right_id, data=hot, is_extended_id=True), 0.0)
    assert d.feedback.faults == MotorFaults.OVERCURRENT | MotorFaults.OVERTEMP


def test_wrong_length_unknown_controller_and_native_frames_are_named_faults() -> None:
    d = drive()
    d.feed(can.Message(arbitration_id=9 << 8 | VC.left_id, data=bytes(5), is_extended_id=True), 0)
    assert d.problem() is not None and d.problem()[0] is FaultCode.TRACK_PROTOCOL
    d = drive()
    d.feed(status1(42, 0, 0, 0), 0.0)
    problem = d.problem()
    assert problem is not None and problem[0] is FaultCode.TRACK_UNKNOWN_NODE
    assert "id 42" in problem[1] and "tracks.vesc.left_id" in problem[1]
    d = drive()
    assert not d.feed(can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False), 0)
    assert d.problem() is not None and 'tracks.adapter = "mowerd"' in d.problem()[1]


frames_near_the_controllers = st.lists(st.tuples(
    st.tuples(st.sampled_from([2, 3, 9, 16, 27, 0, 255]),  # packet ids, then controller ids
              st.sampled_from([VC.left_id, VC.right_id, 0, 255])).map(lambda p: p[0] << 8 | p[1]),
    st.binary(max_size=8), st.booleans(), st.sampled_from(["data", "remote", "error"]),
    st.floats(-1.0, 10.0)), max_size=30)


@settings(max_examples=200, deadline=None)
@given(frames_near_the_controllers, st.floats(allow_nan=True, allow_infinity=True),
       st.floats(allow_nan=True, allow_infinity=True))
def test_garbage_frames_never_raise_and_the_feedback_stays_finite(
        frames: list[tuple[int, bytes, bool, str, float]], left: float, right: float) -> None:
    feed_garbage(drive(), frames, left, right)
