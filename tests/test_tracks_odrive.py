"""The ODrive CANSimple adapter, checked against the published DBC (dbc/odrive-cansimple.dbc,
as ODrive ships it): what it sends decodes there as the messages and values meant, and
what an ODrive sends (encoded there) reads as the feedback meant."""

from __future__ import annotations

import math

import can
import cantools
import pytest
from helpers import feed_garbage
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.config import Config, ConfigError, parse_config
from daemon.core.tracks import make_track_drive
from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.freshness import LinkStatus
from drivers.odrive import ODRIVE_DBC_PATH, ODriveDrive
from drivers.values import DriveMode, FaultCode, MotorFaults

PUBLISHED = cantools.database.load_file(str(ODRIVE_DBC_PATH))  # not through the adapter's code
CFG = parse_config({"tracks": {"adapter": "odrive",
                               "drivetrain": {"gear_ratio": 20.0, "sprocket_radius_m": 0.08}}})
OD, DT = CFG.tracks.odrive, CFG.tracks.drivetrain
TURNS_PER_M = DT.gear_ratio / (2 * math.pi * DT.sprocket_radius_m)


def drive() -> ODriveDrive:
    d = make_track_drive(CFG, CanInputs(InputTimeouts(0.05, 0.1, 0.0)))
    assert isinstance(d, ODriveDrive)
    return d


def odrive_frame(name: str, **signals: float) -> can.Message:
    m = PUBLISHED.get_message_by_name(name)
    return can.Message(arbitration_id=m.frame_id, data=m.encode(signals), is_extended_id=False)


def heartbeat(node: int, state: int = 8, error: int = 0) -> can.Message:
    return odrive_frame(f"Axis{node}_Heartbeat", Axis_Error=error, Axis_State=state,
                        Motor_Error_Flag=0, Encoder_Error_Flag=0, Controller_Error_Flag=0,
                        Trajectory_Done_Flag=0)


def encoder(node: int, vel: float) -> can.Message:
    return odrive_frame(f"Axis{node}_Get_Encoder_Estimates", Pos_Estimate=0.0, Vel_Estimate=vel)


def decoded(frames: list[can.Message]) -> list[tuple[str, dict]]:
    return [(PUBLISHED.get_message_by_frame_id(f.arbitration_id).name,
             dict(PUBLISHED.decode_message(f.arbitration_id, f.data, decode_choices=False)))
            for f in frames]


def test_set_input_vel_per_axis_in_motor_turns_with_the_direction_signs() -> None:
    d = drive()
    for node, state in ((0, 8), (1, 8)):
        d.feed(heartbeat(node, state), 0.0)
    frames = d.command(0.01, 0.01, DriveMode.DRIVE, 0.02)
    assert frames is not None and all(not f.is_extended_id for f in frames)
    out = decoded(frames)
    assert [n for n, _ in out] == ["Axis0_Set_Input_Vel", "Axis1_Set_Input_Vel"]
    left, right = out[0][1]["Input_Vel"], out[1][1]["Input_Vel"]
    assert left == pytest.approx(d.last.left_mps * TURNS_PER_M, rel=1e-6) and left > 0
    assert right == pytest.approx(-d.last.right_mps * TURNS_PER_M, rel=1e-6)  # right_sign -1


def test_arms_an_idle_axis_and_clears_an_error_on_stop() -> None:
    d = drive()
    d.feed(heartbeat(0, state=1), 0.0)  # IDLE, no error
    d.feed(heartbeat(1, state=1, error=0x800), 0.0)  # WATCHDOG_TIMER_EXPIRED
    names = [n for n, s in decoded(d.command(0.0, 0.0, DriveMode.STOP, 0.02) or [])]
    assert names == ["Axis0_Set_Axis_State", "Axis0_Set_Input_Vel", "Axis1_Clear_Errors",
                     "Axis1_Set_Input_Vel"]
    state = decoded(d.command(0.0, 0.0, DriveMode.STOP, 0.02) or [])[0][1]
    assert state == {"Axis_Requested_State": 8}  # CLOSED_LOOP_CONTROL
    fb = d.feedback
    assert fb is not None and fb.faults == MotorFaults.CMD_TIMEOUT and fb.mode is DriveMode.STOP


def test_a_stop_still_ramping_down_never_re_arms_an_axis_its_watchdog_stopped() -> None:
    """After mowerd stalled, the watchdog left both axes IDLE; a STOP that still carries the
    ramp's speed must not put them back into closed loop at that speed (the tracks would
    move again).  The STOP at zero arms them, to hold the machine at rest."""
    d = drive()
    for node in (0, 1):
        d.feed(heartbeat(node), 0.0)  # CLOSED_LOOP_CONTROL
    for _ in range(50):
        d.command(0.5, 0.5, DriveMode.DRIVE, 0.02)
    for node in (0, 1):
        d.feed(heartbeat(node, state=1), 1.0)  # IDLE after the watchdog, error cleared
    ramp = decoded(d.command(0.0, 0.0, DriveMode.STOP, 0.02) or [])
    assert d.last.mode is DriveMode.STOP and d.last.left_mps > 0.0  # still ramping down
    assert [n for n, _ in ramp] == ["Axis0_Set_Input_Vel", "Axis1_Set_Input_Vel"]
    d.reset()  # the tracks known at rest
    held = decoded(d.command(0.0, 0.0, DriveMode.STOP, 0.02) or [])
    assert [n for n, _ in held] == ["Axis0_Set_Axis_State", "Axis0_Set_Input_Vel",
                                    "Axis1_Set_Axis_State", "Axis1_Set_Input_Vel"]


