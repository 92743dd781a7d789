"""Engagement check: is the machine close enough to the path, and aligned, to start following?

:func:`engage_point` finds the point of the path nearest to the pose among the
segments that overlap an arc-length window, measuring the distance to the path
*itself*: a pose before the first point or after the last one is that far from
the end point, not its perpendicular distance to the extended line.  It is a
pure function over the path arrays (numpy over the window: it runs once per
request, and once per tick while ARMED / PAUSED with a one-segment window).

:func:`engage_problems` turns it, with the heading uncertainty, into the
reasons why ``start`` / ``resume`` / engage are refused (empty: fit to engage);
:func:`pivot_problems` those of a ``resume`` in the middle of a turn on the spot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.config import SafetyConfig


@dataclass(frozen=True, slots=True)
class EngagePoint:
    s: float  # arc length of the nearest path point, m
    distance_m: float  # pose to that point
    heading_error_rad: float  # pose heading - path heading there, wrapped to [-pi, pi)


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def engage_point(x: np.ndarray, y: np.ndarray, s: np.ndarray, heading: np.ndarray,
                 e: float, n: float, pose_heading: float,
                 s_from: float = 0.0, s_to: float = math.inf) -> EngagePoint:
    """The nearest point to (e, n) on the segments overlapping [s_from, s_to] of the path."""
    last = len(s) - 2  # index of the last segment
    lo = min(max(int(np.searchsorted(s, s_from, side="right")) - 1, 0), last)
    hi = min(max(int(np.searchsorted(s, s_to, side="right")), lo + 1), last + 1)
    x0, y0 = x[lo:hi], y[lo:hi]
    dx, dy = x[lo + 1:hi + 1] - x0, y[lo + 1:hi + 1] - y0
    len2 = dx * dx + dy * dy
    rx, ry = e - x0, n - y0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(len2 > 0.0, (rx * dx + ry * dy) / len2, 0.0)
    t = np.clip(t, 0.0, 1.0)  # clamped: the ends of the path are points, not lines
    d = np.hypot(rx - t * dx, ry - t * dy)
    k = int(np.argmin(d))
    i, f = lo + k, float(t[k])
    h0 = float(heading[i])
    path_heading = h0 + f * float(_wrap(float(heading[i + 1]) - h0))
    return EngagePoint(s=float(s[i] + f * (s[i + 1] - s[i])), distance_m=float(d[k]),
                       heading_error_rad=float(_wrap(pose_heading - path_heading)))


def engage_problems(point: EngagePoint, std_heading_rad: float,
                    limits: SafetyConfig) -> tuple[str, ...]:
    """Why the machine may not engage at ``point`` (empty tuple: it may)."""
    out: list[str] = []
    if not point.distance_m <= limits.engage_max_distance_m:  # NaN counts as too far
        out.append(f"{point.distance_m:.2f} m from the path at s = {point.s:.2f} m "
                   f"(limit {limits.engage_max_distance_m:g} m)")
    err = math.degrees(abs(point.heading_error_rad))
    if not err <= limits.engage_max_heading_deg:
        out.append(f"heading {err:.1f} deg off the path (limit {limits.engage_max_heading_deg:g} "
                   "deg)")
    return (*out, *_heading_known(std_heading_rad, limits))


def pivot_problems(distance_m: float, s: float, remaining_rad: float, std_heading_rad: float,
                   limits: SafetyConfig) -> tuple[str, ...]:
    """Why the machine may not go on with a pivot it stopped in (a pause in the middle of a
    turn on the spot): it must stand at the pivot point (within ``engage_max_distance_m``:
    it turns on the spot, never drives back to it) with a known heading.  No heading
    against the path: the pivot goes on from the heading the machine has, by the
    ``remaining_rad`` it has still to turn."""
    out: list[str] = []
    if not distance_m <= limits.engage_max_distance_m:
        out.append(f"{distance_m:.2f} m from the pivot point at s = {s:.2f} m (limit "
                   f"{limits.engage_max_distance_m:g} m; {math.degrees(remaining_rad):.0f} deg "
                   "still to turn there)")
    return (*out, *_heading_known(std_heading_rad, limits))


def _heading_known(std_heading_rad: float, limits: SafetyConfig) -> tuple[str, ...]:
    std = math.degrees(std_heading_rad)
    if std <= limits.engage_max_heading_std_deg:
        return ()
    what = "unknown" if math.isinf(std) else f"too uncertain ({std:.1f} deg 1-sigma)"
    return (f"heading {what} (limit {limits.engage_max_heading_std_deg:g} deg)",)
