"""TrackCommander: NaN guard, clamp, slew, modes, counter and strict encode."""

from __future__ import annotations

import math

from helpers import CODEC
from hypothesis import example, given, settings
from hypothesis import strategies as st

from drivers.tracks import TrackCommander, TrackLimits, slew
from drivers.values import DriveMode

LIMITS = TrackLimits(max_speed_mps=1.5, accel_mps2=0.5, decel_mps2=1.5)
DT = 0.02


def _decode(msg):
    assert msg.arbitration_id == 0x100 and not msg.is_extended_id and len(msg.data) == 8
    return CODEC.decode(msg.arbitration_id, bytes(msg.data))


def test_accelerates_at_the_limit_and_counts_frames() -> None:
    cmd = TrackCommander(LIMITS)
    frames = [_decode(cmd.command(1.0, 1.0, DriveMode.DRIVE, DT)) for _ in range(20)]
    speeds = [f.signals["LeftSpeed"] for f in frames]
    assert speeds[0] == 0.01 and math.isclose(speeds[-1], 0.2, abs_tol=1e-9)
    assert [f.counter for f in frames] == [i & 0xF for i in range(20)]
    assert all(f.signals["DriveMode"] == DriveMode.DRIVE for f in frames)


def test_decelerates_at_the_decel_limit_and_crosses_zero_via_zero() -> None:
    cmd = TrackCommander(LIMITS)
    for _ in range(200):
        cmd.command(1.0, -1.0, DriveMode.DRIVE, DT)
    assert cmd.last.left_mps == 1.0 and cmd.last.right_mps == -1.0
    cmd.command(-1.0, 1.0, DriveMode.DRIVE, DT)
    assert math.isclose(cmd.last.left_mps, 0.97) and math.isclose(cmd.last.right_mps, -0.97)
    for _ in range(33):
        cmd.command(-1.0, 1.0, DriveMode.DRIVE, DT)
    assert cmd.last.left_mps == 0.0 and cmd.last.right_mps == 0.0  # stops at zero first
    cmd.command(-1.0, 1.0, DriveMode.DRIVE, DT)
    assert math.isclose(cmd.last.left_mps, -0.01)  # then accelerates the other way


def test_clamps_to_max_track_speed() -> None:
    cmd = TrackCommander(LIMITS)
    for _ in range(400):
        msg = cmd.command(9.0, -9.0, DriveMode.DRIVE, DT)
    s = _decode(msg).signals
    assert s["LeftSpeed"] == 1.5 and s["RightSpeed"] == -1.5 and cmd.clamps == 800


def test_nan_and_inf_are_guarded_to_zero() -> None:
    cmd = TrackCommander(LIMITS)
    for _ in range(50):
        cmd.command(0.5, 0.5, DriveMode.DRIVE, DT)
    before = cmd.last.left_mps
    msg = cmd.command(math.nan, math.inf, DriveMode.DRIVE, DT)
    s = _decode(msg).signals
    assert cmd.guard_trips == 2
    assert math.isclose(s["LeftSpeed"], before - 1.5 * DT, abs_tol=1e-3)
    held = cmd.last.left_mps
    cmd.command(0.5, 0.5, DriveMode.DRIVE, math.nan)  # bad dt: no change allowed
    assert cmd.last.left_mps == held


def test_long_dt_does_not_open_the_slew_limit() -> None:
    cmd = TrackCommander(LIMITS, max_dt_s=0.1)
    cmd.command(1.5, 1.5, DriveMode.DRIVE, 10.0)
    assert math.isclose(cmd.last.left_mps, 0.05)


def test_stop_mode_follows_the_ramp_but_never_speeds_up() -> None:
    cmd = TrackCommander(LIMITS)
    for _ in range(60):
        cmd.command(0.6, 0.6, DriveMode.DRIVE, DT)
    v = cmd.last.left_mps
    cmd.command(v - 0.01, 1.5, DriveMode.STOP, DT)
    assert math.isclose(cmd.last.left_mps, v - 0.01) and cmd.last.right_mps == v
    cmd.command(-0.5, 0.0, DriveMode.STOP, DT)  # no reversal in STOP
    assert 0.0 <= cmd.last.left_mps < v
    assert cmd.last.mode is DriveMode.STOP


def test_estop_is_zero_immediately() -> None:
    cmd = TrackCommander(LIMITS)
    for _ in range(100):
        cmd.command(1.0, 1.0, DriveMode.DRIVE, DT)
    s = _decode(cmd.command(1.0, 1.0, DriveMode.ESTOP, DT)).signals
    assert s["LeftSpeed"] == 0 and s["RightSpeed"] == 0 and s["DriveMode"] == DriveMode.ESTOP
    assert cmd.last.left_mps == 0.0


def test_at_rest_is_what_was_sent_not_what_was_asked() -> None:
    cmd = TrackCommander(LIMITS)
    assert cmd.at_rest  # nothing sent yet: at rest, STOP
    for _ in range(20):
        cmd.command(1.0, 1.0, DriveMode.DRIVE, DT)
    cmd.command(0.0, 0.0, DriveMode.STOP, DT)  # asked for rest; the slew limit lags it
    assert not cmd.at_rest and cmd.last.left_mps > 0.0
    for _ in range(100):
        cmd.command(0.0, 0.0, DriveMode.STOP, DT)
    assert cmd.at_rest
    cmd.command(0.0, 0.0, DriveMode.DRIVE, DT)
    assert not cmd.at_rest  # zero, but DRIVE: the motor controller holds, it is not stopped
    cmd.command(0.0, 0.0, DriveMode.ESTOP, DT)
    assert cmd.at_rest


@settings(max_examples=200, deadline=None)
@example([(1.0, 0.0, DriveMode.DRIVE, 1.0), (2.2250738585e-313, 0.0, DriveMode.STOP, 0.0)])
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from(list(DriveMode)),
                          st.floats(allow_nan=True, allow_infinity=True)), max_size=30))
def test_any_request_sequence_yields_valid_limited_frames(steps) -> None:
    cmd = TrackCommander(LIMITS)
    prev = (0.0, 0.0)
    for left, right, mode, dt in steps:
        msg = cmd.command(left, right, mode, dt)
        assert msg is not None
        s = _decode(msg).signals
        for side, before in zip(("LeftSpeed", "RightSpeed"), prev, strict=True):
            assert abs(s[side]) <= 1.5 + 1e-9
            if mode is not DriveMode.ESTOP:
                assert abs(s[side] - before) <= 1.5 * 0.1 + 2e-3
        prev = (s["LeftSpeed"], s["RightSpeed"])
    assert cmd.encode_errors == 0


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(0, 0.1))
def test_slew_moves_towards_target_within_the_step(prev, target, dt) -> None:
    out = slew(prev, target, dt, 0.5, 1.5)
    assert abs(out - prev) <= 1.5 * dt + 1e-12
    assert min(prev, target) - 1e-12 <= out <= max(prev, target) + 1e-12
