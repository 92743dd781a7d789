"""``mowerctl replay``: run the daemon's decisions over a CAN + raw GNSS recording."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay", help="what the daemon would have decided over a recording",
        description="Replay a recording (drivers, estimation, guidance, safety; nothing is "
                    "sent) and report state changes, faults, xte and counts.")
    p.add_argument("--can", type=Path, required=True, metavar="FILE",
                   help="CAN recording: can-*.blf / can-*.log, or a directory of them")
    p.add_argument("--nmea", type=Path, metavar="FILE",
                   help="raw GNSS recording: gnss-*-NNNN.bin, or a directory of them")
    p.add_argument("--path", type=Path, metavar="FILE",
                   help="path file to follow (without one the core cannot start)")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="daemon config (default: built-in defaults)")
    p.add_argument("--start-at", type=_seconds, action="append", metavar="T",
                   help="operator start at T s after the recording start (repeatable); "
                        "replaces the starts inferred from mowerd's recorded frames")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=run)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite time >= 0")
    return value


def _fail(msg: str) -> int:
    print(f"mowerctl replay: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from daemon.config import Config, ConfigError, load_config
    from daemon.recording.replay import replay
    from drivers.recording import RecordingError

    try:
        cfg = load_config(args.config) if args.config is not None else Config()
    except ConfigError as exc:
        return _fail("\n".join([f"config {exc.source}:", *exc.errors]))
    except OSError as exc:
        return _fail(f"cannot read config {args.config}: {exc.strerror or exc}")
    path = None
    if args.path is not None:
        from daemon.paths.codec import PathFileError, load_path
        r = cfg.vehicle.min_turn_radius_m
        try:
            path = load_path(args.path.read_bytes(), max_curvature=1.0 / r if r > 0 else math.inf,
                             max_speed=cfg.vehicle.max_speed_mps,
                             reverse=cfg.vehicle.reverse_turns, pivot=cfg.vehicle.pivot_turns,
                             max_yaw_rate=cfg.control.max_yaw_rate_rps)
        except OSError as exc:
            return _fail(f"cannot read path file {args.path}: {exc.strerror or exc}")
        except PathFileError as exc:
            return _fail(f"path file {args.path} refused: {exc}")
    try:
        report = replay(cfg, args.can, args.nmea, path, start_at=args.start_at)
    except RecordingError as exc:
        return _fail(str(exc))
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print(report.format_text())
    return 0
