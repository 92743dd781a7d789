"""GNSS content freshness: a fix whose UTC time does not advance is stale.

A receiver can keep talking while its content is frozen: one cached GGA repeated
byte for byte every epoch passes every checksum, every range check and (each
repeat being close to the prediction) the estimator's jump gate.  What gives it
away is its UTC time.  :class:`UtcMonitor` is fed the time of every position
epoch (GGA with a position) and its receive time, and says when the content is
stale:

* **repeat**: the same time as the newest one seen (a second GGA of the same
  epoch, e.g. GP and GN talkers, is a repeat too, but harmless: the epoch
  before it was fresh);
* **backwards**: earlier than the newest one seen -- stale at once, and for
  ``limit_s`` after the step; then the new time line is taken as it is (a
  receiver that corrects its clock once recovers; one that loops a cached
  sequence is caught at every loop point);
* **no time**: a position without a UTC time cannot be shown to be fresh.

Stale means: the latest position epoch was not fresh, and the last fresh one
was received more than ``limit_s`` ago.  A receiver that goes silent is not
stale (that is the GNSS timeout).  Times compare modulo one day with a half-day
window, so 23:59:59.9 -> 00:00:00.0 advances: GGA carries no date and none is
needed (a step of half a day or more counts as backwards).  RMC / VTG / GST of
an epoch carry the same time as its GGA and are not looked at.

Pure: values and time in, verdict out; no clock, no I/O, no logging.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

DAY_MS = 86_400_000
_UTC = re.compile(r"(\d\d):(\d\d):(\d\d)\.(\d\d\d)")  # drivers.gnss.parser.utc_text


def utc_ms(text: str | None) -> int | None:
    """``hh:mm:ss.sss`` (as the parser writes it) -> milliseconds of the day; None if absent."""
    m = _UTC.fullmatch(text) if text else None
    if m is None:
        return None
    h, mi, s, ms = map(int, m.groups())
    return ((h * 60 + mi) * 60 + s) * 1000 + ms


def _text(ms: int) -> str:
    s, ms = divmod(ms, 1000)
    m, s = divmod(s, 60)
    h, m = divmod(m, 60)
    return f"{h:02d}:{m:02d}:{s:02d}.{ms:03d}"


@dataclass
class UtcCounters:
    fresh: int = 0  # position epochs whose time advanced
    repeated: int = 0  # the same time as the newest one seen
    backwards: int = 0  # earlier than the newest one seen
    no_time: int = 0  # a position without a UTC time


class UtcMonitor:
    """``observe(utc, t_rx) -> fresh`` per position epoch; ``stale(now) -> reason | None``."""

    def __init__(self, limit_s: float):
        if not limit_s > 0.0:
            raise ValueError(f"limit_s {limit_s} must be > 0")
        self.limit_s = limit_s
        self.counters = UtcCounters()
        self._newest: int | None = None  # newest UTC time seen, ms of the day
        self._fresh_rx = -math.inf  # receive time of the last fresh epoch
        self._last_fresh = True  # the latest epoch was fresh (or none has come)
        self._back: tuple[float, int, int] | None = None  # (t_rx, from ms, to ms) of a step back
        self._no_time = False  # the latest epoch had no time

    def observe(self, utc: str | None, t_rx: float) -> bool:
        """Account one position epoch; True when it is fresh (its time advanced)."""
        c = self.counters
        t = utc_ms(utc)
        self._no_time = t is None
        fresh = False
        if t is None:
            c.no_time += 1
        elif self._newest is None or 0 < (t - self._newest) % DAY_MS < DAY_MS // 2:
            c.fresh += 1
            fresh = True
        elif t == self._newest:
            c.repeated += 1
        else:
            c.backwards += 1
            self._back = (t_rx, self._newest, t)
            self._newest = t  # from here on the new time line counts
        if fresh:
            self._newest = t
        if fresh:
            self._fresh_rx = t_rx
        self._last_fresh = fresh
        return fresh

    def stale(self, now: float) -> str | None:
        """Why the GNSS content is stale at ``now``, or None when it is not."""
        back = self._back
        if back is not None and now - back[0] <= self.limit_s:
            step = ((back[1] - back[2]) % DAY_MS) / 1000.0
            return (f"GNSS UTC time went back {step:.3f} s "
                    f"({_text(back[2])} after {_text(back[1])})")
        if self._last_fresh or now - self._fresh_rx <= self.limit_s:
            return None
        since = "" if math.isinf(self._fresh_rx) else f" for {now - self._fresh_rx:.2f} s"
        if self._no_time:
            return f"GNSS fixes without UTC time{since} (> {self.limit_s:g} s)"
        assert self._newest is not None
        return f"GNSS UTC time frozen at {_text(self._newest)}{since} (> {self.limit_s:g} s)"
