"""Driven coverage: the deck's sweeps of a driven track against the mission's field, by
the definition the planned coverage uses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely

from daemon.config import VehicleConfig
from daemon.paths.codec import load_path
from daemon.paths.model import ReferencePath
from daemon.planning.coverage.driven import deck_sweeps, driven_coverage, mission_field
from daemon.planning.coverage.mission import dump_mission
from daemon.planning.coverage.planner import CoverageOptions, plan_coverage
from daemon.planning.fields import load_field
from daemon.planning.grid import MapError
from daemon.telemetry.records import TrackSample
from daemon.telemetry.report import write_report
from daemon.telemetry.store import TelemetryStore

VEHICLE = VehicleConfig()
RECT = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {},
        "geometry": {"type": "Polygon", "coordinates": [[
            [5.0, 52.0], [5.0006, 52.0], [5.0006, 52.0003], [5.0, 52.0003], [5.0, 52.0]]]}}]}


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    field = tmp_path_factory.mktemp("field") / "rect.geojson"
    field.write_text(json.dumps(RECT))
    plan = plan_coverage(load_field(field), VEHICLE,
                         CoverageOptions(width_m=VEHICLE.deck_width_m))
    path = load_path(dump_mission(plan.mission, 1 / VEHICLE.min_turn_radius_m),
                     max_curvature=1 / VEHICLE.min_turn_radius_m,
                     max_speed=VEHICLE.max_speed_mps)
    return plan, path, field


def deck_of(path: ReferencePath) -> np.ndarray:
    on = np.zeros(len(path), dtype=bool)
    for g in path.segments:
        if g.deck:
            on[g.start:g.end + 1] = True
    return on


def test_driving_the_mission_exactly_covers_what_was_planned(mission: tuple) -> None:
    plan, path, _ = mission
    model = mission_field(path.planner)
    assert model is not None and model.mowable.area == pytest.approx(plan.report.mowable_m2)
    cov = driven_coverage(path.x, path.y, deck_of(path), model, VEHICLE.deck_width_m)
    assert cov.coverage_pct == pytest.approx(plan.report.coverage_pct, abs=0.3)
    assert cov.missed_m2 == pytest.approx(plan.report.missed_m2, abs=0.01 * cov.mowable_m2)
    assert cov.deck_on_m == pytest.approx(plan.report.mowing_m, rel=0.01)


def test_a_lane_mown_with_the_deck_off_is_missed_where_it_is(mission: tuple) -> None:
    _, path, _ = mission
    model = mission_field(path.planner)
    assert model is not None
    on = deck_of(path)
    lane = next(g for g in path.segments
                if g.kind == "mow" and path.s[g.end] - path.s[g.start] > 15)
    full = driven_coverage(path.x, path.y, on, model, VEHICLE.deck_width_m)
    on[lane.start + 1:lane.end] = False
    cov = driven_coverage(path.x, path.y, on, model, VEHICLE.deck_width_m)
    length = path.s[lane.end] - path.s[lane.start]
    assert full.missed_m2 + 0.5 * length * 0.5 < cov.missed_m2  # most of a lane's strip
    biggest = cov.missed_patches[0]
    mid = (lane.start + lane.end) // 2
    assert abs(biggest["x"] - path.x[mid]) < 2 and abs(biggest["y"] - path.y[mid]) < 2


def test_a_loop_driven_twice_counts_as_overlap() -> None:
    t = np.linspace(0, 2 * np.pi, 400)
    x, y = 5 * np.cos(t), 5 * np.sin(t)
    once, _ = deck_sweeps(x, y, np.ones(400, dtype=bool), 1.0)
    twice, d = deck_sweeps(np.tile(x, 2), np.tile(y, 2), np.ones(800, dtype=bool), 1.0)
    assert sum(g.area for g in twice) == pytest.approx(2 * sum(g.area for g in once), rel=0.02)
    assert d == pytest.approx(4 * np.pi * 5, rel=0.01)


def test_a_mission_whose_field_changed_is_not_measured(mission: tuple, tmp_path: Path) -> None:
    _, path, field = mission
    moved = tmp_path / "rect.geojson"
    moved.write_text(field.read_text().replace("5.0006", "5.0007"))
    planner = {**path.planner, "field": {**path.planner["field"], "source": str(moved)}}
    with pytest.raises(MapError, match="not the field the mission was planned on"):
        mission_field(planner)
    assert mission_field({"name": "iastar"}) is None


def test_the_run_report_measures_a_mission_from_the_estimate(mission: tuple,
                                                             tmp_path: Path) -> None:
    """``mowerctl report`` on a run of a coverage mission: coverage.png and the driven
    coverage from the logged estimated pose and deck command in summary.json."""
    plan, path, _ = mission
    on = deck_of(path)
    with TelemetryStore.open(str(tmp_path / "t.sqlite")) as store:
        with store.transaction():
            store.insert_run(1, "p", "fsmc", 0.0, 1.7e9, (path.x, path.y), path.planner)
            store.insert_samples(
                TrackSample(float(i), float(path.x[i]), float(path.y[i]), 0.0, 0.5, 0.0, 0.0,
                            float(path.s[i]), 0.5, 0.5, 0.5, 0.5, 4, 1.0, bool(on[i])).row(1)
                for i in range(len(path)))
        summary = write_report(store, 1, tmp_path / "report")
    assert (tmp_path / "report" / "coverage.png").stat().st_size > 10_000
    assert summary["coverage"]["coverage_pct"] == pytest.approx(plan.report.coverage_pct,
                                                                abs=0.3)
    assert json.loads((tmp_path / "report" / "summary.json").read_text())["coverage"] \
        == summary["coverage"]


def test_a_wavering_lane_is_swept_without_gaps_at_the_cuts() -> None:
    """A lane driven with a few mm of weave: the pieces' flat ends at the 5 m cuts leave no
    wedge unswept (abutting ends across chords of different directions did: 0.2 % missed)."""
    x = np.linspace(0.0, 30.0, 1501)
    y = 0.005 * np.sin(7.0 * x)
    sweeps, _ = deck_sweeps(x, y, np.ones(len(x), dtype=bool), 1.2)
    strip = shapely.box(1.0, -0.55, 29.0, 0.55)
    assert strip.difference(shapely.union_all(sweeps)).area < 1e-6
