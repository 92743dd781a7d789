"""Controller comparison in the in-process SIL: six laws x scenarios x seeds, plus stop targets.

Every run is the daemon's real loop (:class:`daemon.core.loop.GuidanceCore`) against
the plant (``hil/``) with RTK noise (1.5 cm, 10 Hz, 50 ms latency) and, except
where the table says "ideal", track slip and lateral/yaw drift.  Metrics come from
the plant's ground truth (``hil.sil.tracking_metrics``) and are summarised over
seeds: mean, and the worst seed where a worst case matters.

Cases (vehicle as ``mowerctl sim``: G33 config; the U-turn uses the paper's
Table 2 machine, gauge 0.68 m, length 1.04 m):

* straight 60 m at 0.5 and 1.0 m/s, G33 plant (slip, drift);
* offset: straight, starting 0.3 m left and 10 deg off, G33 plant;
* circle r = 5 m, G33 plant;
* uturn (paper Table 2 path) at 0.5 m/s on the paper's ideal plant (no slip, like
  the MATLAB study, but with RTK noise), at 0.5 m/s with G33-like slip and drift,
  and at the abstract's 0.2 m/s with slip;
* uturn-entry: the U-turn path from its turn entry, starting 0.3 m left and 10 deg
  off (the disturbance the clean U-turn lacks), with slip.

Settling (``hil.sil.settling_time``): from the turn start (straight/offset/circle:
from the start of following) until |heading err| < 2 deg and |xte| < 5 cm hold for
the rest of the run; ``settle tight`` uses 1 deg / 2 cm.  Chattering = total
variation of the commanded yaw rate per second (rad/s^2).  ``est lat`` is the RMS
of the estimator's position error across the path (estimate minus truth), the
part of the estimation error that reaches xte.

Stop targets: gnss-dropout, feedback-loss and estop injected at t = 12 s on the
straight (G33), at 0.5 and 1.0 m/s; ``stopped_after_s`` is from the fault start to
true speed < 0.01 m/s, the limit is ``safety.stop_within_s``.

    .venv/bin/python benchmarks/controllers.py [--seeds 10] [--quick] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from daemon.cli.sim import DEFAULT_CONFIG, scenario_config
from daemon.config import Config, load_config
from daemon.core.control import CONTROLLERS
from daemon.core.metrics import SETTLE_XTE_M
from daemon.paths.model import ReferencePath
from drivers.values import MachineState
from hil import scenarios
from hil.plant.vehicle import PlantParams
from hil.scenarios import Scenario
from hil.sil import SilOptions, SilResult, parse_faults, run_sil, settling_time

RTK_SIGMA_M = 0.015
RTK_LATENCY_S = 0.05
RTK_RATE_HZ = 10.0
TIGHT_HEADING_RAD = math.radians(1.0)
TIGHT_XTE_M = 0.02
ENTRY_OFFSET_M = 0.3
ENTRY_HEADING_DEG = 10.0
FAULT_AT_S = 12.0
SAFETY_FAULTS = ("gnss-dropout", "feedback-loss", "estop")
XTE_TARGET_M = 0.025
PAPER_SETTLE_S = 1.92
FOLLOWING = float(MachineState.FOLLOWING)


@dataclass(frozen=True)
class Case:
    """One table: a scenario (or a section of it), a speed, a plant."""

    label: str
    scenario: str  # straight | offset | circle | uturn
    speed_mps: float
    plant: str  # g33 | paper | paper-slip
    length_m: float | None = None  # straight/offset: only the first length_m of the path
    turn_only: bool = False  # uturn: from TURN_LEAD_M before the turn to EXIT_LEG_M after it
    entry_offset: bool = False  # uturn: start at the turn entry, 0.3 m left and 10 deg off


TURN_LEAD_M = 2.0
EXIT_LEG_M = 5.0
CASES = (  # in the order they run: the targets first
    Case("straight 30 m, 0.5 m/s (G33, slip + drift)", "straight", 0.5, "g33", length_m=30.0),
    Case("straight 30 m, 1.0 m/s (G33, slip + drift)", "straight", 1.0, "g33", length_m=30.0),
    Case("uturn 0.5 m/s, ideal plant (paper Table 2), turn section", "uturn", 0.5, "paper",
         turn_only=True),
    Case("uturn-entry 0.3 m / 10 deg at the turn, 0.5 m/s, ideal plant", "uturn", 0.5, "paper",
         turn_only=True, entry_offset=True),
    Case("uturn-entry 0.3 m / 10 deg at the turn, 0.2 m/s (abstract), ideal plant", "uturn",
         0.2, "paper", turn_only=True, entry_offset=True),
    Case("uturn 0.5 m/s, slip + drift, turn section", "uturn", 0.5, "paper-slip",
         turn_only=True),
    Case("uturn 0.2 m/s (abstract), slip + drift, turn section", "uturn", 0.2, "paper-slip",
         turn_only=True),
    Case("uturn-entry 0.3 m / 10 deg at the turn, 0.5 m/s, slip + drift", "uturn", 0.5,
         "paper-slip", turn_only=True, entry_offset=True),
    Case("offset 0.3 m / 10 deg, 20 m, 0.5 m/s (G33, slip + drift)", "offset", 0.5, "g33",
         length_m=20.0),
    Case("circle r 5 m, 0.5 m/s (G33, slip + drift)", "circle", 0.5, "g33"),
)
QUICK_CASES = (CASES[0], CASES[3], CASES[5])


def plant_for(kind: str) -> PlantParams:
    """The paper's ideal machine, the G33, or the paper's machine with the G33's slip/drift."""
    if kind == "g33":
        return PlantParams.g33()
    paper = PlantParams.paper_sim()
    if kind == "paper":
        return paper
    g33 = PlantParams.g33()
    icr = paper.track_gauge_m / 2 * g33.y_icr_left_m / (g33.track_gauge_m / 2)
    return dataclasses.replace(
        paper, y_icr_left_m=icr, y_icr_right_m=-icr, x_icr_m=g33.x_icr_m,
        slip_left=g33.slip_left, slip_right=g33.slip_right, slip_turn_gain=g33.slip_turn_gain,
        lateral_disturbance_mps=g33.lateral_disturbance_mps,
        yaw_disturbance_rps=g33.yaw_disturbance_rps, lateral_walk_mps=g33.lateral_walk_mps,
        yaw_walk_rps=g33.yaw_walk_rps)


