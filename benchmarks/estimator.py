"""The estimator against plant truth: issue 12's estimator and single-antenna targets.

Every run is the daemon's real loop against the G33 plant (slip, lateral and yaw drift,
1.5 cm / 10 Hz / 50 ms RTK) on the first 30 m of ``straight`` with the configured
controller (F-SMC), at 0.5, 1.0 and 1.5 m/s.  Three configurations per seed and speed:

* ``EKF``: the estimator as configured, dual antenna (HDT);
* ``reference``: the same filter with its drift, slip and gyro-bias states pinned at
  zero (their initial and process noise set to 0) and the odometry noise of the filter
  the EKF replaced (0.03 m/sqrt(m)): position and heading only, measured in the same run;
* ``single``: the EKF without HDT: standstill until the gyro is calibrated, the
  alignment creep (``align``), then following; and in the same job its **paired** dual
  run: the ``EKF`` configuration started (standing until then) when the single run
  began following, so that both follow through the same stretch of the plant's drift.
  The drift is a function of time alone (its own random stream) and starts at zero at
  t = 0, so the ``EKF`` run, which follows from 0.5 s, meets a drift still growing
  towards its stationary 2 cm/s (RMS over its FOLLOWING, in expectation, 1.63 / 1.75 /
  1.90 cm/s at 1.5 / 1.0 / 0.5 m/s with the constant 5 mm/s), while the single run,
  which follows from about 16.5 s, meets 1.98-2.03 cm/s: 1.21 / 1.14 / 1.07x the
  drift, which is not the estimator's doing.

Printed per speed, for the train seeds (101-103: the noise settings were chosen on
these) and the test seeds (104-106) apart, every figure from plant truth while
FOLLOWING:

* est-vs-true: RMS of (estimated - true) position across the path (cm), EKF and
  reference, and their ratio; target EKF <= 0.5 cm; beside it the floor no estimator
  beats on this plant (:func:`drift_floor_m`) and the EKF's RMS over the seeds against it;
* single antenna: the creep distance (m; target <= 2 m), the estimated heading's error
  RMS (deg; target <= 1 deg) and, beside it, the error of the estimated course over
  ground (heading + the crab angle the drift state gives: what one antenna measures),
  and the true xte RMS against the paired dual-antenna run's on the same seed (target
  <= 1.2x; beside it, ``unpaired``, the ratio to the ``EKF`` run, the reference of
  earlier versions of this script), over all of FOLLOWING (it includes the recovery
  from where the creep left the machine) and steady (the middle of the line,
  ``daemon.core.metrics.steady_xte``).

    nice -n 19 .venv/bin/python benchmarks/estimator.py [--seeds 101,...] [--workers 2]
        [--set SECTION.KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from controllers import (
    RTK_LATENCY_S,
    RTK_RATE_HZ,
    RTK_SIGMA_M,
    SPEEDS,
    TEST_SEEDS,
    TRAIN_SEEDS,
    Case,
    build,
    estimator_lateral_rms,
    options,
    parse_overrides,
    plant_for,
    print_table,
    run_parallel,
    with_overrides,
)

from daemon.cli.sim import DEFAULT_CONFIG
from daemon.config import Config, load_config
from daemon.core.guidance import wrap_angle
from daemon.core.loop import GuidanceCore
from drivers.values import MachineState
from hil.plant.gnss import GnssParams
from hil.plant.plant import Plant
from hil.sil import run_sil

CONFIGS = ("ekf", "reference", "single")
EST_TARGET_M = 0.005
CREEP_TARGET_M = 2.0
HEADING_TARGET_DEG = 1.0
XTE_RATIO_TARGET = 1.2
REPLACED_ODOMETRY_STD = 0.03  # m/sqrt(m): the replaced filter's estimation.odometry_std_per_sqrt_m


def drift_floor_m(pos_std: float, vel_std: float, drift_std: float, tau_s: float,
                  rate_hz: float, latency_s: float, tick_s: float) -> float:
    """The est-vs-true lateral RMS no estimator beats on this plant: a Kalman filter on the
    lateral position and the drift velocity alone (a Gauss-Markov process, ``drift_std``
    and ``tau_s``), the heading and the odometry known exactly, fed the antenna's position
    (``pos_std``) and velocity (``vel_std``) at ``rate_hz``, each ``latency_s`` old; the RMS
    of its steady prediction at the loop's ticks (``tick_s``) between two fixes."""
    def step(dt: float) -> tuple[np.ndarray, np.ndarray]:
        a = math.exp(-dt / tau_s)
        var = drift_std ** 2
        q12 = var * tau_s * (1.0 - a) ** 2
        q11 = var * tau_s ** 2 * (2.0 * dt / tau_s - 3.0 + 4.0 * a - a * a)
        return (np.array([[1.0, tau_s * (1.0 - a)], [0.0, a]]),
                np.array([[q11, q12], [q12, var * (1.0 - a * a)]]))
    F, Q = step(1.0 / rate_hz)
    R = np.diag([pos_std ** 2, vel_std ** 2])
    P = np.diag([pos_std ** 2, drift_std ** 2])
    for _ in range(2000):  # the Riccati recursion to its fixed point
        M = F @ P @ F.T + Q
        P = M - M @ np.linalg.solve(M + R, M)
    ticks = round(1.0 / (rate_hz * tick_s))
    variances = []
    for k in range(ticks):
        Fk, Qk = step(latency_s + k * tick_s)
        variances.append((Fk @ P @ Fk.T + Qk)[0, 0])
    return math.sqrt(float(np.mean(variances)))


