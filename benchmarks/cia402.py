"""The CiA 402 adapter against the native one (the reference), in the in-process SIL.

Three tables, everything measured in this run:

1. tracking: the straight, U-turn and orchard scenarios (as ``mowerctl sim`` builds them),
   each seed once per adapter (``[tracks] adapter`` mowerd, then cia402; the same plant,
   its motor-controller front end the native controller or the CiA 402 drives); steady xte
   RMS, its ratio to the native run of the same seed (target: within 10 %), completed;
2. stops: feedback loss, a motor fault, the REMOTE_CMD e-stop and a dead mowerd (its loop
   stops: only the device's own timeout acts), seconds from the event to rest, worst over
   the seeds, against ``safety.stop_within_s``;
3. cost per control period on this machine: the adapter's command plus decoding one
   period's feedback (native: TRACK_CMD + TRACK_FB; cia402: two RPDOs + heartbeat, two
   TPDOs + heartbeats), p50 / p90 in µs (p99 is the shared machine's preemption, ~10 ms
   slices, not the code), and the ratio to native.

    .venv/bin/python benchmarks/cia402.py [--seeds 104 105 106] [--scenarios straight uturn orchard]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import can
import numpy as np

from daemon.cli.sim import scenario_config
from daemon.config import Config, load_config
from daemon.core.loop import GuidanceCore
from daemon.core.tracks import cia402_settings
from daemon.planning import plan_demo_orchard
from daemon.service.logs import configure_logging
from dbc import load_database
from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.cia402_tracks import Cia402Drive
from drivers.e2e import E2ECodec
from drivers.native_drive import NativeDrive
from drivers.tracks import TrackLimits
from drivers.values import DriveMode
from hil import scenarios
from hil.plant.cia402_drive import Cia402Drives
from hil.plant.drive_models import Cia402DriveParams, drive_model_for
from hil.plant.noise import NormalStream
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.scenarios import Scenario
from hil.sil import SilOptions, SilResult, parse_faults, run_sil

SIL_TOML = Path(__file__).resolve().parent.parent / "daemon" / "examples" / "sil.toml"
ADAPTERS = ("mowerd", "cia402")
T_EVENT = 6.0  # the machine follows at full speed by then
STOPS = ("feedback-loss", "motor-overcurrent", "estop", "mowerd dies")
TOLERANCE = 0.10


def configs(base: Config, scenario: str) -> dict[str, Config]:
    cfg = scenario_config(base, scenario, None, None)
    return {a: dataclasses.replace(cfg, tracks=dataclasses.replace(cfg.tracks, adapter=a))
            for a in ADAPTERS}


def build(name: str, cfg: Config) -> tuple[Scenario, PlantParams]:
    """The scenario and plant ``mowerctl sim --scenario NAME`` runs."""
    speed = cfg.control.speed_mps
    if name == "orchard":
        return scenarios.from_path("orchard", plan_demo_orchard(cfg.vehicle, speed)), \
            PlantParams.g33()
    scenario = getattr(scenarios, name)(speed_mps=speed,
                                        lat_accel=cfg.vehicle.max_lateral_accel_mps2)
    return scenario, PlantParams.paper_sim() if name == "uturn" else PlantParams.g33()


def tracking(base: Config, names: Sequence[str], seeds: Sequence[int]) -> None:
    print("## tracking: steady xte RMS, cia402 against native (same scenario, plant, seed)\n")
    print("| scenario | seed | native steady xte (cm) | cia402 (cm) | ratio | within 10 % "
          "| completed native / cia402 | CPU s native / cia402 |")
    print("|---|---|---|---|---|---|---|---|")
    for name in names:
        cfgs = configs(base, name)
        for seed in seeds:
            res: dict[str, SilResult] = {}
            cpu: dict[str, float] = {}
            for adapter, cfg in cfgs.items():
                scenario, plant = build(name, cfg)
                t0 = time.process_time()
                res[adapter] = run_sil(cfg, scenario, plant, SilOptions(seed=seed))
                cpu[adapter] = time.process_time() - t0
            ref = res["mowerd"].metrics["steady_xte_rms_m"]
            got = res["cia402"].metrics["steady_xte_rms_m"]
            ratio = got / ref if ref else math.nan
            print(f"| {name} | {seed} | {100 * ref:.2f} | {100 * got:.2f} | {ratio:.3f} | "
                  f"{'yes' if abs(ratio - 1.0) <= TOLERANCE else 'NO'} | "
                  f"{res['mowerd'].completed} / {res['cia402'].completed} | "
                  f"{cpu['mowerd']:.1f} / {cpu['cia402']:.1f} |", flush=True)
    print()


def _stop_after(cfg: Config, event: str, seed: int) -> float | None:
    scenario, plant = build("straight", cfg)
    if event != "mowerd dies":
        result = run_sil(cfg, scenario, plant, SilOptions(
            seed=seed, faults=parse_faults([f"{event}@{T_EVENT}"]),
            max_duration_s=T_EVENT + 4.0))
        return result.faults[0]["stopped_after_s"]
    seen: dict[str, float] = {}

    def die(core: GuidanceCore, plant: Plant, now: float) -> None:
        if now >= T_EVENT and "dead" not in seen:
            seen["dead"] = now
            core.step = _silent  # type: ignore[method-assign]
        elif "dead" in seen and "rest" not in seen and \
                math.hypot(plant.truth.vx, plant.truth.vy) < 0.01:
            seen["rest"] = now

    run_sil(cfg, scenario, plant, SilOptions(seed=seed, max_duration_s=T_EVENT + 3.0,
                                             end_at_rest_s=None), on_tick=die)
    return seen["rest"] - seen["dead"] if "rest" in seen else None


def _silent(now: float) -> None:
    """A dead daemon's period: nothing."""


