"""Fuel consumption G = (H1 - H2) / H3 x 100 % with slosh filtering, litres and rates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.telemetry.fuel import (
    RectangularTank,
    TableTank,
    consumption_percent,
    settled_level,
    summarize_fuel,
)


def test_paper_formula() -> None:
    # Table 5: G = 6.30 % on the 0.32 m tank means H1 - H2 = 0.02016 m
    assert consumption_percent(0.30, 0.30 - 0.02016, 0.32) == pytest.approx(6.30)
    with pytest.raises(ValueError, match="full-tank height"):
        consumption_percent(0.3, 0.2, 0.0)


def test_sloshing_is_filtered_by_the_stationary_median() -> None:
    t = np.arange(0.0, 100.0, 0.1)
    rng = np.random.default_rng(1)
    true = 0.25 - 0.0001 * t
    moving = (t > 10) & (t < 90)
    slosh = np.where(moving, rng.normal(0, 0.02, t.size), rng.normal(0, 0.0005, t.size))
    level = true + slosh
    level[5] = 0.9  # a spike while standing
    h1 = settled_level(t, level, ~moving, at_end=False, window_s=10.0)
    h2 = settled_level(t, level, ~moving, at_end=True, window_s=10.0)
    assert h1 == pytest.approx(0.25 - 0.0001 * 5, abs=5e-4)
    assert h2 == pytest.approx(0.25 - 0.0001 * 95, abs=5e-4)


def test_summary_litres_and_rates() -> None:
    t = np.array([0.0, 1.0, 3599.0, 3600.0])
    level = np.array([0.30, 0.30, 0.26, 0.26])
    s = summarize_fuel(t, level, np.ones(4, bool), full_height_m=0.32, duration_s=3600.0,
                       distance_m=2000.0, tank=RectangularTank(0.05), window_s=5.0)
    assert s is not None
    assert s.g_percent == pytest.approx(12.5)
    assert s.litres == pytest.approx(2.0)
    assert s.litres_per_h == pytest.approx(2.0) and s.litres_per_km == pytest.approx(1.0)
    assert s.percent_per_h == pytest.approx(12.5) and s.percent_per_km == pytest.approx(6.25)
    none = summarize_fuel(t, level, np.ones(4, bool), full_height_m=0.32, duration_s=0.0,
                          distance_m=0.0, window_s=5.0)
    assert none is not None and none.litres is None and none.percent_per_h is None


def test_table_tank_interpolates_and_rejects_bad_tables() -> None:
    tank = TableTank((0.0, 0.1, 0.32), (0.0, 5.0, 30.0))
    assert tank.litres(0.05) == pytest.approx(2.5)
    assert tank.litres(0.21) == pytest.approx(17.5)
    with pytest.raises(ValueError, match="strictly increasing"):
        TableTank((0.0, 0.0), (1.0, 2.0))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=0,
                max_size=40))
def test_settled_level_never_raises_on_garbage(levels: list[float]) -> None:
    t = np.arange(len(levels), dtype=float)
    h = settled_level(t, np.array(levels, dtype=float), np.ones(len(levels), bool),
                      at_end=True, window_s=5.0)
    finite = [v for v in levels if math.isfinite(v)]
    assert math.isnan(h) == (not finite)
