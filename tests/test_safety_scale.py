"""TRACK_SCALE's monitor: measured track speed against the GNSS ground speed over a window."""

from __future__ import annotations

from daemon.core.plausibility import ScaleMonitor

DT = 0.02


def feed(m: ScaleMonitor, seconds: float, ground: float | None, track: float | None) -> str | None:
    finding = None
    for _ in range(round(seconds / DT)):
        finding = m.update(DT, ground, track)
    return finding


def test_a_plausible_ratio_passes_and_a_wrong_scale_is_found_after_one_window() -> None:
    m = ScaleMonitor(tolerance=0.3, window_s=3.0, min_speed_mps=0.2)
    assert feed(m, 3.05, 1.0, 1.05) is None and m.windows == 1  # 5 % slip
    assert feed(m, 2.8, 1.0, 1.5) is None  # the next window is not full yet
    finding = feed(m, 0.4, 1.0, 1.5)
    assert finding is not None and "x the GNSS ground speed" in finding and m.windows == 2
    assert "gear ratio" in finding
    assert feed(m, 3.1, 1.0, 1.0) is None  # the next good window clears it


def test_slow_or_missing_ground_speed_restarts_the_window_and_reset_forgets() -> None:
    m = ScaleMonitor(tolerance=0.3, window_s=3.0, min_speed_mps=0.2)
    feed(m, 2.0, 1.0, 2.0)
    feed(m, 0.1, 0.1, 2.0)  # below min speed: the window starts over
    assert feed(m, 2.0, 1.0, 2.0) is None and m.windows == 0
    feed(m, 2.0, None, 2.0)  # no fresh GNSS speed
    assert feed(m, 3.1, 1.0, 2.0) is not None
    m.reset()
    assert m.finding is None


def test_reversing_is_judged_on_the_size_of_the_speed() -> None:
    m = ScaleMonitor(tolerance=0.3, window_s=3.0, min_speed_mps=0.2)
    assert feed(m, 3.1, 0.5, abs(-0.52)) is None  # the loop passes |mean track speed|
