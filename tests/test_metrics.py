"""daemon.core.metrics: the one definition of the tracking metrics."""

from __future__ import annotations

import math

import numpy as np
import shapely

from daemon.core.metrics import (
    chattering,
    coverage,
    deck_sweep,
    edges,
    footprint,
    leaves,
    missed_patches,
    settled_after,
    unreachable_corners_m2,
    xte_stats,
)


def test_xte_stats_of_known_samples() -> None:
    stats = xte_stats([0.03, -0.04, 0.0, 0.0])
    assert stats == {"samples": 4, "rms_m": 0.025, "max_m": 0.04,
                     "p95_m": round(float(np.percentile([0.03, 0.04, 0.0, 0.0], 95)), 5)}


def test_settled_after_holds_to_the_end() -> None:
    t = np.arange(10) * 0.1
    xte = np.array([0.2, 0.1, 0.06, 0.04, 0.03, 0.02, 0.01, 0.0, 0.0, 0.0])
    heading = np.zeros(10)
    assert math.isclose(settled_after(t, xte, heading, 0.0) or -1, 0.3)
    assert settled_after(t, xte, heading, 0.5) == 0.0  # inside the band from t0 on
    xte[-1] = 0.1  # leaves the band at the last sample: never settled
    assert settled_after(t, xte, heading, 0.0) is None
    assert settled_after(t, np.zeros(10), np.full(10, math.radians(3.0)), 0.0) is None


def test_chattering_is_total_variation_per_second() -> None:
    t = np.array([0.0, 1.0, 2.0])
    assert chattering(t, np.array([0.0, 1.0, 0.0])) == 1.0
    assert chattering(t, np.array([0.0, math.nan, 0.5])) == 0.25  # NaN commands left out
    assert chattering(t[:1], np.array([1.0])) == 0.0


def test_coverage_of_two_passes_that_overlap() -> None:
    field = shapely.box(0, 0, 10, 3)
    mowable = field.difference(shapely.box(0, 2, 10, 3))  # a 1 m keep-out buffer strip
    a = deck_sweep(np.array([0.0, 10.0]), np.array([0.5, 0.5]), 1.0)  # flat ends: 10 m²
    b = deck_sweep(np.array([0.0, 5.0, 10.0]), np.array([1.3, 1.3, 1.3]), 1.0)
    assert math.isclose(a.area, 10.0)
    c = coverage([a, b], field, mowable)
    assert math.isclose(c.mown_m2, 18.0)  # 0 .. 1.8 m across, 10 m long
    assert math.isclose(c.coverage_pct, 90.0) and math.isclose(c.missed_m2, 2.0)
    assert math.isclose(c.coverage_raw_pct, 60.0)
    assert math.isclose(c.overlap_pct, 100.0 * 2.0 / 18.0)  # 0.2 m x 10 m mown twice
    assert missed_patches([a, b], mowable) == [{"x": 5.0, "y": 1.9, "area_m2": 2.0}]
    assert coverage([], field, mowable).coverage_pct == 0.0


def test_a_footprint_leaves_the_field_or_enters_a_buffer() -> None:
    field, buffers = edges(shapely.box(0, 0, 10, 10), shapely.box(4, 4, 6, 6))
    x = np.array([1.0, 9.0])
    assert not leaves(footprint(x, np.array([2.0, 2.0]), 0.5), field, buffers)
    assert leaves(footprint(x, np.array([0.48, 0.48]), 0.5), field, buffers)  # the edge
    assert leaves(footprint(x, np.array([3.52, 3.52]), 0.5), field, buffers)  # the keep-out
    # a few millimetres over the edges is their rounding, not leaving: 1 cm either way
    assert not leaves(footprint(x, np.array([0.495, 0.495]), 0.5), field, buffers)
    assert not leaves(footprint(x, np.array([3.505, 3.505]), 0.5), field, buffers)
    spot = footprint(np.array([5.0, 5.0]), np.array([1.0, 1.0]), 0.5)
    assert math.isclose(spot.area, math.pi * 0.25, rel_tol=0.01)


def test_unreachable_corners_of_a_forward_only_machine() -> None:
    square = shapely.box(0, 0, 10, 10)
    right = 2.6 ** 2 * (1 - math.pi / 4)  # R 2 m, deck 1.2 m: outside an arc of 2.6 m
    assert math.isclose(unreachable_corners_m2(square, 2.0, 1.2), 4 * right)
    assert unreachable_corners_m2(square, 0.0, 1.2) == 0.0  # turns on the spot
    ell = shapely.Polygon([(0, 0), (10, 0), (10, 5), (5, 5), (5, 10), (0, 10)])
    assert math.isclose(unreachable_corners_m2(ell, 2.0, 1.2), 5 * right)  # reflex: none
    sharp = shapely.Polygon([(0, 0), (10, 0), (0, 10 * math.tan(math.radians(60)))])
    at_30 = 2.6 ** 2 * (1 / math.tan(math.radians(15)) - math.radians(150) / 2)
    at_60 = 2.6 ** 2 * (1 / math.tan(math.radians(30)) - math.radians(120) / 2)
    at_90 = right
    assert math.isclose(unreachable_corners_m2(sharp, 2.0, 1.2), at_30 + at_60 + at_90)
