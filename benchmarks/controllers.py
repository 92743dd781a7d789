"""Controller comparison in the in-process SIL: issue 12's targets for the six laws.

Every run is the daemon's real loop (:class:`daemon.core.loop.GuidanceCore`) against
the plant (``hil/``): the G33 with slip and lateral/yaw drift, RTK noise (1.5 cm,
10 Hz, 50 ms latency), track lag and the motor controller's slew.  Every figure is
on truth (``hil.sil.tracking_metrics``, defined in ``daemon.core.metrics``), for every
controller on the same seeds; the train seeds (101-103) and the test seeds (104-106)
are printed apart.

Cases, each at 0.5, 1.0 and 1.5 m/s:

* straight: the first 30 m of ``straight``, started on the line: steady xte RMS over
  the middle of the line (``steady_margins``: the ramp to speed plus 2 s, and the final
  approach plus 2 s, left out), the mean speed there against the commanded speed,
  chattering and the time saturated;
* offset: the first 20 m of ``offset`` (0.3 m left, 10 deg off): completed, recovery
  time (|xte| < 5 cm for 1 s), overshoot, IAE over 10 s;
* push: the first 20 m of ``straight`` with a ``lateral-push`` (0.25 m/s sideways for
  1 s) when the machine is 10 m down the line: recovery from the push.
* uturn-entry: the U-turn of ``uturn`` entered 0.3 m left / 10 deg off at its start, to
  5 m past it: recovery from the disturbed entry;
* uturn: the U-turn from 2 m before it to 5 m past it, started on the path: the paper's
  Table 3 statistic (variance of the deviation angle over the turn), on the course (the
  velocity direction: the paper's phi) and on the heading.

``--paper`` adds the same two U-turn cases at 0.5 m/s on the paper's ideal machine
(``--paper --speeds ''``: only these).  ``--truth-drift`` (benchmark only) gives the laws
the plant's true sideways velocity as ``VehicleState.lateral_velocity``.
``--stops-only`` runs the stop targets instead: gnss-dropout, feedback-loss and estop at
t = 12 s on the straight (F-SMC), at 0.5 and 1.0 m/s; ``stopped_after_s`` is from the
fault to true speed < 0.01 m/s, the limit ``safety.stop_within_s``.

    nice -n 19 .venv/bin/python benchmarks/controllers.py [--quick] [--paper] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from daemon.cli.sim import DEFAULT_CONFIG, scenario_config
from daemon.config import Config, load_config
from daemon.core.control import CONTROLLERS, Controller, ControlOutput, VehicleState
from daemon.core.guidance import TrackingError
from daemon.core.loop import GuidanceCore
from daemon.core.metrics import RECOVERY_BAND_M, RECOVERY_DWELL_S, RECOVERY_WINDOW_S
from daemon.paths.model import ReferencePath
from drivers.values import MachineState
from hil import scenarios
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.scenarios import Scenario
from hil.sil import SilOptions, SilResult, parse_faults, run_sil

RTK_SIGMA_M = 0.015
RTK_LATENCY_S = 0.05
RTK_RATE_HZ = 10.0
SPEEDS = (0.5, 1.0, 1.5)
TRAIN_SEEDS = (101, 102, 103)
TEST_SEEDS = (104, 105, 106)
REFERENCE = "pid"  # ratios are against it, measured in the same run
ENTRY_OFFSET_M = 0.3
ENTRY_HEADING_DEG = 10.0
PUSH_AT_M = 10.0
PUSH_S = 1.0
TURN_LEAD_M = 2.0
EXIT_LEG_M = 5.0
FAULT_AT_S = 12.0
SAFETY_FAULTS = ("gnss-dropout", "feedback-loss", "estop")
# issue 12's targets
SPEED_SHARE = 0.9  # mean speed on straights >= 90 % of the commanded speed
STEADY_MEAN_M = 0.015  # F-SMC steady xte RMS, mean over seeds
STEADY_WORST_M = 0.020  # ... and worst seed
CHATTER_RATIO = 1.2  # F-SMC chattering <= 1.2 x PID's
TABLE3_LAWS = ("fsmc", "fuzzy", "pid")  # the paper's Table 3: F-SMC's variance the lowest


@dataclass(frozen=True)
class Case:
    """One table: a scenario (or a section of it), a speed, a plant."""

    kind: str  # straight | offset | push | uturn | uturn-entry
    speed_mps: float
    plant: str = "g33"  # g33 | paper

    @property
    def label(self) -> str:
        ideal = " ideal" if self.plant == "paper" else ""
        return f"{self.kind} {self.speed_mps:.1f} m/s{ideal}"


KINDS = ("straight", "offset", "push", "uturn-entry", "uturn")
TARGET_CASES = tuple(Case(kind, v) for kind in KINDS for v in SPEEDS)
PAPER_CASES = (Case("uturn", 0.5, "paper"), Case("uturn-entry", 0.5, "paper"))


def plant_for(kind: str) -> PlantParams:
    """The G33 (slip, drift) or the paper's ideal machine of its MATLAB study."""
    return PlantParams.g33() if kind == "g33" else PlantParams.paper_sim()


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
    scenario = "uturn" if case.kind.startswith("uturn") else case.kind
    scenario = "straight" if scenario == "push" else scenario
    cfg = scenario_config(base, scenario, controller, case.speed_mps)
    full = getattr(scenarios, scenario)(speed_mps=case.speed_mps,
                                        lat_accel=cfg.vehicle.max_lateral_accel_mps2)
    if case.kind == "straight":
        return cfg, section(full, 0.0, 30.0)
    if case.kind in ("offset", "push"):
        return cfg, section(full, 0.0, 20.0)
    assert full.turn_start_s is not None
    turn_end = float(full.path.s[[k != "line" for k in full.path.kind]][-1])
    if case.kind == "uturn-entry":
        return cfg, section(full, full.turn_start_s, turn_end + EXIT_LEG_M,
                            offset_m=ENTRY_OFFSET_M, heading_deg=ENTRY_HEADING_DEG)
    return cfg, section(full, full.turn_start_s - TURN_LEAD_M, turn_end + EXIT_LEG_M)


