"""daemon.core.metrics: the one definition of the tracking metrics, on signals whose
answers are known in closed form, and on runs that must not score well."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from daemon.core.metrics import (
    chattering,
    coverage,
    deck_sweep,
    edges,
    footprint,
    leaves,
    mean_speed,
    missed_patches,
    recovery,
    saturated,
    steady_margins,
    steady_mask,
    steady_xte,
    straight_sections,
    time_in,
    unreachable_corners,
    xte_stats,
)

DT = 0.02
T = np.arange(0.0, 30.0, DT)


def test_xte_stats_of_known_samples() -> None:
    stats = xte_stats([0.03, -0.04, 0.0, 0.0])
    assert stats == {"samples": 4, "rms_m": 0.025, "max_m": 0.04,
                     "p95_m": round(float(np.percentile([0.03, 0.04, 0.0, 0.0], 95)), 5)}


def test_recovery_of_an_exponential_decay() -> None:
    """xte = 0.3 exp(-t/tau): inside 5 cm from tau*ln(6) on; IAE = 0.3*tau*(1 - e^-W/tau)."""
    tau = 1.5
    r = recovery(T, 0.3 * np.exp(-T / tau), 0.0)
    assert r.recovered
    assert r.time_s is not None and abs(r.time_s - tau * math.log(6.0)) <= DT
    assert r.peak_m == pytest.approx(0.3) and r.overshoot_m == 0.0
    assert r.iae_m_s == pytest.approx(0.3 * tau * (1 - math.exp(-10.0 / tau)), rel=1e-3)


def test_overshoot_is_the_excursion_to_the_other_side() -> None:
    """A damped oscillation that crosses the path: overshoot = its first negative peak."""
    wd, sigma = 2.0, 0.6
    x = 0.3 * np.exp(-sigma * T) * np.cos(wd * T)
    r = recovery(T, x, 0.0)
    t_min = math.pi / wd + math.atan(-sigma / wd) / wd  # first minimum of e^-st cos(wt)
    expected = -0.3 * math.exp(-sigma * t_min) * math.cos(wd * t_min)
    assert r.overshoot_m == pytest.approx(expected, rel=1e-3)
    # the recovery waits for the oscillation, not for the first entry into the band
    first_entry = float(T[np.argmax(np.abs(x) < 0.05)])
    assert r.time_s is not None and r.time_s > first_entry


def test_recovery_from_a_push_counts_from_the_push() -> None:
    """On the path until t = 10 s, then pushed out (ramp to 0.5 s) and back as 0.2 e^-u:
    inside 5 cm from u = ln 4 on, timed from the push."""
    u = T - 10.0
    x = np.where(u < 0.0, 0.0, 0.2 * np.exp(-u) * np.minimum(u / 0.5, 1.0))
    r = recovery(T, x, 10.0)
    assert r.time_s is not None and abs(r.time_s - math.log(4.0)) <= DT
    assert r.peak_m == pytest.approx(0.2 * math.exp(-0.5), rel=1e-6)


@pytest.mark.parametrize("name, xte, t", [
    ("does nothing: stays where it started", np.full(len(T), 0.3), T),
    ("stops before the dwell ends", 0.3 * np.exp(-T / 0.5), T[T < 1.2]),
    ("oscillates for ever", 0.1 * np.sin(2.0 * T), T),
])
def test_no_recovery_time_without_a_recovery(name: str, xte: np.ndarray,
                                             t: np.ndarray) -> None:
    r = recovery(t, xte[:len(t)], 0.0)
    assert not r.recovered and r.time_s is None, name


def test_iae_needs_the_whole_window() -> None:
    short = T < 5.0
    assert recovery(T[short], 0.3 * np.exp(-T[short]), 0.0).iae_m_s is None


def test_noise_after_the_window_is_not_a_disturbance() -> None:
    """A start on the path that leaves the band much later (drift) recovered at once."""
    x = np.where(T < 25.0, 0.01, 0.08)
    assert recovery(T, x, 0.0).time_s == 0.0


def test_steady_window_leaves_out_the_start_and_the_approach() -> None:
    s = np.linspace(0.0, 30.0, 1501)
    kind = ("line",) * 1501
    sections = straight_sections(s, kind)
    assert sections == [(0.0, 30.0)]
    xte = np.where((s < 5.0) | (s > 25.0), 0.3, 0.01)  # large only at the ends
    assert steady_xte(s, xte, sections, 5.0, 5.0)["rms_m"] == pytest.approx(0.01)
    assert steady_mask(s, sections, 5.0, 5.0).sum() == 1001
    # a run that stopped at 20 m has no steady figure
    assert steady_xte(s[s < 20.0], xte[s < 20.0], sections, 5.0, 5.0) is None


def test_straight_sections_of_a_uturn() -> None:
    s = np.arange(10.0)
    kind = ("line",) * 3 + ("turn",) * 4 + ("line",) * 3
    assert straight_sections(s, kind) == [(0.0, 2.0), (7.0, 9.0)]


def test_steady_margins_from_the_kinematics() -> None:
    lead, tail = steady_margins(1.5, 0.5, 0.3)
    assert lead == pytest.approx(1.5 ** 2 / 1.0 + 2.0 * 1.5)
    assert tail == pytest.approx(1.5 ** 2 / 0.6 + 2.0 * 1.5)


def test_chattering_is_total_variation_per_second() -> None:
    t = np.array([0.0, 1.0, 2.0])
    assert chattering(t, np.array([0.0, 1.0, 0.0])) == 1.0
    assert chattering(t, np.array([0.0, math.nan, 0.5])) == 0.25  # NaN commands left out
    assert chattering(t[:1], np.array([1.0])) == 0.0


def test_a_run_pinned_at_the_limit_is_smooth_but_saturated() -> None:
    """The chattering of a command stuck at the yaw-rate limit is 0: the time saturated
    says what it is."""
    pinned = np.full(len(T), 1.0)
    assert chattering(T, pinned) == 0.0
    assert time_in(T, saturated(pinned, pinned, 1.0)) == pytest.approx(T[-1] - T[0])
    # a law whose yaw rate the tracks cannot follow (sent lags the command) is saturated too
    cmd = 0.3 * np.sign(np.sin(25.0 * T))
    sent = np.zeros(len(T))
    assert time_in(T, saturated(cmd, sent, 1.0)) > 0.9 * (T[-1] - T[0])
    # delivered as asked, below the limit: never saturated
    smooth = 0.2 * np.sin(T)
    assert time_in(T, saturated(smooth, smooth + 0.005, 1.0)) == 0.0
    assert not saturated(np.array([math.nan]), np.array([0.0]), 1.0).any()


def test_mean_speed() -> None:
    assert mean_speed(np.array([1.0, 1.5, math.nan, 2.0])) == pytest.approx(1.5)
    assert mean_speed(np.array([])) is None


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
    assert math.isclose(unreachable_corners(square, 2.0, 1.2).area, 4 * right, rel_tol=1e-3)
    assert unreachable_corners(square, 0.0, 1.2).is_empty  # turns on the spot
    ell = shapely.Polygon([(0, 0), (10, 0), (10, 5), (5, 5), (5, 10), (0, 10)])
    assert math.isclose(unreachable_corners(ell, 2.0, 1.2).area, 5 * right,
                        rel_tol=1e-3)  # the reflex corner has none
    sharp = shapely.Polygon([(0, 0), (10, 0), (0, 10 * math.tan(math.radians(60)))])
    at_30 = 2.6 ** 2 * (1 / math.tan(math.radians(15)) - math.radians(150) / 2)
    at_60 = 2.6 ** 2 * (1 / math.tan(math.radians(30)) - math.radians(120) / 2)
    at_90 = right
    assert math.isclose(unreachable_corners(sharp, 2.0, 1.2).area, at_30 + at_60 + at_90,
                        rel_tol=1e-3)


def test_corners_cannot_be_scored_by_excluding_ground() -> None:
    """A 30 x 4 m right triangle: the per-corner formula sums to 95 m² (its 9.7 m tangent at
    the 7.6-degree corner runs past the 4 m edge, corners overlap); as geometry, clipped to
    the field and unioned, it is at most the field.  Unmown corner ground is left out of the
    reachable figure, mown corner ground stays in it, and nothing outside the mowable area
    is left out: so the figure never exceeds what was mown."""
    thin = shapely.Polygon([(0, 0), (30, 0), (0, 4)])
    corners = unreachable_corners(thin, 2.0, 1.2)
    assert corners.area <= thin.area + 1e-9 and thin.contains(corners.buffer(-1e-6))
    half = shapely.box(0, 0, 15, 4).intersection(thin)  # mown: the triangle's wide half
    c = coverage([half], thin, thin, corners)
    assert math.isclose(c.corners_m2, corners.difference(half).area)
    assert math.isclose(c.coverage_reachable_pct,
                        100 * half.area / (thin.area - c.corners_m2))
    assert c.coverage_reachable_pct <= 100.0
    nothing = coverage([], thin, thin, corners)
    assert nothing.coverage_reachable_pct == 0.0  # a whole field excluded is not 100 %
    # corners in a keep-out (not mowable) leave nothing out of the mowable area
    mowable = thin.difference(shapely.box(0, 0, 3, 4))
    assert coverage([mowable], thin, mowable, corners).coverage_reachable_pct == \
        pytest.approx(100.0)
    assert coverage([half], thin, mowable, corners).corners_m2 == pytest.approx(
        corners.intersection(mowable).difference(half).area)
