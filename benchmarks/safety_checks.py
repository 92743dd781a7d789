"""Cost of the core's safety checks per call, against a reference measured in the same run.

Reference: ``dataclasses.replace`` of a :class:`~daemon.core.safety.SafetyInputs` (the
runtime builds one per tick).  Per tick: ``SafetySupervisor.evaluate``,
``ProgressMonitor.update`` (FOLLOWING), ``engage_point`` over one segment
(ARMED / PAUSED).  Per ``start`` request: ``engage_point`` over the acquire window
of the 60 m SIL path and over a whole 200,000-point path.

    .venv/bin/python benchmarks/safety_checks.py [--repeats 5] [--calls 20000]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from daemon.config import Config
from daemon.core.engage import engage_point
from daemon.core.progress import ProgressKind, ProgressMonitor, ProgressSample
from daemon.core.safety import SafetyInputs, SafetySupervisor
from drivers.freshness import LinkStatus
from drivers.values import MachineState, MotorFaults


def best_us(fn: Callable[[], object], calls: int, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--calls", type=int, default=20000)
    args = parser.parse_args()
    cfg = Config()
    inputs = SafetyInputs(
        state=MachineState.FOLLOWING, gnss_t_rx=99.95, fix_quality=4, correction_age_s=1.0,
        imu=LinkStatus.OK, track_fb=LinkStatus.OK, remote=LinkStatus.OK,
        motor_faults=MotorFaults.NONE, remote_estop=False, can_bus_fault=False,
        estimator_valid=True, gnss_jump_streak=0, overrun_streak=0, xte_m=0.05, past_end_m=-3.0)
    sup = SafetySupervisor(cfg)
    sup.evaluate(inputs, 95.0)
    mon = ProgressMonitor(cfg.safety, 0.75)
    tick = [0]

    def progress() -> object:
        tick[0] += 1
        t = 0.02 * tick[0]
        return mon.update(ProgressSample(t, ProgressKind.ALONG_PATH, 0.5 * t, 0.0, 0.5, 0.5, True))

    def line(n: int, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x = np.linspace(0.0, length, n)
        return x, np.zeros(n), x.copy(), np.zeros(n)

    sil = line(1201, 60.0)
    big = line(200_000, 10_000.0)
    rows = [
        ("dataclasses.replace(SafetyInputs) (reference)",
         lambda: dataclasses.replace(inputs, xte_m=0.06), args.calls),
        ("SafetySupervisor.evaluate, healthy", lambda: sup.evaluate(inputs, 100.0), args.calls),
        ("ProgressMonitor.update, per tick", progress, args.calls),
        ("engage_point, one segment (ARMED/PAUSED tick)",
         lambda: engage_point(*sil, 30.0, 0.1, 0.0, 30.0, 30.0), args.calls),
        ("engage_point, 5 m acquire window, 60 m path (start)",
         lambda: engage_point(*sil, 1.0, 0.1, 0.0, 0.0, 5.0), args.calls // 4),
        ("engage_point, whole 200,000-point path (start)",
         lambda: engage_point(*big, 1.0, 0.1, 0.0), max(args.calls // 500, 5)),
    ]
    ref = None
    print(f"{'operation':<52} {'us/call':>10} {'x ref':>8}")
    print("-" * 72)
    for name, fn, calls in rows:
        us = best_us(fn, calls, args.repeats)
        ref = ref or us
        print(f"{name:<52} {us:10.2f} {us / ref:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
