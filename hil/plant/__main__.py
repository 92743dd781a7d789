"""Standalone SIL plant process: the machine on a python-can bus and an NMEA pty.

    python -m hil.plant --can-interface socketcan --can-channel vcan0 \\
        --nmea-pty /tmp/mowerd-gnss [--seed N] [--truth-log FILE] [--start E,N,HEADING] \\
        [--origin LAT,LON] [--fault KIND@T[+DUR]] ... [--rate realtime|FACTOR]

Runs in real time (monotonic clock, absolute deadlines every ``--loop-period``,
5 ms by default; every period first takes all frames waiting on the bus, each
stamped with its receive time from the bus, so a plant that falls behind still
sees when each command really arrived), writes NMEA into a pty whose slave is symlinked at
``--nmea-pty``, and plays the operator remote (REMOTE_CMD at 20 Hz).  Line
commands on stdin inject faults while it runs (``help`` lists them).  SIGTERM or
SIGINT ends it cleanly.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import gc
import json
import math
import queue
import signal
import sys
import threading
import time
from importlib import resources
from pathlib import Path
from typing import TextIO

import can

from daemon.config import load_config
from hil.plant.drive_models import (
    ODriveModelParams,
    VescModelParams,
    bus_id,
    drive_model_for,
    plant_id,
)
from hil.plant.injection import PLANT_FAULTS, FaultSpec
from hil.plant.plant import Plant, SensorsConfig
from hil.plant.truth import TRUTH_COLUMNS
from hil.plant.vehicle import PlantParams
from hil.plant.wires import NmeaPty, Remote

LOOP_PERIOD_S = 0.005
SIL_CONFIG = Path(str(resources.files("daemon").joinpath("examples", "sil.toml")))  # mowerd's
REMOTE_PERIOD_S = 0.05
TRUTH_FLUSH_S = 0.1
HARNESS_FAULTS = ("estop",)  # played through REMOTE_CMD, not by the plant
COMMANDS_HELP = """commands (one per line):
  fault KIND [SECONDS]   switch a fault on (for SECONDS, default until cleared)
  clear KIND             switch a fault off
  badcrc FRAME [COUNT]   next COUNT frames of FRAME carry a wrong CRC
  jump FRAME             next FRAME frame skips a counter value
  remote pause|resume    one REMOTE_CMD with that bit set
  quit                   stop the plant
