"""PathTracker: xte sign, heading error, monotone matching on a hairpin, speed, finish."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers import mission_path
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.config import GuidanceConfig, VehicleConfig
from daemon.core.guidance import (
    PIVOT_HOLD_MAX_MPS,
    PathTracker,
    PoseInput,
    TrackingError,
    pivot_speed,
    pivot_yaw_rate,
    wrap_angle,
)
from daemon.paths.model import ReferencePath

GUIDANCE = GuidanceConfig()
VEHICLE = VehicleConfig()


def line(heading: float = 0.0, length: float = 20.0, step: float = 0.1,
         speed: float = 0.5) -> ReferencePath:
    s = np.arange(0.0, length + step / 2, step)
    n = len(s)
    return ReferencePath(x=s * math.cos(heading), y=s * math.sin(heading),
                         heading=np.full(n, wrap_angle(heading)), curvature=np.zeros(n), s=s,
                         speed=np.full(n, speed), kind=("line",) * n)


def hairpin(gap: float = 1.0, leg: float = 10.0, step: float = 0.05,
            speed: float = 0.5) -> ReferencePath:
    """East along y=0, a left half circle of diameter ``gap``, west along y=gap."""
    r = gap / 2
    a = np.arange(0.0, leg, step)
    t = np.linspace(-math.pi / 2, math.pi / 2, math.ceil(math.pi * r / step) + 1)
    b = leg - np.arange(step, leg + step / 2, step)
    x = np.concatenate((a, leg + r * np.cos(t), b))
    y = np.concatenate((np.zeros_like(a), r + r * np.sin(t), np.full_like(b, gap)))
    heading = np.concatenate((np.zeros_like(a), t + math.pi / 2, np.full_like(b, math.pi)))
    curvature = np.concatenate((np.zeros_like(a), np.full_like(t, 1 / r), np.zeros_like(b)))
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    n = len(x)
    return ReferencePath(x=x, y=y, heading=np.array([wrap_angle(h) for h in heading]),
                         curvature=curvature, s=s, speed=np.full(n, speed), kind=("line",) * n)


def tracker(path: ReferencePath, speed: float = 0.5) -> PathTracker:
    return PathTracker(path, GUIDANCE, VEHICLE, speed)


def settle(tr: PathTracker, pose: PoseInput) -> TrackingError:
    """Update until the match stops moving (it advances at most one search window per call)."""
    err = tr.update(pose)
    for _ in range(20):
        nxt = tr.update(pose)
        if nxt.s == err.s:
            return nxt
        err = nxt
    raise AssertionError("match never settled")


@settings(max_examples=80, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(1.0, 15.0), st.floats(-2.0, 2.0),
       st.floats(-math.pi, math.pi))
def test_xte_positive_left_and_heading_error_wrapped(path_heading: float, along: float,
                                                     offset: float, vehicle_heading: float) -> None:
    path = line(path_heading)
    tr = PathTracker(path, GuidanceConfig(acquire_window_m=30.0), VEHICLE, 0.5)
    c, s = math.cos(path_heading), math.sin(path_heading)
    e = along * c - offset * s  # ``offset`` metres along the left normal
    n = along * s + offset * c
    err = tr.update(PoseInput(e, n, vehicle_heading, 0.5))
    assert math.isclose(err.xte, offset, abs_tol=1e-6)
    assert math.isclose(err.s, along, abs_tol=1e-6)
    assert -math.pi <= err.heading_error < math.pi
    expected = wrap_angle(vehicle_heading - path_heading)
    assert math.isclose(math.remainder(err.heading_error - expected, 2 * math.pi), 0.0,
                        abs_tol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.45, 0.45), min_size=20, max_size=20))
def test_hairpin_progress_is_monotone_and_never_jumps_legs(noise: list[float]) -> None:
    """Follow the hairpin with lateral noise up to 0.45 m (legs 1 m apart)."""
    path = hairpin()
    tr = tracker(path)
    samples = np.linspace(0.0, path.length_m - 0.01, 400)
    last_s = -1.0
    for k, s_true in enumerate(samples):
        i = min(int(np.searchsorted(path.s, s_true)), len(path) - 1)
        d = noise[k * len(noise) // len(samples)]
        h = float(path.heading[i])
        e = float(path.x[i]) - d * math.sin(h)
        n = float(path.y[i]) + d * math.cos(h)
        err = tr.update(PoseInput(e, n, h, 0.5))
        assert err.s >= last_s
        last_s = err.s
        assert abs(err.s - float(path.s[i])) < 0.8  # matched on the right leg
        assert math.isclose(err.xte, d, abs_tol=0.1) or path.kind[i] != "line"


def test_hairpin_vehicle_nearer_the_other_leg_stays_on_its_own_leg() -> None:
    path = hairpin(gap=1.0)
    tr = tracker(path)
    tr.update(PoseInput(2.0, 0.0, 0.0, 0.5))
    err = tr.update(PoseInput(3.0, 0.7, 0.0, 0.5))  # 0.3 m from the return leg
    assert err.s < 4.0
    assert math.isclose(err.xte, 0.7, abs_tol=1e-9)


def test_progress_never_decreases_when_reversing() -> None:
    tr = tracker(line())
    first = tr.update(PoseInput(5.0, 0.0, 0.0, 0.5))
    back = tr.update(PoseInput(4.0, 0.0, 0.0, -0.5))
    assert back.s == first.s and back.index == first.index


def test_curve_and_approach_slow_the_target_speed() -> None:
    path = hairpin(gap=2.0, speed=0.9)  # radius 1 m
    tr = tracker(path, speed=0.8)
    v_line = tr.update(PoseInput(2.0, 0.0, 0.0, 0.8)).target_speed
    assert math.isclose(v_line, 0.8)  # the nominal speed caps the path's 0.9
    v_before_turn = settle(tr, PoseInput(9.5, 0.0, 0.0, 0.5))
    assert v_before_turn.curvature == 0.0 and v_before_turn.curvature_preview == 1.0
    assert math.isclose(v_before_turn.target_speed, math.sqrt(VEHICLE.max_lateral_accel_mps2))
    for i in range(190, len(path) - 1):  # drive along the turn and the return leg
        near_end = tr.update(PoseInput(float(path.x[i]), float(path.y[i]),
                                       float(path.heading[i]), 0.1))
    remaining = near_end.remaining_m
    assert math.isclose(near_end.target_speed,
                        max(math.sqrt(2 * GUIDANCE.approach_decel_mps2 * remaining),
                            GUIDANCE.approach_min_speed_mps), rel_tol=1e-9)


def test_finish_past_the_end_or_stopped_within_tolerance() -> None:
    tr = tracker(line(length=5.0))
    assert not tr.update(PoseInput(4.95, 0.0, 0.0, 0.2)).finished  # moving: not yet
    err = tr.update(PoseInput(5.2, 0.0, 0.0, 0.2))
    assert err.finished and err.target_speed == 0.0 and err.progress == 1.0
    assert tr.update(PoseInput(4.0, 0.0, 0.0, 0.0)).finished  # latched
    tr2 = tracker(line(length=5.0))
    tr2.update(PoseInput(4.0, 0.0, 0.0, 0.2))
    assert tr2.update(PoseInput(4.95, 0.02, 0.0, 0.0)).finished
    far = tracker(line(length=5.0))
    far.update(PoseInput(4.0, 0.0, 0.0, 0.2))
    assert not far.update(PoseInput(4.5, 0.0, 0.0, 0.0)).finished  # stopped, but too far


def test_approach_floor_keeps_the_vehicle_moving_to_the_end() -> None:
    tr = tracker(line(length=5.0))
    tr.update(PoseInput(4.0, 0.0, 0.0, 0.2))
    err = tr.update(PoseInput(4.9999, 0.0, 0.0, 0.2))
    assert err.target_speed >= GUIDANCE.approach_min_speed_mps


def test_match_advances_at_most_one_window_per_update() -> None:
    tr = tracker(line(length=20.0))
    tr.update(PoseInput(0.0, 0.0, 0.0, 0.5))
    err = tr.update(PoseInput(15.0, 0.0, 0.0, 0.5))
    assert err.s <= GUIDANCE.search_window_m + 0.1 + 1e-9
    assert math.isclose(settle(tr, PoseInput(15.0, 0.0, 0.0, 0.5)).s, 15.0)


def test_lookahead_point_in_the_body_frame() -> None:
    tr = tracker(line())
    ahead = tr.update(PoseInput(2.0, 0.0, 0.0, 1.0))
    ld = min(max(GUIDANCE.lookahead_time_s * 1.0, GUIDANCE.lookahead_min_m),
             GUIDANCE.lookahead_max_m)
    assert math.isclose(ahead.lookahead_forward_m, ld, abs_tol=1e-9)
    assert abs(ahead.lookahead_left_m) < 1e-9
    facing_north = tr.update(PoseInput(2.0, 0.0, math.pi / 2, 1.0))
    assert facing_north.lookahead_left_m < 0.0  # the path is to the right
    beyond = tracker(line(length=5.0)).update(PoseInput(4.9, 0.0, 0.0, 1.0))
    assert math.isclose(beyond.lookahead_forward_m, ld, abs_tol=1e-9)  # extended past the end


def test_start_s_acquires_mid_path() -> None:
    path = hairpin(gap=1.0)
    tr = PathTracker(path, GUIDANCE, VEHICLE, 0.5, start_s=path.length_m - 5.0)
    err = tr.update(PoseInput(5.0, 0.9, math.pi, 0.5))
    assert err.s > path.length_m - 7.0


@settings(max_examples=80, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(0.01, 15.0), st.floats(-5.0, 5.0),
       st.booleans())
def test_xte_is_the_distance_to_the_path_before_its_start_and_after_its_end(
        path_heading: float, outside: float, offset: float, after_end: bool) -> None:
    """Beyond an end the nearest point of the path is that end: |xte| is the distance to it."""
    path = line(path_heading, length=20.0)
    c, s = math.cos(path_heading), math.sin(path_heading)
    along = path.length_m + outside if after_end else -outside
    e, n = along * c - offset * s, along * s + offset * c
    tr = tracker(path)
    err = settle(tr, PoseInput(e, n, path_heading, 0.5))
    assert math.isclose(abs(err.xte), math.hypot(outside, offset), rel_tol=1e-9, abs_tol=1e-9)
    if abs(offset) > 1e-6:  # on the line itself the side is a matter of rounding
        assert (err.xte > 0.0) == (offset > 0.0)
    assert math.isclose(err.s, path.length_m if after_end else 0.0, abs_tol=1e-9)
    assert math.isclose(err.heading_error, 0.0, abs_tol=1e-9)


def test_fifteen_metres_before_the_start_on_its_line_is_fifteen_metres_off() -> None:
    """Issue 10 item 3: on the start's line, 15 m short of it, xte was ~0."""
    err = tracker(line(0.3)).update(PoseInput(-15.0 * math.cos(0.3), -15.0 * math.sin(0.3),
                                              0.3, 0.0))
    assert math.isclose(abs(err.xte), 15.0, rel_tol=1e-9)
    assert err.progress == 0.0


