"""Values the control loop hands to the telemetry writer."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TrackSample:
    """One time-series row: pose, tracking errors, track commands and feedback, GNSS state."""

    t: float  # monotonic loop time, s
    e_m: float  # local ENU east
    n_m: float  # local ENU north
    heading_rad: float  # ENU: 0 = east, counter-clockwise positive
    speed_mps: float
    xte_m: float  # cross-track error, positive = left of the path
    heading_err_rad: float
    progress_m: float  # distance along the path
    left_cmd_mps: float
    right_cmd_mps: float
    left_fb_mps: float | None
    right_fb_mps: float | None
    fix_quality: int  # GGA quality
    correction_age_s: float | None
    deck_on: bool | None = None  # the deck as commanded (IMPLEMENT_CMD)
    heading_std_rad: float | None = None  # the estimate's 1-sigma (None: no heading yet)
    lateral_velocity_mps: float | None = None  # the estimator's drift state (body y, left)

    def row(self, run_id: int) -> tuple:
        return (run_id, self.t, self.e_m, self.n_m, self.heading_rad, self.speed_mps,
                self.xte_m, self.heading_err_rad, self.progress_m, self.left_cmd_mps,
                self.right_cmd_mps, self.left_fb_mps, self.right_fb_mps, self.fix_quality,
                self.correction_age_s, None if self.deck_on is None else int(self.deck_on),
                self.heading_std_rad, self.lateral_velocity_mps)


OUTCOMES = ("finished", "stopped", "fault", "estop", "aborted")
"""Recommended run outcomes; "aborted" is what a restart writes for a run left open."""
