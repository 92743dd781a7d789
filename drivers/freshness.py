"""Per-message receive monitor: freshness, CRC and counter continuity.

One :class:`FrameMonitor` watches one received message (IMU_ACCEL, TRACK_FB, ...).
The decoders report every outcome to it; the safety supervisor asks
``status(now)`` once per loop and turns the answer into a named fault.

Latching rule: a CRC error (or any frame rejected as corrupt: wrong length,
undecodable) and a counter fault (jump or repeat) are *latched* in the status
until the caller calls :meth:`FrameMonitor.acknowledge`.  Staleness is not
latched: it clears by itself when good frames arrive again.  The supervisor
latches its own fault anyway; the latch here makes sure a single bad frame
between two loop iterations is never missed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from drivers.e2e import CounterCheck, CounterVerdict


class LinkStatus(Enum):
    """Health of one received message, worst first when ranked by :func:`worst`."""

    CRC = "crc"  # latched: a frame failed its CRC (or was otherwise corrupt)
    COUNTER = "counter"  # latched: the rolling counter jumped or repeated
    NEVER = "never"  # no good frame received yet
    STALE = "stale"  # last good frame older than the timeout
    OK = "ok"


_RANK = {s: i for i, s in enumerate(LinkStatus)}


def worst(*statuses: LinkStatus) -> LinkStatus:
    """The most severe of several statuses (CRC > COUNTER > NEVER > STALE > OK)."""
    return min(statuses, key=_RANK.__getitem__)


@dataclass(frozen=True, slots=True)
class MonitorCounters:
    good: int
    crc_errors: int
    decode_errors: int
    counter_jumps: int
    repeats: int
    stale_events: int


class FrameMonitor:
    """Freshness and integrity of one message; time is always passed in (seconds, monotonic).

    ``timeout_s <= 0`` disables the STALE verdict (an optional message); NEVER is
    still reported until the first good frame.
    """

    def __init__(self, name: str, timeout_s: float):
        self.name = name
        self.timeout_s = timeout_s
        self._counter = CounterCheck()
        self._last_good: float | None = None
        self._crc_latched = False
        self._counter_latched = False
        self._stale = False
        self._good = self._crc = self._decode = self._jumps = self._repeats = self._stales = 0

    def frame_ok(self, t_rx: float, counter: int | None = None) -> bool:
        """Record an intact frame; returns whether its data may be used.

        A repeated counter means the sender is stuck: the frame is counted and
        its data refused.  After a jump the frame itself is intact (frames were
        lost), so its data is used, but the jump is latched.
        """
        if counter is not None:
            verdict = self._counter.accept(counter)
            if verdict is CounterVerdict.REPEAT:
                self._repeats += 1
                self._counter_latched = True
                return False
            if verdict is CounterVerdict.JUMP:
                self._jumps += 1
                self._counter_latched = True
        self._good += 1
        self._last_good = t_rx
        return True

    def crc_error(self) -> None:
        self._crc += 1
        self._crc_latched = True

    def stuck(self) -> None:
        """The sender repeats the same data (a source without a counter, such as a serial
        IMU, whose readings stop changing): latched like a repeated counter."""
        self._repeats += 1
        self._counter_latched = True

    def decode_error(self) -> None:
        """A frame with this message's ID that is not a valid frame (length, range)."""
        self._decode += 1
        self._crc_latched = True

    def age(self, now: float) -> float:
        """Seconds since the last good frame (inf if none yet)."""
        return math.inf if self._last_good is None else now - self._last_good

    def status(self, now: float) -> LinkStatus:
        if self._crc_latched:
            return LinkStatus.CRC
        if self._counter_latched:
            return LinkStatus.COUNTER
        if self._last_good is None:
            return LinkStatus.NEVER
        stale = self.timeout_s > 0 and self.age(now) > self.timeout_s
        if stale and not self._stale:
            self._stales += 1
        self._stale = stale
        return LinkStatus.STALE if stale else LinkStatus.OK

    def acknowledge(self) -> None:
        """Clear the CRC/counter latches; the next frame restarts counter continuity."""
        self._crc_latched = self._counter_latched = False
        self._counter.reset()

    @property
    def counters(self) -> MonitorCounters:
        return MonitorCounters(self._good, self._crc, self._decode, self._jumps, self._repeats,
                               self._stales)
