"""Tracking metrics: one definition, used by the SIL, replay, the benchmarks and the tests.

Pure functions over sample arrays (DESIGN, "Metrics"):

* :func:`xte_stats`: RMS, max and p95 of the cross-track error;
* :func:`steady_mask` / :func:`steady_xte`: the same over the middle of the path's
  straight lines, leaving out the start (the machine is still speeding up and
  converging) and the final approach (it slows down to stop);
* :func:`recovery`: after a defined disturbance (an offset start, a turn entry, a
  lateral push), the time until |xte| stays inside a band for a dwell time, with the
  overshoot and the integrated absolute error;
* :func:`chattering` with :func:`saturated` / :func:`time_in`: the total variation of
  the yaw-rate command, and the time the command was not delivered (a run pinned at a
  limit has a smooth command and is not smooth);
* :func:`mean_speed`: the speed actually reached, reported beside accuracy so that no
  controller buys accuracy by going slowly.

None of them scores well for doing nothing: a run that stops before the window it is
measured over ends has no steady figure, no IAE and no recovery time (reported as not
recovered).

Coverage, what a deck sweeps against a field's mowable area:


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
  R = 2 m and w = 1.2 m (:func:`unreachable_corners`: the corners as geometry, unioned and
  clipped to the field); the *reachable coverage* is the coverage of the mowable area
  without the mowable part of those corners that was not mown;
- a stretch *leaves* the drivable space when the machine's footprint along it (a disc of
  ``reach`` around the centre) leaves the field or enters a keep-out buffer by more than
  1 cm², the field grown and the buffers shrunk by 1 cm (edges closer than that are the
  polygons' rounding, not a place the machine goes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

RECOVERY_BAND_M = 0.05  # |xte| band of the recovery time
RECOVERY_DWELL_S = 1.0  # ... which |xte| has to stay inside for this long
RECOVERY_WINDOW_S = 10.0  # overshoot and IAE are taken over this long after the disturbance
STEADY_SETTLE_S = 2.0  # steady window: this long at speed after the ramp from standstill
SATURATION_TOL_RPS = 0.01  # yaw rate sent this far from the law's output counts as saturated
_EPS_S = 1e-9
AREA_TOLERANCE_M2 = 1e-4  # a footprint may stick out of the field or into a buffer this much
EDGE_TOLERANCE_M = 0.01  # the field is grown and the buffers shrunk by this for the test


def xte_stats(xte: np.ndarray | list[float]) -> dict[str, Any]:
    """RMS, max and 95th percentile of |xte| (m, rounded to 10 µm) over non-empty samples."""
    a = np.abs(np.asarray(xte, dtype=float))
    return {"samples": len(a), "rms_m": round(float(np.sqrt(np.mean(a ** 2))), 5),
            "max_m": round(float(a.max()), 5),
            "p95_m": round(float(np.percentile(a, 95)), 5)}


def straight_sections(s: np.ndarray, kind: Sequence[str]) -> list[tuple[float, float]]:
    """Arc-length intervals [start, end] of the path's maximal runs of ``"line"`` points."""
    line = np.array([k == "line" for k in kind], dtype=bool)
    return [(float(s[i]), float(s[j])) for i, j in _runs(line) if j > i]


