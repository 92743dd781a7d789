"""``mowerctl bench spin|timeout``: the tracks-lifted bench steps of docs/bench.md.

Both talk to the motor controller directly on the bus (mowerd must not run: a second
sender of TRACK_CMD is refused), through the same code mowerd uses (``TrackCommander``:
clamp, slew, rolling counter, E2E CRC) at 50 Hz, and read its TRACK_FB back.

* ``spin --track left|right|both --speed V``: STOP frames first (a motor controller that
  timed out at power-up waits for one), then DRIVE at V (m/s, negative backwards) for
  ``--duration`` s, a ramp down and STOP.  Reported per track: commanded, measured
  (the mean over the second half of the run), their ratio (the speed scale), the sign
  (the direction), and how much the other track moved.
* ``timeout --speed V``: spins both tracks, then stops sending, as a dead mowerd would, and
  reports when the motor controller flagged its command timeout (FaultCmdTimeout, or left
  DRIVE) after the last TRACK_CMD, and when the tracks came to rest; then STOP frames to
  clear its latch.

Safety: ``|V|`` is capped by ``--max-speed`` (default 0.3 m/s), the slew by the config's
``vehicle.max_accel_mps2`` / ``max_decel_mps2``; a REMOTE_CMD e-stop sends ESTOP at once
and ends the run; Ctrl-C ramps down and stops; without ``--yes`` the operator confirms.
Exit status: 0 every check passed, 1 a check failed (each printed with what to look at),
2 bad arguments or config, 3 the bus or the motor controller is not there or busy.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any

from daemon.config import Config, ConfigError, load_config
from dbc import load_database
from drivers.canbus import CanBus
from drivers.e2e import E2ECodec, FrameError
from drivers.remote import remote_command
from drivers.tracks import TrackCommander, TrackLimits, track_feedback
from drivers.values import DriveMode, MotorFaults, TrackFeedback

EXIT_FAILED, EXIT_LOCAL, EXIT_UNAVAILABLE = 1, 2, 3
PERIOD_S = 0.02  # TRACK_CMD's cycle (dbc/mowerd.dbc)
LISTEN_S = 0.5  # before anything is sent: is the motor controller there, is anyone else?
STOP_FRAMES_S = 0.3  # STOP before DRIVE (clears a power-up timeout latch) and at the end
WATCH_S = 3.0  # after going silent: how long the timeout test watches
AT_REST_MPS = 0.02
SCALE_OK = (0.9, 1.1)  # measured / commanded
CMD_TIMEOUT_S = 0.2  # the motor controller's command timeout (DESIGN.md, dbc comment)


@dataclass
class Run:
    """What happened on the bus, for the report (times relative to the first frame sent)."""

    feedback: list[TrackFeedback] = field(default_factory=list)
    last_cmd_t: float | None = None  # the last TRACK_CMD sent
    estop_t: float | None = None
    foreign_commands: int = 0
    interrupted: bool = False


def add_parser(subparsers: Any) -> None:
    bench = subparsers.add_parser("bench", help="bench steps with the tracks lifted "
                                  "(docs/bench.md)", description=__doc__)
    sub = bench.add_subparsers(dest="bench_command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", metavar="TOML", help="mowerd.toml: [can] and the "
                        "vehicle's acceleration limits (default: the built-in defaults)")
    common.add_argument("--can-interface", help="python-can interface (default: the config's)")
    common.add_argument("--can-channel", help="CAN channel (default: the config's, can0)")
    common.add_argument("--max-speed", type=float, default=0.3, metavar="M_S",
                        help="refuse any |speed| above this (default 0.3 m/s)")
    common.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    common.add_argument("--json", action="store_true", help="print the report as JSON")
    spin = sub.add_parser("spin", parents=[common], help="spin a track, report its feedback")
    spin.add_argument("--track", choices=("left", "right", "both"), required=True)
    spin.add_argument("--speed", type=float, default=0.2, metavar="M_S",
                      help="track speed, negative backwards (default 0.2)")
    spin.add_argument("--duration", type=float, default=3.0, metavar="S",
                      help="seconds at speed (default 3)")
    spin.set_defaults(func=run_spin)
    timeout = sub.add_parser("timeout", parents=[common],
                             help="go silent while the tracks turn: the device-side stop")
    timeout.add_argument("--speed", type=float, default=0.2, metavar="M_S")
    timeout.add_argument("--spin-s", type=float, default=2.0, metavar="S",
                         help="seconds at speed before going silent (default 2)")
    timeout.add_argument("--expect-timeout-s", type=float, default=CMD_TIMEOUT_S, metavar="S",
                         help=f"the motor controller's command timeout (default "
                              f"{CMD_TIMEOUT_S:g}); a flag later than this plus 0.1 s fails")
    timeout.set_defaults(func=run_timeout)


# --------------------------------------------------------------------------- the reports


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else math.nan


def spin_report(run: Run, track: str, speed: float, start: float, end: float) -> dict[str, Any]:
    """The spin's verdict from the feedback of its steady half (``start``..``end``)."""
    steady = [f for f in run.feedback if start <= f.t_rx <= end]
    measured = {"left": _mean([f.left_mps for f in steady]),
                "right": _mean([f.right_mps for f in steady])}
    spun = ("left", "right") if track == "both" else (track,)
    problems: list[str] = []
    rows = {}
    for side in ("left", "right"):
        commanded = speed if side in spun else 0.0
        m = measured[side]
        ratio = m / commanded if commanded and math.isfinite(m) else None
        rows[side] = {"commanded_mps": commanded, "measured_mps": _round(m), "ratio": _round(ratio)}
        name = side.upper()
        if not math.isfinite(m):
            problems.append("no TRACK_FB during the run: is the motor controller still on the "
                            "bus (cable, termination, bitrate)?")
            break
        if commanded and abs(m) < 0.25 * abs(commanded):
            problems.append(f"{name} track did not move ({m:+.3f} m/s for {commanded:+.2f}): "
                            "is the drive enabled, did it reach DRIVE (modes seen), is the "
                            "brake released?")
        elif commanded and m * commanded < 0:
            problems.append(f"{name} track turned the wrong way ({m:+.3f} m/s for "
                            f"{commanded:+.2f}): the motor's direction sign (wiring or the "
                            "controller's direction parameter)")
        elif ratio is not None and not SCALE_OK[0] <= abs(ratio) <= SCALE_OK[1]:
            problems.append(f"{name} track speed scale off: measured / commanded = "
                            f"{ratio:.2f} (allowed {SCALE_OK[0]}-{SCALE_OK[1]}): gear ratio, "
                            "sprocket radius or encoder counts in the motor controller")
        if not commanded and abs(m) > AT_REST_MPS + 0.1 * abs(speed):
            problems.append(f"{name} track moved ({m:+.3f} m/s) while only "
                            f"{spun[0].upper()} was commanded: left and right swapped or "
                            "coupled")
    faults = MotorFaults.NONE
    for f in run.feedback:
        if start <= f.t_rx:
            faults |= f.faults
    if faults:
        problems.append(f"motor controller faults during the run: {faults!r}")
    modes = sorted({f.mode.name for f in steady})
    if steady and "DRIVE" not in modes:
        problems.append(f"the motor controller never reported DRIVE (modes: {modes})")
    _common_problems(run, problems)
    return {"test": "spin", "track": track, "tracks": rows, "modes": modes,
            "feedback_frames": len(run.feedback), "problems": problems}