def section(full: Scenario, s0: float, s1: float, *, offset_m: float = 0.0,
            heading_deg: float = 0.0) -> Scenario:
    """``full`` between arc lengths s0 and s1; the start pose at s0, ``offset_m`` to the left
    and ``heading_deg`` off (the start pose of ``full`` when s0 is 0)."""
    p = full.path
    i0, i1 = int(np.searchsorted(p.s, s0)), int(np.searchsorted(p.s, s1)) + 1
    path = ReferencePath(
        x=p.x[i0:i1], y=p.y[i0:i1], heading=p.heading[i0:i1], curvature=p.curvature[i0:i1],
        s=p.s[i0:i1] - p.s[i0], speed=p.speed[i0:i1], kind=p.kind[i0:i1], planner=p.planner,
        path_id=f"{p.path_id}-{s0:g}-{s1:g}")
    if i0 == 0:
        e, n, h = full.start_e, full.start_n, full.start_heading
    else:
        e, n, h = float(p.x[i0]), float(p.y[i0]), float(p.heading[i0])
    turn = None if full.turn_start_s is None else max(full.turn_start_s - float(p.s[i0]), 0.0)
    return Scenario(full.name, path, e - offset_m * math.sin(h), n + offset_m * math.cos(h),
                    h + math.radians(heading_deg), turn_start_s=turn)


