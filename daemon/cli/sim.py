"""``mowerctl sim``: drive a scenario in the in-process SIL (real daemon code, simulated plant).

Prints the run's summary (``--json``: one object).  Each ``--fault`` is reported with
``injected`` (false: the run ended before its time, also warned about on stderr) and
``stopped_after_s``: seconds from the injection until the machine was at rest, halted
(FAULT, ESTOP, ...); null when it did not stop for it (it crept on, or finished the path).
Every output (``--db``, ``--record``, ``--report``) is checked before the run.  Exit 0 ok,
1 an output lost records during the run (named on stderr), 2 bad arguments, config or
path file, or an output that cannot be written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from daemon.config import Config, ConfigError, checked, load_config
from daemon.core.control import CONTROLLERS
from daemon.core.tracks import ADAPTERS

if TYPE_CHECKING:
    from daemon.telemetry.writer import TelemetryWriter
    from hil.plant.injection import FaultSpec
    from hil.scenarios import Scenario
    from hil.sil import SilResult

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "examples" / "sil.toml"


def add_parser(sub: argparse._SubParsersAction) -> None:
    from hil.scenarios import SCENARIOS
    from hil.sil import SIM_FAULTS

    p = sub.add_parser("sim", help="run a scenario in the in-process SIL",
                       description=__doc__)
    p.add_argument("--scenario", choices=SCENARIOS, default="uturn",
                   help="built-in path and plant (default uturn: the paper's Table 2 U-turn "
                        "on its ideal plant; the others on the G33 plant with slip)")
    p.add_argument("--path", type=Path, help="follow this path file instead of the scenario's")
    p.add_argument("--tracks", choices=tuple(ADAPTERS), default=None, metavar="ADAPTER",
                   help="track-drive adapter and its SIL device model (default: the config's "
                   f"tracks.adapter; one of {', '.join(ADAPTERS)})")
    p.add_argument("--controller", choices=tuple(CONTROLLERS), default=None,
                   help="path tracking controller (default: the config's, fsmc)")
    p.add_argument("--speed", type=float, metavar="M_S", help="nominal speed, m/s")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the simulated noise and disturbances (RTK position noise, "
                        "slip, sensors): the same seed gives the same run (default 0)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@T[+DUR]",
                   help=f"inject a fault; kinds: {', '.join(SIM_FAULTS)}")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                   help="daemon config (default: the bundled SIL config)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--report", type=Path, metavar="DIR",
                   help="write plots, summary.json and truth.csv")
    p.add_argument("--db", type=Path, metavar="FILE", help="record the run into a telemetry db")
    p.add_argument("--record", type=Path, metavar="DIR",
                   help="record every CAN frame and the raw GNSS bytes (for mowerctl replay)")
    p.add_argument("--record-format", choices=("blf", "log"), default="log",
                   help="CAN recording format (default: candump .log)")
    p.add_argument("--imu", choices=("can", "witmotion"), default="can",
                   help="the plant's IMU: the DBC's IMU frames (default), or a WitMotion "
                        "serial sensor on a pty that the daemon reads (docs/imu.md)")
    p.add_argument("--single-antenna", action="store_true",
                   help="a receiver without HDT: the operator starts with the alignment creep "
                        "(align) once the gyro is calibrated at standstill")
    p.set_defaults(func=run)


def _fail(msg: str) -> int:
    print(f"mowerctl sim: {msg}", file=sys.stderr)
    return 2


def scenario_config(cfg: Config, scenario: str, controller: str | None,
                    speed: float | None) -> Config:
    """The config a scenario runs with: the paper's Table 2 machine for ``uturn``."""
    vehicle = cfg.vehicle
    if scenario == "uturn":
        vehicle = dataclasses.replace(vehicle, track_gauge_m=0.68, track_length_m=1.04)
    control = cfg.control
    if controller is not None:
        control = dataclasses.replace(control, controller=controller)
    if speed is not None:
        control = dataclasses.replace(control, speed_mps=speed)
        if speed > vehicle.max_speed_mps:
            vehicle = dataclasses.replace(vehicle, max_speed_mps=speed)
    return dataclasses.replace(cfg, vehicle=vehicle, control=control)


def run(args: argparse.Namespace) -> int:
    from hil.sil import parse_faults

    if args.speed is not None and not 0.05 <= args.speed <= 3.0:
        return _fail(f"--speed {args.speed}: allowed range [0.05, 3.0] m/s")
    try:
        faults = parse_faults(args.fault)
    except ValueError as exc:
        return _fail(str(exc))
    try:
        base = load_config(args.config)
        cfg = scenario_config(base, args.scenario, args.controller, args.speed)
        if args.tracks is not None:  # the adapter's own checks too (ids, drivetrain, budget)
            cfg = checked(dataclasses.replace(cfg, tracks=dataclasses.replace(
                cfg.tracks, adapter=args.tracks)), f"{args.config} with --tracks {args.tracks}")
    except ConfigError as exc:
        return _fail("\n".join([f"config {exc.source}:", *exc.errors]))
    if cfg.vehicle.max_speed_mps > cfg.vehicle.max_track_speed_mps:
        return _fail(f"--speed {args.speed}: above the track speed limit "
                     f"{cfg.vehicle.max_track_speed_mps} m/s")
    # every output is checked before the run: a run of minutes must not end in "cannot write"
    for option, directory in (("--report", args.report), ("--record", args.record)):
        problem = None if directory is None else _unwritable_directory(directory)
        if problem is not None:
            return _fail(f"{option} {directory}: {problem}")
    writer = None
    if args.db is not None:
        from daemon.telemetry.writer import TelemetryWriter
        writer = TelemetryWriter(args.db, cfg.telemetry)
        writer.start()  # waits for the first open
        if not writer.healthy:
            writer.close()
            return _fail(f"--db {args.db}: {writer.degraded_reason}")
    try:
        return _run(args, cfg, faults, writer)
    finally:
        if writer is not None:
            writer.close()


