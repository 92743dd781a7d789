"""Body vibration felt by the IMU: track links, engine, ground roughness, command jerk.

* track-link passing: every link that rolls over a sprocket/idler knocks the frame,
  at f = |v| / pitch (plus a second harmonic), amplitude growing with speed;
* engine: a steady tone around 30-40 Hz while the engine runs;
* ground roughness: broadband, proportional to speed;
* command jerk: each change of the commanded track speeds jolts the drive train and
  excites broadband vibration that decays within ~0.1 s.  A chattering controller
  keeps re-exciting it, so it shakes the machine more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.plant.noise import NormalStream

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class VibrationParams:
    track_pitch_m: float = 0.09
    link_mps2_per_mps: float = 0.8  # link-passing amplitude per m/s of track speed
    link_second_harmonic: float = 0.3  # relative amplitude of the 2nd harmonic
    engine_hz: float = 36.0
    engine_mps2: float = 0.3
    roughness_mps2_per_mps: float = 0.25  # broadband 1-sigma per m/s of speed
    jerk_mps2_per_mps: float = 4.0  # broadband burst per m/s of command step
    jerk_decay_s: float = 0.08
    axis_gain: tuple[float, float, float] = (0.35, 0.25, 1.0)  # x, y, z share


class Vibration:
    def __init__(self, params: VibrationParams, normal: NormalStream):
        self.p = params
        self._normal = normal
        self._link_phase = 0.0
        self._engine_phase = 0.0
        self._burst = 0.0  # current jerk-burst envelope, m/s^2

    def excite(self, command_step_mps: float) -> None:
        """A new track command differing from the previous one by ``command_step_mps``."""
        self._burst += self.p.jerk_mps2_per_mps * abs(command_step_mps)

    def sample(self, dt: float, speed_mps: float, engine_on: bool) -> tuple[float, float, float]:
        """Vibration acceleration (x, y, z) after ``dt`` more seconds at track speed ``speed``."""
        p, normal = self.p, self._normal
        speed = abs(speed_mps)
        self._link_phase = (self._link_phase + _TWO_PI * speed / p.track_pitch_m * dt) % _TWO_PI
        tone = p.link_mps2_per_mps * speed * (
            math.sin(self._link_phase) + p.link_second_harmonic * math.sin(2.0 * self._link_phase))
        if engine_on:
            self._engine_phase = (self._engine_phase + _TWO_PI * p.engine_hz * dt) % _TWO_PI
            tone += p.engine_mps2 * math.sin(self._engine_phase)
        self._burst *= math.exp(-dt / p.jerk_decay_s)
        broad = p.roughness_mps2_per_mps * speed + self._burst
        gx, gy, gz = p.axis_gain
        return (gx * (tone + broad * normal()), gy * (tone + broad * normal()),
                gz * (tone + broad * normal()))