def push_time_s(cfg: Config, speed: float) -> float:
    """When the machine is PUSH_AT_M down the line: the operator's start, the ramp to speed
    at vehicle.max_accel_mps2, then at speed."""
    ramp_s = speed / cfg.vehicle.max_accel_mps2
    return SilOptions().start_delay_s + ramp_s + (PUSH_AT_M - 0.5 * speed * ramp_s) / speed


def options(seed: int, faults: Sequence[str] = ()) -> SilOptions:
    return SilOptions(seed=seed, faults=parse_faults(faults), gnss_sigma_m=RTK_SIGMA_M,
                      gnss_latency_s=RTK_LATENCY_S, gnss_rate_hz=RTK_RATE_HZ)


def estimator_lateral_rms(result: SilResult) -> float | None:
    """RMS of (estimate - truth) across the path direction while following."""
    a = result.series
    ok = (a["state"] == float(MachineState.FOLLOWING)) & np.isfinite(a["est_e"])
    if not ok.any():
        return None
    path_heading = a["heading"][ok] - a["heading_err"][ok]
    lateral = (-(a["est_e"][ok] - a["e"][ok]) * np.sin(path_heading)
               + (a["est_n"][ok] - a["n"][ok]) * np.cos(path_heading))
    return float(np.sqrt(np.mean(lateral ** 2)))


def with_overrides(cfg: Config, overrides: dict[str, dict[str, Any]]) -> Config:
    """``cfg`` with ``{"section": {"field": value}}`` replaced (tuning sweeps)."""
    for name, values in overrides.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name),
                                                                    **values)})
    return cfg


