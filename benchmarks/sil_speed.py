"""Speed of the in-process SIL: a 10-minute simulated run, whole and split by stage.

Three runs of the same simulated time (``--seconds``, default 600) in this process:

1. the SIL itself (``hil.sil.run_sil``, ``laps`` scenario: ten laps of the 5 m
   circle, ``daemon/examples/sil.toml``), untouched: wall and CPU time;
2. the same run with every stage wrapped by an exclusive CPU-time account (a
   nested call charges the inner stage), for the split; the wrapping costs
   time of its own, so the split is given as shares and scaled to run 1;
3. the reference: the bare plant (``Plant.receive`` + ``Plant.advance``)
   replaying every frame the daemon sent it in run 2, at the same times.

CPU time is this process's (``time.process_time``); the machine is shared, so
wall time depends on the load average printed with it.

    .venv/bin/python benchmarks/sil_speed.py [--seconds 600] [--scenario laps]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any
from unittest import mock

from daemon.config import Config, load_config
from daemon.core.loop import GuidanceCore
from daemon.service.logs import configure_logging
from drivers.canbus import CanBus
from drivers.e2e import E2ECodec
from drivers.gnss.reader import GnssReader
from hil import scenarios
from hil.plant.gnss import GnssParams
from hil.plant.plant import Plant, SensorsConfig
from hil.plant.vehicle import PlantParams
from hil.plant.wires import NmeaPty
from hil.sil import SilOptions, SilResult, plant_params_for, run_sil

SIL_TOML = Path(__file__).resolve().parent.parent / "daemon" / "examples" / "sil.toml"
TARGET_WALL_S = 20.0  # issue 4 item 7: a 10-minute run finishes in <= 20 s here
HARNESS = "SIL harness (truth metrics, series, frames)"
# (class, method, stage); the innermost wrapped call is charged
STAGES: tuple[tuple[type, str, str], ...] = (
    (Plant, "advance", "plant (physics, sensors)"),
    (Plant, "receive", "plant (physics, sensors)"),
    (Plant, "remote_frame", "plant (physics, sensors)"),
    (GuidanceCore, "step", "daemon step (est., guidance, control, safety)"),
    (GuidanceCore, "request", "daemon step (est., guidance, control, safety)"),
    (E2ECodec, "encode", "E2E codec (cantools + CRC, both ends)"),
    (E2ECodec, "decode", "E2E codec (cantools + CRC, both ends)"),
    (CanBus, "send", "bus (python-can virtual, both ends)"),
    (CanBus, "poll", "bus (python-can virtual, both ends)"),
    (NmeaPty, "write", "GNSS wire (pty write + reader)"),
    (GnssReader, "poll", "GNSS wire (pty write + reader)"),
)


class StageAccount:
    """Exclusive CPU seconds per stage while wrapped methods run (the rest: ``HARNESS``)."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = defaultdict(float)
        self._stack = [HARNESS]
        self._t = time.process_time()
        self._saved: list[tuple[type, str, Callable[..., Any]]] = []

    def _charge(self) -> None:
        now = time.process_time()
        self.cpu[self._stack[-1]] += now - self._t
        self._t = now

    def wrap(self, cls: type, name: str, stage: str) -> None:
        original = getattr(cls, name)
        self._saved.append((cls, name, original))

        @functools.wraps(original)
        def timed(*args: Any, **kwargs: Any) -> Any:
            self._charge()
            self._stack.append(stage)
            try:
                return original(*args, **kwargs)
            finally:
                self._charge()
                self._stack.pop()

        setattr(cls, name, timed)

    def __enter__(self) -> StageAccount:
        for cls, name, stage in STAGES:
            self.wrap(cls, name, stage)
        self._t = time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self._charge()
        for cls, name, original in reversed(self._saved):
            setattr(cls, name, original)


def _setup(scenario: str) -> tuple[Config, scenarios.Scenario]:
    cfg = load_config(SIL_TOML)
    return cfg, getattr(scenarios, scenario)(speed_mps=cfg.control.speed_mps,
                                             lat_accel=cfg.vehicle.max_lateral_accel_mps2)


