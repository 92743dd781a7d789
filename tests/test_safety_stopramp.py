"""Stop ramp, e-stop and creep cap; the config cross-check that makes the stop limit achievable."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.config import Config, ConfigError, parse_config
from daemon.core.command import ESTOPPED, STOPPED, creep_limit, stop_step, stop_time_s
from drivers.values import DriveMode, TrackCommand

DT = 0.02


def ramp(cmd: TrackCommand, decel: float) -> list[TrackCommand]:
    out = [cmd]
    while out[-1].mode is DriveMode.DRIVE:
        out.append(stop_step(out[-1], decel, DT))
        assert len(out) < 10_000
    return out


def test_stop_from_max_track_speed_reaches_rest_within_the_limit():
    cfg = Config()
    v = cfg.vehicle.max_track_speed_mps
    seq = ramp(TrackCommand(v, -v, DriveMode.DRIVE), cfg.vehicle.max_decel_mps2)
    assert seq[-1] == STOPPED
    assert (len(seq) - 1) * DT <= cfg.safety.stop_within_s + DT / 2
    assert stop_time_s(seq[0], cfg.vehicle.max_decel_mps2) <= cfg.safety.stop_within_s


@settings(max_examples=60)
@given(left=st.floats(-3, 3), right=st.floats(-3, 3), decel=st.floats(0.05, 20))
def test_ramp_respects_the_decel_limit_and_keeps_curvature(left, right, decel):
    seq = ramp(TrackCommand(left, right, DriveMode.DRIVE), decel)
    assert seq[-1] == STOPPED
    assert len(seq) - 1 <= math.ceil(stop_time_s(seq[0], decel) / DT) + 1
    for a, b in itertools.pairwise(seq):
        for sa, sb in ((a.left_mps, b.left_mps), (a.right_mps, b.right_mps)):
            assert abs(sa - sb) <= decel * DT + 1e-9  # never faster than the limit
            assert abs(sb) <= abs(sa) and sa * sb >= 0  # towards zero, never reversing
        if b.mode is DriveMode.DRIVE and abs(a.right_mps) > 1e-6:
            assert b.left_mps * a.right_mps == pytest.approx(a.left_mps * b.right_mps, abs=1e-9)


def test_nan_command_stops_at_once():
    assert stop_step(TrackCommand(math.nan, 0.3, DriveMode.DRIVE), 1.5, DT) == STOPPED


def test_a_stop_that_went_out_as_stop_stays_stop():
    """The track driver ramps a STOP's speeds down itself; a DRIVE after that STOP would drive
    a motor controller the STOP re-armed (after the controller's own command timeout)."""
    assert stop_step(TrackCommand(0.26, 0.26, DriveMode.STOP), 1.5, DT) == STOPPED
    assert stop_step(TrackCommand(-0.4, 0.1, DriveMode.STOP), 0.1, DT) == STOPPED


def test_estop_stays_estop():
    assert stop_step(TrackCommand(1.0, 1.0, DriveMode.ESTOP), 1.5, DT) == ESTOPPED
    assert TrackCommand(0.0, 0.0, DriveMode.ESTOP) == ESTOPPED


@pytest.mark.parametrize(("v", "w", "cap", "expected"), [
    (0.8, 0.4, 0.2, (0.2, 0.1)),
    (-0.8, 0.4, 0.2, (-0.2, 0.1)),
    (0.1, 0.4, 0.2, (0.1, 0.4)),
    (0.0, 0.5, 0.2, (0.0, 0.5)),
    (0.5, 0.5, 0.0, (0.0, 0.0)),
])
def test_creep_caps_speed_and_keeps_curvature(v, w, cap, expected):
    assert creep_limit(v, w, cap) == pytest.approx(expected)


def test_config_rejects_a_stop_limit_the_brakes_cannot_meet():
    with pytest.raises(ConfigError, match=r"safety.stop_within_s: .* takes 2 s > 1 s"):
        parse_config({"vehicle": {"max_decel_mps2": 0.75}})
    parse_config({"vehicle": {"max_decel_mps2": 0.75}, "safety": {"stop_within_s": 2.0}})