def parse_overrides(texts: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``["control.k=2.0", ...]`` -> ``{"control": {"k": 2.0}}``; ValueError naming a bad one."""
    base = load_config(DEFAULT_CONFIG)
    out: dict[str, dict[str, Any]] = {}
    for text in texts:
        key, eq, value = text.partition("=")
        name, dot, field = key.partition(".")
        current = getattr(getattr(base, name, None), field, None) if dot else None
        if not eq or current is None:
            raise ValueError(f"--set {text!r}: expected SECTION.KEY=VALUE of the config")
        out.setdefault(name, {})[field] = type(current)(value)
    return out


class TruthDrift(Controller):
    """BENCHMARK ONLY: ``inner`` given the plant's true sideways velocity (body y) as
    ``VehicleState.lateral_velocity``, where the daemon gives the estimator's (the EKF's
    drift state).  It shows what F-SMC's model term does with a good
    drift estimate; the other laws do not read the field."""

    def __init__(self, inner: Controller, plant: Plant) -> None:
        self.name = inner.name
        self._inner = inner
        self._plant = plant

    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        truth = dataclasses.replace(state, lateral_velocity=self._plant.truth.vy)
        return self._inner.step(err, truth, dt)

    def reset(self) -> None:
        self._inner.reset()


def feed_truth_drift(core: GuidanceCore, plant: Plant, _now: float) -> None:
    """``run_sil``'s on_tick: wraps the daemon's controller in :class:`TruthDrift` (from the
    second tick on: the first is not FOLLOWING yet)."""
    if not isinstance(core.controller, TruthDrift):
        core.controller = TruthDrift(core.controller, plant)


Job = tuple[Case, str, int, dict[str, dict[str, Any]], bool]  # ..., truth drift


def run_one(job: Job) -> tuple[Case, str, int, dict[str, Any]]:
    """One SIL run: its summary, with the seed and the estimator's lateral error."""
    case, controller, seed, overrides, truth_drift = job
    cfg, scenario = build(case, controller, with_overrides(load_config(DEFAULT_CONFIG),
                                                           overrides))
    faults = ([f"lateral-push@{push_time_s(cfg, case.speed_mps):.2f}+{PUSH_S:g}"]
              if case.kind == "push" else [])
    result = run_sil(cfg, scenario, plant_for(case.plant), options(seed, faults),
                     on_tick=feed_truth_drift if truth_drift else None)
    summary = result.summary()
    summary["seed"] = seed
    summary["commanded_mps"] = cfg.control.speed_mps
    summary["est_lateral_rms_m"] = estimator_lateral_rms(result)
    return case, controller, seed, summary


def run_fault(job: tuple[str, float, int]) -> tuple[str, float, int, dict[str, Any]]:
    kind, speed, seed = job
    cfg = scenario_config(load_config(DEFAULT_CONFIG), "straight", "fsmc", speed)
    scenario = scenarios.straight(speed_mps=speed, lat_accel=cfg.vehicle.max_lateral_accel_mps2)
    result = run_sil(cfg, scenario, PlantParams.g33(), options(seed, [f"{kind}@{FAULT_AT_S}"]))
    return kind, speed, seed, {"stopped_after_s": result.faults[0]["stopped_after_s"],
                               "stop_reason": result.stop_reason,
                               "limit_s": cfg.safety.stop_within_s}


def _init_worker() -> None:
    from daemon.service.logs import configure_logging
    configure_logging("warning")


def run_parallel(fn: Callable[[Any], Any], jobs: list[Any], workers: int) -> Iterable[Any]:
    if workers <= 1:
        _init_worker()
        yield from map(fn, jobs)
        return
    with multiprocessing.get_context("fork").Pool(workers, initializer=_init_worker) as pool:
        yield from pool.imap_unordered(fn, jobs)


# ---------------------------------------------------------------------- summaries


def _vals(xs: Iterable[float | None]) -> list[float]:
    return [x for x in xs if x is not None]


