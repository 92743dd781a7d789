"""TRACK_SCALE: the track speeds the drive measures against the GNSS ground speed.

No adapter protocol but the native one carries a CRC and a counter; what stands for them
against a wrong scale (gear ratio, sprocket radius, pole pairs, a sign) or a drive that
reports speeds it does not run is the receiver: over a window of ``window_s`` with the
GNSS ground speed above ``min_speed_mps``, the distance the tracks report (the size of
their mean speed: GNSS speed over ground has no sign) divided by the distance over ground
must stay within ``1 +- tolerance``.  Track slip makes the ratio a little above 1 (a few
percent), a turn at the antenna's lever arm moves it a little either way; the tolerance
covers both.
"""

from __future__ import annotations


class ScaleMonitor:
    def __init__(self, tolerance: float, window_s: float, min_speed_mps: float) -> None:
        self.tolerance, self.window_s, self.min_speed_mps = tolerance, window_s, min_speed_mps
        self.finding: str | None = None  # the last full window's verdict (None: plausible)
        self.windows = 0
        self._reset_window()

    def _reset_window(self) -> None:
        self._t = self._ground_m = self._track_m = 0.0

    def reset(self) -> None:
        """Not driving: start over, forget the finding."""
        self._reset_window()
        self.finding = None

    def update(self, dt: float, ground_mps: float | None, track_mps: float | None) -> str | None:
        """One period: ``ground_mps`` the fresh GNSS speed over ground (None: none fresh),
        ``track_mps`` the size of the mean measured track speed; returns the standing
        finding."""
        if ground_mps is None or track_mps is None or ground_mps < self.min_speed_mps \
                or dt <= 0.0:
            self._reset_window()
            return self.finding
        self._t += dt
        self._ground_m += ground_mps * dt
        self._track_m += track_mps * dt
        if self._t >= self.window_s:
            ratio = self._track_m / self._ground_m
            self.windows += 1
            self.finding = None if abs(ratio - 1.0) <= self.tolerance else (
                f"tracks report {ratio:.2f} x the GNSS ground speed over {self._t:.1f} s "
                f"(limit 1 +- {self.tolerance:g}): check the gear ratio, sprocket radius, pole "
                "pairs and direction signs of the track adapter")
            self._reset_window()
        return self.finding
