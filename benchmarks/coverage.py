"""Planned and driven coverage on the shipped fields: --angle auto vs 0 degrees vs the
longest edge.

    .venv/bin/python benchmarks/coverage.py [--field NAME ...] [--drive NAME ... | --no-drive]
                                            [--pivot-turns]

Per field a table: planned coverage of the mowable area (the field minus the keep-out
buffers, stated), of the same without what of the boundary's corners a forward-only
machine cannot reach was not mown (daemon.core.metrics.unreachable_corners) and of the raw
field area, overlap,
missed area, turns (and turns whose footprint leaves the field or enters a buffer: must be
0), transits (through obstacles: must be 0), path length, distance not mowing, estimated
time (and its ratio to the longest-edge row's: what the angle objective gains), and the
planning time per hectare, wall and the process's CPU time (the machine is shared: CPU time
is what load does not inflate), without the first, uncached run's numba compile or cache
load (its own line).
Driven (``--drive``, default demo-orchard; the auto plan only: a SIL run takes about a
quarter of the mission's time on this machine, more under load): the plan written as its
path file (version 2), loaded through the upload check, mown in the in-process SIL (F-SMC,
RTK noise 0.015 m, the plant's slip), and the ground the deck swept while on measured from
the plant's truth
(daemon.planning.coverage.driven): coverage of the mowable area, overlap, missed area, and
whether the run finished.
Under each table, the auto row's overlap by source (daemon.planning.coverage.report.
overlap_sources): ground two lanes, a lane and a headland pass, or two headland passes
both mow, and what the passes over leftover patches add.
The issue's targets: coverage >= 99.5 % of the mowable area, driven >= 98 %, overlap <= 8 %,
<= 2 s/ha.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from daemon.config import Config, VehicleConfig
from daemon.paths.codec import load_path
from daemon.planning.coverage.mission import dump_mission
from daemon.planning.coverage.planner import CoverageOptions, CoveragePlan, plan_coverage
from daemon.planning.coverage.report import overlap_sources
from daemon.planning.fields import Field, load_field
from daemon.planning.planner import warm_up
from daemon.service.logs import configure_logging
from hil import scenarios
from hil.plant.vehicle import PlantParams
from hil.sil import SilOptions, run_sil

SCENES = "daemon/scenes"
FIELDS = ("demo-orchard", "concave-pond", "orchard-block")
ANGLES = (("auto", "auto", None), ("0 deg", "deg", 0.0), ("longest edge", "edge", None))


def run(f: Field, vehicle: VehicleConfig, angle: str, deg: float | None) -> CoveragePlan:
    return plan_coverage(f, vehicle, CoverageOptions(width_m=vehicle.deck_width_m, angle=angle,
                                                     angle_deg=deg))


def drive(plan: CoveragePlan, cfg: Config) -> tuple[str, dict]:
    """The plan mown in the SIL: (how the run ended, the truth's driven coverage)."""
    v = cfg.vehicle
    r_min = 1.0 / v.min_turn_radius_m
    path = load_path(dump_mission(plan.mission, r_min), max_curvature=r_min,
                     max_speed=v.max_speed_mps, reverse=v.reverse_turns, pivot=v.pivot_turns,
                     max_yaw_rate=cfg.control.max_yaw_rate_rps)
    result = run_sil(cfg, scenarios.from_path("coverage", path), PlantParams.g33(),
                     SilOptions(seed=1))
    return result.stop_reason, result.metrics["coverage"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--field", action="append", choices=FIELDS)
    parser.add_argument("--drive", action="append", choices=FIELDS,
                        help="mow these fields' plans in the SIL (default demo-orchard)")
    parser.add_argument("--no-drive", action="store_true", help="planned coverage only")
    parser.add_argument("--pivot-turns", action="store_true",
                        help="a vehicle that may turn on the spot (vehicle.pivot_turns): "
                             "pivot turns, and corner reaches in the headland rings")
    args = parser.parse_args()
    configure_logging("warning")  # the SIL's state changes would interleave with the tables
    cfg = Config()  # the defaults: F-SMC
    if args.pivot_turns:
        cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle,
                                                                   pivot_turns=True))
    vehicle = cfg.vehicle
    first = time.perf_counter()
    compile_s = warm_up()
    first_s = time.perf_counter() - first
    print(f"first (uncached) run: IA* compile / cache load {first_s:.2f} s wall "
          f"({compile_s:.2f} s compiling) before any planning; the rows below exclude it")
    print(f"vehicle: deck {vehicle.deck_width_m} m, overlap {CoverageOptions.overlap_m} m, "
          f"turning radius {vehicle.min_turn_radius_m} m, half width {vehicle.half_width_m} m, "
          f"pivot turns {'yes' if vehicle.pivot_turns else 'no'}; "
          f"keep-out buffer {CoverageOptions.margin_m} m beyond every obstacle "
          "(trees: their radius + that)")
    header = (f"{'angle':13s} {'cov %':>7s} {'reach %':>7s} {'raw %':>7s} {'overl %':>7s} "
              f"{'missed':>7s} "
              f"{'turns':>5s} {'out':>3s} {'trans':>5s} {'thru':>4s} {'path m':>7s} "
              f"{'non-mow':>7s} {'time min':>8s} {'t/edge':>6s} {'s/ha':>6s} {'cpu s/ha':>8s} "
              f"{'warn':>4s} {'driven %':>8s} {'d-overl %':>9s} {'d-missed':>8s} "
              f"{'run':>8s}")
    for name in args.field or FIELDS:
        f = load_field(f"{SCENES}/{name}.geojson")
        ha = f.area_m2 / 10_000
        print(f"\n## {name}: {f.area_m2:.0f} m² ({ha:.2f} ha), {len(f.obstacles)} obstacles")
        print(header)
        plans = [(label, run(f, vehicle, angle, deg)) for label, angle, deg in ANGLES]
        reference = plans[-1][1].report.time_s  # lanes along the longest edge
        for label, p in plans:
            r = p.report
            print(f"{label:13s} {r.coverage_pct:7.2f} {r.coverage_reachable_pct:7.2f} "
                  f"{r.coverage_raw_pct:7.2f} "
                  f"{r.overlap_pct:7.2f} {r.missed_m2:7.1f} {r.turns:5d} {r.turns_outside:3d} "
                  f"{r.transits:5d} {r.transits_through_obstacles:4d} {r.path_m:7.0f} "
                  f"{r.non_mowing_m:7.0f} {r.time_s / 60:8.1f} {r.time_s / reference:6.3f} "
                  f"{p.runtime_s / ha:6.2f} {p.cpu_s / ha:8.2f} {len(p.warnings):4d}"
                  + _driven(p, cfg, label == "auto" and not args.no_drive
                            and name in (args.drive or ["demo-orchard"])))
        print(f"(mowable {r.mowable_m2:.0f} m² = field {r.field_m2:.0f} - buffers "
              f"{r.buffers_m2:.0f} - narrow gaps {r.gaps_m2:.1f}; of it "
              f"{plans[0][1].report.corners_m2:.1f} m² "
              "unmown in the boundary's corners out of a forward-only machine's reach "
              "(auto row): reach % is of the rest)")
        src = overlap_sources(plans[0][1].mission, plans[0][1].model)
        print(f"(overlap of the auto row by source, % of the mown area: lane-lane "
              f"{src['lane_lane']:.2f}, lane-headland {src['lane_headland']:.2f}, "
              f"headland-headland {src['headland_headland']:.2f}, patch passes "
              f"{src['patch']:.2f})")


def _driven(plan: CoveragePlan, cfg: Config, wanted: bool) -> str:
    if not wanted:
        return f" {'-':>8s} {'-':>9s} {'-':>8s} {'-':>8s}"
    ended, c = drive(plan, cfg)
    return (f" {c['coverage_pct']:8.2f} {c['overlap_pct']:9.2f} {c['missed_m2']:8.1f} "
            f"{ended:>8s}")


if __name__ == "__main__":
    main()