def _mean(xs: Sequence[float | None]) -> float | None:
    """Mean over all runs; None when any run has no value (stopped, not recovered)."""
    vals = _vals(xs)
    return float(np.mean(vals)) if vals and len(vals) == len(xs) else None


def _worst(xs: Sequence[float | None]) -> float | None:
    vals = _vals(xs)
    return float(max(vals)) if vals and len(vals) == len(xs) else None


def _fmt(x: float | None, digits: int = 2, scale: float = 1.0) -> str:
    return "-" if x is None else f"{x * scale:.{digits}f}"


def _order(x: float | None) -> float:
    """Sort key: a missing value (not recovered, stopped) after every number."""
    return math.inf if x is None else x


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or not b else f"{a / b:.2f}"


def _rec(runs: Sequence[dict[str, Any]], key: str, field: str) -> list[float | None]:
    """``field`` of each run's recovery ``key``; None when it did not recover."""
    out: list[float | None] = []
    for r in runs:
        rec = r[key]
        out.append(rec[field] if rec is not None and rec["recovered"] else None)
    return out


def _recovery_cells(runs: Sequence[dict[str, Any]], key: str) -> tuple[str, ...]:
    times = _rec(runs, key, "time_s")
    recovered = len(_vals(times))
    raw = [r[key] or {} for r in runs]
    return (f"{recovered}/{len(runs)}", _fmt(_mean(times)), _fmt(_worst(times)),
            _fmt(_mean([x.get("peak_m") for x in raw]), 1, 100),
            _fmt(_mean([x.get("overshoot_m") for x in raw]), 1, 100),
            _fmt(_worst([x.get("overshoot_m") for x in raw]), 1, 100),
            _fmt(_mean([x.get("iae_m_s") for x in raw]), 3))


def _col(runs: Sequence[dict[str, Any]], key: str) -> list[Any]:
    return [r[key] for r in runs]


def straight_row(ctrl: str, runs: Sequence[dict[str, Any]],
                 ref: Sequence[dict[str, Any]]) -> tuple[str, ...]:
    steady, ref_steady = _col(runs, "steady_xte_rms_m"), _col(ref, "steady_xte_rms_m")
    chat, ref_chat = _col(runs, "chattering"), _col(ref, "chattering")
    share = [None if v is None else v / c
             for v, c in zip(_col(runs, "steady_speed_mps"), _col(runs, "commanded_mps"),
                             strict=True)]
    return (ctrl, f"{sum(_col(runs, 'completed'))}/{len(runs)}",
            _fmt(_mean(steady), 2, 100), _fmt(_worst(steady), 2, 100),
            _ratio(_mean(steady), _mean(ref_steady)),
            _fmt(_mean(_col(runs, "steady_speed_mps")), 3), _fmt(_mean(share), 1, 100),
            _fmt(_mean(chat), 3), _ratio(_mean(chat), _mean(ref_chat)),
            _fmt(_mean(_col(runs, "time_saturated_s")), 2),
            _fmt(_mean(_col(ref, "time_saturated_s")), 2),
            _fmt(_mean(_col(runs, "est_lateral_rms_m")), 2, 100))


def straight_header(ref: str) -> tuple[str, ...]:
    return ("controller", "done", "steady xte cm", "worst", f"x {ref.upper()}", "speed m/s",
            "% cmd", "chatter", f"x {ref.upper()}", "sat s", f"{ref.upper()} sat s",
            "est lat cm")


RECOVERY_HEADER = ("controller", "done", "recovered", "rec s", "worst", "peak cm", "over cm",
                   "worst", "IAE m s", "mean speed m/s", "chatter", "sat s")


def recovery_row(ctrl: str, runs: Sequence[dict[str, Any]], key: str) -> tuple[str, ...]:
    return (ctrl, f"{sum(_col(runs, 'completed'))}/{len(runs)}", *_recovery_cells(runs, key),
            _fmt(_mean(_col(runs, "mean_speed_mps")), 3),
            _fmt(_mean(_col(runs, "chattering")), 3),
            _fmt(_mean(_col(runs, "time_saturated_s")), 2))


