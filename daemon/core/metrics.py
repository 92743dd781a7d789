"""Tracking metrics: one definition, used by the SIL, replay, the benchmarks and the tests.

Pure functions over sample arrays (DESIGN, "Metrics"): statistics of the
cross-track error, the settling (recovery) time after a turn or a disturbance,
chattering, and coverage — what a deck sweeps against a field's mowable area:

- the deck sweeps, along every stretch driven with the deck on, the path buffered by half
  the deck width with flat ends (the deck is a bar across the machine);
- coverage = swept ∩ mowable / mowable (and swept ∩ field / field area: the raw figure);
- overlap = (sum of the stretches' swept areas - the area of their union) / the union: area
  mown more than once, as a share of the mown area (each within the field);
- missed = mowable minus swept, m², with its largest patches;
- the boundary's corners a forward-only machine cannot reach: at a convex corner of
  angle a, no path of turning radius R keeps its centre a half deck width from both edges
  closer to the corner than an arc of radius R, so the deck misses the corner outside an
  arc of radius R + w/2: (R + w/2)² (cot(a/2) - (pi - a)/2), 1.45 m² at a right angle with
  R = 2 m and w = 1.2 m (:func:`unreachable_corners_m2`);
- a stretch *leaves* the drivable space when the machine's footprint along it (a disc of
  ``reach`` around the centre) leaves the field or enters a keep-out buffer by more than
  1 cm², the field grown and the buffers shrunk by 1 cm (edges closer than that are the
  polygons' rounding, not a place the machine goes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

SETTLE_HEADING_RAD = math.radians(2.0)  # |heading error| band of the settling time
SETTLE_XTE_M = 0.05  # |xte| band of the settling time
AREA_TOLERANCE_M2 = 1e-4  # a footprint may stick out of the field or into a buffer this much
EDGE_TOLERANCE_M = 0.01  # the field is grown and the buffers shrunk by this for the test


def xte_stats(xte: np.ndarray | list[float]) -> dict[str, Any]:
    """RMS, max and 95th percentile of |xte| (m, rounded to 10 µm) over non-empty samples."""
    a = np.abs(np.asarray(xte, dtype=float))
    return {"samples": len(a), "rms_m": round(float(np.sqrt(np.mean(a ** 2))), 5),
            "max_m": round(float(a.max()), 5),
            "p95_m": round(float(np.percentile(a, 95)), 5)}


def settled_after(t: np.ndarray, xte: np.ndarray, heading_error: np.ndarray, t0: float, *,
                  heading_rad: float = SETTLE_HEADING_RAD,
                  xte_m: float = SETTLE_XTE_M) -> float | None:
    """Seconds from ``t0`` until |heading error| < ``heading_rad`` and |xte| < ``xte_m``
    hold for the rest of the samples: 0.0 when they hold from ``t0`` on, None when they
    do not hold at the last sample."""
    ok = (np.abs(heading_error) < heading_rad) & (np.abs(xte) < xte_m)
    bad = (t >= t0) & ~ok
    if not bad.any():
        return 0.0
    last_bad = int(np.nonzero(bad)[0][-1])
    if last_bad + 1 >= len(t):
        return None
    return float(t[last_bad + 1] - t0)


def chattering(t: np.ndarray, omega: np.ndarray) -> float:
    """Total variation of the commanded yaw rate per second (rad/s per s, rounded to 1e-5)
    over the samples' time span; non-finite commands are left out; 0.0 without a span."""
    omega = omega[np.isfinite(omega)]
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if span > 0 and len(omega) > 1:
        return round(float(np.sum(np.abs(np.diff(omega)))) / span, 5)
    return 0.0


# --------------------------------------------------------------------------- coverage


def _line(x: np.ndarray, y: np.ndarray) -> BaseGeometry:
    return shapely.LineString(np.column_stack((x, y))).simplify(0.001)


def deck_sweep(x: np.ndarray, y: np.ndarray, width_m: float) -> BaseGeometry:
    """What a deck ``width_m`` wide sweeps along the polyline (x, y): flat ends."""
    return _line(x, y).buffer(0.5 * width_m, cap_style="flat", quad_segs=8)


