"""The planning pipeline: properties of IA* paths, ACO ordering, the demo orchard, the CLI."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from daemon.cli import main
from daemon.config import VehicleConfig
from daemon.planning import (
    NoPathError,
    OccupancyGrid,
    PlanInputError,
    PlanOptions,
    demo_orchard_file,
    dump_path,
    load_map,
    load_path,
    plan,
    plan_demo_orchard,
    planner,
)
from daemon.planning.aco import AcoParams, order_visits, route_length
from daemon.planning.maps import load_scen
from daemon.planning.planner import warm_up

SCENES = Path(__file__).resolve().parents[1] / "daemon" / "scenes"
RES = 0.5
SIZE = 60  # cells: a 30 m x 30 m field


def field_with_discs(discs: list[tuple[float, float, float]]) -> OccupancyGrid:
    c = (np.arange(SIZE) + 0.5) * RES
    x, y = np.meshgrid(c, c[::-1])
    blocked = np.zeros((SIZE, SIZE), dtype=bool)
    for cx, cy, r in discs:
        blocked |= np.hypot(x - cx, y - cy) < r
    return OccupancyGrid(blocked, RES)


coord = st.floats(1.0, 29.0)
discs = st.lists(st.tuples(st.floats(5, 25), st.floats(5, 25), st.floats(0.5, 2.5)),
                 max_size=4)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(discs=discs, start=st.tuples(coord, coord), goal=st.tuples(coord, coord),
       via=st.none() | st.tuples(coord, coord))
@example(discs=[(10.5, 16.0, 2.0)], start=(12.0, 12.0), goal=(6.5, 17.0), via=None)
def test_iastar_path_properties(discs: list, start: tuple, goal: tuple, via: tuple | None) -> None:
    grid = field_with_discs(discs)
    opt = PlanOptions(inflation_m=0.8, min_turn_radius_m=2.0, via_tolerance_m=1.0)
    vias = (via,) if via else ()
    try:
        result = plan(grid, start, goal, vias, opt)
    except PlanInputError:
        assume(False)
        return
    except NoPathError:
        return
    path, stats = result.path, result.stats
    inflated = grid.inflated(opt.inflation_m)
    rows = [inflated.cell_of_m(x, y) for x, y in zip(path.x, path.y, strict=True)]
    assert not any(inflated.blocked[r, c] for r, c in rows), "a path point in an obstacle"
    assert stats.collision_free
    # the path runs between the centres of the start and goal cells
    assert np.hypot(path.x[0] - start[0], path.y[0] - start[1]) <= RES * 0.7072
    assert np.hypot(path.x[-1] - goal[0], path.y[-1] - goal[1]) <= RES * 0.7072
    straight = np.hypot(path.x[-1] - path.x[0], path.y[-1] - path.y[0])
    assert stats.length_m >= straight - 1e-9
    assert stats.length_m == pytest.approx(path.s[-1])
    kmax = stats.max_curvature
    if np.isfinite(kmax):
        assert kmax == pytest.approx(float(np.abs(path.curvature).max()))
    # curvature_ok also holds each blend's analytic peak to the radius: the samples (every
    # step_m) may pass between a corner's peak, never the other way round
    if kmax > 1 / opt.min_turn_radius_m + 1e-9:
        assert not stats.curvature_ok
    for v in vias:
        gap = float(np.min(np.hypot(path.x - v[0], path.y - v[1])))
        assert gap <= opt.via_tolerance_m + RES
    assert np.all(np.diff(path.s) > 0)
    assert np.all(path.speed <= opt.nominal_speed_mps + 1e-12)
    bend = np.abs(path.curvature) > 1e-9
    assert np.all(path.speed[bend] ** 2 * np.abs(path.curvature[bend])
                  <= opt.max_lateral_accel_mps2 + 1e-9)


def test_open_field_turns_meet_the_turning_radius() -> None:
    grid = field_with_discs([(15, 15, 3.0)])
    result = plan(grid, (3.0, 3.0), (27.0, 27.0), ((27.0, 3.0),),
                  PlanOptions(inflation_m=0.8, min_turn_radius_m=2.0))
    assert result.stats.curvature_ok and result.stats.collision_free
    assert np.abs(result.path.curvature).max() <= 0.5 + 1e-9
    assert result.stats.turning_points >= 1


def test_curve_is_g2_continuous() -> None:
    """Heading and curvature jumps between samples shrink with the step: no discontinuity."""
    jumps = []
    for step in (0.04, 0.02):
        p = plan(field_with_discs([]), (3.0, 3.0), (27.0, 27.0), ((27.0, 3.0),),
                 PlanOptions(min_turn_radius_m=2.0, sample_step_m=step)).path
        assert p.curvature[0] == 0 and p.curvature[-1] == 0
        jumps.append((np.abs(np.diff(p.heading)).max(), np.abs(np.diff(p.curvature)).max()))
    (h1, k1), (h2, k2) = jumps
    assert h2 < 0.6 * h1 and k2 < 0.6 * k1


def test_astar_length_is_octile_and_exact_on_bundled_scene() -> None:
    grid = load_map(SCENES / "large-warehouse.map").grid
    (entry,) = load_scen(SCENES / "large-warehouse.scen")
    sx, sy = entry.start
    gx, gy = entry.goal
    result = plan(grid, grid.cell_centre_m(sy, sx), grid.cell_centre_m(gy, gx), (),
                  PlanOptions.astar())
    assert abs(result.stats.length_m - entry.optimal_length) < 1e-6
    assert result.path.s[-1] == pytest.approx(entry.optimal_length)


def test_aco_orders_reproducibly_and_not_worse_than_given() -> None:
    rng = np.random.default_rng(1)
    pts = rng.random((8, 2)) * 50
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    a = order_visits(dist, AcoParams(seed=4))
    b = order_visits(dist, AcoParams(seed=4))
    assert a == b and a[0] == 0 and a[-1] == 7 and sorted(a) == list(range(8))
    assert route_length(dist, a) <= route_length(dist, list(range(8))) + 1e-9


def test_aco_finds_the_mowing_order_of_the_demo_orchard() -> None:
    field = load_map(demo_orchard_file())
    vias = field.vias[::-1]  # hand the vias over in the wrong order
    result = plan(field.grid, field.start, field.goal, vias,
                  PlanOptions.for_vehicle(VehicleConfig(), 0.5))
    assert [vias[i] for i in result.stats.visit_order] == list(field.vias)


def test_demo_orchard_is_drivable_and_loads_back() -> None:
    vehicle = VehicleConfig()
    path = plan_demo_orchard(vehicle, 0.5)
    assert 50 <= path.length_m <= 150
    assert path.origin is not None
    q = load_path(dump_path(path), max_curvature=1 / vehicle.min_turn_radius_m,
                  max_speed=vehicle.max_speed_mps)
    assert np.array_equal(q.x, path.x)
    assert q.planner["map_sha256"] == load_map(demo_orchard_file()).grid.checksum


def test_start_goal_errors() -> None:
    grid = field_with_discs([(15, 15, 3.0)])
    with pytest.raises(PlanInputError, match=r"start .* outside"):
        plan(grid, (-1.0, 3.0), (5.0, 5.0))
    with pytest.raises(PlanInputError, match=r"goal .* lies in an obstacle"):
        plan(grid, (3.0, 3.0), (15.0, 15.0))
    with pytest.raises(PlanInputError, match=r"via 1 .* inflation"):
        plan(grid, (3.0, 3.0), (5.0, 5.0), ((11.6, 15.0),), PlanOptions(inflation_m=1.0))
    walled = field_with_discs([])
    blocked = walled.blocked.copy()
    blocked[:, 30] = True
    with pytest.raises(NoPathError, match="no path from start to goal"):
        plan(OccupancyGrid(blocked, RES), (3.0, 3.0), (27.0, 3.0))


MAZE = "type octile\nheight 3\nwidth 5\nmap\n..@..\n..@..\n..@..\n"


def test_cli_exit_codes_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = tmp_path / "m.map"
    m.write_text(MAZE)
    assert main(["plan", "--map", str(m), "--start", "0,0", "--goal", "4,2"]) == 3
    assert "no path" in capsys.readouterr().err
    assert main(["plan", "--map", str(m), "--start", "2,0", "--goal", "4,2"]) == 2
    assert "start cell 2,0 is blocked" in capsys.readouterr().err
    assert main(["plan", "--map", str(m), "--start", "0,0", "--goal", "9,2"]) == 2
    assert "goal cell 9,2 is outside the 5 x 3 map" in capsys.readouterr().err
    assert main(["plan", "--map", str(m), "--start", "0,0", "--goal", "1.5,2"]) == 2
    assert "whole cells" in capsys.readouterr().err
    geo = str(demo_orchard_file())
    assert main(["plan", "--map", geo, "--start", "8,20", "--goal", "20,20"]) == 2
    assert "start (8, 20) lies in an obstacle" in capsys.readouterr().err
    assert main(["plan", "--map", str(tmp_path / "none.map"), "--start", "0,0",
                 "--goal", "1,1"]) == 2
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["plan", "--map", str(m), "--start", "0;0", "--goal", "1,1"])
    assert exc.value.code == 2
    capsys.readouterr()
    assert main(["plan", "--map", str(m), "--start", "0,0", "--goal", "1,2",
                 "--algorithm", "astar", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"algorithm", "length_m", "turning_points", "runtime_s", "compile_s",
                        "expanded_nodes", "max_curvature", "min_clearance_m", "collision_free"}
    assert out["length_m"] == pytest.approx(1 + np.sqrt(2))
    assert out["algorithm"] == "astar" and out["max_curvature"] is None


def test_cli_writes_a_path_file_for_the_demo(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo.path.json"
    assert main(["plan", "--map", str(demo_orchard_file()), "-o", str(out), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    path = load_path(out.read_bytes(), max_curvature=0.5, max_speed=1.0)
    assert path.length_m == pytest.approx(stats["length_m"])
    assert main(["plan", "--map", str(demo_orchard_file()), "--no-bezier", "-o",
                 str(out)]) == 2


SQUARE_AROUND_ZERO = {
    "type": "FeatureCollection", "properties": {"frame": "local", "resolution_m": 0.5},
    "features": [{"type": "Feature", "properties": {"role": "boundary"}, "geometry": {
        "type": "Polygon", "coordinates": [[[-10, -10], [10, -10], [10, 10], [-10, 10],
                                            [-10, -10]]]}}]}


def test_cli_negative_coordinates_as_written(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """``--start -5,5`` is a value, not an unknown option (argparse's default); all of them."""
    field = tmp_path / "square.geojson"
    field.write_text(json.dumps(SQUARE_AROUND_ZERO))
    assert main(["plan", "--map", str(field), "--start", "-5,5", "--goal", "5,-5.5",
                 "--via", "-.5,-2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["collision_free"] and out["length_m"] > 10.0
    # still an error where it is one: outside the map, not "expected one argument"
    assert main(["plan", "--map", str(field), "--start", "-50,5", "--goal", "5,5"]) == 2
    assert "start (-50, 5) is outside the map" in capsys.readouterr().err


def test_runtime_leaves_out_jit_compilation(monkeypatch: pytest.MonkeyPatch) -> None:
    """What numba compiles during planning is reported as compile_s, not in runtime_s."""
    fresh = numba.njit(lambda x: x + 1)  # not cached: compiled on its first call
    searching = planner.grid_search

    def compiling_search(*args: Any, **kwargs: Any) -> Any:
        fresh(1)
        return searching(*args, **kwargs)

    grid = OccupancyGrid(np.zeros((10, 10), dtype=bool), 1.0)
    warm_up()
    plan(grid, (0.5, 0.5), (8.5, 8.5))  # anything else it compiles, compiled now
    monkeypatch.setattr(planner, "grid_search", compiling_search)
    t0 = time.perf_counter()
    first = plan(grid, (0.5, 0.5), (8.5, 8.5)).stats
    elapsed = time.perf_counter() - t0
    assert first.compile_s > 0.0
    assert first.runtime_s >= 0.0 and first.runtime_s + first.compile_s <= elapsed
    assert plan(grid, (0.5, 0.5), (8.5, 8.5)).stats.compile_s == 0.0  # compiled now
