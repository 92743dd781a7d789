"""CanInputs + FrameMonitor: decode, CRC, counter continuity, freshness, garbage frames."""

from __future__ import annotations

import time

import can
from cantools.autosar import compute_profile2_crc
from helpers import can_frame
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.freshness import FrameMonitor, LinkStatus, worst
from drivers.values import DriveMode, MotorFaults

TIMEOUTS = InputTimeouts(imu_s=0.05, track_fb_s=0.1, remote_s=0.2)


def accel(c: int, x: float = 0.1) -> can.Message:
    return can_frame("IMU_ACCEL", {"AccelX": x, "AccelY": -0.2, "AccelZ": 9.81}, c)


def gyro(c: int, z: float = 0.05) -> can.Message:
    return can_frame("IMU_GYRO", {"GyroX": 0.0, "GyroY": 0.001, "GyroZ": z}, c)


def fb(c: int, **faults: int) -> can.Message:
    sig = {"FaultOvercurrent": 0, "FaultStall": 0, "FaultOverTemp": 0, "FaultCmdTimeout": 0,
           "LeftSpeed": 0.5, "RightSpeed": -0.25, "ActualMode": 1, **faults}
    return can_frame("TRACK_FB", sig, c)


def test_imu_pairs_into_samples_and_goes_stale() -> None:
    inp = CanInputs(TIMEOUTS)
    assert inp.imu_status(0.0) is LinkStatus.NEVER
    for i in range(3):
        inp.feed(accel(i, x=0.1 * i), 0.01 * i)
        inp.feed(gyro(i), 0.01 * i)
    samples = inp.drain_imu()
    assert [s.accel[0] for s in samples] == [0.0, 0.1, 0.2]
    assert samples[-1] == inp.latest_imu and samples[-1].t_rx == 0.02
    assert samples[-1].gyro == (0.0, 0.001, 0.05) and samples[-1].accel[2] == 9.81
    assert inp.drain_imu() == []
    assert inp.imu_status(0.07) is LinkStatus.OK
    assert inp.imu_status(0.071) is LinkStatus.STALE
    assert inp.monitors["IMU_ACCEL"].counters.stale_events == 1
    inp.feed(accel(3), 0.08)
    assert inp.imu_status(0.08) is LinkStatus.STALE  # gyro still stale
    inp.feed(gyro(3), 0.08)
    assert inp.imu_status(0.08) is LinkStatus.OK


def test_attitude_decodes_with_validity() -> None:
    inp = CanInputs(TIMEOUTS)
    inp.feed(can_frame("IMU_ATTITUDE", {"AttitudeValid": 1, "Heading": 359.5, "Roll": -1.25,
                                        "Pitch": 2.5}, 0), 1.0)
    att = inp.attitude
    assert att is not None and att.valid and att.heading_deg == 359.5 and att.roll_deg == -1.25
    assert att.t_rx == 1.0 and inp.attitude_status(1.0) is LinkStatus.OK


def test_track_feedback_faults_and_mode() -> None:
    inp = CanInputs(TIMEOUTS)
    inp.feed(fb(0, FaultStall=1, FaultCmdTimeout=1), 2.0)
    f = inp.feedback
    assert f is not None and f.left_mps == 0.5 and f.right_mps == -0.25
    assert f.faults == MotorFaults.STALL | MotorFaults.CMD_TIMEOUT and f.mode is DriveMode.DRIVE
    assert inp.track_fb_status(2.09) is LinkStatus.OK
    assert inp.track_fb_status(2.11) is LinkStatus.STALE


def test_out_of_range_value_with_good_crc_is_a_decode_error() -> None:
    data = bytearray(fb(0).data)
    data[6] |= 0x03  # ActualMode = 3: not a drive mode
    data[0] = compute_profile2_crc(bytes(data), 2)
    inp = CanInputs(TIMEOUTS)
    inp.feed(can.Message(arbitration_id=0x101, data=data, is_extended_id=False), 0.0)
    assert inp.feedback is None and inp.monitors["TRACK_FB"].counters.decode_errors == 1
    assert inp.track_fb_status(0.0) is LinkStatus.CRC


def test_crc_error_is_latched_until_acknowledged_and_data_dropped() -> None:
    inp = CanInputs(TIMEOUTS)
    inp.feed(fb(0), 0.0)
    bad = fb(1, FaultOverTemp=1)
    bad.data[3] ^= 0x10
    inp.feed(bad, 0.02)
    assert inp.feedback is not None and inp.feedback.faults == MotorFaults.NONE
    assert inp.monitors["TRACK_FB"].counters.crc_errors == 1
    inp.feed(fb(1), 0.02)
    assert inp.track_fb_status(0.02) is LinkStatus.CRC  # latched
    inp.acknowledge("TRACK_FB")
    assert inp.track_fb_status(0.02) is LinkStatus.OK