def plant_floor_m(cfg: Config) -> float:
    """:func:`drift_floor_m` for the G33 plant and the benchmark's RTK."""
    plant = plant_for("g33")
    return drift_floor_m(RTK_SIGMA_M, GnssParams().speed_sigma_mps, plant.lateral_walk_mps,
                         plant.disturbance_tau_s, RTK_RATE_HZ, RTK_LATENCY_S,
                         1.0 / cfg.loop.rate_hz)


def reference_config(cfg: Config) -> Config:
    """The EKF with its drift, slip and bias states pinned at zero."""
    est = dataclasses.replace(cfg.estimation, drift_std_mps=0.0, slip_init_std=0.0,
                              slip_std_per_sqrt_s=0.0, gyro_bias_init_std_rps=0.0,
                              gyro_bias_walk_rps=0.0,
                              odometry_std_per_sqrt_m=REPLACED_ODOMETRY_STD)
    return dataclasses.replace(cfg, estimation=est)


class _Watch:
    """on_tick: the estimated heading and course against the truth while FOLLOWING, the
    alignment creep's distance and when FOLLOWING began."""

    def __init__(self) -> None:
        self.heading: list[float] = []
        self.course: list[float] = []
        self.creep_m: float | None = None
        self.follow_t: float | None = None

    def __call__(self, core: GuidanceCore, plant: Plant, now: float) -> None:
        if core.creep is not None:
            self.creep_m = core.creep.travelled_m
        pose = core.estimator.pose
        if core.sm.state is not MachineState.FOLLOWING:
            return
        if self.follow_t is None:
            self.follow_t = now
        if not pose.valid or pose.speed < 0.1:
            return
        truth = plant.truth
        self.heading.append(wrap_angle(pose.heading - truth.heading))
        est_course = pose.heading + math.atan2(pose.lateral_velocity,
                                               pose.speed * (1.0 - pose.slip))
        true_course = truth.heading + math.atan2(truth.vy, truth.vx)
        self.course.append(wrap_angle(est_course - true_course))


def _rms_deg(x: list[float]) -> float | None:
    return math.degrees(float(np.sqrt(np.mean(np.square(x))))) if x else None


Job = tuple[str, float, int, dict[str, dict[str, Any]]]  # config, speed, seed, overrides


def run_one(job: Job) -> tuple[str, float, int, dict[str, Any]]:
    config, speed, seed, overrides = job
    cfg, scenario = build(Case("straight", speed), "fsmc",
                          with_overrides(load_config(DEFAULT_CONFIG), overrides))
    if config == "reference":
        cfg = reference_config(cfg)
    opts = dataclasses.replace(options(seed), dual_antenna=config != "single")
    watch = _Watch()
    result = run_sil(cfg, scenario, plant_for("g33"), opts, on_tick=watch)
    out = {
        "completed": result.completed, "stop_reason": result.stop_reason,
        "est_m": estimator_lateral_rms(result), "xte_m": result.metrics["xte_rms_m"],
        "steady_m": result.metrics["steady_xte_rms_m"],
        "heading_deg": _rms_deg(watch.heading), "course_deg": _rms_deg(watch.course),
        "creep_m": watch.creep_m}
    if config == "single" and watch.follow_t is not None:
        t0 = watch.follow_t
        paired = run_sil(cfg, scenario, plant_for("g33"), dataclasses.replace(
            options(seed), start_delay_s=t0,
            max_duration_s=t0 + 10.0 + 2.5 * scenario.path.length_m / speed))
        out["paired"] = {"xte_m": paired.metrics["xte_rms_m"],
                         "steady_m": paired.metrics["steady_xte_rms_m"],
                         "completed": paired.completed}
    return config, speed, seed, out


Results = dict[tuple[str, float, int], dict[str, Any]]


def _cell(x: float | None, digits: int = 2, scale: float = 1.0) -> str:
    return "-" if x is None else f"{x * scale:.{digits}f}"


def _mean_worst(xs: Sequence[float | None], digits: int = 2, scale: float = 1.0) -> str:
    if not xs or any(x is None for x in xs):
        return "-"
    vals = [float(x) for x in xs if x is not None]
    return f"{np.mean(vals) * scale:.{digits}f} ({max(vals) * scale:.{digits}f})"


