"""IMU frames, vibration spectrum, fuel consumption."""

import dataclasses

import numpy as np
import pytest
from helpers import CODEC

from drivers.e2e import CounterCheck, CounterVerdict
from hil.plant import FaultSpec, FuelParams, Plant, PlantParams, SensorsConfig, VibrationParams
from hil.plant.fuel import FuelTank
from hil.plant.imu import GRAVITY
from hil.plant.noise import NormalStream
from hil.plant.vibration import Vibration

IDS = {name: CODEC.frame_id(name) for name in ("TRACK_CMD", "IMU_ACCEL", "IMU_GYRO",
                                                "IMU_ATTITUDE", "FUEL")}


def _drive(plant: Plant, seconds: float, left: float, right: float, t0: float = 0.0,
           chatter: float = 0.0) -> list[tuple[float, str, dict]]:
    """Command the plant at 50 Hz (STOP first to arm); decoded frames the plant sent."""
    out, t = [], t0
    for k in range(round(seconds / 0.02)):
        wobble = chatter if k % 2 else -chatter
        mode = 0 if k < 3 else 1
        data = CODEC.encode("TRACK_CMD", {"DriveMode": mode, "LeftSpeed": left + wobble,
                                          "RightSpeed": right - wobble}, k & 0xF)
        plant.receive(IDS["TRACK_CMD"], data, t)
        t = round(t + 0.02, 9)
        for ts, fid, raw in plant.advance(t).can_frames:
            frame = CODEC.decode(fid, raw)  # every frame must pass CRC
            out.append((ts, frame.name, frame.signals))
    return out


def test_imu_frames_decode_at_100hz_with_good_counters_and_physics():
    cfg = SensorsConfig(imu=dataclasses.replace(SensorsConfig().imu, attitude=True))
    plant = Plant(PlantParams.paper_sim(), cfg, seed=2)
    frames = _drive(plant, 4.0, 0.4, 0.6)
    for name in ("IMU_ACCEL", "IMU_GYRO", "IMU_ATTITUDE"):
        times = [t for t, n, _ in frames if n == name]
        assert len(times) == 400 and np.allclose(np.diff(times), 0.01)
    check = CounterCheck()
    counters = [CODEC.decode(fid, raw).counter
                for _, fid, raw in Plant(PlantParams.paper_sim(), seed=2).advance(0.5).can_frames
                if fid == IDS["IMU_GYRO"]]
    verdicts = [check.accept(c) for c in counters]
    assert verdicts[0] is CounterVerdict.FIRST
    assert all(v is CounterVerdict.OK for v in verdicts[1:])
    late = [s for t, n, s in frames if t > 3.0]
    gyro_z = np.mean([s["GyroZ"] for s in late if "GyroZ" in s])
    assert gyro_z == pytest.approx(0.2 / 0.68, abs=0.02)
    accel = [s for s in late if "AccelZ" in s]
    assert np.mean([s["AccelZ"] for s in accel]) == pytest.approx(GRAVITY, abs=0.1)
    # centripetal acceleration omega * vx, to the left
    assert np.mean([s["AccelY"] for s in accel]) - plant.imu.accel_bias[1] \
        == pytest.approx(0.5 * 0.2 / 0.68, abs=0.02)
    heading = [s["Heading"] for s in late if "Heading" in s]
    assert all(0.0 <= h < 360.0 for h in heading)


def test_imu_timeout_fault_stops_imu_frames_only():
    plant = Plant(PlantParams.paper_sim(), seed=2)
    plant.schedule_fault(FaultSpec.parse("imu-timeout@1+1"))
    frames = _drive(plant, 3.0, 0.3, 0.3)
    imu_t = [t for t, n, _ in frames if n == "IMU_ACCEL"]
    assert not [t for t in imu_t if 1.01 < t < 2.0]
    assert [t for t in imu_t if t > 2.0] and [n for t, n, _ in frames if n == "TRACK_FB"
                                              and 1.0 < t < 2.0]


def _dominant_hz(signal: np.ndarray, rate: float) -> float:
    spectrum = np.abs(np.fft.rfft(signal - signal.mean()))
    return float(np.fft.rfftfreq(len(signal), 1.0 / rate)[np.argmax(spectrum)])


@pytest.mark.parametrize("speed", [0.3, 0.6, 1.2])
def test_vibration_dominant_frequency_is_track_link_passing(speed):
    params = VibrationParams(engine_mps2=0.0)
    vib = Vibration(params, NormalStream(np.random.default_rng(0)))
    z = np.array([vib.sample(0.01, speed, engine_on=True)[2] for _ in range(2000)])
    assert _dominant_hz(z, 100.0) == pytest.approx(speed / params.track_pitch_m, abs=0.2)


def test_engine_tone_when_parked():
    vib = Vibration(VibrationParams(), NormalStream(np.random.default_rng(0)))
    z = np.array([vib.sample(0.01, 0.0, engine_on=True)[2] for _ in range(1000)])
    assert _dominant_hz(z, 100.0) == pytest.approx(36.0, abs=0.2)


def test_chattering_commands_shake_the_machine_more():
    rms = []
    for chatter in (0.0, 0.1):
        plant = Plant(PlantParams.g33(), seed=4)
        frames = _drive(plant, 6.0, 0.6, 0.6, chatter=chatter)
        z = np.array([s["AccelZ"] for t, n, s in frames if n == "IMU_ACCEL" and t > 2.0])
        rms.append(float(np.std(z)))
    assert rms[1] > 1.5 * rms[0]


def test_fuel_falls_faster_under_load():
    tank = FuelTank(FuelParams(), NormalStream(np.random.default_rng(0)))
    idle, loaded = tank.flow_lph(0.0, False), tank.flow_lph(1500.0, False)
    assert idle == FuelParams().idle_lph and loaded > 1.5 * idle
    assert tank.flow_lph(0.0, True) > idle  # the deck draws power too
    drops = []
    for speed in (0.0, 1.2):
        plant = Plant(PlantParams.g33(), seed=6)
        frames = _drive(plant, 20.0, speed, speed)
        fuel = [(t, s) for t, n, s in frames if n == "FUEL"]
        assert len(fuel) == 20 and all(s["EngineRunning"] == 1 for _, s in fuel)
        drops.append(FuelParams().initial_level_mm - plant.truth.fuel_mm)
        levels = [s["FuelLevel"] for _, s in fuel]
        assert max(levels) - min(levels) < 10.0  # slosh + sender noise stay small
    assert drops[0] > 0.0 and drops[1] > 1.2 * drops[0]