def test_counter_jump_latches_but_keeps_data_repeat_drops_data() -> None:
    inp = CanInputs(TIMEOUTS)
    inp.feed(can_frame("REMOTE_CMD", {"EStop": 0, "Pause": 0, "Resume": 0}, 14), 0.0)
    inp.feed(can_frame("REMOTE_CMD", {"EStop": 0, "Pause": 0, "Resume": 0}, 15), 0.05)
    inp.feed(can_frame("REMOTE_CMD", {"EStop": 0, "Pause": 1, "Resume": 0}, 0), 0.10)  # wraps: ok
    assert inp.remote_status(0.1) is LinkStatus.OK and inp.remote.pause
    inp.feed(can_frame("REMOTE_CMD", {"EStop": 1, "Pause": 0, "Resume": 0}, 5), 0.15)  # jump
    assert inp.remote.estop and inp.remote_status(0.15) is LinkStatus.COUNTER
    inp.feed(can_frame("REMOTE_CMD", {"EStop": 0, "Pause": 0, "Resume": 0}, 5), 0.2)  # repeat
    assert inp.remote.estop  # the repeated frame's data was refused
    c = inp.monitors["REMOTE_CMD"].counters
    assert (c.counter_jumps, c.repeats, c.good) == (1, 1, 4)
    period = inp.drain_remote()
    assert period is not None and period.frames == 4 and period.estop and period.pause
    assert period.last.estop and inp.drain_remote() is None
    inp.acknowledge()
    inp.feed(can_frame("REMOTE_CMD", {"EStop": 0, "Pause": 0, "Resume": 0}, 9), 0.25)
    assert inp.remote_status(0.25) is LinkStatus.OK  # continuity restarts after acknowledge


def test_a_flag_of_0_is_false_and_of_1_true() -> None:
    """The flags have value tables, and cantools' named values are truthy even for 0 (a
    "NOT_REQUESTED" EStop would stop the machine): the records say what the bit says."""
    for v in (0, 1):
        inp = CanInputs(TIMEOUTS)
        inp.feed(can_frame("REMOTE_CMD", {"EStop": v, "Pause": v, "Resume": v}, 0), 0.0)
        inp.feed(can_frame("IMU_ATTITUDE", {"AttitudeValid": v, "Heading": 1.0, "Roll": 0.0,
                                            "Pitch": 0.0}, 0), 0.0)
        inp.feed(can_frame("FUEL", {"FuelLevel": 1.0, "EngineRunning": v}), 0.0)
        inp.feed(fb(0, FaultOvercurrent=v, FaultStall=v, FaultOverTemp=v, FaultCmdTimeout=v),
                 0.0)
        remote, att, fuel, feedback = inp.remote, inp.attitude, inp.fuel, inp.feedback
        assert remote is not None and att is not None and fuel is not None
        assert feedback is not None
        assert (remote.estop, remote.pause, remote.resume) == (bool(v),) * 3
        assert att.valid is bool(v) and fuel.engine_running is bool(v)
        all_faults = MotorFaults.OVERCURRENT | MotorFaults.STALL | MotorFaults.OVERTEMP | \
            MotorFaults.CMD_TIMEOUT
        assert feedback.faults == (all_faults if v else MotorFaults.NONE)


def test_fuel_is_unprotected_and_slow() -> None:
    inp = CanInputs(TIMEOUTS)
    inp.feed(can_frame("FUEL", {"FuelLevel": 250.5, "EngineRunning": 1}), 5.0)
    assert inp.fuel is not None and inp.fuel.level_mm == 250.5 and inp.fuel.engine_running
    assert inp.fuel_status(7.9) is LinkStatus.OK and inp.fuel_status(8.1) is LinkStatus.STALE


def test_wrong_length_foreign_and_error_frames() -> None:
    inp = CanInputs(TIMEOUTS)
    short = accel(0)
    short.data, short.dlc = short.data[:6], 6
    inp.feed(short, 0.0)
    assert inp.monitors["IMU_ACCEL"].counters.decode_errors == 1
    assert inp.imu_status(0.0) is LinkStatus.CRC
    inp.feed(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False), 0.0)
    inp.feed(can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=True), 0.0)
    inp.feed(can_frame("TRACK_CMD", {"LeftSpeed": 0, "RightSpeed": 0, "DriveMode": 0}, 0), 0.0)
    inp.feed(can.Message(arbitration_id=0x4, is_error_frame=True), 0.0)
    assert inp.ignored == 3 and inp.error_frames == 1 and inp.frames == 5


def test_optional_message_never_goes_stale() -> None:
    mon = FrameMonitor("REMOTE_CMD", timeout_s=0.0)
    assert mon.status(0.0) is LinkStatus.NEVER
    assert mon.frame_ok(0.0, 3)
    assert mon.status(1e6) is LinkStatus.OK and mon.age(10.0) == 10.0


