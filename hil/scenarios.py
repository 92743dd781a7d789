"""SIL scenarios: reference paths and start poses for ``mowerctl sim``.

Geometry is analytic (heading and curvature in closed form), sampled every
``step_m`` metres of arc length.  The ``uturn`` case is the paper's Table 2
path: east along y = -10 from x = 1 to 25, a half-ellipse through (32, 0),
west along y = 10 back to x = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.paths.model import ReferencePath

SCENARIOS = ("uturn", "straight", "offset", "circle", "laps", "orchard")


@dataclass(frozen=True)
class Scenario:
    name: str
    path: ReferencePath
    start_e: float
    start_n: float
    start_heading: float  # rad, ENU (0 = east, CCW positive)
    turn_start_s: float | None = None  # arc length where the turn begins (settling reference)


def _finish(name: str, x: np.ndarray, y: np.ndarray, heading: np.ndarray, curvature: np.ndarray,
            kind: list[str], speed_mps: float, lat_accel: float) -> ReferencePath:
    ds = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate(([0.0], np.cumsum(ds)))
    with np.errstate(divide="ignore"):
        v_curve = np.sqrt(lat_accel / np.maximum(np.abs(curvature), 1e-9))
    speed = np.minimum(speed_mps, v_curve)
    return ReferencePath(x=x, y=y, heading=heading, curvature=curvature, s=s, speed=speed,
                         kind=tuple(kind), planner={"name": f"scenario:{name}"},
                         path_id=f"scenario-{name}")


def _line(x0: float, y0: float, x1: float, y1: float, step: float) -> tuple[np.ndarray, ...]:
    length = math.hypot(x1 - x0, y1 - y0)
    n = max(2, math.ceil(length / step) + 1)
    t = np.linspace(0.0, 1.0, n)
    h = math.atan2(y1 - y0, x1 - x0)
    return x0 + t * (x1 - x0), y0 + t * (y1 - y0), np.full(n, h), np.zeros(n)


def _half_ellipse(cx: float, cy: float, a: float, b: float, step: float) -> tuple[np.ndarray, ...]:
    """x = cx + a sin t, y = cy - b cos t, t in [0, pi]: from (cx, cy-b) through (cx+a, cy)."""
    t_dense = np.linspace(0.0, math.pi, 4000)
    seg = np.hypot(a * np.cos(t_dense), b * np.sin(t_dense))
    arc = np.concatenate(([0.0], np.cumsum(0.5 * (seg[1:] + seg[:-1]) * np.diff(t_dense))))
    n = max(3, math.ceil(arc[-1] / step) + 1)
    t = np.interp(np.linspace(0.0, arc[-1], n), arc, t_dense)
    x = cx + a * np.sin(t)
    y = cy - b * np.cos(t)
    dx, dy = a * np.cos(t), b * np.sin(t)
    ddx, ddy = -a * np.sin(t), b * np.cos(t)
    heading = np.arctan2(dy, dx)
    curvature = (dx * ddy - dy * ddx) / np.power(dx * dx + dy * dy, 1.5)
    return x, y, heading, curvature


def uturn(speed_mps: float = 0.5, lat_accel: float = 0.3, step: float = 0.05) -> Scenario:
    x1, y1, h1, k1 = _line(1.0, -10.0, 25.0, -10.0, step)
    x2, y2, h2, k2 = _half_ellipse(25.0, 0.0, 7.0, 10.0, step)
    x3, y3, h3, k3 = _line(25.0, 10.0, 1.0, 10.0, step)
    x = np.concatenate((x1, x2[1:], x3[1:]))
    y = np.concatenate((y1, y2[1:], y3[1:]))
    heading = np.concatenate((h1, h2[1:], h3[1:]))
    curvature = np.concatenate((k1, k2[1:], k3[1:]))
    kind = ["line"] * len(x1) + ["turn"] * (len(x2) - 1) + ["line"] * (len(x3) - 1)
    path = _finish("uturn", x, y, heading, curvature, kind, speed_mps, lat_accel)
    return Scenario("uturn", path, 1.0, -10.0, 0.0, turn_start_s=float(path.s[len(x1) - 1]))


def straight(speed_mps: float = 0.5, lat_accel: float = 0.3, step: float = 0.05, *,
             offset_m: float = 0.0, heading_err_deg: float = 0.0,
             name: str = "straight") -> Scenario:
    x, y, h, k = _line(0.0, 0.0, 60.0, 0.0, step)
    path = _finish(name, x, y, h, k, ["line"] * len(x), speed_mps, lat_accel)
    return Scenario(name, path, 0.0, offset_m, math.radians(heading_err_deg), turn_start_s=0.0)


def offset(speed_mps: float = 0.5, lat_accel: float = 0.3, step: float = 0.05) -> Scenario:
    return straight(speed_mps, lat_accel, step, offset_m=0.3, heading_err_deg=10.0, name="offset")


def circle(speed_mps: float = 0.5, lat_accel: float = 0.3, step: float = 0.05,
           radius: float = 5.0, laps: int = 1, name: str = "circle") -> Scenario:
    """``laps`` times round a circle through the origin, counter-clockwise from heading east."""
    n = math.ceil(2 * math.pi * radius * laps / step) + 1
    t = np.linspace(0.0, 2 * math.pi * laps, n)
    x = radius * np.sin(t)
    y = radius * (1.0 - np.cos(t))
    heading = t.copy()
    curvature = np.full(n, 1.0 / radius)
    path = _finish(name, x, y, heading, curvature, ["curve"] * n, speed_mps, lat_accel)
    return Scenario(name, path, 0.0, 0.0, 0.0, turn_start_s=0.0)


def laps(speed_mps: float = 0.5, lat_accel: float = 0.3, step: float = 0.05) -> Scenario:
    """The long run: ten laps of the 5 m circle (314 m, ~10.5 simulated minutes at 0.5 m/s)."""
    return circle(speed_mps, lat_accel, step, laps=10, name="laps")


def from_path(name: str, path: ReferencePath) -> Scenario:
    """A scenario that starts on the first point of an arbitrary path (``--path`` / orchard)."""
    return Scenario(name, path, float(path.x[0]), float(path.y[0]), float(path.heading[0]),
                    turn_start_s=None)