def timeout_report(run: Run, expect_s: float) -> dict[str, Any]:
    """When the motor controller flagged the silence, and when the tracks came to rest."""
    assert run.last_cmd_t is not None
    after = [f for f in run.feedback if f.t_rx > run.last_cmd_t]
    flagged = next((f.t_rx for f in after if f.faults & MotorFaults.CMD_TIMEOUT
                    or f.mode is not DriveMode.DRIVE), None)
    rest = next((f.t_rx for f in after if abs(f.left_mps) < AT_REST_MPS
                 and abs(f.right_mps) < AT_REST_MPS), None)
    problems: list[str] = []
    before = [f for f in run.feedback if f.t_rx <= run.last_cmd_t]
    moving = bool(before) and max(abs(before[-1].left_mps), abs(before[-1].right_mps)) > 0.05
    if not moving:
        problems.append("the tracks were not turning when mowerctl went silent (see spin)")
    if flagged is None:
        problems.append(f"the motor controller did not react within {WATCH_S:g} s of "
                        "silence: its command timeout is off or longer; it must stop the "
                        "tracks when mowerd dies")
    elif flagged - run.last_cmd_t > expect_s + 0.1:
        problems.append(f"the motor controller flagged the silence after "
                        f"{flagged - run.last_cmd_t:.3f} s, expected {expect_s:g} s")
    if rest is None:
        problems.append(f"the tracks did not come to rest within {WATCH_S:g} s")
    _common_problems(run, problems)
    return {"test": "timeout",
            "flagged_after_s": None if flagged is None else _round(flagged - run.last_cmd_t),
            "at_rest_after_s": None if rest is None else _round(rest - run.last_cmd_t),
            "timeout_flag_seen": any(f.faults & MotorFaults.CMD_TIMEOUT for f in after),
            "feedback_frames": len(run.feedback), "problems": problems}


