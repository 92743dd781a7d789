"""engage_point / engage_problems: the distance to the path itself, ends included."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.config import Config
from daemon.core.engage import engage_point, engage_problems, pivot_problems

LIMITS = Config().safety  # 0.5 m, 30 deg, heading std 10 deg


def line(x0: float, x1: float, step: float = 0.05) -> tuple[np.ndarray, ...]:
    x = np.arange(x0, x1 + step / 2, step)
    y = np.zeros_like(x)
    return x, y, x - x0, np.zeros_like(x)


def test_a_path_that_begins_15_m_ahead_on_the_same_line_is_15_m_away() -> None:
    """The observed case: the perpendicular distance to the line is 0, the path is 15 m off."""
    x, y, s, h = line(15.0, 25.0)
    p = engage_point(x, y, s, h, 0.0, 0.0, 0.0)
    assert p.distance_m == pytest.approx(15.0) and p.s == 0.0
    problems = engage_problems(p, 0.01, LIMITS)
    assert problems == ("15.00 m from the path at s = 0.00 m (limit 0.5 m)",)


def test_after_the_end_counts_too() -> None:
    x, y, s, h = line(0.0, 10.0)
    p = engage_point(x, y, s, h, 13.0, 4.0, 0.0)
    assert p.distance_m == pytest.approx(5.0) and p.s == pytest.approx(10.0)


def test_on_the_path_and_aligned_is_fit() -> None:
    x, y, s, h = line(0.0, 10.0)
    p = engage_point(x, y, s, h, 3.02, 0.3, math.radians(20.0))
    assert p.distance_m == pytest.approx(0.3) and p.s == pytest.approx(3.02)
    assert math.degrees(p.heading_error_rad) == pytest.approx(20.0)
    assert engage_problems(p, math.radians(2.0), LIMITS) == ()


def test_heading_off_unknown_or_uncertain_is_refused() -> None:
    x, y, s, h = line(0.0, 10.0)
    p = engage_point(x, y, s, h, 1.0, 0.0, math.radians(-150.0))
    assert engage_problems(p, 0.01, LIMITS) == ("heading 150.0 deg off the path (limit 30 deg)",)
    aligned = engage_point(x, y, s, h, 1.0, 0.0, 0.0)
    assert engage_problems(aligned, math.inf, LIMITS) == ("heading unknown (limit 10 deg)",)
    assert engage_problems(aligned, math.radians(12.0), LIMITS) == (
        "heading too uncertain (12.0 deg 1-sigma) (limit 10 deg)",)


def test_nan_pose_is_refused() -> None:
    x, y, s, h = line(0.0, 10.0)
    p = engage_point(x, y, s, h, math.nan, 0.0, math.nan)
    assert len(engage_problems(p, math.nan, LIMITS)) == 3


def test_the_window_limits_the_segments_considered() -> None:
    """A U-turn: the other leg is nearer, but only the window [s_from, s_to] counts."""
    x = np.array([0.0, 10.0, 10.0, 0.0])
    y = np.array([0.0, 0.0, 2.0, 2.0])
    s = np.array([0.0, 10.0, 12.0, 22.0])
    h = np.array([0.0, 0.0, math.pi / 2, math.pi])
    near_second_leg = (5.0, 1.8)
    whole = engage_point(x, y, s, h, *near_second_leg, math.pi)
    assert whole.distance_m == pytest.approx(0.2) and whole.s == pytest.approx(17.0)
    first = engage_point(x, y, s, h, *near_second_leg, math.pi, 0.0, 5.0)
    assert first.distance_m == pytest.approx(1.8) and first.s == pytest.approx(5.0)
    assert math.degrees(abs(first.heading_error_rad)) == pytest.approx(180.0)
    one = engage_point(x, y, s, h, 10.5, 1.0, math.pi / 2, 11.0, 11.0)  # one segment
    assert one.distance_m == pytest.approx(0.5) and one.s == pytest.approx(11.0)


def test_heading_is_interpolated_across_the_wrap() -> None:
    x = np.array([0.0, -1.0])
    y = np.array([0.0, 0.0])
    s = np.array([0.0, 1.0])
    h = np.array([math.pi - 0.1, -math.pi + 0.1])
    p = engage_point(x, y, s, h, -0.5, 0.0, math.pi)
    assert abs(p.heading_error_rad) == pytest.approx(0.0, abs=1e-9)


coords = st.floats(-50.0, 50.0, allow_nan=False)


@given(st.lists(st.tuples(coords, coords), min_size=2, max_size=12), coords, coords)
def test_distance_is_the_minimum_over_densely_sampled_segments(pts, e, n) -> None:
    xy = np.array(pts, dtype=float)
    x, y = xy[:, 0], xy[:, 1]
    seg = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate(([0.0], np.cumsum(seg)))
    p = engage_point(x, y, s, np.zeros_like(x), e, n, 0.0)
    f = np.linspace(0.0, 1.0, 201)[:, None]
    dense_x = x[:-1] + f * np.diff(x)
    dense_y = y[:-1] + f * np.diff(y)
    brute = float(np.min(np.hypot(dense_x - e, dense_y - n)))
    longest = float(seg.max()) if len(seg) else 0.0
    assert p.distance_m <= brute + 1e-9
    assert p.distance_m >= brute - longest / 200 - 1e-9
    assert 0.0 <= p.s <= s[-1] + 1e-9


def test_a_pivot_goes_on_at_its_point_whatever_the_heading() -> None:
    """Stopped in a turn on the spot: no heading against the path (the pivot turns from the
    heading the machine has), only the distance to the pivot point and a known heading."""
    assert pivot_problems(0.2, 10.0, math.radians(90.0), 0.01, LIMITS) == ()
    assert pivot_problems(0.8, 10.0, math.radians(-90.0), 0.01, LIMITS) == (
        "0.80 m from the pivot point at s = 10.00 m (limit 0.5 m; -90 deg still to turn "
        "there)",)
    assert pivot_problems(0.2, 10.0, 1.0, math.inf, LIMITS) == (
        "heading unknown (limit 10 deg)",)