def test_xte_outside_a_corner_is_the_distance_to_the_corner() -> None:
    """A polyline corner (east, then north): outside it the nearest point is the vertex."""
    leg = np.arange(0.0, 5.0 + 1e-9, 0.5)
    x = np.concatenate((leg, np.full(len(leg) - 1, 5.0)))
    y = np.concatenate((np.zeros(len(leg)), leg[1:]))
    n = len(x)
    heading = np.concatenate((np.zeros(len(leg)), np.full(len(leg) - 1, math.pi / 2)))
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    path = ReferencePath(x=x, y=y, heading=heading, curvature=np.zeros(n), s=s,
                         speed=np.full(n, 0.5), kind=("line",) * n)
    tr = tracker(path)
    tr.update(PoseInput(4.0, -0.3, 0.0, 0.5))
    err = tr.update(PoseInput(5.3, -0.4, 0.0, 0.5))  # outside the corner at (5, 0)
    assert math.isclose(abs(err.xte), 0.5, rel_tol=1e-9) and err.xte < 0.0


# --------------------------------------------------------------------------- missions

def test_a_mission_s_turn_does_not_mow_and_its_lanes_do() -> None:
    tr = tracker(mission_path("u"))
    lane = settle(tr, PoseInput(5.0, 0.0, 0.0, 0.5))
    assert lane.deck and not lane.reverse and lane.pivot_rad is None
    turn = settle(tr, PoseInput(12.0, 2.0, math.pi / 2, 0.5))
    assert not turn.deck
    back = settle(tr, PoseInput(5.0, 4.0, math.pi, 0.5))
    assert back.deck and abs(back.heading_error) < 1e-9