def build(case: Case, controller: str, base: Config) -> tuple[Config, Scenario]:
    cfg = scenario_config(base, case.scenario, controller, case.speed_mps)
    full = getattr(scenarios, case.scenario)(speed_mps=case.speed_mps,
                                             lat_accel=cfg.vehicle.max_lateral_accel_mps2)
    if case.length_m is not None:
        return cfg, section(full, 0.0, case.length_m)
    if not case.turn_only:
        return cfg, full
    assert full.turn_start_s is not None
    turn_end = float(full.path.s[[k != "line" for k in full.path.kind]][-1])
    if case.entry_offset:
        return cfg, section(full, full.turn_start_s, turn_end + EXIT_LEG_M,
                            offset_m=ENTRY_OFFSET_M, heading_deg=ENTRY_HEADING_DEG)
    return cfg, section(full, full.turn_start_s - TURN_LEAD_M, turn_end + EXIT_LEG_M)


def options(seed: int, faults: Sequence[str] = ()) -> SilOptions:
    return SilOptions(seed=seed, faults=parse_faults(faults), gnss_sigma_m=RTK_SIGMA_M,
                      gnss_latency_s=RTK_LATENCY_S, gnss_rate_hz=RTK_RATE_HZ)


def estimator_lateral_rms(result: SilResult) -> float | None:
    """RMS of (estimate - truth) across the path direction while following."""
    a = result.series
    following = a["state"] == FOLLOWING
    ok = following & np.isfinite(a["est_e"])
    if not ok.any():
        return None
    path_heading = a["heading"][ok] - a["heading_err"][ok]
    lateral = (-(a["est_e"][ok] - a["e"][ok]) * np.sin(path_heading)
               + (a["est_n"][ok] - a["n"][ok]) * np.cos(path_heading))
    return float(np.sqrt(np.mean(lateral ** 2)))


def with_overrides(cfg: Config, overrides: dict[str, dict[str, Any]]) -> Config:
    """``cfg`` with ``{"section": {"field": value}}`` replaced (tuning sweeps)."""
    for section, values in overrides.items():
        cfg = dataclasses.replace(
            cfg, **{section: dataclasses.replace(getattr(cfg, section), **values)})
    return cfg


def run_one(job: tuple[Case, str, int, dict[str, dict[str, Any]]]
            ) -> tuple[Case, str, int, dict[str, Any]]:
    """One SIL run; returns the summary plus the tight settling and the estimator error."""
    case, controller, seed, overrides = job
    base = with_overrides(load_config(DEFAULT_CONFIG), overrides)
    cfg, scenario = build(case, controller, base)
    result = run_sil(cfg, scenario, plant_for(case.plant), options(seed))
    summary = result.summary()
    a = result.series
    following = a["state"] == FOLLOWING
    summary["settling_tight_s"] = settling_time(a, scenario, following,
                                                heading_rad=TIGHT_HEADING_RAD,
                                                xte_m=TIGHT_XTE_M)
    summary["settling_xte_s"] = settling_time(a, scenario, following, heading_rad=math.inf,
                                              xte_m=SETTLE_XTE_M)
    summary["est_lateral_rms_m"] = estimator_lateral_rms(result)
    summary["seed"] = seed
    return case, controller, seed, summary


def run_fault(job: tuple[str, float, int]) -> tuple[str, float, int, dict[str, Any]]:
    kind, speed, seed = job
    base = load_config(DEFAULT_CONFIG)
    cfg = scenario_config(base, "straight", "fsmc", speed)
    scenario = scenarios.straight(speed_mps=speed, lat_accel=cfg.vehicle.max_lateral_accel_mps2)
    result = run_sil(cfg, scenario, PlantParams.g33(), options(seed, [f"{kind}@{FAULT_AT_S}"]))
    return kind, speed, seed, {"stopped_after_s": result.faults[0]["stopped_after_s"],
                               "stop_reason": result.stop_reason,
                               "limit_s": cfg.safety.stop_within_s}