TABLE3_HEADER = ("controller", "samples", "heading: mean deg", "variance deg2", "var worst",
                 "course: mean deg", "variance deg2", "var worst")


def table3_row(ctrl: str, runs: Sequence[dict[str, Any]]) -> tuple[str, ...] | None:
    devs = [r["turn_deviation"] for r in runs]
    if any(d is None for d in devs):
        return None
    course = [d.get("course_variance_deg2") for d in devs]
    return (ctrl, f"{np.mean([d['samples'] for d in devs]):.0f}",
            f"{np.mean([d['mean_deg'] for d in devs]):.4f}",
            f"{np.mean([d['variance_deg2'] for d in devs]):.4f}",
            f"{max(d['variance_deg2'] for d in devs):.4f}",
            _fmt(_mean([d.get("course_mean_deg") for d in devs]), 4),
            _fmt(_mean(course), 4), _fmt(_worst(course), 4))


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    for line in (header, None, *rows):
        if line is None:
            print("-" * (sum(widths) + 2 * (len(widths) - 1)))
            continue
        print("  ".join(c.rjust(w) if i else c.ljust(w)
                        for i, (c, w) in enumerate(zip(line, widths, strict=True))))


Results = dict[tuple[str, str], list[dict[str, Any]]]


def print_cases(cases: Sequence[Case], controllers: Sequence[str], results: Results,
                seeds: Sequence[int]) -> None:
    for case in cases:
        runs = {c: [r for r in results[(case.label, c)] if r["seed"] in seeds]
                for c in controllers}
        title = f"== {case.label}, seeds {seeds[0]}-{seeds[-1]}"
        if case.kind == "straight":
            ref = REFERENCE if REFERENCE in controllers else controllers[0]
            print_table(title + ": steady xte over the middle of the line",
                        straight_header(ref),
                        [straight_row(c, runs[c], runs[ref]) for c in controllers])
        elif case.kind == "uturn":
            print_table(title + ": paper Table 3, deviation angle over the turn"
                        + (" (ideal plant)" if case.plant == "paper" else ""),
                        TABLE3_HEADER,
                        [r for c in controllers if (r := table3_row(c, runs[c])) is not None])
        else:
            key = "push_recovery" if case.kind == "push" else "recovery"
            what = {"offset": "offset start 0.3 m / 10 deg", "push": "lateral push mid-line",
                    "uturn-entry": "U-turn entered 0.3 m / 10 deg off"
                    + (" (ideal plant)" if case.plant == "paper" else "")}
            print_table(f"{title}: recovery from the {what[case.kind]}", RECOVERY_HEADER,
                        [recovery_row(c, runs[c], key) for c in controllers])


