"""The clock that reads time: the monotonic clock of the daemon process.

It is the production :class:`~daemon.core.timing.Clock`; the core never reads
time itself (SIL and replay run it on :class:`~daemon.core.timing.SimClock`).
"""

from __future__ import annotations

import time


class MonotonicClock:
    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
