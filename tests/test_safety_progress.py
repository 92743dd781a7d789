"""ProgressMonitor and past_end_m: progress must follow what the tracks report."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.config import Config, SafetyConfig
from daemon.core.progress import (
    PROGRESS_BY_KIND,
    ProgressKind,
    ProgressMonitor,
    ProgressSample,
    expected_progress,
    past_end_m,
)

LIMITS = Config().safety  # window 2 s, ratio 0.5, min travel 0.3 m, min turn 15 deg
GAUGE = 0.75
DT = 0.02
ALONG, HEADING = ProgressKind.ALONG_PATH, ProgressKind.HEADING


def drive(mon: ProgressMonitor, seconds: float, *, v: float = 0.5, ds_per_s: float = 0.5,
          yaw: float = 0.0, dh_per_s: float = 0.0, kind: ProgressKind = ALONG,
          t0: float = 0.0, s0: float = 0.0, h0: float = 0.0,
          driving: bool = True, std: float = 0.0) -> list[tuple[float, str | None]]:
    """Feed ticks: tracks at speed ``v`` and yaw ``yaw``; the estimate gains ``ds_per_s``
    along the path and ``dh_per_s`` of heading."""
    out = []
    for k in range(round(seconds / DT) + 1):
        t = t0 + k * DT
        left, right = v - yaw * GAUGE / 2, v + yaw * GAUGE / 2
        h = math.remainder(h0 + dh_per_s * (t - t0), 2 * math.pi)
        out.append((t, mon.update(ProgressSample(t, kind, s0 + ds_per_s * (t - t0), h,
                                                 left, right, driving, std))))
    return out


def first_fault(found: list[tuple[float, str | None]]) -> float | None:
    return next((t for t, why in found if why is not None), None)


def test_progress_along_the_path_is_quiet() -> None:
    assert first_fault(drive(ProgressMonitor(LIMITS, GAUGE), 20.0)) is None


def test_slip_within_the_ratio_is_quiet() -> None:
    mon = ProgressMonitor(LIMITS, GAUGE)
    assert first_fault(drive(mon, 20.0, v=0.5, ds_per_s=0.3)) is None  # 40 % slip


def test_stuck_estimate_with_moving_tracks_is_no_progress_after_the_window() -> None:
    """The observed case: the fixes hold the estimate still while the tracks drive on."""
    mon = ProgressMonitor(LIMITS, GAUGE)
    found = drive(mon, 10.0, ds_per_s=0.0)
    t = first_fault(found)
    assert t is not None and LIMITS.progress_window_s <= t <= LIMITS.progress_window_s + DT
    why = next(w for _, w in found if w)
    assert "along the path" in why and "tracks travelled 1.00 m" in why


def test_a_deficit_within_the_position_noise_is_no_finding() -> None:
    """Creep on an RTK float fix (seen in the vcan0 tier): 0.17 m along the path in 2 s
    while the tracks travelled 0.41 m, with a decimetre-level position std."""
    assert first_fault(drive(ProgressMonitor(LIMITS, GAUGE), 10.0, v=0.2, ds_per_s=0.085,
                             std=0.15)) is None
    # a deficit beyond an RTK fixed estimate's noise (2 cm) is a finding, not on a float's
    assert first_fault(drive(ProgressMonitor(LIMITS, GAUGE), 10.0, v=0.2, ds_per_s=0.04,
                             std=0.02)) is not None
    assert first_fault(drive(ProgressMonitor(LIMITS, GAUGE), 10.0, v=0.2, ds_per_s=0.04,
                             std=0.15)) is None
    # a position that does not move at all at full speed is caught on a 5 cm estimate (a
    # float fix's decimetres hide one window's deficit: there the speed is capped to creep
    # and GNSS_STALE / GNSS_TIMEOUT watch the receiver)
    assert first_fault(drive(ProgressMonitor(LIMITS, GAUGE), 10.0, v=0.5, ds_per_s=0.0,
                             std=0.05)) is not None


def test_progress_that_stops_later_is_caught_one_window_after() -> None:
    mon = ProgressMonitor(LIMITS, GAUGE)
    assert first_fault(drive(mon, 5.0)) is None
    # from t = 5 s the estimate freezes at s = 2.5 m: the window must fill with the stall
    found = drive(mon, 6.0, ds_per_s=0.0, t0=5.0 + DT, s0=2.5 + 0.5 * DT)
    t = first_fault(found)
    assert t is not None
    # gained < 0.5 * travelled first holds when 0.5 * (2 s - stall) < 0.25 * 2 s ... at ~1 s
    # into the stall at the earliest, and by a full window at the latest
    assert 5.0 + 1.0 <= t <= 5.0 + LIMITS.progress_window_s + 2 * DT


def test_tracks_at_rest_or_slow_never_fault() -> None:
    mon = ProgressMonitor(LIMITS, GAUGE)
    assert first_fault(drive(mon, 10.0, v=0.0, ds_per_s=0.0)) is None
    slow = 0.5 * LIMITS.progress_min_travel_m / LIMITS.progress_window_s
    assert first_fault(drive(mon, 10.0, v=slow, ds_per_s=0.0, t0=20.0)) is None


def test_not_driving_clears_the_window() -> None:
    mon = ProgressMonitor(LIMITS, GAUGE)
    assert first_fault(drive(mon, 1.5, ds_per_s=0.0)) is None
    assert first_fault(drive(mon, 0.1, ds_per_s=0.0, t0=1.6, driving=False)) is None
    # a fresh window: 1.5 s more of the stall is still not a full window
    assert first_fault(drive(mon, 1.5, ds_per_s=0.0, t0=1.8)) is None


def test_kind_change_restarts_the_window() -> None:
    mon = ProgressMonitor(LIMITS, GAUGE)
    assert first_fault(drive(mon, 1.5, ds_per_s=0.0)) is None
    assert first_fault(drive(mon, 1.5, v=0.0, yaw=0.5, dh_per_s=0.5, kind=HEADING,
                             t0=1.6)) is None


# ------------------------------------------------------------------ heading progress


def test_pivot_segments_expect_heading_progress() -> None:
    assert expected_progress("pivot") is HEADING
    assert expected_progress("line") is ALONG and expected_progress("turn") is ALONG
    assert set(PROGRESS_BY_KIND.values()) <= set(ProgressKind)


@pytest.mark.parametrize("yaw", [0.4, -0.4])
def test_turning_on_the_spot_as_the_tracks_say_is_quiet(yaw: float) -> None:
    """Synthetic pivot: no along-path progress at all, the heading turns with the tracks."""
    mon = ProgressMonitor(LIMITS, GAUGE)
    found = drive(mon, 15.0, v=0.0, ds_per_s=0.0, yaw=yaw, dh_per_s=0.9 * yaw, kind=HEADING,
                  h0=3.0)  # crosses +-pi: unwrapped per tick
    assert first_fault(found) is None


@pytest.mark.parametrize(("dh", "what"), [(0.0, "frozen"), (-0.4, "the wrong way")])
def test_pivot_with_a_heading_that_does_not_follow_is_no_progress(dh: float, what: str) -> None:
    mon = ProgressMonitor(LIMITS, GAUGE)
    found = drive(mon, 10.0, v=0.0, ds_per_s=0.0, yaw=0.4, dh_per_s=dh, kind=HEADING)
    t = first_fault(found)
    assert t is not None and t <= LIMITS.progress_window_s + DT, what
    assert "turned" in next(w for _, w in found if w)


def test_pivot_below_the_minimum_turn_is_not_judged() -> None:
    mon = ProgressMonitor(LIMITS, GAUGE)
    yaw = 0.5 * math.radians(LIMITS.progress_min_turn_deg) / LIMITS.progress_window_s
    assert first_fault(drive(mon, 10.0, v=0.0, ds_per_s=0.0, yaw=yaw, kind=HEADING)) is None


@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.sampled_from(list(ProgressKind)), st.booleans()),
                max_size=60))
def test_garbage_samples_never_raise(rows: list) -> None:
    mon = ProgressMonitor(SafetyConfig(), GAUGE)
    for k, (s, h, v, kind, driving) in enumerate(rows):
        why = mon.update(ProgressSample(k * DT, kind, s, h, v, -v, driving))
        assert why is None or isinstance(why, str)


def test_past_end_along_the_final_heading() -> None:
    assert past_end_m(10.0, 0.0, 0.0, 10.6, 0.3) == pytest.approx(0.6)
    assert past_end_m(10.0, 0.0, 0.0, 9.0, 0.0) == pytest.approx(-1.0)
    assert past_end_m(0.0, 5.0, math.pi / 2, 0.0, 7.0) == pytest.approx(2.0)