def _common_problems(run: Run, problems: list[str]) -> None:
    if run.estop_t is not None:
        problems.append("REMOTE_CMD e-stop: ESTOP sent, run ended")
    if run.foreign_commands:
        problems.append(f"{run.foreign_commands} TRACK_CMD frames from another sender during "
                        "the run")
    if run.interrupted:
        problems.append("interrupted (Ctrl-C): ramped down and stopped")


def _round(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, 3)


# --------------------------------------------------------------------------- the bus


class Bench:
    """The bus, the TRACK_CMD encoder and what came back, on the monotonic clock."""

    def __init__(self, bus: CanBus, commander: TrackCommander, codec: E2ECodec) -> None:
        self.bus, self.commander, self.codec = bus, commander, codec
        self.ids = {name: codec.frame_id(name) for name in ("TRACK_CMD", "TRACK_FB",
                                                             "REMOTE_CMD")}
        self.t0 = time.monotonic()
        self.run = Run()
        self._next = self.t0

    def now(self) -> float:
        return time.monotonic() - self.t0

    def listen(self) -> None:
        for msg in self.bus.poll(time.monotonic()):
            t = self.now()
            try:
                if msg.arbitration_id == self.ids["TRACK_FB"]:
                    fb = track_feedback(self.codec.decode(msg.arbitration_id, bytes(msg.data)), t)
                    self.run.feedback.append(fb)
                elif msg.arbitration_id == self.ids["TRACK_CMD"]:
                    self.run.foreign_commands += 1
                elif msg.arbitration_id == self.ids["REMOTE_CMD"] and self.run.estop_t is None:
                    frame = self.codec.decode(msg.arbitration_id, bytes(msg.data))
                    remote = remote_command(frame, t)
                    if remote.estop:
                        self.run.estop_t = t
            except FrameError:
                continue  # a corrupt frame is not feedback; mowerd counts them, we skip them

    def period(self, left: float, right: float, mode: DriveMode, *, send: bool = True) -> None:
        """One 20 ms period: send (unless silent), then read until the next deadline."""
        if self.run.estop_t is not None:
            left = right = 0.0
            mode = DriveMode.ESTOP
        if send:
            msg = self.commander.command(left, right, mode, PERIOD_S)
            if msg is not None and self.bus.send(msg, time.monotonic()):
                self.run.last_cmd_t = self.now()
        self._next += PERIOD_S
        while True:
            self.listen()
            left_s = self._next - time.monotonic()
            if left_s <= 0:
                break
            time.sleep(min(left_s, 0.005))

    def hold(self, seconds: float, left: float, right: float, mode: DriveMode, *,
             send: bool = True) -> None:
        """``seconds`` of periods; a DRIVE phase ends early at an e-stop (ESTOP is sent)."""
        end = self.now() + seconds
        while self.now() < end:
            self.period(left, right, mode, send=send)
            if mode is DriveMode.DRIVE and self.run.estop_t is not None:
                return

    def ramp_down(self) -> None:
        """STOP frames until the command is at rest, then STOP_FRAMES_S more."""
        for _ in range(1000):
            last = self.commander.last
            if last.left_mps == 0.0 and last.right_mps == 0.0:
                break
            self.period(0.0, 0.0, DriveMode.STOP)
        self.hold(STOP_FRAMES_S, 0.0, 0.0, DriveMode.STOP)


