"""In-process SIL with a WitMotion serial IMU (``--imu witmotion``): the plant's packets
through a real pty into the daemon's reader, and the IMU rows of the safety table."""

from __future__ import annotations

from typing import Any

from sil_rig import BASE, T_FAULT, Action, Operator, assert_latched_stop, reset_and_start, run

from daemon.core.loop import GuidanceCore
from drivers.values import FaultCode
from hil.plant.plant import Plant


def _sensor(accel: dict[str, float], gyro: dict[str, float]) -> Action:
    """From now on the plant's IMU reads ``accel`` and ``gyro``, whatever the machine does
    (the plant's own faults have no reading out of range: the DBC's ranges bound them)."""
    def act(_core: GuidanceCore, plant: Plant, _now: float) -> None:
        def sample(*_args: Any) -> tuple[dict[str, float], dict[str, float]]:
            return dict(accel), dict(gyro)
        plant.imu.sample = sample  # type: ignore[method-assign]
    return act


def _sensor_healthy(_core: GuidanceCore, plant: Plant, _now: float) -> None:
    del plant.imu.sample  # the class's method again: the sensor reads the machine


def _faulty_second(op: Operator, accel: dict[str, float], gyro: dict[str, float]) -> None:
    """The sensor misbehaves for one second from T_FAULT; reset and start at 8 s."""
    op.actions = [(T_FAULT, _sensor(accel, gyro)), (T_FAULT + 1.0, _sensor_healthy),
                  (8.0, reset_and_start(op))]


ACCEL = {"AccelX": 0.01, "AccelY": -0.02, "AccelZ": 9.81}


def test_the_serial_imu_feeds_the_core() -> None:
    op = Operator([])
    r = run(BASE, op=op, duration=4.0, imu="witmotion")
    i = r.index(3.5)
    assert r.op.ticks[i].fault is None and r.speed[i] > 0.4  # following, no IMU fault


def test_silent_serial_imu_stops_with_imu_timeout() -> None:
    op = Operator([])
    op.actions = [(8.0, reset_and_start(op))]
    r = run(BASE, faults=(f"imu-timeout@{T_FAULT}+1",), op=op, imu="witmotion")
    det = assert_latched_stop(r, FaultCode.IMU_TIMEOUT, restart_at=8.0)
    assert r.t[det] - T_FAULT <= BASE.timeouts.imu_s + 0.05


def test_frozen_serial_imu_stops_with_imu_counter() -> None:
    op = Operator([])
    op.actions = [(8.0, reset_and_start(op))]
    r = run(BASE, faults=(f"imu-frozen@{T_FAULT}+1",), op=op, imu="witmotion")
    det = assert_latched_stop(r, FaultCode.IMU_COUNTER, restart_at=8.0)
    assert r.t[det] - T_FAULT <= BASE.imu.frozen_samples / 100.0 + 0.05  # 100 Hz IMU


def test_serial_imu_out_of_range_stops_with_imu_crc() -> None:
    op = Operator([])
    gyro = {"GyroX": 0.0, "GyroY": 0.0, "GyroZ": 5.0}  # beyond IMU_GYRO's 3.2 rad/s
    _faulty_second(op, ACCEL, gyro)
    r = run(BASE, op=op, imu="witmotion")
    det = assert_latched_stop(r, FaultCode.IMU_CRC, restart_at=8.0)
    assert r.t[det] - T_FAULT <= 0.05
