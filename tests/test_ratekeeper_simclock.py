"""RateKeeper on a SimClock: absolute deadlines, overruns, streaks, re-anchoring, statistics."""

from __future__ import annotations

import random

import pytest

from daemon.core.timing import RateKeeper, SimClock

RATE = 50.0
P = 1.0 / RATE


def test_no_drift_over_ten_thousand_periods():
    clock = SimClock(1000.0)
    rk = RateKeeper(RATE, clock)
    rng = random.Random(7)
    for _ in range(10_000):
        clock.advance(rng.uniform(0.0, 0.9 * P))  # the work of one iteration
        assert rk.keep_time()
    assert clock.now() == pytest.approx(1000.0 + 10_000 * P, abs=1e-9)
    s = rk.stats()
    assert (s.frames, s.overruns, s.overrun_streak, s.reanchors) == (10_000, 0, 0, 0)
    assert not s.lagging and s.lag_s < 0
    assert 0.0 < s.work_p50_s < s.work_p99_s <= s.work_max_s <= 0.9 * P
    assert s.jitter_p99_s == pytest.approx(0.0, abs=1e-9)


def test_small_overrun_is_caught_up_on_the_same_grid():
    clock = SimClock(0.0)
    rk = RateKeeper(RATE, clock, reanchor_periods=3)
    clock.advance(1.5 * P)  # iteration 1 overruns by half a period
    assert not rk.keep_time()
    assert rk.overrun_streak == 1 and rk.lag_s == pytest.approx(0.5 * P)
    assert clock.now() == pytest.approx(1.5 * P)  # no sleep: the next iteration starts at once
    clock.advance(0.1 * P)
    assert rk.keep_time()  # ends by 2P: back on time
    assert rk.overrun_streak == 0 and rk.overruns == 1
    assert clock.now() == pytest.approx(2 * P)


def test_overrun_streak_counts_consecutive_late_iterations():
    clock = SimClock(0.0)
    rk = RateKeeper(RATE, clock, reanchor_periods=1000)
    streaks = []
    for _ in range(6):
        clock.advance(1.2 * P)
        rk.keep_time()
        streaks.append(rk.overrun_streak)
    assert streaks == [1, 2, 3, 4, 5, 6]
    assert rk.lagging


def test_large_overrun_reanchors_instead_of_bursting():
    clock = SimClock(0.0)
    rk = RateKeeper(RATE, clock, reanchor_periods=3)
    clock.advance(10 * P)  # a 10-period stall
    assert not rk.keep_time()
    assert rk.stats().reanchors == 1
    t_stall = clock.now()
    assert rk.next_deadline == pytest.approx(t_stall + P)
    clock.advance(0.5 * P)
    assert rk.keep_time()  # on time against the new anchor: no burst of late iterations
    assert clock.now() == pytest.approx(t_stall + P)
    assert rk.overruns == 1


def test_without_reanchoring_a_stall_would_burst():
    """The counterpart: below the re-anchor threshold the missed deadlines are caught up."""
    clock = SimClock(0.0)
    rk = RateKeeper(RATE, clock, reanchor_periods=5)
    clock.advance(3.5 * P)
    rk.keep_time()
    late = 0
    while not rk.keep_time():
        late += 1
    assert late == 2 and rk.stats().reanchors == 0  # deadlines 2P and 3P were already past


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError):
        RateKeeper(0.0, SimClock())
    with pytest.raises(ValueError):
        RateKeeper(RATE, SimClock(), reanchor_periods=0)
