"""IMU at the rotation centre: body-frame specific force and angular rate, as CAN signals
or as the packets of a WitMotion serial sensor (``ImuParams.protocol``).

accel = kinematic body acceleration (dv/dt + omega x v) + gravity (flat ground) +
vibration + bias + noise; gyro = true rates + bias (random walk) + noise.  The
optional attitude solution reports heading (clockwise from north) with a small
error and zero roll/pitch plus noise.  A WitMotion sensor always sends its angle packet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers import witmotion
from hil.plant.noise import NormalStream

GRAVITY = 9.80665


@dataclass(frozen=True)
class ImuParams:
    rate_hz: float = 100.0
    gyro_noise_rps: float = 0.002
    gyro_bias_rps: float = 0.003  # 1-sigma of the turn-on bias per axis
    gyro_bias_walk_rps: float = 2e-5  # bias random walk per sqrt(s)
    accel_noise_mps2: float = 0.03
    accel_bias_mps2: float = 0.05
    attitude: bool = False  # also send IMU_ATTITUDE
    attitude_heading_sigma_deg: float = 0.5
    attitude_tilt_sigma_deg: float = 0.1
    protocol: str = "can"  # "can": the DBC's IMU frames; "witmotion": serial packets
    temperature_c: float = 25.0  # the WitMotion acceleration packet's fourth word


class Imu:
    def __init__(self, params: ImuParams, normal: NormalStream):
        self.p = params
        self._normal = normal
        self.gyro_bias = [params.gyro_bias_rps * normal() for _ in range(3)]
        self.accel_bias = [params.accel_bias_mps2 * normal() for _ in range(3)]
        self._prev_v: tuple[float, float] | None = None
        self.body_accel = (0.0, 0.0)  # latest kinematic body acceleration (x, y)

    def sample(self, dt: float, vx: float, vy: float, omega: float,
               vib: tuple[float, float, float]) -> tuple[dict[str, float], dict[str, float]]:
        """IMU_ACCEL and IMU_GYRO signal values for one sample, ``dt`` after the previous."""
        p, normal = self.p, self._normal
        if self._prev_v is None:
            ax = ay = 0.0
        else:
            ax = (vx - self._prev_v[0]) / dt
            ay = (vy - self._prev_v[1]) / dt
        self._prev_v = (vx, vy)
        ax -= omega * vy
        ay += omega * vx
        self.body_accel = (ax, ay)
        walk = p.gyro_bias_walk_rps * math.sqrt(dt)
        b = self.gyro_bias = [x + walk * normal() for x in self.gyro_bias]
        ab, an = self.accel_bias, p.accel_noise_mps2
        accel = {
            "AccelX": _q(ax + vib[0] + ab[0] + an * normal(), 0.001, 32.0),
            "AccelY": _q(ay + vib[1] + ab[1] + an * normal(), 0.001, 32.0),
            "AccelZ": _q(GRAVITY + vib[2] + ab[2] + an * normal(), 0.001, 32.0),
        }
        gn = p.gyro_noise_rps
        gyro = {
            "GyroX": _q(b[0] + gn * normal(), 0.0001, 3.2),
            "GyroY": _q(b[1] + gn * normal(), 0.0001, 3.2),
            "GyroZ": _q(omega + b[2] + gn * normal(), 0.0001, 3.2),
        }
        return accel, gyro

    def attitude(self, heading: float) -> dict[str, float]:
        """IMU_ATTITUDE signal values for ENU heading ``heading`` (rad, 0 east, CCW+)."""
        p, normal = self.p, self._normal
        hdg = (90.0 - math.degrees(heading) + p.attitude_heading_sigma_deg * normal()) % 360.0
        return {
            "AttitudeValid": 1,
            "Heading": min(round(hdg, 2) % 360.0, 359.99),
            "Roll": _q(p.attitude_tilt_sigma_deg * normal(), 0.01, 180.0),
            "Pitch": _q(p.attitude_tilt_sigma_deg * normal(), 0.01, 90.0),
        }


def witmotion_packets(accel: dict[str, float], gyro: dict[str, float],
                      attitude: dict[str, float], temperature_c: float) -> bytes:
    """One output cycle of a WitMotion sensor: acceleration, angular velocity and angle
    packets (0x51, 0x52, 0x53) for the signal values of IMU_ACCEL, IMU_GYRO, IMU_ATTITUDE."""
    def raw(value: float, lsb: float) -> int:
        return max(-32768, min(32767, round(value / lsb)))

    a = tuple(raw(accel[k], witmotion.ACCEL_LSB) for k in ("AccelX", "AccelY", "AccelZ"))
    g = tuple(raw(gyro[k], witmotion.GYRO_LSB) for k in ("GyroX", "GyroY", "GyroZ"))
    yaw = (180.0 - attitude["Heading"]) % 360.0 - 180.0  # CCW+, in [-180, 180)
    angles = tuple(raw(v, witmotion.ANGLE_LSB) for v in (attitude["Roll"], attitude["Pitch"], yaw))
    temperature = round(temperature_c * 100.0)
    return (witmotion.encode(witmotion.ACCEL, (*a, temperature))
            + witmotion.encode(witmotion.GYRO, (*g, 330))  # the fourth word: 3.30 V
            + witmotion.encode(witmotion.ANGLE, (*angles, 0)))


def _q(value: float, lsb: float, limit: float) -> float:
    """Saturate to the DBC range and round to the signal's resolution (strict encode)."""
    value = max(-limit, min(limit, value))
    return round(round(value / lsb) * lsb, 6)