def test_a_cusp_is_a_stop_then_the_machine_backs_facing_the_same_way() -> None:
    """The lane east ends in a cusp: the search never runs onto the reversing leg beside it
    while the machine is moving; stopped at the cusp, the tracker goes on to the reverse leg,
    on which the machine (still facing east) has no heading error and a speed to make."""
    tr = tracker(mission_path("cusp"))
    near = settle(tr, PoseInput(9.7, 0.0, 0.0, 0.5))
    assert not near.reverse and near.remaining_m == pytest.approx(0.3)
    assert near.target_speed < 0.5  # the approach to the stop
    moving = settle(tr, PoseInput(9.98, 0.0, 0.0, 0.3))
    assert not moving.reverse and moving.index <= 49
    tr.update(PoseInput(9.99, 0.0, 0.0, 0.0))  # stopped at the cusp
    back = settle(tr, PoseInput(9.9, 0.0, 0.0, -0.2))
    assert back.reverse and back.index >= 50 and back.deck
    assert abs(back.heading_error) < 1e-9 and back.target_speed > 0
    left = settle(tr, PoseInput(5.0, 0.1, 0.0, -0.5))
    assert left.reverse and left.xte == pytest.approx(-0.1)  # left of the machine = right of
    # the travel west: the xte is signed by the travel, as the flipped machine sees it


