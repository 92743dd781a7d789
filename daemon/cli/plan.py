"""``mowerctl plan --map FILE --start X,Y --goal X,Y [--via X,Y ...]``: plan a path (A* / IA*).

With ``--coverage`` a coverage mission for a GeoJSON field instead (``daemon.cli.plan_coverage``).

Coordinates are cells (x = column, y = row from the top) for MovingAI ``.map``
files and local metres (east, north) otherwise; a GeoJSON field may suggest
start, goal and vias in its properties.  ``--json`` prints one object with
length_m, turning_points, runtime_s (planning, without JIT compilation),
compile_s (numba compiling in this command: the first run after an install, and
after a change to the planner's code; 0 once numba's cache is warm), expanded_nodes,
max_curvature (null = unbounded: a polyline with corners), min_clearance_m and
collision_free.
Exit 0 on success, 2 on bad input (unreadable map, start/goal/via outside or
blocked, bad arguments), 3 when no (drivable) path exists.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

from daemon.atomicfile import atomic_write
from daemon.cli import plan_coverage
from daemon.config import Config, ConfigError, load_config
from daemon.planning import (
    MapError,
    NoPathError,
    PlanInputError,
    PlanOptions,
    dump_path,
    load_map,
    plan,
)
from daemon.planning.planner import warm_up

DEFAULT_MARGIN_M = 0.3


def _xy(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y")
    return values[0], values[1]


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number >= 0")
    return value


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("plan", help="plan a path with A* or IA* and write a path file",
                              description=__doc__.split("\n\n", 1)[1])
    p.add_argument("--map", required=True, metavar="FILE",
                   help="MovingAI .map, .pgm/.png image (dark = blocked) or GeoJSON field")
    p.add_argument("--start", type=_xy, metavar="X,Y",
                   help="where the path begins: cells (column,row from the top) for .map "
                        "files, local metres (east,north) otherwise; negative values as "
                        "written (--start -5,5); default: the GeoJSON field's suggestion")
    p.add_argument("--goal", type=_xy, metavar="X,Y",
                   help="where the path ends (same units as --start)")
    p.add_argument("--via", type=_xy, action="append", default=None, metavar="X,Y",
                   help="a point to visit (repeatable); ACO orders them unless --no-aco")
    p.add_argument("--algorithm", choices=("astar", "iastar"), default="iastar",
                   help="iastar: the paper's improved A* with smoothing (default); astar: the "
                        "exact A* baseline (a grid path: no path file)")
    for part, what in (("weights", "variable-weight heuristic"), ("penalty", "line penalty"),
                       ("bezier", "Bezier smoothing"), ("aco", "ant colony via ordering")):
        p.add_argument(f"--no-{part}", dest=part, action="store_false",
                       help=f"IA* without the {what}")
    p.add_argument("--resolution", type=_positive, metavar="M",
                   help="cell size in metres (default: 1 for .map/images, the file's for GeoJSON)")
    p.add_argument("--threshold", type=int, default=128, metavar="0-255",
                   help="images: grey values below this are blocked (default 128)")
    p.add_argument("--config", metavar="TOML", help="take the vehicle from this config file")
    p.add_argument("--margin", type=_non_negative, default=DEFAULT_MARGIN_M, metavar="M",
                   help=f"clearance beyond the half width (default {DEFAULT_MARGIN_M})")
    p.add_argument("--inflation", type=_non_negative, metavar="M",
                   help="inflate obstacles by exactly this (default: half width + margin; "
                        "0 for .map files)")
    p.add_argument("--speed", type=_positive, default=0.5, metavar="M/S",
                   help="nominal path speed (default 0.5, capped at the vehicle limit)")
    p.add_argument("-o", "--output", metavar="PATHFILE", help="write the path file here")
    p.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    plan_coverage.add_arguments(p)
    p.set_defaults(func=run)


def _fail(code: int, message: str) -> int:
    print(f"mowerctl plan: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    cfg = Config()
    if args.config:
        try:
            cfg = load_config(args.config)
        except ConfigError as exc:
            return _fail(2, str(exc))
    vehicle = cfg.vehicle
    if args.coverage:
        return plan_coverage.run(args, vehicle, cfg.control.max_yaw_rate_rps)
    if not 0 <= args.threshold <= 255:
        return _fail(2, f"--threshold {args.threshold} is outside 0..255")
    if args.output and (args.algorithm == "astar" or not args.bezier):
        return _fail(2, "a path file needs the Bezier step (an unsmoothed grid path has "
                        "corners of unbounded curvature): use --algorithm iastar with bezier")
    try:
        field = load_map(args.map, args.resolution, args.threshold)
    except MapError as exc:
        return _fail(2, str(exc))
    grid = field.grid
    is_cells = Path(args.map).suffix.lower() == ".map"
    suggested = args.start is None and args.goal is None and args.via is None
    start, goal = args.start or field.start, args.goal or field.goal
    vias = field.vias if suggested else tuple(args.via or ())
    if start is None or goal is None:
        return _fail(2, f"--{'start' if start is None else 'goal'} is required for this map")
    if is_cells:
        for name, (x, y) in (("start", start), ("goal", goal), *(("via", v) for v in vias)):
            if x != int(x) or y != int(y):
                return _fail(2, f"{name} {x:g},{y:g}: .map coordinates are whole cells")
            if not grid.inside(int(y), int(x)):
                return _fail(2, f"{name} cell {x:g},{y:g} is outside the {grid.cols} x "
                                f"{grid.rows} map")
            if grid.blocked[int(y), int(x)]:
                return _fail(2, f"{name} cell {x:g},{y:g} is blocked")
        start, goal = (grid.cell_centre_m(y, x) for x, y in (start, goal))
        vias = tuple(grid.cell_centre_m(y, x) for x, y in vias)
    inflation = args.inflation
    if inflation is None:
        inflation = 0.0 if is_cells else vehicle.half_width_m + args.margin
    common = {"inflation_m": inflation, "min_turn_radius_m": vehicle.min_turn_radius_m,
              "nominal_speed_mps": min(args.speed, vehicle.max_speed_mps),
              "max_lateral_accel_mps2": vehicle.max_lateral_accel_mps2}
    if args.algorithm == "astar":
        options = PlanOptions.astar(**common)
    else:
        options = PlanOptions(weights=args.weights, penalty=args.penalty, bezier=args.bezier,
                              aco=args.aco, **common)
    warm_compile_s = warm_up()  # load (or compile) the search now: runtime_s is planning only
    try:
        result = plan(grid, start, goal, vias, options)
    except PlanInputError as exc:
        return _fail(2, str(exc))
    except NoPathError as exc:
        return _fail(3, str(exc))
    stats = dataclasses.replace(result.stats, compile_s=warm_compile_s + result.stats.compile_s)
    if args.json:
        print(json.dumps(stats.as_json()))
    else:
        print(f"{stats.algorithm}: {stats.length_m:.3f} m, {stats.turning_points} turning points, "
              f"{stats.expanded_nodes} nodes expanded, {stats.runtime_s * 1000:.1f} ms"
              + (f" (+ {stats.compile_s:.1f} s JIT compile)" if stats.compile_s else "") + ", "
              f"max curvature {stats.max_curvature:.3g} 1/m, "
              f"min clearance {stats.min_clearance_m:.2f} m, "
              f"{'collision-free' if stats.collision_free else 'COLLIDES'}"
              + ("" if stats.curvature_ok else ", sharper than the turning radius"))
    if args.output:
        if not (stats.collision_free and stats.curvature_ok):
            return _fail(3, "no drivable path: the smoothed curve "
                            + ("collides" if not stats.collision_free else
                               f"is sharper than the {vehicle.min_turn_radius_m} m turning "
                               "radius") + "; path file not written")
        try:
            atomic_write(Path(args.output), dump_path(result.path))
        except OSError as exc:
            return _fail(2, f"{args.output}: cannot write: {exc.strerror or exc}")
    return 0
