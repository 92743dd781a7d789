"""``mowerctl plan --coverage --map FIELD``: a coverage mission for a field (docs/planning.md).

Prints a summary (``--json``: one object: runtime, the planned coverage report, warnings,
the planner's choices); ``-o MISSION`` writes the mission as a path file (version 2:
segments).  Exit 0 on success,
2 on bad input (an unreadable or inconsistent field, a bad option), 3 when no mission the
vehicle may drive exists (it says what is missing).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from daemon.atomicfile import atomic_write
from daemon.cli import finite_number as number
from daemon.config import VehicleConfig
from daemon.planning.coverage.mission import dump_mission
from daemon.planning.coverage.planner import (
    CoverageInputError,
    CoverageOptions,
    InfeasibleError,
    plan_coverage,
)
from daemon.planning.fields import DEFAULT_TREE_RADIUS_M, load_field
from daemon.planning.grid import MapError

ANGLE_WORDS = ("auto", "rows", "edge")


def angle(text: str) -> str:
    if text in ANGLE_WORDS:
        return text
    number(text)
    return text


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("coverage missions (--coverage)")
    g.add_argument("--coverage", action="store_true",
                   help="plan a coverage mission for the field (--map: a GeoJSON field)")
    g.add_argument("--width", type=number, metavar="M",
                   help="deck width (default: vehicle.deck_width_m)")
    g.add_argument("--overlap", type=number, default=CoverageOptions.overlap_m, metavar="M",
                   help=f"overlap of neighbouring passes (default {CoverageOptions.overlap_m})")
    g.add_argument("--headlands", type=int, metavar="N",
                   help="headland passes (default: as many as the turns need)")
    g.add_argument("--angle", type=angle, default="auto", metavar="auto|DEG|rows|edge",
                   help="lane direction: auto (searched against the estimated time), degrees "
                        "(ENU: 0 = east, 90 = north), rows (along the tree rows), edge (along "
                        "the boundary's longest edge); alleys between tree rows always run "
                        "along the rows")
    g.add_argument("--order", choices=("auto", "snake", "boustrophedon"), default="auto",
                   help="lane order within a cell (snake skips rows so that turns are U-turns)")
    g.add_argument("--turn", choices=("auto", "omega", "fishtail", "pivot"), default="auto",
                   help="the turn between lanes closer than twice the turning radius "
                        "(fishtail needs vehicle.reverse_turns, pivot vehicle.pivot_turns)")
    g.add_argument("--corners", choices=("auto", "pivot", "round"), default="auto",
                   help="headland rings at corners sharper than the turning radius: pivot "
                        "(drive into the corner, turn on the spot; needs vehicle.pivot_turns), "
                        "round (bend with the turning radius), auto (pivot where the vehicle "
                        "may; default)")
    g.add_argument("--headland", choices=("first", "last"), default="last",
                   help="mow the headland before or after the lanes (default last)")
    g.add_argument("--tree-radius", type=number, default=DEFAULT_TREE_RADIUS_M, metavar="M",
                   help="radius of a tree or row without properties.radius_m "
                        f"(default {DEFAULT_TREE_RADIUS_M})")


def _fail(code: int, message: str) -> int:
    print(f"mowerctl plan: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace, vehicle: VehicleConfig, pivot_rate_rps: float) -> int:
    """Plan the mission; pivots turn at ``pivot_rate_rps`` (the config's
    control.max_yaw_rate_rps, the most the upload check accepts)."""
    if not (math.isfinite(args.tree_radius) and args.tree_radius > 0):
        return _fail(2, f"--tree-radius {args.tree_radius:g}: must be > 0")
    try:
        fld = load_field(args.map, args.tree_radius)
    except MapError as exc:
        return _fail(2, str(exc))
    word = args.angle if args.angle in ANGLE_WORDS else "deg"
    options = CoverageOptions(
        width_m=vehicle.deck_width_m if args.width is None else args.width,
        overlap_m=args.overlap, headlands=args.headlands, angle=word,
        angle_deg=None if word != "deg" else float(args.angle), order=args.order,
        turn=args.turn, corners=args.corners, headland_first=args.headland == "first",
        margin_m=args.margin,
        speed_mps=min(args.speed, vehicle.max_speed_mps),
        transit_speed_mps=vehicle.max_speed_mps, yaw_rate_rps=pivot_rate_rps,
        start=args.start, end=args.goal)
    try:
        plan = plan_coverage(fld, vehicle, options)
    except CoverageInputError as exc:
        return _fail(2, str(exc))
    except InfeasibleError as exc:
        return _fail(3, f"no feasible mission: {exc}")
    r = plan.report
    hectares = fld.area_m2 / 10_000.0
    if args.json:
        out: dict[str, Any] = {"runtime_s": round(plan.runtime_s, 4),
                               "compile_s": round(plan.compile_s, 3),
                               "runtime_s_per_ha": round(plan.runtime_s / hectares, 4),
                               "cpu_s": round(plan.cpu_s, 4),
                               **r.as_json(), "warnings": list(plan.warnings),
                               "planner": plan.mission.planner}
        print(json.dumps(out))
    else:
        print(f"coverage: {r.coverage_pct:.2f} % of {r.mowable_m2:.0f} m² mowable "
              f"({r.coverage_raw_pct:.2f} % of the field's {r.field_m2:.0f} m²), overlap "
              f"{r.overlap_pct:.1f} %, missed {r.missed_m2:.1f} m²; {r.turns} turns "
              f"({r.turns_outside} outside), {r.transits} transits "
              f"({r.transits_through_obstacles} through obstacles); path {r.path_m:.0f} m, "
              f"not mowing {r.non_mowing_m:.0f} m; planned in {plan.runtime_s:.2f} s"
              + (f" (+ {plan.compile_s:.1f} s JIT compile)" if plan.compile_s > 0.05 else ""))
        for w in plan.warnings:
            print(f"warning: {w}", file=sys.stderr)
    if args.output:
        try:
            r_min = vehicle.min_turn_radius_m
            atomic_write(Path(args.output), dump_mission(
                plan.mission, 1.0 / r_min if r_min > 0 else math.inf))
        except OSError as exc:
            return _fail(2, f"{args.output}: cannot write: {exc.strerror or exc}")
    return 0