def _init_worker() -> None:
    from daemon.service.logs import configure_logging
    configure_logging("warning")


def run_parallel(fn: Any, jobs: list[Any], workers: int) -> Iterable[Any]:
    if workers <= 1:
        _init_worker()
        yield from map(fn, jobs)
        return
    with multiprocessing.get_context("fork").Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(fn, jobs)


def _mean(xs: Sequence[float | None]) -> float | None:
    vals = [x for x in xs if x is not None]
    return float(np.mean(vals)) if len(vals) == len(xs) and vals else None


def _worst(xs: Sequence[float | None]) -> float | None:
    """Largest value; None (never settled / stopped) is worse than any number."""
    vals = [x for x in xs if x is not None]
    return float(max(vals)) if len(vals) == len(xs) and vals else None


def _fmt(x: float | None, digits: int = 2, scale: float = 1.0) -> str:
    return "never" if x is None else f"{x * scale:.{digits}f}"


def _settle(xs: Sequence[float | None]) -> str:
    """Mean over the seeds that settled, and how many did."""
    vals = [x for x in xs if x is not None]
    if not vals:
        return "never"
    mean = f"{np.mean(vals):.2f}"
    return mean if len(vals) == len(xs) else f"{mean} ({len(vals)}/{len(xs)})"


TRACK_HEADER = ("controller", "done", "settle s", "worst", "tight s", "xte<5cm s", "xte rms cm",
                "rms worst", "max cm", "p95 cm", "hdg rms deg", "chatter", "chat worst",
                "est lat cm")


def tracking_row(controller: str, runs: Sequence[dict[str, Any]]) -> tuple[str, ...]:
    col = {k: [r[k] for r in runs] for k in runs[0]}
    return (controller, f"{sum(col['completed'])}/{len(runs)}",
            _settle(col["settling_time_s"]), _fmt(_worst(col["settling_time_s"])),
            _settle(col["settling_tight_s"]), _settle(col["settling_xte_s"]),
            _fmt(_mean(col["xte_rms_m"]), 2, 100), _fmt(_worst(col["xte_rms_m"]), 2, 100),
            _fmt(_worst(col["xte_max_m"]), 1, 100), _fmt(_mean(col["xte_p95_m"]), 2, 100),
            _fmt(_mean(col["heading_rms_deg"])), _fmt(_mean(col["chattering"]), 3),
            _fmt(_worst(col["chattering"]), 3), _fmt(_mean(col["est_lateral_rms_m"]), 2, 100))


TABLE3_HEADER = ("controller", "samples", "total deg", "mean deg", "variance deg2",
                 "var worst")


def table3_row(controller: str, runs: Sequence[dict[str, Any]]) -> tuple[str, ...] | None:
    devs = [r["turn_deviation"] for r in runs]
    if any(d is None for d in devs):
        return None
    return (controller, f"{np.mean([d['samples'] for d in devs]):.0f}",
            f"{np.mean([d['total_deg'] for d in devs]):.3f}",
            f"{np.mean([d['mean_deg'] for d in devs]):.4f}",
            f"{np.mean([d['variance_deg2'] for d in devs]):.4f}",
            f"{max(d['variance_deg2'] for d in devs):.4f}")


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    for line in (header, None, *rows):
        if line is None:
            print("-" * (sum(widths) + 2 * (len(widths) - 1)))
            continue
        print("  ".join(c.rjust(w) if i else c.ljust(w)
                        for i, (c, w) in enumerate(zip(line, widths, strict=True))))


def print_tracking(cases: Sequence[Case], controllers: Sequence[str],
                   results: dict[tuple[str, str], list[dict[str, Any]]]) -> None:
    for case in cases:
        rows = [tracking_row(c, results[(case.label, c)]) for c in controllers]
        print_table(f"== {case.label}  [{len(results[(case.label, controllers[0])])} seeds]",
                    TRACK_HEADER, rows)
        t3 = [r for c in controllers if (r := table3_row(c, results[(case.label, c)]))]
        if t3:
            print_table("   paper Table 3 over the turn: deviation angle (heading error), "
                        "mean over seeds", TABLE3_HEADER, t3)