def target_lines(results: Results, controllers: Sequence[str],
                 seeds: Sequence[int]) -> list[tuple[bool, str]]:
    """Issue 12's targets that these cases measure, met or not."""
    def runs(kind: str, v: float, c: str) -> list[dict[str, Any]]:
        return [r for r in results.get((Case(kind, v).label, c), []) if r["seed"] in seeds]

    lines: list[tuple[bool, str]] = []
    speeds = [v for v in SPEEDS if runs("straight", v, controllers[0])]
    for v in speeds:
        done = {c: sum(_col(runs("offset", v, c), "completed")) for c in controllers}
        n = len(runs("offset", v, controllers[0]))
        if n == 0:
            continue
        lines.append((all(d == n for d in done.values()),
                      f"offset start at {v:.1f} m/s: every controller completes "
                      f"({', '.join(f'{c} {d}/{n}' for c, d in done.items())})"))
    for v in speeds:
        share = {c: _mean([None if s is None else s / cm for s, cm in zip(
            _col(runs("straight", v, c), "steady_speed_mps"),
            _col(runs("straight", v, c), "commanded_mps"), strict=True)])
            for c in controllers}
        slow = [c for c, s in share.items() if s is None or s < SPEED_SHARE]
        lines.append((not slow, f"straight at {v:.1f} m/s: mean speed >= "
                      f"{SPEED_SHARE:.0%} of commanded"
                      + (f" (below: {', '.join(f'{c} {_fmt(share[c], 1, 100)} %' for c in slow)})"
                         if slow else "")))
    for v in speeds:
        steady = {c: _col(runs("straight", v, c), "steady_xte_rms_m") for c in controllers}
        f_mean, f_worst = _mean(steady["fsmc"]), _worst(steady["fsmc"])
        best = min((c for c in controllers if c != "fsmc"),
                   key=lambda c: _order(_mean(steady[c])))
        lines.append((f_mean is not None and f_mean <= STEADY_MEAN_M,
                      f"straight at {v:.1f} m/s: F-SMC steady xte mean {_fmt(f_mean, 2, 100)} cm "
                      f"<= {STEADY_MEAN_M * 100:.1f} cm"))
        lines.append((f_worst is not None and f_worst <= STEADY_WORST_M,
                      f"straight at {v:.1f} m/s: F-SMC steady xte worst seed "
                      f"{_fmt(f_worst, 2, 100)} cm <= {STEADY_WORST_M * 100:.1f} cm"))
        b_mean = _mean(steady[best])
        lines.append((f_mean is not None and b_mean is not None and f_mean <= b_mean,
                      f"straight at {v:.1f} m/s: F-SMC steady xte {_fmt(f_mean, 2, 100)} cm no "
                      f"worse than the best baseline ({best} {_fmt(b_mean, 2, 100)} cm)"))
    for v in speeds:
        for kind, key in (("offset", "recovery"), ("push", "push_recovery"),
                          ("uturn-entry", "recovery")):
            if not runs(kind, v, "fsmc"):
                continue
            times = {c: _mean(_rec(runs(kind, v, c), key, "time_s")) for c in controllers}
            over = {c: _mean([(r[key] or {}).get("overshoot_m") for r in runs(kind, v, c)])
                    for c in controllers}
            fastest = min(controllers, key=lambda c: _order(times[c]))
            least = min(controllers, key=lambda c: _order(over[c]))
            lines.append((fastest == "fsmc", f"{kind} at {v:.1f} m/s: F-SMC recovers fastest "
                          f"({_fmt(times['fsmc'])} s; fastest {fastest} {_fmt(times[fastest])} s)"))
            lines.append((least == "fsmc", f"{kind} at {v:.1f} m/s: F-SMC least overshoot "
                          f"({_fmt(over['fsmc'], 1, 100)} cm; least {least} "
                          f"{_fmt(over[least], 1, 100)} cm)"))
    for v in [v for v in speeds if runs("uturn", v, "fsmc")]:
        for angle, field in (("course", "course_variance_deg2"), ("heading", "variance_deg2")):
            var = {c: _mean([(r["turn_deviation"] or {}).get(field)
                             for r in runs("uturn", v, c)]) for c in TABLE3_LAWS}
            lowest = min(TABLE3_LAWS, key=lambda c: _order(var[c]))
            lines.append((lowest == "fsmc", f"U-turn at {v:.1f} m/s: F-SMC {angle}-error "
                          f"variance lowest of {', '.join(TABLE3_LAWS)} ("
                          + ", ".join(f"{c} {_fmt(var[c], 4)}" for c in TABLE3_LAWS)
                          + " deg2)"))
    for v in speeds:
        f, p = runs("straight", v, "fsmc"), runs("straight", v, "pid")
        fc, pc = _mean(_col(f, "chattering")), _mean(_col(p, "chattering"))
        fs, ps = _mean(_col(f, "time_saturated_s")), _mean(_col(p, "time_saturated_s"))
        lines.append((fc is not None and pc is not None and fc <= CHATTER_RATIO * pc,
                      f"straight at {v:.1f} m/s: F-SMC chattering {_fmt(fc, 3)} <= "
                      f"{CHATTER_RATIO} x PID {_fmt(pc, 3)} (x{_ratio(fc, pc)})"))
        lines.append((fs is not None and ps is not None and fs <= ps,
                      f"straight at {v:.1f} m/s: F-SMC time saturated {_fmt(fs)} s <= PID "
                      f"{_fmt(ps)} s"))
    return lines


