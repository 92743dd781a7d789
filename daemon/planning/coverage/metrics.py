"""Planned coverage: what a mission's deck sweeps, against the field's mowable area.

One definition, used by the planner's summary, the benchmark and the tests:

- the deck sweeps, on every segment with the deck on, the path buffered by half the deck
  width with flat ends (the deck is a bar across the machine);
- coverage = swept ∩ mowable / mowable (and ∩ field / field area, the raw figure);
- overlap = (sum of the segments' swept areas - the area of their union) / the union: area
  mown more than once, as a share of the mown area;
- missed = mowable minus swept, m², with its largest patches;
- a turn (or transit) is *outside* when the machine's footprint (a disc of ``reach`` around
  the centre) leaves the field by more than 1 cm² or enters a keep-out buffer by more than
  1 cm² (the buffers shrunk by 1 cm against rounding); a transit through an obstacle is a
  transit whose footprint enters a buffer that way.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import shapely
from shapely.geometry.base import BaseGeometry

from daemon.planning.coverage.mission import Mission, Segment
from daemon.planning.coverage.region import FieldModel

AREA_TOLERANCE_M2 = 1e-4
EDGE_TOLERANCE_M = 0.01


@dataclass(frozen=True)
class CoverageReport:
    field_m2: float
    mowable_m2: float
    buffers_m2: float  # keep-out buffers inside the field
    gaps_m2: float  # narrower than the deck: not mowable
    mown_m2: float  # swept, within the field
    coverage_pct: float  # of the mowable area
    coverage_raw_pct: float  # of the field area
    overlap_pct: float
    missed_m2: float
    turns: int
    turns_outside: int
    transits: int
    transits_through_obstacles: int
    path_m: float
    mowing_m: float
    non_mowing_m: float
    time_s: float

    def as_json(self) -> dict[str, float | int]:
        return {k: (round(v, 4) if isinstance(v, float) else v)
                for k, v in asdict(self).items()}


def sweep(seg: Segment, width_m: float) -> BaseGeometry:
    r = seg.run
    line = shapely.LineString(list(zip(r.x, r.y, strict=True))).simplify(0.001)
    return line.buffer(0.5 * width_m, cap_style="flat", quad_segs=8)


def footprint(seg: Segment, reach_m: float) -> BaseGeometry:
    r = seg.run
    if seg.direction == "pivot" or r.length < 1e-9:
        return shapely.Point(float(r.x[0]), float(r.y[0])).buffer(reach_m, quad_segs=16)
    line = shapely.LineString(list(zip(r.x, r.y, strict=True))).simplify(0.001)
    return line.buffer(reach_m, quad_segs=16)


def _outside(geom: BaseGeometry, field: BaseGeometry, buffers: BaseGeometry) -> bool:
    out = geom.difference(field).area > AREA_TOLERANCE_M2
    return out or geom.intersection(buffers).area > AREA_TOLERANCE_M2


def evaluate(mission: Mission, model: FieldModel) -> CoverageReport:
    m = model.machine
    deck = [s for s in mission.segments if s.deck and s.direction != "pivot" and s.length > 0]
    sweeps = [sweep(s, m.width_m) for s in deck]
    field = model.boundary
    mown = shapely.union_all(sweeps).intersection(field) if sweeps else shapely.Polygon()
    total = sum(g.intersection(field).area for g in sweeps)
    mowable = model.mowable
    covered = mown.intersection(mowable).area
    field_area = field.area
    buffers = model.buffers.buffer(-EDGE_TOLERANCE_M) if not model.buffers.is_empty \
        else model.buffers
    groups: dict[tuple[str, int], list[Segment]] = {}
    for s in mission.segments:
        if s.kind in ("turn", "transit"):
            groups.setdefault((s.kind, s.unit), []).append(s)
    outside = {"turn": 0, "transit": 0}
    counts = {"turn": 0, "transit": 0}
    for (kind, _), segs in groups.items():
        counts[kind] += 1
        geom = shapely.union_all([footprint(s, m.reach_m) for s in segs])
        if kind == "turn":
            outside[kind] += _outside(geom, field, buffers)
        else:
            outside[kind] += geom.intersection(buffers).area > AREA_TOLERANCE_M2 or \
                geom.difference(field).area > AREA_TOLERANCE_M2
    path = sum(s.length for s in mission.segments)
    mowing = sum(s.length for s in deck)
    return CoverageReport(
        field_m2=field_area, mowable_m2=mowable.area, buffers_m2=model.buffers.area,
        gaps_m2=model.gaps.area, mown_m2=mown.area,
        coverage_pct=100.0 * covered / mowable.area if mowable.area > 0 else 0.0,
        coverage_raw_pct=100.0 * mown.area / field_area,
        overlap_pct=100.0 * (total - mown.area) / mown.area if mown.area > 0 else 0.0,
        missed_m2=mowable.area - covered, turns=counts["turn"], turns_outside=outside["turn"],
        transits=counts["transit"], transits_through_obstacles=outside["transit"],
        path_m=path, mowing_m=mowing, non_mowing_m=path - mowing, time_s=_time(mission))


def _time(mission: Mission) -> float:
    t = 0.0
    for s in mission.segments:
        if s.direction == "pivot":
            t += s.run.turned / s.yaw_rate_rps if s.yaw_rate_rps > 0 else 0.0
        elif s.speed_mps > 0:
            t += s.length / s.speed_mps
    return t


def missed_patches(mission: Mission, model: FieldModel, top: int = 5
                   ) -> list[dict[str, float]]:
    """The largest missed patches: centroid (local m) and area (m²)."""
    deck = [s for s in mission.segments if s.deck and s.direction != "pivot" and s.length > 0]
    mown = shapely.union_all([sweep(s, model.machine.width_m) for s in deck])
    missed = model.mowable.difference(mown)
    parts = sorted(getattr(missed, "geoms", [missed]), key=lambda g: g.area, reverse=True)
    return [{"x": round(p.centroid.x, 2), "y": round(p.centroid.y, 2),
             "area_m2": round(p.area, 3)} for p in parts[:top]
            if p.area > 0 and not math.isnan(p.centroid.x)]