def _setup(args: argparse.Namespace, speed: float) -> tuple[Bench, Config] | int:
    try:
        cfg = load_config(args.config) if args.config else Config()
    except ConfigError as exc:
        for error in exc.errors:
            print(f"{exc.source}: {error}", file=sys.stderr)
        return EXIT_LOCAL
    if not 0 < args.max_speed <= cfg.vehicle.max_track_speed_mps:
        print(f"mowerctl: --max-speed must be within (0, vehicle.max_track_speed_mps = "
              f"{cfg.vehicle.max_track_speed_mps:g}]", file=sys.stderr)
        return EXIT_LOCAL
    if not math.isfinite(speed) or speed == 0 or abs(speed) > args.max_speed:
        print(f"mowerctl: --speed {speed:g}: must be non-zero and within "
              f"+-{args.max_speed:g} m/s (--max-speed)", file=sys.stderr)
        return EXIT_LOCAL
    db = load_database()
    v = cfg.vehicle
    commander = TrackCommander(TrackLimits(args.max_speed, v.max_accel_mps2, v.max_decel_mps2),
                               db)
    bus = CanBus(args.can_interface or cfg.can.interface, args.can_channel or cfg.can.channel,
                 cfg.can.bitrate)
    if not bus.open(time.monotonic()):
        print(f"mowerctl: cannot open CAN {bus.interface}/{bus.channel}: {bus.last_error} "
              "(docs/bench.md: ip link set can0 up type can bitrate 500000)", file=sys.stderr)
        return EXIT_UNAVAILABLE
    bench = Bench(bus, commander, E2ECodec(db))
    bench.hold(LISTEN_S, 0.0, 0.0, DriveMode.STOP, send=False)
    where = f"{bus.interface}/{bus.channel}"
    if bench.run.foreign_commands:
        bus.shutdown()
        print(f"mowerctl: another node sends TRACK_CMD on {where} (is mowerd running? "
              "systemctl stop mowerd)", file=sys.stderr)
        return EXIT_UNAVAILABLE
    if not bench.run.feedback:
        bus.shutdown()
        print(f"mowerctl: no TRACK_FB on {where} within {LISTEN_S:g} s: is the motor "
              "controller powered and on the bus (termination, bitrate "
              f"{cfg.can.bitrate})?", file=sys.stderr)
        return EXIT_UNAVAILABLE
    return bench, cfg


def _confirm(args: argparse.Namespace, what: str) -> bool:
    if args.yes:
        return True
    if not sys.stdin.isatty():
        print("mowerctl: not a terminal: confirm with --yes", file=sys.stderr)
        return False
    answer = input(f"Tracks lifted off the ground, nobody near them, e-stop at hand?\n"
                   f"{what}. Type yes: ")
    return answer.strip().lower() == "yes"


def _finish(args: argparse.Namespace, report: dict[str, Any]) -> int:
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            if key != "problems":
                print(f"{key}: {json.dumps(value) if isinstance(value, dict) else value}")
        for problem in report["problems"]:
            print(f"CHECK: {problem}")
        print("all checks passed" if not report["problems"] else
              f"{len(report['problems'])} check(s) failed")
    return EXIT_FAILED if report["problems"] else 0


def run_spin(args: argparse.Namespace) -> int:
    if not 0.5 <= args.duration <= 30:
        print("mowerctl: --duration must be within [0.5, 30] s", file=sys.stderr)
        return EXIT_LOCAL
    setup = _setup(args, args.speed)
    if isinstance(setup, int):
        return setup
    bench, _cfg = setup
    left = args.speed if args.track in ("left", "both") else 0.0
    right = args.speed if args.track in ("right", "both") else 0.0
    try:
        if not _confirm(args, f"Spin {args.track.upper()} at {args.speed:+.2f} m/s for "
                        f"{args.duration:g} s"):
            return EXIT_LOCAL
        bench.hold(STOP_FRAMES_S, 0.0, 0.0, DriveMode.STOP)
        start = bench.now()
        try:
            bench.hold(args.duration, left, right, DriveMode.DRIVE)
        except KeyboardInterrupt:
            bench.run.interrupted = True
        steady = (start + args.duration / 2, bench.now())
        bench.ramp_down()
    finally:
        bench.bus.shutdown()
    return _finish(args, {**spin_report(bench.run, args.track, args.speed, *steady),
                          "bus": asdict(bench.bus.counters)})


def run_timeout(args: argparse.Namespace) -> int:
    setup = _setup(args, args.speed)
    if isinstance(setup, int):
        return setup
    bench, _cfg = setup
    try:
        if not _confirm(args, f"Spin both tracks at {args.speed:+.2f} m/s, then stop sending "
                        "commands (the motor controller must stop them by itself)"):
            return EXIT_LOCAL
        bench.hold(STOP_FRAMES_S, 0.0, 0.0, DriveMode.STOP)
        try:
            bench.hold(args.spin_s, args.speed, args.speed, DriveMode.DRIVE)
            bench.hold(WATCH_S, 0.0, 0.0, DriveMode.STOP, send=False)  # silence
        except KeyboardInterrupt:
            bench.run.interrupted = True
        report = timeout_report(bench.run, args.expect_timeout_s)
        bench.commander.reset()  # the tracks are at rest (or the report says they are not)
        bench.hold(STOP_FRAMES_S, 0.0, 0.0, DriveMode.STOP)  # clears the controller's latch
        cleared = [f for f in bench.run.feedback[-5:] if not f.faults & MotorFaults.CMD_TIMEOUT]
        report["latch_cleared_by_stop"] = bool(cleared)
    finally:
        bench.bus.shutdown()
    return _finish(args, report)
