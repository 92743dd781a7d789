"""The planned-coverage report of a mission, by the one definition of coverage in
:mod:`daemon.core.metrics` (used by the planner's summary, the benchmark and the tests):
the deck sweeps of every segment with the deck on against the field's mowable area, and
the turns and transits whose footprint leaves the field or enters a keep-out buffer (a
transit that does is a transit through an obstacle).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass

import shapely
from shapely.geometry.base import BaseGeometry

from daemon.core import metrics
from daemon.planning.coverage.mission import Mission, Segment
from daemon.planning.coverage.region import FieldModel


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
    corners_m2: float  # mowable, unmown, in the corners out of a forward-only machine's reach
    coverage_reachable_pct: float  # of the mowable area without those m²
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


def deck_segments(mission: Mission) -> list[Segment]:
    return [s for s in mission.segments if s.deck and s.direction != "pivot" and s.length > 0]


def sweeps(mission: Mission, width_m: float) -> list[BaseGeometry]:
    return [metrics.deck_sweep(s.run.x, s.run.y, width_m) for s in deck_segments(mission)]


def evaluate(mission: Mission, model: FieldModel, forward_only: bool = True
             ) -> CoverageReport:
    """The report; ``forward_only``: the machine may neither turn on the spot nor reverse
    (then the boundary's corners are partly out of its reach)."""
    m = model.machine
    deck = deck_segments(mission)
    corners = metrics.unreachable_corners(model.boundary, m.radius_m if forward_only
                                          else 0.0, m.width_m)
    cov = metrics.coverage(sweeps(mission, m.width_m), model.boundary, model.mowable, corners)
    field, buffers = metrics.edges(model.boundary, model.buffers)
    groups: dict[tuple[str, int], list[Segment]] = {}
    for s in mission.segments:
        if s.kind in ("turn", "transit"):
            groups.setdefault((s.kind, s.unit), []).append(s)
    outside = {"turn": 0, "transit": 0}
    counts = {"turn": 0, "transit": 0}
    for (kind, _), segs in groups.items():
        counts[kind] += 1
        ground = shapely.union_all([metrics.footprint(s.run.x, s.run.y, m.reach_m)
                                    for s in segs])
        outside[kind] += metrics.leaves(ground, field, buffers)
    path = sum(s.length for s in mission.segments)
    mowing = sum(s.length for s in deck)
    return CoverageReport(
        field_m2=model.boundary.area, mowable_m2=model.mowable.area,
        buffers_m2=model.buffers.area, gaps_m2=model.gaps.area, mown_m2=cov.mown_m2,
        coverage_pct=cov.coverage_pct, coverage_raw_pct=cov.coverage_raw_pct,
        overlap_pct=cov.overlap_pct, missed_m2=cov.missed_m2, corners_m2=cov.corners_m2,
        coverage_reachable_pct=cov.coverage_reachable_pct, turns=counts["turn"],
        turns_outside=outside["turn"], transits=counts["transit"],
        transits_through_obstacles=outside["transit"], path_m=path, mowing_m=mowing,
        non_mowing_m=path - mowing, time_s=time_s(mission.segments))


def time_s(segments: Iterable[Segment]) -> float:
    """The segments' time, each at its speed limit, pivots at their yaw rate: a mission's
    (the report's ``time_s``, and the objective of the planner's ``auto`` angle)."""
    t = 0.0
    for s in segments:
        if s.direction == "pivot":
            t += s.run.turned / s.yaw_rate_rps if s.yaw_rate_rps > 0 else 0.0
        elif s.speed_mps > 0:
            t += s.length / s.speed_mps
    return t


def missed_patches(mission: Mission, model: FieldModel, top: int = 5
                   ) -> list[dict[str, float]]:
    """The largest missed patches: centroid (local m) and area (m²)."""
    return metrics.missed_patches(sweeps(mission, model.machine.width_m), model.mowable, top)


def overlap_sources(mission: Mission, model: FieldModel) -> dict[str, float]:
    """Where the overlap comes from, as shares (%) of the mown area: ground both lanes
    mow, or a lane and a headland pass, or two headland passes (each pair's common area,
    each within the field), and what the passes over leftover patches (shape ``patch``)
    add to the ground mown twice."""
    w, field = model.machine.width_m, model.boundary
    groups: dict[str, list[BaseGeometry]] = {"lane": [], "headland": [], "patch": []}
    for s in deck_segments(mission):
        group = "patch" if s.shape == "patch" else \
            "headland" if s.kind == "headland" else "lane"
        groups[group].append(metrics.deck_sweep(s.run.x, s.run.y, w).intersection(field))

    def twice(gs: list[BaseGeometry]) -> float:
        return sum(g.area for g in gs) - shapely.union_all(gs).area if gs else 0.0

    lanes, rings = groups["lane"], groups["headland"]
    mown = shapely.union_all(lanes + rings + groups["patch"]).area
    if mown <= 0:
        return {"lane_lane": 0.0, "lane_headland": 0.0, "headland_headland": 0.0,
                "patch": 0.0}
    common = shapely.union_all(lanes).intersection(shapely.union_all(rings)).area \
        if lanes and rings else 0.0
    return {k: 100.0 * v / mown for k, v in (
        ("lane_lane", twice(lanes)), ("lane_headland", common),
        ("headland_headland", twice(rings)),
        ("patch", twice(lanes + rings + groups["patch"]) - twice(lanes + rings)))}
