"""FUEL (tank level sender, 1 Hz, unprotected) -> FuelSample."""

from __future__ import annotations

from drivers.e2e import DecodedFrame
from drivers.values import FuelSample


def fuel_sample(frame: DecodedFrame, t_rx: float) -> FuelSample:
    s = frame.signals
    return FuelSample(t_rx=t_rx, level_mm=float(s["FuelLevel"]),
                      engine_running=bool(s["EngineRunning"]))