def tables(results: Results, seeds: Sequence[int], label: str, floor_m: float) -> None:
    rows: list[tuple[str, ...]] = []
    for v in SPEEDS:
        ekf = [results[("ekf", v, s)]["est_m"] for s in seeds]
        ref = [results[("reference", v, s)]["est_m"] for s in seeds]
        ratio = "-" if None in ekf or None in ref else \
            f"{np.mean([a / b for a, b in zip(ekf, ref, strict=True) if a and b]):.2f}"
        to_floor = "-" if None in ekf else \
            f"{np.sqrt(np.mean([x * x for x in ekf if x is not None])) / floor_m:.2f}"
        met = "-" if None in ekf else \
            ("met" if max(x for x in ekf if x is not None) <= EST_TARGET_M else "not met")
        rows.append((f"{v:.1f}", _mean_worst(ekf, scale=100), _mean_worst(ref, scale=100),
                     ratio, f"{floor_m * 100:.2f}", to_floor, met))
    print_table(f"est-vs-true xte RMS, cm, mean (worst) over seeds {label} "
                f"(target EKF <= {EST_TARGET_M * 100:g} cm; floor: drift_floor_m)",
                ("speed m/s", "EKF", "reference", "EKF/ref", "floor", "EKF rms/floor",
                 "target"), rows)
    rows = []
    for v in SPEEDS:
        single = [results[("single", v, s)] for s in seeds]
        dual = [results[("ekf", v, s)] for s in seeds]
        done = sum(r["completed"] for r in single)
        paired = [r.get("paired", {}) for r in single]
        paired_done = sum(bool(p.get("completed")) for p in paired)
        cells = [f"{v:.1f}", f"{done}/{len(seeds)} ({paired_done})",
                 _mean_worst([r["creep_m"] for r in single]),
                 _mean_worst([r["heading_deg"] for r in single]),
                 _mean_worst([r["course_deg"] for r in single])]
        for key in ("xte_m", "steady_m"):
            cells += [_mean_worst([r[key] for r in single], scale=100),
                      _mean_worst([p.get(key) for p in paired], scale=100),
                      _mean_worst(_ratios(single, paired, key)),
                      _mean_worst(_ratios(single, dual, key))]
        rows.append(tuple(cells))
    print_table(f"single antenna, mean (worst) over seeds {label} (targets: creep <= "
                f"{CREEP_TARGET_M:g} m, heading error <= {HEADING_TARGET_DEG:g} deg, xte <= "
                f"{XTE_RATIO_TARGET:g}x dual; dual: the paired run, unpaired: x the EKF run)",
                ("speed m/s", "completed (paired)", "creep m", "heading err deg", "course err deg",
                 "xte cm single", "dual", "ratio", "unpaired", "steady cm single", "dual",
                 "ratio", "unpaired"), rows)


def _ratios(single: Sequence[dict[str, Any]], dual: Sequence[dict[str, Any]],
            key: str) -> list[float | None]:
    return [a[key] / b[key] if a[key] and b.get(key) else None
            for a, b in zip(single, dual, strict=True)]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=",".join(map(str, TRAIN_SEEDS + TEST_SEEDS)),
                    help="comma-separated seeds (default: train 101-103 and test 104-106)")
    ap.add_argument("--workers", type=int, default=1, help="parallel SIL runs (default 1)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="a config value for every run (e.g. alignment.reverse_m=0.5); "
                         "repeatable")
    args = ap.parse_args(argv)
    try:
        overrides = parse_overrides(args.set)
    except ValueError as exc:
        ap.error(str(exc))
    if overrides:
        print(f"config overrides: {args.set}")
    seeds = [int(x) for x in args.seeds.split(",") if x]
    jobs = [(c, v, s, overrides) for s in seeds for v in SPEEDS for c in CONFIGS]
    results: Results = {}
    for i, (c, v, s, r) in enumerate(run_parallel(run_one, jobs, args.workers), 1):
        results[(c, v, s)] = r
        print(f"[{i}/{len(jobs)}] {c} {v:.1f} m/s seed {s}: est {_cell(r['est_m'], 2, 100)} cm, "
              f"{r['stop_reason']}", file=sys.stderr, flush=True)
    floor_m = plant_floor_m(with_overrides(load_config(DEFAULT_CONFIG), overrides))
    for label, group in (("101-103 (train)", TRAIN_SEEDS), ("104-106 (test)", TEST_SEEDS)):
        chosen = [s for s in group if s in seeds]
        if chosen:
            tables(results, chosen, label, floor_m)
    others = [s for s in seeds if s not in TRAIN_SEEDS + TEST_SEEDS]
    if others:
        tables(results, others, ",".join(map(str, others)), floor_m)
    return 0


if __name__ == "__main__":
    sys.exit(main())
