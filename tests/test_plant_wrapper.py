"""Plant wrapper: reproducibility, fault API, CRC/counter injection, remote, truth log."""

import dataclasses

import numpy as np
import pytest
from helpers import CODEC
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.e2e import CounterCheck, CounterVerdict, FrameError
from hil.plant import PLANT_FAULTS, TRUTH_COLUMNS, FaultSpec, Plant, PlantParams, SensorsConfig

TRACK_CMD = CODEC.frame_id("TRACK_CMD")


def _run(plant: Plant, seconds: float, left: float = 0.5, right: float = 0.7):
    frames, nmea, t = [], [], plant.t
    for k in range(round(seconds / 0.02)):
        data = CODEC.encode("TRACK_CMD", {"DriveMode": 0 if k < 2 else 1, "LeftSpeed": left,
                                          "RightSpeed": right}, k & 0xF)
        plant.receive(TRACK_CMD, data, t)
        t = round(t + 0.02, 9)
        out = plant.advance(t)
        frames += out.can_frames
        nmea += out.nmea
    return frames, nmea


def test_same_seed_same_wire_output_other_seed_differs():
    runs = []
    for seed in (11, 11, 12):
        plant = Plant(PlantParams.g33(), SensorsConfig(), seed=seed)
        runs.append((_run(plant, 3.0), plant.truth))
    assert runs[0] == runs[1]
    assert runs[0][0][1] != runs[2][0][1] and runs[0][1] != runs[2][1]


def test_start_pose_and_truth_log():
    plant = Plant(PlantParams.paper_sim(), seed=1, start=(5.0, -2.0, 1.0))
    assert (plant.truth.e, plant.truth.n, plant.truth.heading) == (5.0, -2.0, 1.0)
    _run(plant, 2.0)
    log = plant.truth_log.arrays()
    assert set(log) == set(TRUTH_COLUMNS) and len(log["t"]) == 100  # 50 Hz
    assert np.allclose(np.diff(log["t"]), 0.02) and log["e"][-1] == plant.truth.e
    assert len(plant.truth_log.drain()) == 100 and plant.truth_log.drain() == []


def test_truth_log_dumps_csv_and_npz(tmp_path):
    plant = Plant(PlantParams.paper_sim(), seed=1)
    _run(plant, 0.5)
    plant.truth_log.save(tmp_path / "truth.csv")
    plant.truth_log.save(tmp_path / "truth.npz")
    lines = (tmp_path / "truth.csv").read_text().splitlines()
    assert lines[0].split(",") == list(TRUTH_COLUMNS) and len(lines) == 26
    assert np.array_equal(np.load(tmp_path / "truth.npz")["e"], plant.truth_log.arrays()["e"])


def test_rates_must_divide_the_physics_rate():
    cfg = SensorsConfig(gnss=dataclasses.replace(SensorsConfig().gnss, rate_hz=7.0))
    with pytest.raises(ValueError, match=r"gnss\.rate_hz"):
        Plant(PlantParams(), cfg)


def test_inject_bad_crc_and_counter_jump_on_sent_frames():
    plant = Plant(PlantParams.paper_sim(), seed=1)
    gyro_id = CODEC.frame_id("IMU_GYRO")
    before = [CODEC.decode(fid, d).counter for _, fid, d in plant.advance(0.2).can_frames
              if fid == gyro_id]
    plant.inject_bad_crc("TRACK_FB", count=2)
    plant.inject_counter_jump("IMU_GYRO")
    out = plant.advance(0.4).can_frames
    fb = [data for _, fid, data in out if fid == CODEC.frame_id("TRACK_FB")]
    for data in fb[:2]:
        with pytest.raises(FrameError, match="crc"):
            CODEC.decode(CODEC.frame_id("TRACK_FB"), data)
    assert all(CODEC.decode(CODEC.frame_id("TRACK_FB"), d) for d in fb[2:])
    gyro = [CODEC.decode(fid, d).counter for _, fid, d in out if fid == gyro_id]
    check = CounterCheck()
    verdicts = [check.accept(c) for c in before + gyro]
    assert verdicts.count(CounterVerdict.JUMP) == 1 and verdicts[len(before)] is CounterVerdict.JUMP
    with pytest.raises(ValueError):
        plant.inject_bad_crc("FUEL")  # unprotected


def test_remote_frame_is_a_valid_remote_cmd():
    plant = Plant(PlantParams.paper_sim(), seed=1)
    frames = [plant.remote_frame(estop=k == 2, pause=False, resume=k == 0, t=0.05 * k)
              for k in range(3)]
    decoded = [CODEC.decode(fid, data) for _, fid, data in frames]
    assert [d.name for d in decoded] == ["REMOTE_CMD"] * 3
    assert [d.counter for d in decoded] == [0, 1, 2]
    assert decoded[2].signals["EStop"] == 1 and decoded[0].signals["Resume"] == 1
    assert frames[1][0] == 0.05


def test_scheduled_faults_switch_on_and_off():
    plant = Plant(PlantParams.paper_sim(), seed=1)
    plant.schedule_fault(FaultSpec.parse("rtk-float@1+1"))
    plant.schedule_fault(FaultSpec.parse("can-bus-off@2.5+0.5"))
    frames, nmea = _run(plant, 4.0)
    quality = {round(t, 1): raw.split(b",")[6] for t, raw in nmea if raw[3:6] == b"GGA"}
    assert quality[0.6] == b"4" and quality[1.6] == b"5" and quality[3.1] == b"4"
    assert not [t for t, _, _ in frames if 2.5 < t <= 3.0]
    assert plant.stats.rx_dropped_bus_off == 25
    assert plant.active_faults == set()


def test_received_frames_of_other_nodes_are_ignored():
    plant = Plant(PlantParams.paper_sim(), seed=1)
    remote = plant.remote_frame(True, False, False, 0.0)
    plant.receive(remote[1], remote[2], 0.0)
    plant.receive(0x7FF, b"\0" * 8, 0.0)
    plant.receive(CODEC.frame_id("IMPLEMENT_CMD"),
                  CODEC.encode("IMPLEMENT_CMD", {"DeckOn": 1}, 0), 0.0)
    plant.advance(0.1)
    assert (plant.stats.rx_ignored, plant.stats.rx_invalid, plant.deck_on) == (1, 1, True)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=40))
def test_fault_spec_parser_rejects_garbage_cleanly(text):
    try:
        spec = FaultSpec.parse(text)
    except ValueError as exc:
        assert "fault" in str(exc)
    else:
        assert spec.kind in PLANT_FAULTS and spec.t_start >= 0.0


@given(st.sampled_from(sorted(PLANT_FAULTS)), st.floats(0, 1e4), st.floats(0.001, 1e4))
@settings(max_examples=50, deadline=None)
def test_fault_spec_round_trip(kind, t, dur):
    assert FaultSpec.parse(f"{kind}@{t!r}+{dur!r}") == FaultSpec(kind, t, dur)
    assert FaultSpec.parse(f"{kind}@{t!r}").duration is None


def test_output_does_not_depend_on_how_time_is_chopped():
    whole = Plant(PlantParams.g33(), seed=9).advance(1.5)
    chopped = Plant(PlantParams.g33(), seed=9)
    frames, nmea = [], []
    for k in range(1, 51):
        out = chopped.advance(0.03 * k)
        frames += out.can_frames
        nmea += out.nmea
    assert frames == whole.can_frames and nmea == whole.nmea