def footprint(x: np.ndarray, y: np.ndarray, reach_m: float) -> BaseGeometry:
    """The ground a disc of ``reach_m`` around the centre covers along the polyline (one
    position when the points do not move: a turn on the spot)."""
    if len(x) < 2 or float(np.hypot(np.diff(x), np.diff(y)).sum()) < 1e-9:
        return shapely.Point(float(x[0]), float(y[0])).buffer(reach_m, quad_segs=16)
    return _line(x, y).buffer(reach_m, quad_segs=16)


def edges(field: BaseGeometry, buffers: BaseGeometry) -> tuple[BaseGeometry, BaseGeometry]:
    """The field (grown) and keep-out buffers (shrunk) as :func:`leaves` tests them."""
    return (field.buffer(EDGE_TOLERANCE_M, join_style="mitre"),
            buffers if buffers.is_empty else buffers.buffer(-EDGE_TOLERANCE_M))


def leaves(ground: BaseGeometry, field: BaseGeometry, buffers: BaseGeometry) -> bool:
    """A footprint ``ground`` leaves the field or enters a keep-out buffer (both as
    :func:`edges` gives them)."""
    return bool(ground.difference(field).area > AREA_TOLERANCE_M2
                or ground.intersection(buffers).area > AREA_TOLERANCE_M2)


def unreachable_corners_m2(boundary: shapely.Polygon, radius_m: float, width_m: float
                           ) -> float:
    """The area in the convex corners of ``boundary``'s exterior that a deck ``width_m``
    wide on a machine that turns no tighter than ``radius_m``, forward only, cannot reach
    (0 with ``radius_m`` 0: a machine that turns on the spot reaches every corner)."""
    c = np.asarray(shapely.geometry.polygon.orient(shapely.Polygon(boundary.exterior))
                   .exterior.coords)[:-1]
    a, b = c - np.roll(c, 1, axis=0), np.roll(c, -1, axis=0) - c  # into, out of each vertex
    turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(axis=1))
    angle = math.pi - turn[turn > 0]  # interior angle of the convex (left-turning) corners
    rho = radius_m + 0.5 * width_m if radius_m > 0 else 0.0
    return float((rho ** 2 * (1.0 / np.tan(0.5 * angle) - 0.5 * (math.pi - angle))).sum())


@dataclass(frozen=True)
class Coverage:
    mown_m2: float  # swept, within the field
    coverage_pct: float  # of the mowable area
    coverage_raw_pct: float  # of the field area
    overlap_pct: float  # of the mown area
    missed_m2: float  # mowable, not swept


def coverage(sweeps: list[BaseGeometry], field: BaseGeometry, mowable: BaseGeometry
             ) -> Coverage:
    """Coverage, raw coverage, overlap and missed area of the deck ``sweeps``."""
    mown = shapely.union_all(sweeps).intersection(field) if sweeps else shapely.Polygon()
    total = sum(g.intersection(field).area for g in sweeps)
    covered = mown.intersection(mowable).area
    return Coverage(mown.area,
                    100.0 * covered / mowable.area if mowable.area > 0 else 0.0,
                    100.0 * mown.area / field.area,
                    100.0 * (total - mown.area) / mown.area if mown.area > 0 else 0.0,
                    mowable.area - covered)


def missed_patches(sweeps: list[BaseGeometry], mowable: BaseGeometry, top: int = 5
                   ) -> list[dict[str, float]]:
    """The ``top`` largest patches of ``mowable`` no sweep reaches: centroid and area (m²)."""
    missed = mowable.difference(shapely.union_all(sweeps)) if sweeps else mowable
    parts = sorted(getattr(missed, "geoms", [missed]), key=lambda g: g.area, reverse=True)
    return [{"x": round(p.centroid.x, 2), "y": round(p.centroid.y, 2),
             "area_m2": round(p.area, 3)} for p in parts[:top]
            if p.area > 0 and not math.isnan(p.centroid.x)]
