"""drivers.tracks.ramp: track speeds ramped together, keeping the commanded curvature."""

from __future__ import annotations

import math

from hypothesis import example, given, settings
from hypothesis import strategies as st

from drivers.tracks import TrackCommander, TrackLimits, ramp
from drivers.values import DriveMode

ACCEL, DECEL, DT = 0.5, 2.5, 0.02
GAUGE = 0.75


def curvature(left: float, right: float) -> float:
    """omega / v of a track pair (skid-steer kinematics, gauge ``GAUGE``)."""
    return (right - left) / GAUGE / (0.5 * (left + right))


speeds = st.floats(0.05, 1.5)


@settings(max_examples=200, deadline=None)
@given(speeds, speeds)
def test_from_standstill_every_step_has_the_target_curvature(left: float,
                                                             right: float) -> None:
    state = (0.0, 0.0)
    for _ in range(400):
        nxt = ramp(state, (left, right), DT, ACCEL, DECEL)
        for before, after in zip(state, nxt, strict=True):
            assert abs(after) - abs(before) <= ACCEL * DT + 1e-12
        state = nxt
        assert math.isclose(curvature(*state), curvature(left, right), rel_tol=1e-9,
                            abs_tol=1e-9)
    assert math.isclose(state[0], left) and math.isclose(state[1], right)


@settings(max_examples=200, deadline=None)
@given(speeds, speeds, st.floats(0.1, 1.0))
def test_speed_changes_on_a_curve_keep_its_curvature(left: float, right: float,
                                                      factor: float) -> None:
    """Slowing down (or speeding up) on a curve stays on that curve."""
    state = (left, right)
    target = (left * factor, right * factor)
    for _ in range(100):
        state = ramp(state, target, DT, ACCEL, DECEL)
        assert math.isclose(curvature(*state), curvature(left, right), rel_tol=1e-9,
                            abs_tol=1e-9)
    assert math.isclose(state[0], target[0]) and math.isclose(state[1], target[1])


track_speeds = st.floats(-1.5, 1.5)  # subnormals too


@settings(max_examples=300, deadline=None)
@example((0.05, 0.0), (2.2250738585e-313, 0.0), 0.0)  # lo / target overflowed to inf
@example((0.05, 0.05), (0.0, 5e-324), 0.0)
@given(st.tuples(track_speeds, track_speeds), st.tuples(track_speeds, track_speeds),
       st.floats(0.0, 0.1))
def test_any_step_is_finite_and_within_one_steps_reach(previous: tuple[float, float],
                                                       target: tuple[float, float],
                                                       dt: float) -> None:
    nxt = ramp(previous, target, dt, ACCEL, DECEL)
    for before, after, aim in zip(previous, nxt, target, strict=True):
        assert math.isfinite(after)
        assert abs(after - before) <= DECEL * dt + 1e-12
        assert abs(after) <= max(abs(before), abs(aim)) + 1e-12


def test_a_zero_target_stops_along_the_curve() -> None:
    state = (1.2, 0.8)
    while state != (0.0, 0.0):
        nxt = ramp(state, (0.0, 0.0), DT, ACCEL, DECEL)
        assert max(abs(state[0]) - abs(nxt[0]), abs(state[1]) - abs(nxt[1])) <= DECEL * DT + 1e-12
        if nxt != (0.0, 0.0):
            assert math.isclose(nxt[1] / nxt[0], 0.8 / 1.2)
        state = nxt


def test_a_new_curvature_at_speed_is_reached_by_slowing_the_inner_track() -> None:
    """Straight at 1.4 m/s, asked for a right turn: the curvature comes first (the inner
    track brakes at the deceleration limit), the speed follows."""
    target = (1.5, 1.3)
    state = (1.4, 1.4)
    steps = 0
    while not math.isclose(curvature(*state), curvature(*target), rel_tol=1e-9):
        state = ramp(state, target, DT, ACCEL, DECEL)
        steps += 1
        assert curvature(*state) <= 1e-12  # always turning right, never the other way
    assert steps <= 5  # per-track slewing needs 10 steps (0.1 m/s at 0.01 m/s per step)


def test_commander_from_standstill_turns_as_commanded() -> None:
    """The offset start at 1.5 m/s: asked for (1.5, 0.9) from rest, the tracks must not
    ramp up together (that drives straight on)."""
    cmd = TrackCommander(TrackLimits(max_speed_mps=1.5, accel_mps2=ACCEL, decel_mps2=DECEL))
    for _ in range(100):
        cmd.command(1.5, 0.9, DriveMode.DRIVE, DT)
        assert math.isclose(cmd.last.right_mps / cmd.last.left_mps, 0.6)
    assert cmd.last.left_mps > 0.9


def test_commander_clamp_keeps_the_curvature() -> None:
    cmd = TrackCommander(TrackLimits(max_speed_mps=1.5, accel_mps2=10.0, decel_mps2=DECEL))
    for _ in range(50):
        cmd.command(3.0, 1.5, DriveMode.DRIVE, DT)
    assert (cmd.last.left_mps, cmd.last.right_mps) == (1.5, 0.75)