def _runs(mask: np.ndarray, start: int = 0) -> list[tuple[int, int]]:
    """(first, last) index of every maximal run of True in ``mask[start:]``."""
    m = np.concatenate(([False], np.asarray(mask[start:], dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(start + int(a), start + int(b) - 1) for a, b in zip(edges[::2], edges[1::2],
                                                                  strict=True)]


def steady_margins(speed_mps: float, accel_mps2: float,
                   approach_decel_mps2: float) -> tuple[float, float]:
    """(lead, tail) in metres left out of a straight for the steady window: the distance to
    reach ``speed_mps`` from standstill plus ``STEADY_SETTLE_S`` at speed, and the
    distance of the final approach's slow-down plus the same margin."""
    margin = STEADY_SETTLE_S * speed_mps
    return (speed_mps ** 2 / (2.0 * accel_mps2) + margin,
            speed_mps ** 2 / (2.0 * approach_decel_mps2) + margin)


def steady_mask(s: np.ndarray, sections: Sequence[tuple[float, float]], lead_m: float,
                tail_m: float) -> np.ndarray:
    """Samples (at arc length ``s`` of their match) in the middle of a straight section:
    at least ``lead_m`` after its start and ``tail_m`` before its end."""
    mask = np.zeros(len(s), dtype=bool)
    for a, b in sections:
        mask |= (s >= a + lead_m) & (s <= b - tail_m)
    return mask


def steady_xte(s: np.ndarray, xte: np.ndarray, sections: Sequence[tuple[float, float]],
               lead_m: float, tail_m: float) -> dict[str, Any] | None:
    """:func:`xte_stats` over :func:`steady_mask`; None when no section has a middle or the
    samples do not reach the end of the last middle (the run stopped early)."""
    ends = [b - tail_m for a, b in sections if b - tail_m > a + lead_m]
    if not ends or len(s) == 0 or float(np.max(s)) < max(ends):
        return None
    mask = steady_mask(s, sections, lead_m, tail_m)
    return xte_stats(xte[mask]) if mask.any() else None


@dataclass(frozen=True, slots=True)
class Recovery:
    """How the cross-track error came back after a disturbance at ``t0``."""

    recovered: bool
    time_s: float | None  # t0 to the start of the dwell inside the band; None: not recovered
    peak_m: float  # largest |xte| in the window
    overshoot_m: float  # largest excursion to the other side of the path after that peak
    iae_m_s: float | None  # integral of |xte| dt over the window; None: the samples end before

    def as_dict(self) -> dict[str, Any]:
        return {"recovered": self.recovered,
                "time_s": None if self.time_s is None else round(self.time_s, 3),
                "peak_m": round(self.peak_m, 5), "overshoot_m": round(self.overshoot_m, 5),
                "iae_m_s": None if self.iae_m_s is None else round(self.iae_m_s, 5)}


def recovery(t: np.ndarray, xte: np.ndarray, t0: float, *, band_m: float = RECOVERY_BAND_M,
             dwell_s: float = RECOVERY_DWELL_S,
             window_s: float = RECOVERY_WINDOW_S) -> Recovery:
    """Recovery after a disturbance at ``t0`` (samples ``t`` increasing, e.g. while following).

    The recovery time runs from ``t0`` to the first sample from which |xte| < ``band_m``
    holds for ``dwell_s``, searched from the first sample in [t0, t0 + ``window_s``]
    outside the band (a disturbance that does not take |xte| out of the band within the
    window recovers at 0 s).  The
    dwell must lie inside the samples: a run that ends (stops, faults, finishes) before
    it has not recovered.  ``peak_m``, ``overshoot_m`` and ``iae_m_s`` are taken over
    [t0, t0 + ``window_s``]; the overshoot is the largest xte of the opposite sign to the
    peak's, after the peak.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(xte, dtype=float)
    after = t >= t0 - _EPS_S
    window = after & (t <= t0 + window_s + _EPS_S)
    if not window.any():
        return Recovery(False, None, 0.0, 0.0, None)
    tw, xw = t[window], x[window]
    p = int(np.argmax(np.abs(xw)))
    sign = 1.0 if xw[p] >= 0.0 else -1.0
    overshoot = max(0.0, float(np.max(-sign * xw[p:])))
    iae = None
    if t[-1] >= t0 + window_s - _EPS_S:
        iae = float(np.sum(0.5 * (np.abs(xw[1:]) + np.abs(xw[:-1])) * np.diff(tw)))
    return Recovery(*_recovered_at(t, x, t0, band_m, dwell_s, window_s), float(np.abs(xw[p])),
                    overshoot, iae)


def _recovered_at(t: np.ndarray, x: np.ndarray, t0: float, band_m: float, dwell_s: float,
                  window_s: float) -> tuple[bool, float | None]:
    idx = np.flatnonzero(t >= t0 - _EPS_S)
    inside = np.abs(x) < band_m
    out = idx[~inside[idx] & (t[idx] <= t0 + window_s + _EPS_S)]
    for i, j in _runs(inside, int(out[0]) if len(out) else int(idx[0])):
        if t[j] - t[i] >= dwell_s - _EPS_S:
            return True, max(float(t[i]) - t0, 0.0)
    return False, None


def chattering(t: np.ndarray, omega: np.ndarray) -> float:
    """Total variation of the commanded yaw rate per second (rad/s per s, rounded to 1e-5)
    over the samples' time span; non-finite commands are left out; 0.0 without a span."""
    omega = omega[np.isfinite(omega)]
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if span > 0 and len(omega) > 1:
        return round(float(np.sum(np.abs(np.diff(omega)))) / span, 5)
    return 0.0


def saturated(omega_cmd: np.ndarray, omega_sent: np.ndarray, omega_max: float,
              tol_rps: float = SATURATION_TOL_RPS) -> np.ndarray:
    """Samples where the yaw rate was not delivered as the law asked: its output at the
    yaw-rate limit, or the yaw rate of the track speeds sent (after the mixer's track-speed
    limit and the ramp) more than ``tol_rps`` from it.  A missing command is not saturated."""
    cmd = np.asarray(omega_cmd, dtype=float)
    sent = np.asarray(omega_sent, dtype=float)
    ok = np.isfinite(cmd) & np.isfinite(sent)
    with np.errstate(invalid="ignore"):
        hit = (np.abs(cmd) >= omega_max * (1.0 - 1e-9)) | (np.abs(sent - cmd) > tol_rps)
    return ok & hit


def time_in(t: np.ndarray, mask: np.ndarray) -> float:
    """Seconds spent where ``mask`` holds (each sample counts until the next one)."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return 0.0
    return float(np.sum(np.diff(t)[np.asarray(mask, dtype=bool)[:-1]]))


def mean_speed(speed: np.ndarray) -> float | None:
    """Mean of the speed samples (uniformly sampled: the time average); None without any."""
    v = np.asarray(speed, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.mean(v)) if len(v) else None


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


def unreachable_corners(boundary: shapely.Polygon, radius_m: float, width_m: float
                        ) -> BaseGeometry:
    """The ground in the convex corners of ``boundary``'s exterior that a deck ``width_m``
    wide on a machine that turns no tighter than ``radius_m``, forward only, cannot reach:
    at each corner the kite between the vertex, the two points where the arc of radius
    R + w/2 touches the edges and the arc's centre, without the arc's disc; all corners
    unioned and clipped to the field (a corner's region may run past a short edge, two may
    overlap).  Empty with ``radius_m`` 0: a machine that turns on the spot reaches every
    corner."""
    if radius_m <= 0:
        return shapely.Polygon()
    c = np.asarray(shapely.geometry.polygon.orient(shapely.Polygon(boundary.exterior))
                   .exterior.coords)[:-1]
    a, b = c - np.roll(c, 1, axis=0), np.roll(c, -1, axis=0) - c  # into, out of each vertex
    turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(axis=1))
    rho = radius_m + 0.5 * width_m
    kites = []
    for i in np.flatnonzero(turn > 1e-9):  # convex (left-turning) corners
        half = 0.5 * (math.pi - float(turn[i]))  # half the interior angle
        e_in = a[i] / float(np.hypot(*a[i]))
        e_out = b[i] / float(np.hypot(*b[i]))
        bisector = (e_out - e_in) / float(np.hypot(*(e_out - e_in)))
        tangent = rho / math.tan(half)
        centre = c[i] + bisector * rho / math.sin(half)
        kite = shapely.Polygon([c[i], c[i] + e_out * tangent, centre, c[i] - e_in * tangent])
        kites.append(kite.difference(shapely.Point(*centre).buffer(rho, quad_segs=64)))
    return shapely.union_all(kites).intersection(boundary) if kites else shapely.Polygon()


@dataclass(frozen=True)
class Coverage:
    mown_m2: float  # swept, within the field
    coverage_pct: float  # of the mowable area
    coverage_raw_pct: float  # of the field area
    overlap_pct: float  # of the mown area
    missed_m2: float  # mowable, not swept
    corners_m2: float  # mowable, in the unreachable corners and not swept: left out of
    coverage_reachable_pct: float  # ... the mowable area for this figure


def coverage(sweeps: list[BaseGeometry], field: BaseGeometry, mowable: BaseGeometry,
             corners: BaseGeometry | None = None) -> Coverage:
    """Coverage, raw coverage, overlap and missed area of the deck ``sweeps``; with the
    ``corners`` out of the machine's reach (:func:`unreachable_corners`), the coverage of
    the mowable area without the part of them that is mowable and was not mown (ground
    mown there was reachable after all; ground outside the mowable area is not in it
    anyway), so that leaving ground out can never raise the figure above what was mown."""
    mown = shapely.union_all(sweeps).intersection(field) if sweeps else shapely.Polygon()
    total = sum(g.intersection(field).area for g in sweeps)
    covered = mown.intersection(mowable).area
    excluded = 0.0 if corners is None or corners.is_empty else \
        corners.intersection(mowable).difference(mown).area
    reachable = mowable.area - excluded
    return Coverage(mown.area,
                    100.0 * covered / mowable.area if mowable.area > 0 else 0.0,
                    100.0 * mown.area / field.area,
                    100.0 * (total - mown.area) / mown.area if mown.area > 0 else 0.0,
                    mowable.area - covered, excluded,
                    100.0 * covered / reachable if reachable > 0 else 0.0)


def missed_patches(sweeps: list[BaseGeometry], mowable: BaseGeometry, top: int = 5
                   ) -> list[dict[str, float]]:
    """The ``top`` largest patches of ``mowable`` no sweep reaches: centroid and area (m²)."""
    missed = mowable.difference(shapely.union_all(sweeps)) if sweeps else mowable
    parts = sorted(getattr(missed, "geoms", [missed]), key=lambda g: g.area, reverse=True)
    return [{"x": round(p.centroid.x, 2), "y": round(p.centroid.y, 2),
             "area_m2": round(p.area, 3)} for p in parts[:top]
            if p.area > 0 and not math.isnan(p.centroid.x)]
