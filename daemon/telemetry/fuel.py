"""Fuel consumption per run, after Liu et al. 2024 section 6.1: G = (H1 - H2) / H3 x 100 %.

H1 and H2 are the tank levels before and after the run, H3 the level of a full
tank.  A level sensor in a moving tank sloshes, so H1/H2 are medians over a
window of samples taken while the machine stands still (falling back to all
samples of the window when it never stood still).  Pure functions over arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RectangularTank:
    """A prismatic tank: volume = cross-section area x level."""

    area_m2: float

    def litres(self, level_m: float) -> float:
        return self.area_m2 * level_m * 1000.0


@dataclass(frozen=True)
class TableTank:
    """A shaped tank: level -> volume by linear interpolation in a calibration table."""

    levels_m: tuple[float, ...]
    volumes_l: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.levels_m) != len(self.volumes_l) or len(self.levels_m) < 2:
            raise ValueError("tank table: need >= 2 (level, volume) pairs of equal length")
        if any(b <= a for a, b in zip(self.levels_m, self.levels_m[1:], strict=False)):
            raise ValueError("tank table: levels must be strictly increasing")

    def litres(self, level_m: float) -> float:
        return float(np.interp(level_m, self.levels_m, self.volumes_l))


TankGeometry = RectangularTank | TableTank


@dataclass(frozen=True)
class FuelSummary:
    h1_m: float  # filtered level at the start of the run
    h2_m: float  # filtered level at the end of the run
    g_percent: float  # the paper's G
    litres: float | None  # None without a tank geometry
    percent_per_h: float | None
    percent_per_km: float | None
    litres_per_h: float | None
    litres_per_km: float | None


def consumption_percent(h1_m: float, h2_m: float, full_height_m: float) -> float:
    """The paper's G = (H1 - H2) / H3 x 100 %."""
    if not full_height_m > 0:
        raise ValueError(f"full-tank height must be > 0, got {full_height_m!r}")
    return (h1_m - h2_m) / full_height_m * 100.0


def settled_level(
    t_s: np.ndarray, level_m: np.ndarray, stationary: np.ndarray, *, at_end: bool,
    window_s: float,
) -> float:
    """Median level over the first (or last) ``window_s`` of the run, stationary samples only.

    Samples with a NaN level are ignored; NaN when there is no usable sample.
    """
    t = np.asarray(t_s, dtype=float)
    lv = np.asarray(level_m, dtype=float)
    still = np.asarray(stationary, dtype=bool)
    ok = np.isfinite(lv) & np.isfinite(t)
    if not ok.any():
        return math.nan
    t, lv, still = t[ok], lv[ok], still[ok]
    edge = t.max() if at_end else t.min()
    in_window = (t >= edge - window_s) if at_end else (t <= edge + window_s)
    chosen = in_window & still
    if not chosen.any():
        chosen = in_window
    return float(np.median(lv[chosen]))


def summarize_fuel(
    t_s: np.ndarray, level_m: np.ndarray, stationary: np.ndarray, *, full_height_m: float,
    duration_s: float, distance_m: float, tank: TankGeometry | None = None,
    window_s: float = 10.0,
) -> FuelSummary | None:
    """G, litres and rates for one run's fuel samples; None when there are no usable samples."""
    h1 = settled_level(t_s, level_m, stationary, at_end=False, window_s=window_s)
    h2 = settled_level(t_s, level_m, stationary, at_end=True, window_s=window_s)
    if math.isnan(h1) or math.isnan(h2):
        return None
    g = consumption_percent(h1, h2, full_height_m)
    litres = None if tank is None else tank.litres(h1) - tank.litres(h2)
    hours = duration_s / 3600.0
    km = distance_m / 1000.0

    def rate(amount: float | None, per: float) -> float | None:
        return None if amount is None or per <= 0 else amount / per

    return FuelSummary(h1, h2, g, litres, rate(g, hours), rate(g, km), rate(litres, hours),
                       rate(litres, km))


def tank_from_area(area_m2: float) -> TankGeometry | None:
    """The configured tank (``telemetry.fuel_tank_area_m2``; NaN means unknown)."""
    return None if math.isnan(area_m2) else RectangularTank(area_m2)
