"""Motor controller behaviour on the bus: command following, timeout, E2E checks, ESTOP, faults."""

import dataclasses

import pytest
from helpers import CODEC

from hil.plant import Plant, PlantParams
from hil.plant.motor_controller import command_timeout_s

TRACK_CMD, TRACK_FB = CODEC.frame_id("TRACK_CMD"), CODEC.frame_id("TRACK_FB")


class Commander:
    """Plays the daemon: TRACK_CMD at 50 Hz with a rolling counter."""

    def __init__(self, plant: Plant):
        self.plant, self.counter, self.t = plant, 0, 0.0
        self.feedback: list[tuple[float, dict]] = []

    def frame(self, mode: int, left: float, right: float) -> bytes:
        data = CODEC.encode("TRACK_CMD", {"DriveMode": mode, "LeftSpeed": left,
                                          "RightSpeed": right}, self.counter)
        self.counter = (self.counter + 1) & 0xF
        return data

    def run(self, seconds: float, mode: int | None = 1, left: float = 0.0,
            right: float = 0.0, corrupt: bool = False) -> None:
        for _ in range(round(seconds / 0.02)):
            if mode is not None:
                data = self.frame(mode, left, right)
                if corrupt:
                    data = bytes([data[0] ^ 0x5A]) + data[1:]
                self.plant.receive(TRACK_CMD, data, self.t)
            self.t = round(self.t + 0.02, 9)
            for t, fid, data in self.plant.advance(self.t).can_frames:
                if fid == TRACK_FB:
                    self.feedback.append((t, CODEC.decode(fid, data).signals))


def _arm(params: PlantParams | None = None) -> Commander:
    cmd = Commander(Plant(params or PlantParams.g33(), seed=3))
    cmd.run(0.1, mode=0)
    return cmd


def test_drive_follows_commanded_speeds_and_reports_them():
    cmd = _arm()
    cmd.run(3.0, left=0.6, right=0.8)
    truth = cmd.plant.truth
    assert (truth.v_left, truth.v_right) == pytest.approx((0.6, 0.8), abs=1e-3)
    fb = cmd.feedback[-1][1]
    assert fb["ActualMode"] == 1 and fb["FaultCmdTimeout"] == 0
    assert (fb["LeftSpeed"], fb["RightSpeed"]) == pytest.approx((0.6, 0.8), abs=0.03)
    fb_times = [t for t, _ in cmd.feedback]
    assert fb_times[-1] - fb_times[-2] == pytest.approx(0.02)  # 50 Hz


def test_power_up_grace_then_timeout_without_commands():
    cmd = Commander(Plant(PlantParams.g33(), seed=3))
    cmd.run(0.5, mode=None)
    flags = [(round(t, 2), fb["FaultCmdTimeout"]) for t, fb in cmd.feedback]
    assert all(f == 0 for t, f in flags if t <= 0.2) and all(f == 1 for t, f in flags if t > 0.21)


def test_command_timeout_brings_tracks_to_rest_and_latches():
    cmd = _arm()
    cmd.run(2.0, left=0.8, right=0.8)
    t_last = cmd.t - 0.02
    cmd.run(2.0, mode=None)
    flagged = [t for t, fb in cmd.feedback if fb["FaultCmdTimeout"]]
    assert t_last + 0.2 <= flagged[0] <= t_last + 0.2 + 0.03
    assert cmd.plant.truth.v_left == pytest.approx(0.0, abs=1e-3)
    assert cmd.plant.motor.stats.timeouts == 1
    cmd.run(1.0, left=0.8, right=0.8)  # DRIVE alone does not re-arm
    assert cmd.plant.truth.v_left == pytest.approx(0.0, abs=1e-3)
    assert cmd.plant.motor.stats.rejected_latched > 0
    assert cmd.feedback[-1][1]["FaultCmdTimeout"] == 0  # commands are arriving again
    cmd.run(0.1, mode=0)
    cmd.run(2.0, left=0.8, right=0.8)
    assert cmd.plant.truth.v_left == pytest.approx(0.8, abs=1e-3)


def test_bad_crc_and_bad_counter_frames_are_ignored_and_counted():
    cmd = _arm()
    cmd.run(1.0, left=0.5, right=0.5, corrupt=True)
    assert cmd.plant.truth.v_left == 0.0
    assert cmd.plant.motor.stats.bad_crc == 50
    frame = cmd.frame(1, 0.5, 0.5)  # counter jumped past the 50 rejected frames
    for _ in range(20):  # then the same counter over and over: repeats
        cmd.plant.receive(TRACK_CMD, frame, cmd.t)
        cmd.t += 0.02
        cmd.plant.advance(cmd.t)
    assert cmd.plant.motor.stats.bad_counter == 20
    assert cmd.plant.truth.v_left == 0.0