def print_targets(results: dict[tuple[str, str], list[dict[str, Any]]],
                  cases: Sequence[Case]) -> None:
    """The issue's closed-loop targets, met or not, from the runs above."""
    print("\n== targets")
    labels = {c.label for c in cases}

    def mean_of(label: str, ctrl: str, key: str) -> float | None:
        return _mean([r[key] for r in results[(label, ctrl)]])

    for case in cases:
        if case.scenario == "straight":
            rms = [r["xte_rms_m"] for r in results[(case.label, "fsmc")]]
            mean, worst = _mean(rms), _worst(rms)
            for what, value in (("mean", mean), ("worst seed", worst)):
                ok = value is not None and value <= XTE_TARGET_M
                print(f"{'met' if ok else 'NOT met':8s} {case.label}: F-SMC xte RMS {what} "
                      f"{_fmt(value, 2, 100)} cm <= {XTE_TARGET_M * 100:.1f} cm")
    for case in cases:
        if not case.scenario.startswith("uturn"):
            continue
        f = [r["settling_time_s"] for r in results[(case.label, "fsmc")]]
        worst = _worst(f)
        ok = worst is not None and worst <= PAPER_SETTLE_S
        print(f"{'met' if ok else 'NOT met':8s} {case.label}: F-SMC settling worst seed "
              f"{_fmt(worst)} s <= {PAPER_SETTLE_S} s")
        for other in ("pid", "fuzzy"):
            a, b = mean_of(case.label, "fsmc", "settling_time_s"), \
                mean_of(case.label, other, "settling_time_s")
            ok = a is not None and (b is None or a < b)
            print(f"{'met' if ok else 'NOT met':8s} {case.label}: F-SMC settling mean "
                  f"{_fmt(a)} s < {other.upper()} {_fmt(b)} s")
    for label in sorted(labels):
        a = mean_of(label, "fsmc", "chattering")
        b = mean_of(label, "smc", "chattering")
        ok = a is not None and b is not None and a < b
        ratio = f" (x{a / b:.2f})" if a is not None and b else ""
        print(f"{'met' if ok else 'NOT met':8s} {label}: F-SMC chattering {_fmt(a, 3)} < SMC "
              f"{_fmt(b, 3)}{ratio}")