fault kinds: """ + ", ".join((*PLANT_FAULTS, *HARNESS_FAULTS))


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers")
    return values


def _fault(text: str) -> FaultSpec:
    try:
        return FaultSpec.parse(text, known=(*PLANT_FAULTS, *HARNESS_FAULTS))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _rate(text: str) -> float:
    if text == "realtime":
        return 1.0
    try:
        factor = float(text)
    except ValueError:
        factor = math.nan
    if not 0.01 <= factor <= 100.0:
        raise argparse.ArgumentTypeError("--rate: 'realtime' or a speed factor in 0.01..100")
    return factor


def _period(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.001 <= value <= 0.1:
        raise argparse.ArgumentTypeError("--loop-period: seconds in 0.001..0.1")
    return value


def _sensor_rate(text: str) -> float:
    physics = PlantParams().physics_rate_hz
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value <= physics or abs(physics / value - round(physics / value)) > 1e-9:
        raise argparse.ArgumentTypeError(f"rate {text!r}: Hz dividing {physics:g} Hz")
    return value


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m hil.plant", description=__doc__.split("\n")[0],
                                 epilog=COMMANDS_HELP,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--can-interface", default="socketcan", help="python-can interface")
    ap.add_argument("--can-channel", default="vcan0", help="python-can channel")
    ap.add_argument("--nmea-pty", type=Path, required=True,
                    help="symlink created to the pty slave the NMEA is written to")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", choices=("g33", "paper-sim"), default="g33",
                    help="machine parameters (Table 4 field machine or Table 2 simulation)")
    ap.add_argument("--truth-log", type=Path,
                    help="ground truth, JSON lines (.csv: CSV), flushed every 0.1 s")
    ap.add_argument("--start", type=lambda s: _floats(s, 3, "--start"), default=(0.0, 0.0, 0.0),
                    metavar="E,N,HEADING",
                    help="start pose: metres east/north of the origin, heading degrees (ENU)")
    ap.add_argument("--origin", type=lambda s: _floats(s, 2, "--origin"), metavar="LAT,LON",
                    help="WGS-84 ENU origin (default: the paper's orchard)")
    ap.add_argument("--fault", type=_fault, action="append", default=[],
                    metavar="KIND@T[+DUR]", help="scheduled fault (repeatable)")
    ap.add_argument("--rate", type=_rate, default=1.0, metavar="realtime|FACTOR",
                    help="simulated seconds per wall-clock second")
    ap.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    ap.add_argument("--gnss-latency", type=float, help="receiver output latency, s")
    ap.add_argument("--antenna", type=lambda s: _floats(s, 2, "--antenna"), metavar="FWD,LEFT",
                    help="antenna lever arm from the rotation centre, m")
    ap.add_argument("--hdt", action="store_true", help="dual-antenna receiver (HDT)")
    ap.add_argument("--cmd-timeout", type=float, metavar="S",
                    help="motor controller command timeout (default 0.2 s; a slow VM scales it)")
    ap.add_argument("--cmd-timeout-periods", type=float, default=0.0, metavar="N",
                    help="the command timeout is at least N of the daemon's measured command "
                         "periods (p90 of the last 32; 0 = off: the fixed timeout only)")
    ap.add_argument("--loop-period", type=_period, default=LOOP_PERIOD_S, metavar="S",
                    help=f"wall-clock period of the I/O loop (default {LOOP_PERIOD_S} s; "
                         "physics steps stay at physics_rate_hz)")
    sensors, motor = SensorsConfig(), PlantParams().motor
    for flag, what, default in (("--imu-rate", "IMU_ACCEL/IMU_GYRO", sensors.imu.rate_hz),
                                ("--feedback-rate", "TRACK_FB", motor.feedback_rate_hz),
                                ("--truth-rate", "truth rows", sensors.truth_rate_hz)):
        ap.add_argument(flag, type=_sensor_rate, default=default, metavar="HZ",
                        help=f"{what} rate (default {default:g} Hz; a divisor of the physics "
                             "rate: a slow VM sends less)")
    ap.add_argument("--tracks", choices=("mowerd", "odrive", "vesc", "cia402"), default="mowerd",
                    help="the track motor controller's protocol: the native one, or an "
                    "adapter's device model with the [tracks.*] ids and drivetrain of "
                    "daemon/examples/sil.toml (--cmd-timeout sets its watchdog / app timeout)")
    ap.add_argument("--imu-attitude", action="store_true", help="also send IMU_ATTITUDE")
    ap.add_argument("--no-remote", action="store_true", help="do not send REMOTE_CMD")
    return ap


def _sensors(args: argparse.Namespace) -> SensorsConfig:
    cfg = SensorsConfig()
    gnss = dataclasses.replace(cfg.gnss, hdt=args.hdt or cfg.gnss.hdt)
    if args.origin:
        gnss = dataclasses.replace(gnss, origin_lat_deg=args.origin[0],
                                   origin_lon_deg=args.origin[1])
    if args.gnss_latency is not None:
        gnss = dataclasses.replace(gnss, latency_s=args.gnss_latency)
    if args.antenna:
        gnss = dataclasses.replace(gnss, antenna_forward_m=args.antenna[0],
                                   antenna_left_m=args.antenna[1])
    imu = dataclasses.replace(cfg.imu, attitude=args.imu_attitude or cfg.imu.attitude,
                              rate_hz=args.imu_rate)
    return dataclasses.replace(cfg, gnss=gnss, imu=imu, truth_rate_hz=args.truth_rate)


class TruthWriter:
    """Streams truth rows as JSON lines (or CSV for a ``.csv`` path)."""

    def __init__(self, path: Path):
        self._fh: TextIO = path.open("w", newline="")
        self._csv = csv.writer(self._fh) if path.suffix == ".csv" else None
        if self._csv:
            self._csv.writerow(TRUTH_COLUMNS)

    def write(self, rows: list[tuple[float, ...]]) -> None:
        for row in rows:
            if self._csv:
                self._csv.writerow(row)
            else:
                self._fh.write(json.dumps(dict(zip(TRUTH_COLUMNS, row, strict=True))) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def _command(line: str, plant: Plant, remote: Remote) -> str:
    """Apply one stdin command; returns a one-line reply."""
    words = line.split()
    try:
        if not words:
            return ""
        verb, rest = words[0], words[1:]
        if verb == "help":
            return COMMANDS_HELP
        if verb == "quit":
            raise SystemExit(0)
        if verb == "fault" and 1 <= len(rest) <= 2:
            duration = float(rest[1]) if len(rest) == 2 else math.inf
            if rest[0] == "estop":
                remote.estop_windows.append((plant.t, plant.t + duration))
            else:
                plant.schedule_fault(FaultSpec(rest[0], plant.t,
                                               None if math.isinf(duration) else duration))
        elif verb == "clear" and len(rest) == 1:
            if rest[0] == "estop":
                remote.estop_windows.clear()
            else:
                plant.set_fault(rest[0], False)
        elif verb == "badcrc" and 1 <= len(rest) <= 2:
            plant.inject_bad_crc(rest[0], int(rest[1]) if len(rest) == 2 else 1)
        elif verb == "jump" and len(rest) == 1:
            plant.inject_counter_jump(rest[0])
        elif verb == "remote" and rest in (["pause"], ["resume"]):
            remote.pulses.add(rest[0])
        else:
            return f"error: cannot understand {line.strip()!r} (try 'help')"
    except ValueError as exc:
        return f"error: {exc}"
    return f"ok {line.strip()}"


class BusStamps:
    """Plant time of a received frame from its bus timestamp (``time.time()`` based for
    socketcan and virtual), or of its arrival when the stamp is missing or implausible."""

    def __init__(self, t_wall0: float, rate: float):
        self._offset = time.time() - t_wall0  # epoch - monotonic
        self._t_wall0 = t_wall0
        self._rate = rate

    def plant_time(self, msg: can.Message) -> float:
        arrival = time.monotonic()
        sent = msg.timestamp - self._offset if msg.timestamp else arrival
        if not arrival - 5.0 <= sent <= arrival:  # no stamp, or a clock step
            sent = arrival
        return (sent - self._t_wall0) * self._rate


def _receive(bus: can.BusABC, plant: Plant, stamps: BusStamps, timeout: float) -> bool:
    """Hand one waiting frame to the plant (``timeout`` 0: every waiting frame, bounded);
    False when none came."""
    for _ in range(1 if timeout > 0.0 else 1000):
        msg = bus.recv(timeout=timeout)
        if msg is None:
            return False
        if not msg.is_error_frame and not msg.is_remote_frame:
            plant.receive(plant_id(msg.arbitration_id, msg.is_extended_id), bytes(msg.data),
                          stamps.plant_time(msg))
    return True


def stdin_lines(lines: queue.Queue[str]) -> None:
    """Every line of stdin into ``lines`` (a daemon thread's body)."""
    for line in sys.stdin:
        lines.put(line)


def _plant(args: argparse.Namespace) -> tuple[Plant, Remote]:
    """The plant and the operator's remote of the command line, with its faults scheduled
    (an e-stop is the remote's, every other fault the plant's)."""
    params = PlantParams.g33() if args.preset == "g33" else PlantParams.paper_sim()
    motor = dataclasses.replace(params.motor, cmd_timeout_periods=args.cmd_timeout_periods,
                                feedback_rate_hz=args.feedback_rate)
    if args.cmd_timeout is not None:
        motor = dataclasses.replace(motor, cmd_timeout_s=args.cmd_timeout)
    sil = load_config(SIL_CONFIG)
    model = drive_model_for(dataclasses.replace(sil, tracks=dataclasses.replace(
        sil.tracks, adapter=args.tracks)))
    if isinstance(model, ODriveModelParams):
        model = dataclasses.replace(model, encoder_rate_hz=args.feedback_rate, **(
            {} if args.cmd_timeout is None else {"watchdog_timeout_s": args.cmd_timeout}))
    elif isinstance(model, VescModelParams):
        model = dataclasses.replace(model, status_rate_hz=args.feedback_rate, **(
            {} if args.cmd_timeout is None else {"app_timeout_s": args.cmd_timeout}))
    params = dataclasses.replace(params, motor=motor, drive_model=model)
    e0, n0, heading_deg = args.start
    plant = Plant(params, _sensors(args), seed=args.seed, start=(e0, n0,
                  math.radians(heading_deg)), keep_truth=False)
    remote = Remote()
    for spec in args.fault:
        if spec.kind == "estop":
            end = math.inf if spec.duration is None else spec.t_start + spec.duration
            remote.estop_windows.append((spec.t_start, end))
        else:
            plant.schedule_fault(spec)
    return plant, remote


def run(args: argparse.Namespace, commands: queue.Queue[str], stop: threading.Event) -> int:
    """The real-time loop; ends on ``stop``, ``quit``, or after ``--duration``."""
    plant, remote = _plant(args)
    period = args.loop_period
    bus = can.Bus(interface=args.can_interface, channel=args.can_channel)
    gc.collect()
    gc.freeze()  # what set-up built is never walked by a full GC in the loop (as mowerd does)
    pty = NmeaPty(args.nmea_pty)
    truth = TruthWriter(args.truth_log) if args.truth_log else None
    rate = args.rate
    t_wall0 = time.monotonic()
    stamps = BusStamps(t_wall0, rate)
    deadline, next_remote, next_flush, lagging = t_wall0, 0.0, 0.0, 0
    try:
        while not stop.is_set():
            now = (time.monotonic() - t_wall0) * rate
            if args.duration is not None and now >= args.duration:
                break
            _receive(bus, plant, stamps, timeout=0.0)  # all that waits, even when lagging
            while not commands.empty():
                reply = _command(commands.get_nowait(), plant, remote)
                if reply:
                    print(reply, file=sys.stderr, flush=True)
            out = plant.advance(now)
            if not args.no_remote and now >= next_remote:
                out.can_frames.append(remote.frame(plant, now))
                next_remote += REMOTE_PERIOD_S
            for _, frame_id, data in out.can_frames:
                arbitration_id, extended = bus_id(frame_id)
                try:
                    bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                         is_extended_id=extended))
                except can.CanError as exc:
                    print(f"plant: CAN send failed: {exc}", file=sys.stderr)
            if out.nmea:
                pty.write(b"".join(raw for _, raw in out.nmea))
            if truth and now >= next_flush:
                truth.write(plant.truth_log.drain())
                next_flush = now + TRUTH_FLUSH_S
            deadline += period
            if time.monotonic() > deadline + period:  # overrun: re-anchor
                lagging += 1
                deadline = time.monotonic()
            while (remaining := deadline - time.monotonic()) > 0.0 and not stop.is_set():
                if not _receive(bus, plant, stamps, timeout=remaining):
                    break
    except SystemExit:
        pass
    finally:
        if truth:
            truth.write(plant.truth_log.drain())
            truth.close()
        pty.close()
        bus.shutdown()
    print(f"plant: stopped at t={plant.t:.2f} s, {lagging} loop overruns, "
          f"{pty.dropped_bytes} NMEA bytes unread, motor controller "
          f"{getattr(plant.drive, 'stats', None)}",
          file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    commands: queue.Queue[str] = queue.Queue()
    threading.Thread(target=stdin_lines, args=(commands,), daemon=True).start()
    return run(args, commands, stop)


if __name__ == "__main__":
    sys.exit(main())