def stops(base: Config, seeds: Sequence[int]) -> None:
    cfgs = configs(base, "straight")
    limit = base.safety.stop_within_s
    print(f"## stops on the straight at {base.control.speed_mps:g} m/s: event to rest, worst of "
          f"seeds {', '.join(map(str, seeds))} (limit safety.stop_within_s = {limit:g} s)\n")
    print("| event | native (s) | cia402 (s) | cia402 within the limit |")
    print("|---|---|---|---|")
    for event in STOPS:
        worst: dict[str, float | None] = {}
        for adapter, cfg in cfgs.items():
            times = [_stop_after(cfg, event, seed) for seed in seeds]
            worst[adapter] = None if None in times else max(t for t in times if t is not None)
        cells = [("did not stop" if w is None else f"{w:.2f}") for w in worst.values()]
        ok = worst["cia402"] is not None and worst["cia402"] <= limit
        print(f"| {event} | {cells[0]} | {cells[1]} | {'yes' if ok else 'NO'} |", flush=True)
    print()


def _timed(periods: int, step: Callable[[int], None]) -> tuple[float, float]:
    samples = np.empty(periods)
    for k in range(periods):
        t0 = time.perf_counter_ns()
        step(k)
        samples[k] = time.perf_counter_ns() - t0
    return float(np.percentile(samples, 50)) / 1e3, float(np.percentile(samples, 90)) / 1e3


def cost(base: Config, periods: int) -> None:
    v = base.vehicle
    limits = TrackLimits(v.max_track_speed_mps, v.max_accel_mps2, v.max_decel_mps2)
    inputs = CanInputs(InputTimeouts(base.timeouts.imu_s, base.timeouts.track_fb_s, 0.0))
    native = NativeDrive(limits, inputs)
    codec = E2ECodec(load_database())
    signals = {"LeftSpeed": 0.5, "RightSpeed": 0.5, "ActualMode": 1, "FaultOvercurrent": 0,
               "FaultStall": 0, "FaultOverTemp": 0, "FaultCmdTimeout": 0}
    fbs = [can.Message(arbitration_id=codec.frame_id("TRACK_FB"), is_extended_id=False,
                       data=codec.encode("TRACK_FB", signals, counter)) for counter in range(16)]

    def native_step(k: int) -> None:
        native.command(0.5, 0.5, DriveMode.DRIVE, 0.02)
        inputs.feed(fbs[k % 16], 0.02 * k)
        native.feedback  # noqa: B018

    cfg = dataclasses.replace(base, tracks=dataclasses.replace(base.tracks, adapter="cia402"))
    drive = Cia402Drive(limits, cia402_settings(cfg))
    params = drive_model_for(cfg)
    assert isinstance(params, Cia402DriveParams)
    drives = Cia402Drives(params, NormalStream(np.random.default_rng(0)), 50.0)
    replies: list[can.Message] = []
    for k in range(100):  # bring-up and enable, then one period's replies kept
        t = 0.02 * k
        for msg in drive.command(0.5, 0.5, DriveMode.DRIVE if k > 60 else DriveMode.STOP,
                                 0.02) or []:
            drives.receive(msg.arbitration_id, bytes(msg.data), t)
        drives.targets(t)
        replies = [can.Message(arbitration_id=i, data=d, is_extended_id=False)
                   for i, d in drives.emit(k, 0.5, 0.5)] or replies
        for msg in replies:
            drive.feed(msg, t)

    def cia_step(k: int) -> None:
        drive.command(0.5, 0.5, DriveMode.DRIVE, 0.02)
        for msg in replies:
            drive.feed(msg, 2.0 + 0.02 * k)
        drive.feedback  # noqa: B018

    results = {"mowerd": _timed(periods, native_step), "cia402": _timed(periods, cia_step)}
    print(f"## cost per control period ({periods} periods; command + one period's feedback)\n")
    print("| adapter | frames out / in | p50 (µs) | p90 (µs) | p50 ratio to native |")
    print("|---|---|---|---|---|")
    ref = results["mowerd"][0]
    counts = {"mowerd": "1 / 1", "cia402": f"2-3 / {len(replies)}"}
    for adapter, (p50, p90) in results.items():
        print(f"| {adapter} | {counts[adapter]} | {p50:.1f} | {p90:.1f} | {p50 / ref:.2f} |")
    print()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[104, 105, 106])
    ap.add_argument("--scenarios", nargs="+", default=["straight", "uturn", "orchard"],
                    choices=["straight", "uturn", "orchard"])
    ap.add_argument("--periods", type=int, default=5000)
    args = ap.parse_args(argv)
    configure_logging("warning")
    logging.getLogger().setLevel(logging.WARNING)
    base = load_config(SIL_TOML)
    print(f"load average at start: {', '.join(f'{x:.1f}' for x in _load())}\n")
    cost(base, args.periods)
    tracking(base, args.scenarios, args.seeds)
    stops(base, args.seeds)
    return 0


def _load() -> tuple[float, float, float]:
    import os
    return os.getloadavg()


if __name__ == "__main__":
    raise SystemExit(main())
