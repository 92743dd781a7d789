"""Every track-drive adapter against the native one in the in-process SIL (issue 14).

Each run is the daemon's real loop with ``tracks.adapter`` mowerd (the reference, measured
in the same run), odrive or vesc, against the same plant (the G33, RTK noise 1.5 cm at
10 Hz) with that adapter's device model in front of the drives, on the same seeds:

* tracking: the ``straight``, ``uturn`` and ``orchard`` scenarios at ``--speed``: completed,
  steady xte RMS (``daemon.core.metrics``, on truth) and its ratio to the native adapter's on
  the same seed (target: within 10 %);
* stop budget: ``gnss-dropout``, ``feedback-loss`` and ``estop`` at t = 12 s on the straight:
  time from the fault to true rest against ``safety.stop_within_s`` (target: the same
  verdicts as the native adapter);
* device-side stop: the adapter drives the device model at 0.5 m/s, then mowerd goes
  silent (killed): time to rest (the native controller's 200 ms timeout, the ODrive
  watchdog, the VESC app timeout).

    nice -n 19 .venv/bin/python benchmarks/adapters.py [--quick] [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from dataclasses import dataclass

import can

from daemon.cli.sim import DEFAULT_CONFIG, scenario_config
from daemon.config import Config, load_config
from daemon.core.tracks import ADAPTERS, make_track_drive
from daemon.planning import plan_demo_orchard
from daemon.service.logs import configure_logging
from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.values import DriveMode
from hil import scenarios
from hil.plant.drive_models import bus_id, plant_id
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.scenarios import Scenario
from hil.sil import SilOptions, parse_faults, plant_params_for, run_sil

REFERENCE = "mowerd"
SCENARIOS = ("straight", "uturn", "orchard")
STOP_FAULTS = ("gnss-dropout", "feedback-loss", "estop")
FAULT_AT_S = 12.0
XTE_TARGET = 0.10  # steady xte RMS within 10 % of the native adapter's
KILL_AT_S = 4.0
KILL_SPEED_MPS = 0.5
DT = 0.02


def config(adapter: str, scenario: str, speed: float) -> Config:
    cfg = scenario_config(load_config(DEFAULT_CONFIG), scenario, "fsmc", speed)
    return dataclasses.replace(cfg, tracks=dataclasses.replace(cfg.tracks, adapter=adapter))


def scenario_for(cfg: Config, name: str) -> Scenario:
    speed, lat = cfg.control.speed_mps, cfg.vehicle.max_lateral_accel_mps2
    if name == "orchard":
        return scenarios.from_path("orchard", plan_demo_orchard(cfg.vehicle, speed))
    return getattr(scenarios, name)(speed_mps=speed, lat_accel=lat)


def options(seed: int, faults: tuple[str, ...] = ()) -> SilOptions:
    return SilOptions(seed=seed, faults=parse_faults(faults), gnss_sigma_m=0.015,
                      gnss_latency_s=0.05, gnss_rate_hz=10.0)


@dataclass(frozen=True)
class Tracking:
    completed: bool
    steady: float  # steady xte RMS, m
    xte_max: float


def tracking(adapter: str, name: str, speed: float, seed: int) -> Tracking:
    cfg = config(adapter, name, speed)
    s = run_sil(cfg, scenario_for(cfg, name), PlantParams.g33(), options(seed)).summary()
    return Tracking(bool(s["completed"]), float(s["steady_xte_rms_m"]), float(s["xte_max_m"]))


def stop_after(adapter: str, kind: str, speed: float, seed: int) -> tuple[float | None, float]:
    cfg = config(adapter, "straight", speed)
    result = run_sil(cfg, scenario_for(cfg, "straight"), PlantParams.g33(),
                     options(seed, (f"{kind}@{FAULT_AT_S}",)))
    return result.faults[0]["stopped_after_s"], cfg.safety.stop_within_s


def device_stop(adapter: str) -> float:
    """Seconds from mowerd's last frame to the tracks at rest (< 0.01 m/s)."""
    cfg = config(adapter, "straight", KILL_SPEED_MPS)
    plant = Plant(plant_params_for(cfg, PlantParams.g33()), seed=1, keep_truth=False)
    inputs = CanInputs(InputTimeouts(0.05, 0.1, 0.0))
    drive = make_track_drive(cfg, inputs)
    t = 0.0
    while t < KILL_AT_S:
        for _, fid, data in plant.advance(t).can_frames:
            arb, ext = bus_id(fid)
            msg = can.Message(arbitration_id=arb, is_extended_id=ext, data=data)
            if not drive.feed(msg, t):
                inputs.feed(msg, t)
        mode = DriveMode.STOP if t < 0.3 else DriveMode.DRIVE
        for f in drive.command(KILL_SPEED_MPS, KILL_SPEED_MPS, mode, DT) or []:
            plant.receive(plant_id(f.arbitration_id, f.is_extended_id), bytes(f.data), t)
        t += DT
    killed = t
    while max(abs(plant.vehicle.v_left), abs(plant.vehicle.v_right)) >= 0.01:
        t += DT
        plant.advance(t)
    return t - killed


