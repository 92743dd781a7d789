"""Per-run statistics, accumulated by the control loop once per tick (pure, no I/O)."""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.values import FixQuality


@dataclass(frozen=True)
class RunStats:
    time_fixed_s: float = 0.0
    time_float_s: float = 0.0
    time_single_s: float = 0.0  # a position without RTK (single, DGPS, dead reckoning)
    time_nofix_s: float = 0.0
    float_fix_recoveries: int = 0
    gnss_jumps_rejected: int = 0
    max_correction_age_s: float = 0.0
    longest_iteration_s: float = 0.0
    stops_by_cause: dict[str, int] = field(default_factory=dict)


class RunStatistics:
    """Mutable accumulator for :class:`RunStats`; the loop owns one per run.

    ``tick`` attributes the time since the previous tick to the previous tick's
    fix quality (the state the machine was in during that interval).
    """

    def __init__(self) -> None:
        self._times = [0.0, 0.0, 0.0, 0.0]  # fixed, float, single, none
        self._t_prev: float | None = None
        self._q_prev: int | None = None
        self._recoveries = 0
        self._jumps = 0
        self._max_age = 0.0
        self._longest = 0.0
        self._stops: dict[str, int] = {}

    @staticmethod
    def _bucket(quality: int) -> int:
        if quality == FixQuality.RTK_FIXED:
            return 0
        if quality == FixQuality.RTK_FLOAT:
            return 1
        return 3 if quality <= 0 else 2

    def tick(self, t: float, fix_quality: int, correction_age_s: float | None,
             iteration_s: float) -> None:
        if self._t_prev is not None and self._q_prev is not None and t > self._t_prev:
            self._times[self._bucket(self._q_prev)] += t - self._t_prev
        if self._q_prev == FixQuality.RTK_FLOAT and fix_quality == FixQuality.RTK_FIXED:
            self._recoveries += 1
        self._t_prev, self._q_prev = t, fix_quality
        if correction_age_s is not None and correction_age_s > self._max_age:
            self._max_age = correction_age_s
        if iteration_s > self._longest:
            self._longest = iteration_s

    def gnss_jump_rejected(self) -> None:
        self._jumps += 1

    def stopped(self, cause: str) -> None:
        """A stop of the machine, by cause (a FaultCode name, "pause", "estop", ...)."""
        self._stops[cause] = self._stops.get(cause, 0) + 1

    def snapshot(self) -> RunStats:
        fixed, flt, single, none = self._times
        return RunStats(fixed, flt, single, none, self._recoveries, self._jumps, self._max_age,
                        self._longest, dict(self._stops))
