"""Coverage missions: how much of the mown area the planner mows twice."""

from __future__ import annotations

import json
from pathlib import Path

from daemon.config import VehicleConfig
from daemon.planning.coverage.planner import CoverageOptions, plan_coverage
from daemon.planning.coverage.report import overlap_sources
from daemon.planning.fields import load_field, parse_field

VEHICLE = VehicleConfig()
BLOCK = Path(__file__).resolve().parents[1] / "daemon" / "scenes" / "orchard-block.geojson"


def rectangle(w: float, h: float) -> str:
    ring = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]]
    return json.dumps({"type": "FeatureCollection", "properties": {
        "frame": "local", "origin": {"lat_deg": 52.0, "lon_deg": 5.0}}, "features": [
        {"type": "Feature", "properties": {"role": "boundary"},
         "geometry": {"type": "Polygon", "coordinates": [ring]}}]})


def test_passes_over_leftover_patches_are_worth_their_overlap() -> None:
    """On the orchard block the passes over what the lanes and rings leave (the crescents
    between rings at the corners, the boundary's corners) mowed 22 m² new ground and 59 m²
    again (1.1 % of the mown area): a pass is driven only where it mows at least a quarter
    of what it mows again (or 1 m²), and the coverage target still holds."""
    plan = plan_coverage(load_field(BLOCK), VEHICLE,
                         CoverageOptions(width_m=VEHICLE.deck_width_m))
    assert plan.report.coverage_pct >= 99.5
    assert any(s.shape == "patch" for s in plan.mission.segments)
    assert overlap_sources(plan.mission, plan.model)["patch"] <= 0.5


def test_a_rectangle_whose_sides_the_deck_does_not_divide() -> None:
    """36.7 x 27.1 m: the headland's corner crescents and the lanes' last fraction of a
    deck are mown twice, but not a deck-wide pass over the corners' last 0.8 m² each (8.6 %
    overlap): at most 7.5 %, and the reachable area still covered to the target."""
    plan = plan_coverage(parse_field(rectangle(36.7, 27.1), "rect.geojson"), VEHICLE,
                         CoverageOptions(width_m=VEHICLE.deck_width_m))
    assert plan.report.coverage_reachable_pct >= 99.5
    assert plan.report.overlap_pct <= 7.5


def test_corridors_too_narrow_for_the_rings_get_lanes_along_them() -> None:
    """On the demo orchard the block's rings and the shed's merge with the boundary's from
    ring 1 on, and the corridors beside the block (4.4 m between the rings that fit) are
    too narrow for the rest: lanes across them had no room to turn at either end and were
    left, to patch passes 0.9 m apart (6.35 % of the mown area, 14.4 % overlap in all).
    Lanes along the corridors mow them instead."""
    demo = BLOCK.with_name("demo-orchard.geojson")
    plan = plan_coverage(load_field(demo), VEHICLE,
                         CoverageOptions(width_m=VEHICLE.deck_width_m))
    assert overlap_sources(plan.mission, plan.model)["patch"] <= 3.0
    assert plan.report.overlap_pct <= 13.5
    assert plan.report.coverage_pct >= 98.6
    assert plan.report.turns_outside == 0 and plan.report.transits_through_obstacles == 0