def test_estop_stops_harder_than_stop():
    distances = {}
    for mode in (0, 2):
        cmd = _arm(PlantParams.paper_sim())
        cmd.run(3.0, left=1.0, right=1.0)
        e0 = cmd.plant.truth.e
        cmd.run(2.0, mode=mode)
        assert cmd.plant.truth.v_left == pytest.approx(0.0, abs=1e-6)
        assert cmd.feedback[-1][1]["ActualMode"] == mode
        distances[mode] = cmd.plant.truth.e - e0
    assert distances[2] < 0.6 * distances[0]


def test_injected_motor_fault_sets_its_bit_and_stops():
    cmd = _arm()
    cmd.run(1.0, left=0.5, right=0.5)
    cmd.plant.set_fault("motor-overtemp", True)
    cmd.run(1.0, left=0.5, right=0.5)
    fb = cmd.feedback[-1][1]
    assert fb["FaultOverTemp"] == 1 and fb["FaultStall"] == 0 and fb["ActualMode"] == 0
    assert cmd.plant.truth.v_left == pytest.approx(0.0, abs=1e-3)
    cmd.plant.set_fault("motor-overtemp", False)
    cmd.run(0.1, mode=0)
    assert cmd.feedback[-1][1]["FaultOverTemp"] == 0


def test_feedback_loss_silences_track_fb_only():
    cmd = _arm()
    cmd.plant.set_fault("feedback-loss", True)
    n = len(cmd.feedback)
    cmd.run(1.0, left=0.5, right=0.5)
    assert len(cmd.feedback) == n and cmd.plant.truth.v_left == pytest.approx(0.5, abs=0.01)


def test_command_timeout_in_measured_periods():
    assert command_timeout_s(0.2, 0.0, [1.0] * 10) == 0.2  # off: the fixed timeout
    assert command_timeout_s(0.2, 10.0, []) == 0.2
    assert command_timeout_s(0.2, 10.0, [0.01] * 32) == 0.2  # fast sender: the floor holds
    intervals = [0.1] * 29 + [5.0] * 3  # three stalls in 32 do not move the p90
    assert command_timeout_s(0.2, 10.0, intervals) == pytest.approx(1.0)


def _slow_sender(plant: Plant, period: float, seconds: float, t: float, counter: int,
                 mode: int = 1) -> tuple[float, int, list[dict]]:
    feedback = []
    for _ in range(round(seconds / period)):
        data = CODEC.encode("TRACK_CMD", {"DriveMode": mode, "LeftSpeed": 0.5,
                                          "RightSpeed": 0.5}, counter)
        counter = (counter + 1) & 0xF
        plant.receive(TRACK_CMD, data, t)
        t = round(t + period, 9)
        feedback += [CODEC.decode(fid, d).signals for _, fid, d in plant.advance(t).can_frames
                     if fid == TRACK_FB]
    return t, counter, feedback


def test_slow_sender_keeps_driving_in_periods_mode_and_a_stall_still_times_out():
    base = PlantParams.g33()
    fixed = Plant(base, seed=3)
    t, c, _ = _slow_sender(fixed, 0.02, 0.1, 0.0, 0, mode=0)
    _, _, fb = _slow_sender(fixed, 0.25, 2.0, t, c)  # a 4 Hz daemon: 250 ms > 200 ms
    assert fixed.motor.stats.timeouts >= 1

    params = dataclasses.replace(base, motor=dataclasses.replace(base.motor,
                                                                 cmd_timeout_periods=10.0))
    plant = Plant(params, seed=3)
    t, c, _ = _slow_sender(plant, 0.1, 1.0, 0.0, 0, mode=0)  # a 10 Hz daemon arms it
    t, c, fb = _slow_sender(plant, 0.25, 8.0, t, c)  # and slows down to 4 Hz
    assert plant.motor.stats.timeouts == 0 and fb[-1]["ActualMode"] == 1
    assert plant.motor.timeout_s == pytest.approx(2.5)
    t_last = t - 0.25  # the last command's time
    for _ in range(200):  # the sender stalls: nothing for 4 s
        t = round(t + 0.02, 9)
        plant.advance(t)
        if plant.motor.cmd_timeout:
            break
    assert plant.motor.stats.timeouts == 1
    assert 2.5 < t - t_last <= 2.5 + 0.02