@pytest.mark.parametrize(("error", "faults"), [
    (0x40, MotorFaults.OVERCURRENT), (0x40000, MotorFaults.OVERTEMP),
    (0x800, MotorFaults.CMD_TIMEOUT), (0x200, MotorFaults.STALL), (0, MotorFaults.NONE)])
def test_axis_errors_map_to_motor_faults(error: int, faults: MotorFaults) -> None:
    d = drive()
    d.feed(heartbeat(0, error=error), 0.0)
    d.feed(heartbeat(1), 0.0)
    assert d.feedback is not None and d.feedback.faults == faults


def test_encoder_estimates_are_the_measured_speeds_and_both_axes_must_be_fresh() -> None:
    d = drive()
    for t in (0.0, 0.01):
        for node in (0, 1):
            d.feed(heartbeat(node), t)
        d.feed(encoder(0, 2.0 * TURNS_PER_M), t)
        d.feed(encoder(1, -2.0 * TURNS_PER_M), t)
    fb = d.feedback
    assert fb is not None and fb.left_mps == pytest.approx(2.0)
    assert fb.right_mps == pytest.approx(2.0)
    assert fb.mode is DriveMode.DRIVE and d.status(0.05) is LinkStatus.OK
    assert d.status(0.01 + OD.encoder_timeout_s + 0.01) is LinkStatus.STALE  # encoder rate
    d.feed(encoder(0, 0.0), 0.2)
    d.feed(encoder(1, 0.0), 0.2)
    assert d.status(0.2) is LinkStatus.OK
    assert d.status(0.01 + OD.heartbeat_timeout_s + 0.01) is LinkStatus.STALE  # heartbeats


def test_a_garbled_heartbeat_is_a_protocol_fault_saying_what_to_check() -> None:
    d = drive()
    assert d.feed(can.Message(arbitration_id=0x001, data=b"\x00\x00", is_extended_id=False), 0.0)
    problem = d.problem()
    assert problem is not None and problem[0] is FaultCode.TRACK_PROTOCOL
    assert "node 0" in problem[1] and "CANSimple" in problem[1]
    d.acknowledge()
    assert d.problem() is None
    d.feed(heartbeat(0, state=99), 0.0)  # not an axis state
    assert d.problem() is not None and d.problem()[0] is FaultCode.TRACK_PROTOCOL


def test_a_native_track_fb_is_the_wrong_protocol_and_an_unknown_node_is_named() -> None:
    d = drive()
    native = can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False)
    assert not d.feed(native, 0.0)  # CanInputs counts it too
    problem = d.problem()
    assert problem is not None and problem[0] is FaultCode.TRACK_PROTOCOL
    assert 'tracks.adapter = "mowerd"' in problem[1]
    d = drive()
    assert d.feed(heartbeat(5), 0.0)
    problem = d.problem()
    assert problem is not None and problem[0] is FaultCode.TRACK_UNKNOWN_NODE
    assert "node 5" in problem[1] and "tracks.odrive.left_node_id" in problem[1]


def test_native_frames_on_shared_ids_are_left_to_can_inputs() -> None:
    d = drive()  # IMU_ACCEL 0x110 = node 8, cmd 0x10: not a heartbeat or encoder estimate
    assert not d.feed(can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False), 0.0)
    assert d.problem() is None


def test_a_missing_dbc_file_is_a_config_error_naming_the_key(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"tracks\.odrive\.dbc: no such file"):
        parse_config({"tracks": {"adapter": "odrive", "odrive": {"dbc": str(tmp_path / "x")}}})
    assert Config().tracks.odrive.dbc == "shipped"


frames_near_the_axes = st.lists(st.tuples(
    st.integers(0, 9 << 5),  # every command of nodes 0..8 (8: the native ids)
    st.binary(max_size=8), st.booleans(), st.sampled_from(["data", "remote", "error"]),
    st.floats(-1.0, 10.0)), max_size=30)


@settings(max_examples=200, deadline=None)
@given(frames_near_the_axes, st.floats(allow_nan=True, allow_infinity=True),
       st.floats(allow_nan=True, allow_infinity=True))
def test_garbage_frames_never_raise_and_the_feedback_stays_finite(
        frames: list[tuple[int, bytes, bool, str, float]], left: float, right: float) -> None:
    feed_garbage(drive(), frames, left, right)