def test_a_pivot_reports_the_heading_to_turn_until_it_is_turned() -> None:
    tr = tracker(mission_path("pivot"))
    tr.update(PoseInput(9.99, 0.0, 0.0, 0.0))
    err = tr.update(PoseInput(10.0, 0.0, 0.0, 0.0))
    assert err.pivot_rad == pytest.approx(math.pi) and err.pivot_rate_rps == 0.5
    assert err.target_speed == 0.0 and not err.deck
    assert tr.pivot_point == (10.0, 0.0, pytest.approx(10.0))  # where it turns, and its s
    for heading in np.linspace(0.2, math.pi - 0.1, 15):
        err = tr.update(PoseInput(10.0, 0.0, float(heading), 0.0))
    assert err.pivot_rad == pytest.approx(0.1)
    err = tr.update(PoseInput(10.0, 0.0, math.pi - 0.01, 0.0))
    assert err.pivot_rad is None and err.deck and tr.pivot_point is None
    on = settle(tr, PoseInput(8.0, 0.0, math.pi, 0.5))
    assert on.s > 10 and abs(on.heading_error) < 0.02 and not on.reverse


def test_a_pivot_reports_the_machine_s_offset_from_its_point_in_the_next_leg_s_frame() -> None:
    """The point hold's input: along the leg after the pivot (west here) and to its left
    (south), from the pivot point; zero off a pivot."""
    tr = tracker(mission_path("pivot"))
    tr.update(PoseInput(9.99, 0.0, 0.0, 0.0))
    err = tr.update(PoseInput(10.0, 0.0, 0.0, 0.0))
    assert err.pivot_rad is not None
    err = tr.update(PoseInput(10.1, 0.05, 1.0, 0.0))
    assert err.pivot_along_m == pytest.approx(-0.1) and err.pivot_left_m == pytest.approx(-0.05)
    # the point hold's speed: back towards the point (behind the body, which faces
    # north-east), and none from a non-finite input
    assert -PIVOT_HOLD_MAX_MPS <= pivot_speed(err, 0.0) < 0.0
    for bad in (dataclasses.replace(err, pivot_left_m=math.nan),
                dataclasses.replace(err, pivot_along_m=math.inf)):
        assert pivot_speed(bad, 0.0) == 0.0
    assert pivot_speed(err, math.nan) == 0.0
    on = settle(tr, PoseInput(8.0, 0.0, math.pi, 0.5))
    assert on.pivot_rad is None and on.pivot_along_m == 0.0 and on.pivot_left_m == 0.0


def test_pivot_yaw_rate() -> None:
    assert pivot_yaw_rate(math.pi, 0.5) == 0.5 and pivot_yaw_rate(-math.pi, 0.5) == -0.5
    assert pivot_yaw_rate(0.1, 0.5) == pytest.approx(0.4)  # 4/s near the end
    assert pivot_yaw_rate(0.01, 0.5) == 0.1