def sil_run(seconds: float, scenario: str, seed: int) -> tuple[SilResult, float, float]:
    """One SIL run of ``seconds``: (result, wall s, CPU s)."""
    cfg, sc = _setup(scenario)
    options = SilOptions(seed=seed, max_duration_s=seconds, end_at_rest_s=None)
    w0, c0 = time.perf_counter(), time.process_time()
    result = run_sil(cfg, sc, PlantParams.g33(), options)
    return result, time.perf_counter() - w0, time.process_time() - c0


def bare_plant(scenario: str, seed: int, frames: list[tuple[float, int, bytes]],
               ticks: list[float]) -> float:
    """CPU seconds of the SIL's plant alone, fed ``frames`` and advanced to each of ``ticks``."""
    cfg, sc = _setup(scenario)
    o = SilOptions(seed=seed)
    gnss = dataclasses.replace(GnssParams(), fixed_sigma_m=o.gnss_sigma_m,
                               latency_s=o.gnss_latency_s, rate_hz=o.gnss_rate_hz,
                               hdt=o.dual_antenna)
    plant = Plant(plant_params_for(cfg, PlantParams.g33()), SensorsConfig(gnss=gnss), seed=seed,
                  start=(sc.start_e, sc.start_n, sc.start_heading), keep_truth=False)
    i, n = 0, len(frames)
    c0 = time.process_time()
    for now in ticks:
        plant.advance(now)
        while i < n and frames[i][0] <= now:
            plant.receive(frames[i][1], frames[i][2], frames[i][0])
            i += 1
    return time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="simulated seconds per run")
    ap.add_argument("--scenario", default="laps",  # orchard needs the planner: not here
                    choices=[s for s in scenarios.SCENARIOS if s != "orchard"])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    configure_logging("warning")
    load_before = os.getloadavg()

    result, wall, cpu = sil_run(args.seconds, args.scenario, args.seed)
    sim = result.duration_s
    load_after = os.getloadavg()

    frames: list[tuple[float, int, bytes]] = []
    receive = Plant.receive

    def capture(plant: Plant, frame_id: int, data: bytes, t: float) -> None:
        frames.append((t, frame_id, bytes(data)))
        receive(plant, frame_id, data, t)

    with mock.patch.object(Plant, "receive", capture), StageAccount() as account:
        split_result, _, split_cpu = sil_run(args.seconds, args.scenario, args.seed)
    ticks = [float(t) for t in split_result.series["t"]]
    plant_cpu = bare_plant(args.scenario, args.seed, frames, ticks)

    print(f"in-process SIL, scenario {args.scenario!r} ({result.scenario}), seed {args.seed}, "
          f"{result.controller}, stop: {result.stop_reason}, "
          f"xte rms {result.metrics['xte_rms_m']} m")
    print(f"load average (1/5/15 min): before {_load(load_before)}, after {_load(load_after)}; "
          f"{os.cpu_count()} CPUs\n")
    print("| run | simulated s | wall s | CPU s | real-time factor (wall) "
          "| ms CPU per sim s | wall s per 10 sim min |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    print(f"| SIL | {sim:.1f} | {wall:.2f} | {cpu:.2f} | {sim / wall:.1f} | "
          f"{1e3 * cpu / sim:.2f} | {600 * wall / sim:.2f} |")
    plant_sim = ticks[-1]
    print(f"| reference: bare plant, same frames | {plant_sim:.1f} | | {plant_cpu:.2f} | | "
          f"{1e3 * plant_cpu / plant_sim:.2f} | |")
    print(f"\nSIL / bare plant (CPU): {cpu / sim / (plant_cpu / plant_sim):.2f}; "
          f"target {TARGET_WALL_S:.0f} s wall per 10 simulated minutes: "
          f"{'met' if 600 * wall / sim <= TARGET_WALL_S else 'NOT met'} in this run\n")
    total = sum(account.cpu.values())
    print(f"split (exclusive CPU, instrumented run: {split_cpu:.2f} s CPU, "
          f"scaled to the untouched run)\n")
    print("| stage | share | ms CPU per sim s |")
    print("|---|---:|---:|")
    for stage, spent in sorted(account.cpu.items(), key=lambda kv: -kv[1]):
        share = spent / total
        print(f"| {stage} | {100 * share:.1f} % | {1e3 * share * cpu / sim:.2f} |")


def _load(avg: tuple[float, float, float]) -> str:
    return "/".join(f"{x:.2f}" for x in avg)


if __name__ == "__main__":
    main()
