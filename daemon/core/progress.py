"""Progress supervision: the machine must get somewhere when the tracks say it moves.

:class:`ProgressMonitor` compares, over a sliding window of
``safety.progress_window_s``, the progress the estimate shows with what the
track feedback (TRACK_FB) says was travelled.  *What* progress is expected is
data: each path segment kind maps to a :class:`ProgressKind` in
:data:`PROGRESS_BY_KIND`.  Along a line or curve it is the arc length of the
tracker's match (metres against the tracks' mean speed); on a turn-on-the-spot
segment (kind ``"pivot"``) it is the heading turned in the tracks' yaw
direction (radians against the track differential).  A receiver that repeats a
cached position, a machine sliding on the spot, or an estimate that the fixes
keep pulling back all show as too little progress: NO_PROGRESS.

:func:`past_end_m` is the distance the pose is beyond the path's end (for
PAST_PATH_END).  Both are pure: values and time in, a finding out.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

from daemon.config import SafetyConfig


class ProgressKind(Enum):
    ALONG_PATH = "along the path"
    HEADING = "heading"


PROGRESS_BY_KIND: dict[str, ProgressKind] = {"pivot": ProgressKind.HEADING}
"""Segment kind -> the progress expected there; every other kind: along the path."""


def expected_progress(kind: str) -> ProgressKind:
    return PROGRESS_BY_KIND.get(kind, ProgressKind.ALONG_PATH)


@dataclass(frozen=True, slots=True)
class ProgressSample:
    """One tick's view: time, what is measured, and what the tracks report."""

    t: float
    kind: ProgressKind
    s: float  # arc length of the tracker's match, m
    heading: float  # estimated heading, rad
    track_left_mps: float  # TRACK_FB measured speeds
    track_right_mps: float
    driving: bool  # FOLLOWING with a DRIVE command: progress is expected
    std_m: float = 0.0  # the estimate's position std: a deficit within its noise is no finding


class ProgressMonitor:
    """Sliding-window progress check; :meth:`update` once per tick, returns a reason or None."""

    def __init__(self, limits: SafetyConfig, gauge_m: float) -> None:
        self._limits = limits
        self._gauge = gauge_m
        self._min_travel = {ProgressKind.ALONG_PATH: limits.progress_min_travel_m,
                            ProgressKind.HEADING: math.radians(limits.progress_min_turn_deg)}
        # (t, cumulative progress, cumulative track travel); bounded by window * loop rate
        self._history: deque[tuple[float, float, float]] = deque()
        self._last: ProgressSample | None = None
        self._progress = self._travel = 0.0

    def reset(self) -> None:
        self._history.clear()
        self._last = None
        self._progress = self._travel = 0.0

    def update(self, x: ProgressSample) -> str | None:
        last = self._last
        window = self._limits.progress_window_s
        if (not x.driving or last is None or last.kind is not x.kind
                or not 0.0 < x.t - last.t < window):  # a gap in the ticks: start again
            self.reset()
            if x.driving:
                self._last = x
                self._history.append((x.t, 0.0, 0.0))
            return None
        dt = x.t - last.t
        if x.kind is ProgressKind.ALONG_PATH:
            rate = 0.5 * (x.track_left_mps + x.track_right_mps)
            gained = x.s - last.s
        else:
            rate = (x.track_right_mps - x.track_left_mps) / self._gauge
            turned = (x.heading - last.heading + math.pi) % (2.0 * math.pi) - math.pi
            gained = turned if rate >= 0.0 else -turned  # in the tracks' turn direction
        if not math.isfinite(rate) or not math.isfinite(gained):
            rate, gained = 0.0, 0.0  # the links' own checks name bad input
        self._progress += gained
        self._travel += abs(rate) * dt
        self._last = x
        hist = self._history
        hist.append((x.t, self._progress, self._travel))
        while len(hist) > 2 and x.t - hist[1][0] >= window:
            hist.popleft()
        t0, p0, d0 = hist[0]
        if x.t - t0 < window:
            return None
        progress, travel = self._progress - p0, self._travel - d0
        # Two positions differenced: the window's progress has ~sqrt(2) std of noise; only a
        # deficit beyond 3 of those counts (a float fix at creep speed is not "no progress").
        noise = 3.0 * math.sqrt(2.0) * x.std_m if x.kind is ProgressKind.ALONG_PATH else 0.0
        enough = progress + noise >= self._limits.progress_min_ratio * travel
        if travel < self._min_travel[x.kind] or enough:
            return None
        if x.kind is ProgressKind.ALONG_PATH:
            return (f"{progress:.2f} m along the path in {x.t - t0:.1f} s while the tracks "
                    f"travelled {travel:.2f} m")
        return (f"turned {math.degrees(progress):.0f} deg in {x.t - t0:.1f} s while the tracks "
                f"turned {math.degrees(travel):.0f} deg")


def past_end_m(x_end: float, y_end: float, heading_end: float, e: float, n: float) -> float:
    """How far (e, n) lies beyond the path's end, along the path's final heading (< 0: short)."""
    return (e - x_end) * math.cos(heading_end) + (n - y_end) * math.sin(heading_end)