def _f(x: object, fmt: str = "{:.4f}") -> str:
    return "-" if x is None else fmt.format(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--speed", type=float, default=1.0, help="m/s (default 1.0)")
    args = ap.parse_args()
    configure_logging("warning")
    seeds = args.seeds[:1] if args.quick else args.seeds
    adapters = [REFERENCE, *(a for a in ADAPTERS if a != REFERENCE)]
    cpu0 = time.process_time()

    print(f"## tracking at {args.speed:g} m/s, F-SMC, G33 plant, seeds {seeds}; "
          f"ratio: steady xte RMS / {REFERENCE}'s on the same seed (target <= "
          f"{1 + XTE_TARGET:.2f})\n")
    print("| scenario | adapter | completed | steady xte RMS m (mean) | worst seed | "
          "ratio (worst seed) | xte max m | target |")
    print("|---|---|---|---|---|---|---|---|")
    for name in SCENARIOS:
        runs = {a: [tracking(a, name, args.speed, s) for s in seeds] for a in adapters}
        ref = [r.steady for r in runs[REFERENCE]]
        for a in adapters:
            steady = [r.steady for r in runs[a]]
            ratios = [x / y for x, y in zip(steady, ref, strict=True)]
            worst = max(ratios, key=lambda q: abs(q - 1.0))
            done = sum(r.completed for r in runs[a])
            met = all(abs(q - 1.0) <= XTE_TARGET for q in ratios) and done == len(seeds)
            print(f"| {name} | {a} | {done}/{len(seeds)} | {statistics.mean(steady):.4f} | "
                  f"{max(steady):.4f} | {worst:.3f} | "
                  f"{max(r.xte_max for r in runs[a]):.3f} | "
                  f"{'reference' if a == REFERENCE else 'met' if met else 'NOT met'} |")

    print(f"\n## stop budget: fault at t = {FAULT_AT_S:g} s on the straight at {args.speed:g} m/s; "
          "seconds to true rest (worst seed), limit safety.stop_within_s\n")
    print("| fault | " + " | ".join(adapters) + " | limit s | same verdicts |")
    print("|---|" + "---|" * len(adapters) + "---|---|")
    for kind in STOP_FAULTS:
        slowest: dict[str, float | None] = {}
        limit = 0.0
        for a in adapters:
            stops = []
            for seed in seeds:
                stopped, limit = stop_after(a, kind, args.speed, seed)
                stops.append(stopped)
            slowest[a] = None if None in stops else max(x for x in stops if x is not None)
        verdict = {a: (x := slowest[a]) is not None and x <= limit for a in adapters}
        same = all(v == verdict[REFERENCE] for v in verdict.values())
        print(f"| {kind} | " + " | ".join(_f(slowest[a], "{:.2f}") for a in adapters)
              + f" | {limit:g} | {'yes' if same else 'NO'} |")

    print(f"\n## device-side stop: driven at {KILL_SPEED_MPS} m/s, then mowerd silent "
          "(killed); seconds to rest\n")
    print("| adapter | device timeout | to rest s | ratio to " + REFERENCE + " |")
    print("|---|---|---|---|")
    ref_stop = device_stop(REFERENCE)
    for a in adapters:
        s = ref_stop if a == REFERENCE else device_stop(a)
        cfg = load_config(DEFAULT_CONFIG).tracks
        timeout = {"mowerd": "TRACK_CMD 200 ms",
                   "odrive": f"watchdog {cfg.odrive.watchdog_timeout_s:g} s",
                   "vesc": f"app timeout {cfg.vesc.app_timeout_s:g} s",
                   "cia402": f"heartbeat consumer {cfg.cia402.consumer_ms} ms"}.get(a, "-")
        print(f"| {a} | {timeout} | {s:.2f} | {s / ref_stop:.2f} |")
    print(f"\nCPU {time.process_time() - cpu0:.1f} s")


if __name__ == "__main__":
    main()
