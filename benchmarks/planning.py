"""Planner benchmark: a Table-1-style comparison (A*, IA*, ablations, a fair baseline) and speed.

Usage: .venv/bin/python benchmarks/planning.py [--repeat N] [--size 1024]

Part 1 runs every planner on the bundled scenes (daemon/scenes: small / large
warehouse and standard orchard, 1 m cells, no inflation, the default vehicle's
2 m turning radius) and on the demo orchard (0.25 m cells, vehicle inflation,
vias handed over in reverse order so ACO has something to do).  Part 2 times
the exact A* against pyastar2d (C++, prices diagonals like straight steps and
allows corner cutting: a speed yardstick, not the same problem) on a random
grid, then the full IA* pipeline.  Runtimes are medians over --repeat runs
after one warm-up run (numba functions are loaded from the on-disk cache or
compiled during warm-up, which is excluded); the speed searches run round by
round, interleaved, and report wall time and thread CPU time (the CPU time is
what the search itself costs on a shared, loaded machine), each with its ratio
to pyastar2d measured in the same rounds.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable, Sized
from pathlib import Path

import numpy as np
import pyastar2d

from daemon.config import VehicleConfig
from daemon.planning import OccupancyGrid, PlanOptions, PlanResult, demo_orchard_file, load_map
from daemon.planning import plan as run_plan
from daemon.planning.maps import load_scen
from daemon.planning.planner import warm_up
from daemon.planning.search import (
    EXACT,
    PLAIN_EXACT,
    SearchParams,
    SearchResult,
    grid_search,
    octile_length,
)

SCENES = Path(__file__).resolve().parents[1] / "daemon" / "scenes"
TABLE1 = (("1 small warehouse", "small-warehouse"), ("2 large warehouse", "large-warehouse"),
          ("3 standard orchard", "standard-orchard"))


def variants(common: dict) -> list[tuple[str, PlanOptions]]:
    return [
        ("A*", PlanOptions.astar(**common)),
        ("IA*", PlanOptions(**common)),
        ("IA* -weights", PlanOptions(weights=False, **common)),
        ("IA* -penalty", PlanOptions(penalty=False, **common)),
        ("IA* -bezier", PlanOptions(bezier=False, **common)),
        ("IA* -aco", PlanOptions(aco=False, **common)),
        ("IA* turning-pt keys", PlanOptions(line_of_sight=False, **common)),
        ("A*+LOS+Bezier", PlanOptions(name="astar+los+bezier", weights=False, penalty=False,
                                      **common)),
    ]


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    fn()  # warm-up, excluded
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def table(title: str, grid: OccupancyGrid, start: tuple, goal: tuple, vias: tuple,
          common: dict, repeat: int) -> None:
    print(f"\n## Scene {title}: {grid.cols} x {grid.rows} cells @ {grid.resolution_m} m, "
          f"{len(vias)} vias, inflation {common.get('inflation_m', 0):.3f} m, "
          f"R_min {common['min_turn_radius_m']} m")
    print(f"{'planner':<21}{'length m':>9}{'red. %':>8}{'runtime ms':>11}{'expanded':>9}"
          f"{'turns':>6}{'red. %':>8}{'max k 1/m':>10}{'k ok':>5}{'clear m':>8}{'free':>5}")
    base = None
    for name, opt in variants(common):
        if name == "IA* -aco" and len(vias) < 2:
            continue
        runtime, result = timed(functools.partial(run_plan, grid, start, goal, vias, opt), repeat)
        assert isinstance(result, PlanResult)
        st = result.stats
        if base is None:
            base = st
        red = 100 * (base.length_m - st.length_m) / base.length_m
        tred = 100 * (base.turning_points - st.turning_points) / max(base.turning_points, 1)
        kmax = "inf" if not np.isfinite(st.max_curvature) else f"{st.max_curvature:.3f}"
        print(f"{name:<21}{st.length_m:>9.2f}{red:>8.2f}{runtime * 1000:>11.2f}"
              f"{st.expanded_nodes:>9}{st.turning_points:>6}{tred:>8.1f}{kmax:>10}"
              f"{'yes' if st.curvature_ok else 'no':>5}{st.min_clearance_m:>8.2f}"
              f"{'yes' if st.collision_free else 'NO':>5}")


def interleaved(fns: dict[str, Callable[[], object]],
                repeat: int) -> dict[str, tuple[float, float, object]]:
    """Median wall and thread-CPU seconds and the last result of each function, run round by
    round (one call of each per round, after one warm-up round) so that every function sees
    the same load on a shared machine."""
    for fn in fns.values():
        fn()
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    out: dict[str, object] = {}
    for _ in range(repeat):
        for k, fn in fns.items():
            t, c = time.perf_counter(), time.thread_time()
            out[k] = fn()
            cpu[k].append(time.thread_time() - c)
            wall[k].append(time.perf_counter() - t)
    return {k: (statistics.median(wall[k]), statistics.median(cpu[k]), out[k]) for k in fns}


def speed(size: int, repeat: int) -> None:
    rng = np.random.default_rng(20240101)
    blocked = rng.random((size, size)) < 0.20
    blocked[:2, :2] = blocked[-2:, -2:] = False  # corners free (2 x 2) so both can leave
    start, goal = (0, 0), (size - 1, size - 1)
    weights = np.where(blocked, np.inf, 1.0).astype(np.float32)
    same = SearchParams(alpha=1.0, beta=0.0, diagonal_cost=1.0, corner_cutting=True)
    runs = interleaved({
        "pyastar2d (C++, diag = straight, cuts corners)":
            lambda: pyastar2d.astar_path(weights, start, goal, allow_diagonal=True),
        "mowerd exact A*, jump points (default)": lambda: grid_search(blocked, start, goal, EXACT),
        "mowerd exact A*, plain": lambda: grid_search(blocked, start, goal, PLAIN_EXACT),
        "mowerd A* on pyastar2d cost model": lambda: grid_search(blocked, start, goal, same),
    }, repeat)
    grid = OccupancyGrid(blocked, 1.0)
    c0, c1 = grid.cell_centre_m(*start), grid.cell_centre_m(*goal)
    ia = PlanOptions(min_turn_radius_m=2.0)
    t_call, result = timed(lambda: run_plan(grid, c0, c1, (), ia), repeat)
    (ref_wall, ref_cpu, ref), *ours = runs.values()
    exact, plain = ours[0][2], ours[1][2]
    assert ref is not None and isinstance(result, PlanResult)
    assert isinstance(exact, SearchResult) and isinstance(plain, SearchResult)
    assert exact.found and plain.found
    assert abs(octile_length(exact.cells) - octile_length(plain.cells)) < 1e-6
    print(f"\n## Speed: {size} x {size}, 20 % random obstacles (seed 20240101), corner to corner,"
          f" median of {repeat} interleaved rounds after warm-up")
    print(f"{'search':<44}{'time ms':>9}{'ratio':>7}{'cpu ms':>8}{'ratio':>7}{'expanded':>10}"
          f"{'path cells':>11}")
    for name, (wall, cpu, out) in runs.items():
        cells = out.cells if isinstance(out, SearchResult) else out
        assert isinstance(cells, Sized)  # pyastar2d: an array of cells
        expanded = out.expanded if isinstance(out, SearchResult) else "-"
        print(f"{name:<44}{wall * 1000:>9.1f}{wall / ref_wall:>7.2f}{cpu * 1000:>8.1f}"
              f"{cpu / ref_cpu:>7.2f}{expanded:>10}{len(cells):>11}")
    print(f"{'mowerd IA* pipeline (search+Bezier+checks)':<44}"
          f"{result.stats.runtime_s * 1000:>9.1f}{result.stats.runtime_s / ref_wall:>7.2f}"
          f"{'-':>8}{'-':>7}{result.stats.expanded_nodes:>10}{len(result.cells):>11}")
    print(f"(IA* plan() call incl. statistics such as clearance: {t_call * 1000:.1f} ms; "
          f"IA* length {result.stats.length_m:.1f} m vs exact A* "
          f"{octile_length(exact.cells):.1f} m, collision-free {result.stats.collision_free})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--size", type=int, default=1024)
    args = parser.parse_args()
    warm_up()
    vehicle = VehicleConfig()
    grid_common = {"min_turn_radius_m": vehicle.min_turn_radius_m}
    for title, name in TABLE1:
        grid = load_map(SCENES / f"{name}.map").grid
        (entry,) = load_scen(SCENES / f"{name}.scen")
        start = grid.cell_centre_m(entry.start[1], entry.start[0])
        goal = grid.cell_centre_m(entry.goal[1], entry.goal[0])
        table(title, grid, start, goal, (), grid_common, args.repeat)
    field = load_map(demo_orchard_file())
    if field.start is None or field.goal is None:
        raise SystemExit(f"{demo_orchard_file()}: the demo orchard names no start or goal")
    orchard = PlanOptions.for_vehicle(vehicle, 0.5)
    orchard_common = {"inflation_m": orchard.inflation_m,
                      "min_turn_radius_m": orchard.min_turn_radius_m}
    table("demo orchard (GeoJSON, vias reversed)", field.grid, field.start, field.goal,
          field.vias[::-1], orchard_common, args.repeat)
    speed(args.size, args.repeat)


if __name__ == "__main__":
    main()
