"""Time one control step per controller: estimation + guidance + control + safety + mixing.

One step = ``PoseEstimator.predict`` (every tick) + ``correct_position`` and
``correct_course`` (every 5th tick: 10 Hz GNSS at a 50 Hz loop) +
``PathTracker.update`` + ``Controller.step`` + ``mix`` + ``SafetySupervisor.evaluate``
(inputs built as the runtime builds them) + ``StateMachine.apply``.  The vehicle is the
ideal differential-drive model driving the paper's U-turn (restarted when the
path is finished); the model and the record construction are outside the timed
region.  First it prints the closed-loop comparison of the controllers on the
same ideal model (recovery, tracking error, chatter).  Reference measured in
the same run: one scikit-fuzzy inference of the FUZZY controller's rule base
(what the lookup table replaces).

    .venv/bin/python benchmarks/control_step.py [--iterations 20000]
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import time
import warnings

import numpy as np

from daemon.config import Config, ControlConfig, GnssConfig, VehicleConfig
from daemon.core.control import CONTROLLERS, VehicleState, effective_gauge_m, make_controller, mix
from daemon.core.estimation import GnssPositionENU, PoseEstimator
from daemon.core.guidance import PathTracker, PoseInput
from daemon.core.metrics import chattering, recovery
from daemon.core.modes import StateMachine
from daemon.core.safety import SafetyInputs, SafetySupervisor
from daemon.paths.model import ReferencePath
from drivers.freshness import LinkStatus
from drivers.values import (
    DriveMode,
    GnssVelocity,
    ImuSample,
    MachineState,
    MotorFaults,
    TrackFeedback,
)
from hil import scenarios

BUDGET_MS = 0.3
TARGET_MS = 0.15
DT = 0.02
GNSS_EVERY = 5


def time_controller(name: str, cfg: Config, iterations: int) -> tuple[list[float], int]:
    """Step times in ms, and how many times the U-turn was completed."""
    vehicle: VehicleConfig = cfg.vehicle
    scenario = scenarios.uturn(cfg.control.speed_mps, vehicle.max_lateral_accel_mps2)
    gauge = effective_gauge_m(vehicle, cfg.control)
    controller = make_controller(name, cfg.control)
    estimator = PoseEstimator.from_config(cfg)
    tracker = PathTracker(scenario.path, cfg.guidance, vehicle, cfg.control.speed_mps)
    e, n, h = scenario.start_e, scenario.start_n, scenario.start_heading
    v = w = 0.0
    t = 0.0
    estimator.predict(t, None, None)
    estimator.correct_position(GnssPositionENU(t, e, n, 4))
    supervisor = SafetySupervisor(cfg)
    sm = StateMachine()
    ok = LinkStatus.OK
    samples: list[float] = []
    laps = 0
    perf = time.perf_counter_ns
    for k in range(iterations):
        t += DT
        fb = TrackFeedback(t, v - 0.5 * w * gauge, v + 0.5 * w * gauge, MotorFaults.NONE,
                           DriveMode.DRIVE)
        imu = ImuSample(t, (0.0, 0.0, 9.81), (0.0, 0.0, w))
        fix = vel = None
        if k % GNSS_EVERY == 0:
            fix = GnssPositionENU(t, e, n, 4, 1.0)
            course = (90.0 - math.degrees(h)) % 360.0
            vel = GnssVelocity(t, course, max(v, 0.3), True, "VTG")
        t0 = perf()
        estimator.predict(t, fb, imu)
        if fix is not None and vel is not None:
            estimator.correct_position(fix)
            estimator.correct_course(vel)
        pose = estimator.pose
        err = tracker.update(pose)
        out = controller.step(err, VehicleState(pose.speed, pose.yaw_rate), DT)
        tracks = mix(out, gauge, vehicle.max_track_speed_mps)
        verdict = supervisor.evaluate(SafetyInputs(
            state=MachineState.FOLLOWING, gnss_t_rx=t, fix_quality=4, correction_age_s=1.0,
            imu=ok, track_fb=ok, remote=ok, motor_faults=fb.faults, remote_estop=False,
            can_bus_fault=False, estimator_valid=pose.valid,
            gnss_jump_streak=estimator.jump_streak, overrun_streak=0, xte_m=err.xte), t)
        sm.apply(verdict)
        samples.append((perf() - t0) / 1e6)
        v = 0.5 * (tracks.left_mps + tracks.right_mps)
        w = (tracks.right_mps - tracks.left_mps) / gauge
        h += w * DT
        e += v * DT * math.cos(h - 0.5 * w * DT)
        n += v * DT * math.sin(h - 0.5 * w * DT)
        if err.finished:
            laps += 1
            tracker = PathTracker(scenario.path, cfg.guidance, vehicle, cfg.control.speed_mps)
            controller.reset()
            e, n, h = scenario.start_e, scenario.start_n, scenario.start_heading
            estimator.reset()
            estimator.predict(t, None, None)
            estimator.correct_position(GnssPositionENU(t, e, n, 4))
    return samples, laps


Row = tuple[float, float, float, float, float]  # t, xte, heading error, s, omega


def closed_loop(name: str, cfg: Config, path: ReferencePath, start: tuple[float, float, float],
                t_max: float) -> list[Row]:
    """(t, xte, heading error, s, omega) per tick on the ideal model with the true pose."""
    vehicle = cfg.vehicle
    controller = make_controller(name, cfg.control)
    tracker = PathTracker(path, cfg.guidance, vehicle, cfg.control.speed_mps)
    e, n, h = start
    v = w = 0.0
    rows = []
    for k in range(int(t_max / DT)):
        err = tracker.update(PoseInput(e, n, h, v))
        if err.finished:
            break
        out = controller.step(err, VehicleState(v, w), DT)
        tracks = mix(out, vehicle.track_gauge_m, vehicle.max_track_speed_mps)
        v = 0.5 * (tracks.left_mps + tracks.right_mps)
        w = (tracks.right_mps - tracks.left_mps) / vehicle.track_gauge_m
        h += w * DT
        e += v * DT * math.cos(h - 0.5 * w * DT)
        n += v * DT * math.sin(h - 0.5 * w * DT)
        rows.append((k * DT, err.xte, err.heading_error, err.s, out.omega))
    return rows


def recovery_s(rows: list[Row], t0: float) -> float:
    """:func:`daemon.core.metrics.recovery` time from t0 (|xte| < 5 cm for 1 s); inf: none."""
    a = np.array(rows)
    rec = recovery(a[:, 0], a[:, 1], t0)
    return math.inf if rec.time_s is None else rec.time_s


def chatter(rows: list[Row], t0: float) -> float:
    """:func:`daemon.core.metrics.chattering` from t0 to the end."""
    a = np.array([r for r in rows if r[0] >= t0])
    return chattering(a[:, 0], a[:, 4])


def print_comparison(cfg: Config) -> None:
    uturn = scenarios.uturn(cfg.control.speed_mps, cfg.vehicle.max_lateral_accel_mps2)
    s_turn = uturn.turn_start_s or 0.0
    line = scenarios.offset(cfg.control.speed_mps)
    print("closed loop on the ideal differential-drive model (true pose), paper Table 2 vehicle;")
    print("recovery = daemon.core.metrics.recovery (|xte| < 5 cm held 1 s); chatter = TV(omega)/s")
    header = (f"{'controller':<12} {'offset rec s':>12} {'turn-entry rec s':>16} "
              f"{'U-turn rec s':>12} {'U-turn max|xte| m':>17} {'chatter rad/s2':>14}")
    print(header)
    print("-" * len(header))
    for name in CONTROLLERS:
        straight = closed_loop(name, cfg, line.path, (2.0, 0.3, math.radians(10.0)), 30.0)
        entry = closed_loop(name, cfg, uturn.path, (25.0, -9.7, math.radians(10.0)), 30.0)
        full = closed_loop(name, cfg, uturn.path, (uturn.start_e, uturn.start_n,
                                                   uturn.start_heading), 200.0)
        t_turn = next(r[0] for r in full if r[3] >= s_turn)
        print(f"{name:<12} {recovery_s(straight, 0.0):12.2f} {recovery_s(entry, 0.0):16.2f} "
              f"{recovery_s(full, t_turn):12.2f} {max(abs(r[1]) for r in full):17.3f} "
              f"{chatter(full, t_turn):14.3f}")
    print()


def skfuzzy_reference_ms(repeats: int = 20) -> float:
    """Median time of one scikit-fuzzy inference of the FUZZY rule base."""
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    import skfuzzy
    from skfuzzy import control as ctrl

    from daemon.core.control.mamdani import INPUT_SETS, OUTPUT_UNIVERSE, PD_RULES

    universe = np.linspace(-3.0, 3.0, 601)
    e = ctrl.Antecedent(universe, "e")
    de = ctrl.Antecedent(universe, "de")
    u = ctrl.Consequent(OUTPUT_UNIVERSE, "u")
    for var in (e, de, u):
        for i, p in enumerate(INPUT_SETS.peaks):
            var[f"t{i}"] = skfuzzy.trimf(var.universe, [p - 1.0, p, p + 1.0])
    rules = [ctrl.Rule(e[f"t{i}"] & de[f"t{j}"], u[f"t{PD_RULES[i][j]}"])
             for i in range(7) for j in range(7)]
    sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))
    times = []
    for k in range(repeats):
        sim.input["e"] = -2.0 + 0.2 * k
        sim.input["de"] = 0.7
        t0 = time.perf_counter_ns()
        sim.compute()
        times.append((time.perf_counter_ns() - t0) / 1e6)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=20_000)
    args = parser.parse_args()
    cfg = Config(vehicle=VehicleConfig(track_gauge_m=0.68, track_length_m=1.04),
                 gnss=GnssConfig(antenna_forward_m=0.0, latency_s=0.05),
                 control=ControlConfig(speed_mps=0.5))
    print_comparison(cfg)
    reference = skfuzzy_reference_ms()
    print(f"control step, {args.iterations} iterations per controller, 50 Hz, GNSS every "
          f"{GNSS_EVERY}th tick; gc disabled while timing")
    print(f"reference: one scikit-fuzzy inference = {reference:.2f} ms (median)")
    print()
    header = (f"{'controller':<12} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
              f"{'p99/budget':>10} {'p99 vs 0.15':>11} {'skfuzzy/p50':>11} {'U-turns':>7}")
    print(header)
    print("-" * len(header))
    for name in CONTROLLERS:
        gc.collect()
        gc.disable()
        try:
            samples, laps = time_controller(name, cfg, args.iterations)
        finally:
            gc.enable()
        samples.sort()
        p50 = samples[len(samples) // 2]
        p99 = samples[int(len(samples) * 0.99)]
        verdict = "ok" if p99 < TARGET_MS else "OVER"
        print(f"{name:<12} {p50:8.4f} {p99:8.4f} {samples[-1]:8.3f} {p99 / BUDGET_MS:10.2f} "
              f"{verdict:>11} {reference / p50:11.0f} {laps:7d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