def print_safety(results: dict[tuple[str, float], list[dict[str, Any]]]) -> bool:
    rows = []
    all_ok = True
    for (kind, speed), runs in sorted(results.items()):
        stops = [r["stopped_after_s"] for r in runs]
        limit = runs[0]["limit_s"]
        within = sum(1 for s in stops if s is not None and s <= limit)
        all_ok &= within == len(runs)
        reasons = sorted({r["stop_reason"] for r in runs})
        rows.append((kind, f"{speed:.1f}", f"{len(runs)}", _fmt(_mean(stops), 3),
                     _fmt(_worst(stops), 3), f"{limit:.2f}", f"{within}/{len(runs)}",
                     "met" if within == len(runs) else "NOT met", ",".join(reasons)))
    print_table(f"== stop targets: fault at t = {FAULT_AT_S:.0f} s on the straight (G33), F-SMC; "
                "stopped = true speed < 0.01 m/s",
                ("fault", "m/s", "seeds", "stopped mean s", "worst s", "limit s", "within",
                 "target", "stop reason"), rows)
    return all_ok


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per case (default 10)")
    ap.add_argument("--quick", action="store_true",
                    help="3 cases, 2 seeds, 4 controllers: a minute, not the full table")
    ap.add_argument("--workers", type=int, default=2, choices=(1, 2))
    ap.add_argument("--save", type=Path, metavar="JSONL",
                    help="append every run's summary to this file as it finishes")
    ap.add_argument("--load", type=Path, metavar="JSONL",
                    help="print the tables from a --save file instead of running")
    ap.add_argument("--stops-only", action="store_true",
                    help="only the stop-target runs (gnss-dropout, feedback-loss, estop)")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds must be >= 1")
    cases: Sequence[Case] = () if args.stops_only else QUICK_CASES if args.quick else CASES
    controllers = ("fsmc", "smc", "pid", "fuzzy") if args.quick else tuple(CONTROLLERS)
    seeds = range(1, (2 if args.quick else args.seeds) + 1)
    speeds = (0.5,) if args.quick else (0.5, 1.0)
    base = load_config(DEFAULT_CONFIG)
    print(f"in-process SIL, daemon config {DEFAULT_CONFIG.name} (defaults), seeds "
          f"{seeds.start}..{seeds.stop - 1}, RTK noise {RTK_SIGMA_M * 100:.1f} cm at "
          f"{RTK_RATE_HZ:.0f} Hz, latency {RTK_LATENCY_S * 1000:.0f} ms, loop "
          f"{base.loop.rate_hz:.0f} Hz")
    print("settle = hil.sil.settling_time (2 deg / 5 cm from the turn start, holding to the end); "
          "tight = 1 deg / 2 cm;\nxte<5cm = |xte| < 5 cm only; 'never' = the band does not hold "
          "to the end (n/N: seeds that settled);\nchatter = TV(omega cmd)/s, rad/s^2; est lat = "
          "estimator position error across the path (RMS)")

    records = _load(args.load) if args.load else _run(cases, controllers, seeds, speeds,
                                                      args.workers, args.save)
    tracking: dict[tuple[str, str], list[dict[str, Any]]] = {}
    safety: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for rec in records:
        if rec["type"] == "tracking":
            tracking.setdefault((rec["case"], rec["controller"]), []).append(rec["summary"])
        else:
            safety.setdefault((rec["fault"], rec["speed"]), []).append(rec["summary"])
    for runs in tracking.values():
        runs.sort(key=lambda r: r["seed"])
    cases = [c for c in cases if all((c.label, k) in tracking for k in controllers)]
    print_tracking(cases, controllers, tracking)
    print_targets(tracking, cases)
    if safety:
        print_safety(safety)
    return 0


def _run(cases: Sequence[Case], controllers: Sequence[str], seeds: range,
         speeds: Sequence[float], workers: int, save: Path | None) -> list[dict[str, Any]]:
    """The stop runs, then case by case (a cut-short --save file holds whole tables)."""
    jobs: list[tuple[Case, str, int, dict[str, Any]]] = [
        (case, c, seed, {}) for case in cases for c in controllers for seed in seeds]
    fault_jobs = [(kind, v, seed) for kind in SAFETY_FAULTS for v in speeds for seed in seeds]
    total = len(jobs) + len(fault_jobs)
    records: list[dict[str, Any]] = []
    out = save.open("a") if save is not None else None
    try:
        for kind, v, seed, summary in run_parallel(run_fault, fault_jobs, workers):
            records.append({"type": "safety", "fault": kind, "speed": v,
                            "summary": {**summary, "seed": seed}})
            _progress(out, records[-1], len(records), total)
        for case, c, _seed, summary in run_parallel(run_one, jobs, workers):
            records.append({"type": "tracking", "case": case.label, "controller": c,
                            "summary": summary})
            _progress(out, records[-1], len(records), total)
    finally:
        if out is not None:
            out.close()
    print(file=sys.stderr)
    return records


def _progress(out: Any, record: dict[str, Any], done: int, total: int) -> None:
    if out is not None:
        out.write(json.dumps(record) + "\n")
        out.flush()
    print(f"\r  {done}/{total} runs", end="", file=sys.stderr, flush=True)


def _load(path: Path) -> list[dict[str, Any]]:
    with path.open() as f:
        return [json.loads(line) for line in f if line.strip()]


if __name__ == "__main__":
    sys.exit(main())
