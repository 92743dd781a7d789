"""Fixed-rate loop timing after openpilot's ``Ratekeeper``: absolute deadlines, measured lag.

Deadline ``k`` is ``anchor + k * period`` (a multiplication, never an
accumulated sum, so the schedule does not drift).  :meth:`RateKeeper.keep_time`
ends an iteration: it measures how long the work took and how late it is, then
sleeps until the next deadline.  An iteration that ends after its deadline is an
overrun; the next one starts at once, so a late tick is caught up.  An overrun
of more than ``reanchor_periods`` periods re-anchors the schedule at *now*
instead: a burst of back-to-back iterations on stale inputs helps nobody.

Statistics are cheap per tick (deque appends); percentiles are computed only
when :meth:`RateKeeper.stats` is called.

The one clock abstraction is :class:`Clock`: monotonic in production
(:class:`daemon.service.clock.MonotonicClock`, the only one that reads time),
simulated in SIL and replay (:class:`SimClock`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time base."""
        ...

    def sleep_until(self, t: float) -> None:
        """Block until ``now() >= t`` (returns at once if already past)."""
        ...


class SimClock:
    """Simulated time: ``sleep_until`` jumps straight to the deadline."""

    def __init__(self, start: float = 0.0):
        self._t = start

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        if t > self._t:
            self._t = t

    def advance(self, dt: float) -> None:
        self._t += dt


@dataclass(frozen=True, slots=True)
class RateStats:
    frames: int  # iterations completed
    overruns: int  # iterations that ended after their deadline
    overrun_streak: int  # current run of consecutive overruns
    reanchors: int
    lag_s: float  # lateness of the last iteration at keep_time (negative: time to spare)
    lagging: bool
    work_p50_s: float  # iteration (work) time statistics over the window
    work_p99_s: float
    work_max_s: float
    jitter_p99_s: float  # p99 of |actual start-to-start interval - period| over the window


def _percentile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile; hand-written because numpy would be heavier than the sort."""
    if not sorted_values:
        return 0.0
    rank = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[rank]


class RateKeeper:
    def __init__(self, rate_hz: float, clock: Clock, *, reanchor_periods: int = 3,
                 window: int = 500):
        if rate_hz <= 0 or reanchor_periods < 1 or window < 1:
            raise ValueError("rate_hz > 0, reanchor_periods >= 1 and window >= 1 required")
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._reanchor_after = reanchor_periods * self.period
        self._anchor = clock.now()
        self._k = 1  # index of the next deadline
        self._iter_start = self._anchor
        self._frames = 0
        self._overruns = 0
        self._streak = 0
        self._reanchors = 0
        self._lag = -self.period
        self._work: deque[float] = deque(maxlen=window)
        self._intervals: deque[float] = deque(maxlen=window)
        self._interval_sum = 0.0

    @property
    def next_deadline(self) -> float:
        return self._anchor + self._k * self.period

    @property
    def lag_s(self) -> float:
        return self._lag

    @property
    def overrun_streak(self) -> int:
        return self._streak

    @property
    def overruns(self) -> int:
        return self._overruns

    @property
    def frames(self) -> int:
        return self._frames

    @property
    def lagging(self) -> bool:
        """openpilot's rule: the mean start-to-start interval over the window > period / 0.9."""
        n = len(self._intervals)
        return n > 0 and self._interval_sum / n > self.period / 0.9

    def keep_time(self) -> bool:
        """End the current iteration and wait for the next deadline; False if it overran."""
        now = self._clock.now()
        self._work.append(now - self._iter_start)
        deadline = self.next_deadline
        self._lag = now - deadline
        self._frames += 1
        on_time = self._lag <= 0.0
        if on_time:
            self._streak = 0
            self._k += 1
            self._clock.sleep_until(deadline)
        else:
            self._overruns += 1
            self._streak += 1
            if self._lag > self._reanchor_after:
                self._reanchors += 1
                self._anchor, self._k = now, 1
            else:
                self._k += 1
        start = self._clock.now()
        interval = start - self._iter_start
        if len(self._intervals) == self._intervals.maxlen:
            self._interval_sum -= self._intervals[0]
        self._intervals.append(interval)
        self._interval_sum += interval
        self._iter_start = start
        return on_time

    def stats(self) -> RateStats:
        work = sorted(self._work)
        jitter = sorted(abs(i - self.period) for i in self._intervals)
        return RateStats(
            frames=self._frames,
            overruns=self._overruns,
            overrun_streak=self._streak,
            reanchors=self._reanchors,
            lag_s=self._lag,
            lagging=self.lagging,
            work_p50_s=_percentile(work, 0.50),
            work_p99_s=_percentile(work, 0.99),
            work_max_s=work[-1] if work else 0.0,
            jitter_p99_s=_percentile(jitter, 0.99),
        )