def test_worst_ranks_statuses() -> None:
    assert worst(LinkStatus.OK, LinkStatus.STALE) is LinkStatus.STALE
    assert worst(LinkStatus.NEVER, LinkStatus.COUNTER, LinkStatus.OK) is LinkStatus.COUNTER
    assert worst(*LinkStatus) is LinkStatus.CRC


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0x50, 0x100, 0x101, 0x110, 0x111, 0x112, 0x120,
                                           0x130, 0x140, 0x7FF]),
                          st.binary(max_size=8), st.booleans()), max_size=40))
def test_garbage_frames_never_raise(frames) -> None:
    inp = CanInputs(TIMEOUTS)
    for i, (fid, data, ext) in enumerate(frames):
        inp.feed(can.Message(arbitration_id=fid, data=data, is_extended_id=ext), 0.01 * i)
    for name in inp.monitors:
        inp.monitors[name].status(1.0)
    assert inp.frames == len(frames)


def test_pair_split_across_two_polls_pairs_by_bus_timestamp() -> None:
    inp = CanInputs(TIMEOUTS)
    for k in range(4):  # the gyro of every cycle lands in the next poll (20 ms later)
        a, g = accel(k, x=float(k)), gyro(k, z=0.01 * k)
        a.timestamp, g.timestamp = 100.0 + 0.01 * k, 100.0 + 0.01 * k + 0.0002
        inp.feed(a, 0.02 * k)
        inp.feed(g, 0.02 * k + 0.02)
    samples = inp.drain_imu()
    assert [(s.accel[0], round(s.gyro[2], 3)) for s in samples] == [
        (float(k), 0.01 * k) for k in range(4)]


def test_frames_through_a_virtual_bus_reach_the_records() -> None:
    from drivers.canbus import open_virtual_pair

    sender, receiver = open_virtual_pair()
    try:
        for k in range(3):
            sender.send(accel(k), 0.0)
            sender.send(gyro(k), 0.0)
        sender.send(fb(0), 0.0)
        inp = CanInputs(TIMEOUTS)
        received: list[object] = []
        for _ in range(600):  # the virtual bus hands frames over in a thread: wait for all 7
            received += receiver.poll(0.5)
            if len(received) >= 7:
                break
            time.sleep(0.05)
        for msg in received:
            inp.feed(msg, 0.5)
        assert len(inp.drain_imu()) == 3 and inp.feedback is not None
        assert inp.imu_status(0.5) is LinkStatus.OK and inp.track_fb_status(0.5) is LinkStatus.OK
    finally:
        sender.shutdown()
        receiver.shutdown()


def remote(c: int, estop: int = 0, pause: int = 0, resume: int = 0) -> can.Message:
    return can_frame("REMOTE_CMD", {"EStop": estop, "Pause": pause, "Resume": resume}, c % 16)


def test_estop_pulses_in_one_period_are_kept_whatever_follows() -> None:
    """The observed case: five EStop=1 frames, each followed within 1 ms by EStop=0."""
    inp = CanInputs(TIMEOUTS)
    c = 0
    for k in range(5):
        inp.feed(remote(c, estop=1), 0.001 * (2 * k))
        inp.feed(remote(c + 1), 0.001 * (2 * k) + 0.0005)
        c += 2
    period = inp.drain_remote()
    assert period is not None and period.frames == 10
    assert period.estop and not period.last.estop  # the edge counts, the level is released
    assert inp.drain_remote() is None


def test_a_pause_edge_survives_a_flood_of_frames_in_one_period() -> None:
    """More REMOTE_CMD frames in one period than any queue holds: the first one's pause stays."""
    inp = CanInputs(TIMEOUTS)
    inp.feed(remote(0, pause=1), 0.0)
    for c in range(1, 200):
        inp.feed(remote(c), 1e-5 * c)
    period = inp.drain_remote()
    assert period is not None and period.frames == 200 and period.pause and not period.estop


def test_corrupt_remote_frames_do_not_count_as_edges() -> None:
    inp = CanInputs(TIMEOUTS)
    bad = remote(0, estop=1)
    bad.data = bytearray(bad.data)
    bad.data[0] ^= 0xFF  # CRC byte
    inp.feed(bad, 0.0)
    assert inp.drain_remote() is None
    assert inp.remote_status(0.0) is LinkStatus.CRC


def test_statuses_if_acknowledged_do_not_acknowledge() -> None:
    inp = CanInputs(TIMEOUTS)
    inp.feed(accel(0), 0.0)
    inp.feed(gyro(0), 0.0)
    inp.feed(fb(0), 0.0)
    inp.feed(remote(0), 0.0)
    inp.feed(fb(5), 0.01)  # counter jump: latched
    inp.feed(remote(3), 0.01)
    assert inp.track_fb_status(0.02) is LinkStatus.COUNTER
    assert inp.statuses_if_acknowledged(0.02) == (LinkStatus.OK, LinkStatus.OK, LinkStatus.OK)
    assert inp.track_fb_status(0.02) is LinkStatus.COUNTER  # still latched
    assert inp.remote_status(0.02) is LinkStatus.COUNTER
    assert inp.statuses_if_acknowledged(0.5)[:2] == (LinkStatus.STALE, LinkStatus.STALE)
