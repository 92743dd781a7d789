"""Fuel tank: level falling with engine fuel flow, with slosh and sender noise.

Fuel flow = idle flow + (traction power / drive-train efficiency + deck power) *
brake-specific fuel consumption.  The level sender sits at the front of the
tank, so forward acceleration tilts the surface under it (first-order slosh).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.plant.imu import GRAVITY
from hil.plant.noise import NormalStream


@dataclass(frozen=True)
class FuelParams:
    rate_hz: float = 1.0
    initial_level_mm: float = 250.0
    tank_area_m2: float = 0.05  # 1 litre = 20 mm
    idle_lph: float = 0.8
    bsfc_g_per_kwh: float = 320.0
    density_g_per_l: float = 740.0
    drivetrain_efficiency: float = 0.5  # hydrostatic drive
    deck_power_w: float = 2500.0  # cutter deck, while IMPLEMENT_CMD DeckOn = 1
    sender_offset_m: float = 0.15  # sender ahead of the tank centre
    slosh_tau_s: float = 0.6
    sender_noise_mm: float = 0.3


class FuelTank:
    def __init__(self, params: FuelParams, normal: NormalStream):
        self.p = params
        self._normal = normal
        self.level_mm = params.initial_level_mm  # true mean level
        self.slosh_mm = 0.0

    @property
    def engine_running(self) -> bool:
        return self.level_mm > 0.0

    def flow_lph(self, traction_w: float, deck_on: bool) -> float:
        p = self.p
        if not self.engine_running:
            return 0.0
        shaft_w = traction_w / p.drivetrain_efficiency + (p.deck_power_w if deck_on else 0.0)
        return p.idle_lph + shaft_w / 1000.0 * p.bsfc_g_per_kwh / p.density_g_per_l

    def update(self, dt: float, traction_w: float, deck_on: bool, accel_x: float) -> None:
        p = self.p
        litres = self.flow_lph(traction_w, deck_on) * dt / 3600.0
        self.level_mm = max(0.0, self.level_mm - litres * 1e-3 / p.tank_area_m2 * 1000.0)
        # Accelerating forward tilts the surface down at the front: -offset * a / g.
        target = -p.sender_offset_m * accel_x / GRAVITY * 1000.0
        self.slosh_mm += (target - self.slosh_mm) * (1.0 - math.exp(-dt / p.slosh_tau_s))

    def signals(self) -> dict[str, float | int]:
        """FUEL signal values as the sender reads them now."""
        reading = self.level_mm + self.slosh_mm + self.p.sender_noise_mm * self._normal()
        return {"FuelLevel": round(max(0.0, min(1000.0, reading)), 1),
                "EngineRunning": int(self.engine_running)}