def _unwritable_directory(directory: Path) -> str | None:
    """Why files cannot be written into ``directory`` (created if missing), or None."""
    if directory.exists() and not directory.is_dir():
        return "exists and is not a directory"
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as exc:
        return f"cannot write there: {exc.strerror or exc}"
    return None


def _run(args: argparse.Namespace, cfg: Config, faults: tuple[FaultSpec, ...],
         writer: TelemetryWriter | None) -> int:
    """The run itself, once every output is known to be writable; the exit code."""
    from hil.plant.vehicle import PlantParams
    from hil.sil import SilOptions, run_sil

    try:
        scenario = _scenario(args, cfg)
    except ValueError as exc:
        return _fail(str(exc))
    logging.getLogger().setLevel(logging.WARNING)
    from daemon.service.logs import configure_logging
    configure_logging("warning")
    plant = PlantParams.paper_sim() if args.scenario == "uturn" and args.path is None \
        else PlantParams.g33()
    recorder = None
    if writer is not None:
        from daemon.telemetry.run_recorder import RunRecorder
        recorder = RunRecorder(writer, cfg, wall_clock=time.time)
    options = SilOptions(seed=args.seed, faults=faults, record_dir=args.record,
                         record_format=args.record_format, imu=args.imu,
                         dual_antenna=not args.single_antenna)
    result = run_sil(cfg, scenario, plant, options, observer=recorder)
    lost = _close_outputs(args, writer, result)
    _show(args, result)
    for problem in lost:
        print(f"mowerctl sim: {problem}", file=sys.stderr)
    return 1 if lost else 0


def _scenario(args: argparse.Namespace, cfg: Config) -> Scenario:
    """The path file's scenario, or the named one; ValueError saying why not."""
    from hil import scenarios

    if args.path is not None:
        from daemon.paths.codec import PathFileError, load_path
        try:
            path = load_path(args.path.read_bytes(), max_curvature=_max_curvature(cfg),
                             max_speed=cfg.vehicle.max_speed_mps,
                             reverse=cfg.vehicle.reverse_turns, pivot=cfg.vehicle.pivot_turns,
                             max_yaw_rate=cfg.control.max_yaw_rate_rps)
        except OSError as exc:
            raise ValueError(f"cannot read path file {args.path}: {exc.strerror or exc}") \
                from None
        except PathFileError as exc:
            raise ValueError(f"path file {args.path} refused: {exc}") from None
        return scenarios.from_path(args.path.stem, path)
    return named_scenario(args.scenario, cfg)


def named_scenario(name: str, cfg: Config) -> Scenario:
    """The built-in scenario ``name`` (hil.scenarios.SCENARIOS) at the config's speed;
    ``orchard`` is planned with IA* over the bundled demo orchard."""
    from hil import scenarios

    speed = cfg.control.speed_mps
    if name == "orchard":
        from daemon.planning import plan_demo_orchard
        return scenarios.from_path("orchard", plan_demo_orchard(cfg.vehicle, speed))
    return getattr(scenarios, name)(speed_mps=speed,
                                    lat_accel=cfg.vehicle.max_lateral_accel_mps2)


def _close_outputs(args: argparse.Namespace, writer: TelemetryWriter | None,
                   result: SilResult) -> list[str]:
    """Close the telemetry (a run cut by the time limit ends "aborted"); what was lost."""
    lost: list[str] = []
    if writer is not None:
        if writer.run_id is not None:  # the run hit the time limit while moving
            writer.end_run(result.duration_s, "aborted")
        writer.close()
        if writer.dropped or not writer.healthy:
            lost.append(f"--db {args.db}: {writer.dropped} records lost"
                        f" ({writer.degraded_reason or writer.last_error})")
    if result.recording_error is not None:
        lost.append(f"--record {args.record}: {result.recording_error}")
    return lost


def _show(args: argparse.Namespace, result: SilResult) -> None:
    """The report (--report), the summary (table or --json), faults never injected."""
    if args.report is not None:
        from daemon.telemetry.report import planned_field
        from hil.sil_report import write_report
        field, note = planned_field(result.path.planner)
        if note is not None:
            print(f"mowerctl sim: {note}", file=sys.stderr)
        write_report(result, args.report, field)
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        _print_table(summary)
    for fault in result.faults:
        if not fault["injected"]:
            print(f"mowerctl sim: warning: --fault {fault['kind']}@{fault['t']:g} was never "
                  f"injected: the run ended at {result.duration_s:.1f} s", file=sys.stderr)


def _max_curvature(cfg: Config) -> float:
    r = cfg.vehicle.min_turn_radius_m
    return 1.0 / r if r > 0 else float("inf")


def _print_table(summary: dict) -> None:
    rows = [(k, v) for k, v in summary.items() if k not in ("faults", "turn_deviation")]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    dev = summary.get("turn_deviation")
    if dev:
        print(f"{'turn_deviation':<{width}}  " + ", ".join(f"{k}={v}" for k, v in dev.items()))
    for f in summary["faults"]:
        outcome = ("never injected (the run ended first)" if not f["injected"] else
                   "did not stop for it" if f["stopped_after_s"] is None else
                   f"at rest after {f['stopped_after_s']} s")
        print(f"{'fault':<{width}}  {f['kind']} at {f['t']:g} s: {outcome}")