def print_targets(results: Results, controllers: Sequence[str],
                  seeds: Sequence[int]) -> None:
    print(f"\n== issue 12 targets, seeds {seeds[0]}-{seeds[-1]}")
    for ok, text in target_lines(results, controllers, seeds):
        print(f"{'met' if ok else 'NOT met':8s} {text}")


def print_safety(results: dict[tuple[str, float], list[dict[str, Any]]]) -> None:
    rows = []
    for (kind, speed), runs in sorted(results.items()):
        stops = [r["stopped_after_s"] for r in runs]
        limit = runs[0]["limit_s"]
        within = sum(1 for s in stops if s is not None and s <= limit)
        rows.append((kind, f"{speed:.1f}", f"{len(runs)}", _fmt(_mean(stops), 3),
                     _fmt(_worst(stops), 3), f"{limit:.2f}", f"{within}/{len(runs)}",
                     "met" if within == len(runs) else "NOT met",
                     ",".join(sorted({r["stop_reason"] for r in runs}))))
    print_table(f"== stop targets: fault at t = {FAULT_AT_S:.0f} s on the straight (G33), F-SMC; "
                "stopped = true speed < 0.01 m/s",
                ("fault", "m/s", "seeds", "stopped mean s", "worst s", "limit s", "within",
                 "target", "stop reason"), rows)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="1.5 m/s only, one train and one test seed: a check, not the table")
    ap.add_argument("--paper", action="store_true",
                    help="also the paper's U-turn (Table 3) and its disturbed entry, 0.5 m/s")
    ap.add_argument("--workers", type=int, default=2, choices=(1, 2))
    ap.add_argument("--save", type=Path, metavar="JSONL",
                    help="append every run's summary to this file as it finishes")
    ap.add_argument("--load", type=Path, metavar="JSONL",
                    help="print the tables from a --save file instead of running")
    ap.add_argument("--stops-only", action="store_true",
                    help="only the stop-target runs (gnss-dropout, feedback-loss, estop)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="a config value for every run (a comparison, e.g. "
                         "control.schedule_speed_mps=3.0); repeatable")
    ap.add_argument("--truth-drift", action="store_true",
                    help="BENCHMARK ONLY: give the laws the plant's true sideways velocity as "
                         "VehicleState.lateral_velocity (the daemon gives the EKF's drift "
                         "estimate); only F-SMC reads it")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS),
                    help="comma-separated subset (default: all six)")
    ap.add_argument("--kinds", default=",".join(KINDS),
                    help=f"comma-separated subset of {','.join(KINDS)}")
    ap.add_argument("--speeds", default=",".join(f"{v:g}" for v in SPEEDS),
                    help="comma-separated subset of 0.5,1,1.5")
    ap.add_argument("--seeds", default="both", choices=("both", "train", "test"),
                    help="the train seeds, the test seeds, or both (default)")
    args = ap.parse_args(argv)
    controllers = tuple(c for c in args.controllers.split(",") if c)
    if unknown := set(controllers) - set(CONTROLLERS):
        ap.error(f"--controllers: unknown {', '.join(sorted(unknown))}")
    try:
        overrides = parse_overrides(args.set)
        speeds = {float(v) for v in args.speeds.split(",") if v}
        kinds = {k for k in args.kinds.split(",") if k}
        if kinds - set(KINDS):
            raise ValueError(f"--kinds: unknown {', '.join(sorted(kinds - set(KINDS)))}")
    except ValueError as exc:
        ap.error(str(exc))
    if args.quick:
        speeds &= {SPEEDS[-1]}
    train, test = (TRAIN_SEEDS[:1], TEST_SEEDS[:1]) if args.quick else (TRAIN_SEEDS, TEST_SEEDS)
    seed_sets = [(seeds, name) for seeds, name in ((train, "train"), (test, "test"))
                 if args.seeds in ("both", name)]
    cases: list[Case] = [] if args.stops_only else [
        c for c in TARGET_CASES if c.speed_mps in speeds and c.kind in kinds]
    if args.paper:
        cases += PAPER_CASES
    base = load_config(DEFAULT_CONFIG)
    print(f"in-process SIL, daemon config {DEFAULT_CONFIG.name} (defaults), G33 plant (slip, "
          f"drift; 'ideal plant': the paper's), RTK noise {RTK_SIGMA_M * 100:.1f} cm at "
          f"{RTK_RATE_HZ:.0f} Hz, latency "
          f"{RTK_LATENCY_S * 1000:.0f} ms, loop {base.loop.rate_hz:.0f} Hz; truth metrics "
          "(daemon.core.metrics)")
    print(f"steady xte: RMS over the middle of the line; recovery: |xte| < "
          f"{RECOVERY_BAND_M * 100:.0f} cm held {RECOVERY_DWELL_S:g} s ('-': not recovered in "
          f"some seed); peak, overshoot and IAE over {RECOVERY_WINDOW_S:g} s;\nchatter = "
          "TV(omega cmd)/s, rad/s^2; sat s = time the yaw rate sent was not the law's "
          f"(limit, mixer, ramp); x {REFERENCE.upper()} = ratio to {REFERENCE.upper()} in "
          "this run; est lat = estimator error across the path (RMS)")
    if overrides:
        print(f"config overrides: {args.set}")
    if args.truth_drift:
        print("TRUTH DRIFT: lateral_velocity = the plant's true body-y velocity (not an "
              "estimate; what F-SMC's model term does given a perfect drift estimate)")

    records = _load(args.load) if args.load else _run(
        cases, controllers, tuple(x for seeds, _ in seed_sets for x in seeds), args.stops_only,
        args.workers, args.save,
        overrides, args.truth_drift)
    tracking: Results = {}
    safety: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for rec in records:
        if rec["type"] == "tracking":
            tracking.setdefault((rec["case"], rec["controller"]), []).append(rec["summary"])
        else:
            safety.setdefault((rec["fault"], rec["speed"]), []).append(rec["summary"])
    for runs in tracking.values():
        runs.sort(key=lambda r: r["seed"])
    cases = [c for c in cases if all((c.label, k) in tracking for k in controllers)]
    for seeds, name in seed_sets if cases else ():
        print(f"\n######## {name} seeds {seeds[0]}-{seeds[-1]}")
        print_cases(cases, controllers, tracking, seeds)
        if any(c in TARGET_CASES for c in cases) and set(TABLE3_LAWS) <= set(controllers):
            print_targets(tracking, controllers, seeds)
    if safety:
        print_safety(safety)
    return 0


def _run(cases: Sequence[Case], controllers: Sequence[str], seeds: Sequence[int],
         stops_only: bool, workers: int, save: Path | None,
         overrides: dict[str, dict[str, Any]], truth_drift: bool) -> list[dict[str, Any]]:
    """The runs, case by case (a cut-short --save file holds whole tables)."""
    jobs: list[Job] = [(case, c, seed, overrides, truth_drift)
                       for case in cases for c in controllers for seed in seeds]
    fault_jobs = ([(kind, v, seed) for kind in SAFETY_FAULTS for v in (0.5, 1.0)
                   for seed in seeds] if stops_only else [])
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
