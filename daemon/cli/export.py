"""``mowerctl export``: telemetry tables as CSV or JSON Lines (streamed, bounded memory)."""

from __future__ import annotations

import argparse
import math
import sys
from datetime import UTC, datetime

from daemon.telemetry.export import FORMATS, TABLES, atomic_output, write_export
from daemon.telemetry.store import StoreError, TelemetryStore, open_store


def parse_time(text: str) -> float:
    """Epoch seconds, or an ISO 8601 date/time (UTC unless it names a zone)."""
    try:
        value = float(text)
    except ValueError:
        try:
            dt = datetime.fromisoformat(text)
            value = (dt if dt.tzinfo else dt.replace(tzinfo=UTC)).timestamp()
        except (ValueError, OverflowError):
            value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected epoch seconds or ISO 8601 (2026-08-02T10:00)")
    return value


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("export", help="export telemetry (runs, fuel, vibration, track, "
                              "faults) as CSV or JSON Lines",
                              description=__doc__.splitlines()[0])
    p.add_argument("--db", required=True, help="telemetry database file")
    p.add_argument("--run", type=int, help="one run id")
    p.add_argument("--since", type=parse_time, help="runs started at or after T")
    p.add_argument("--until", type=parse_time, help="runs started at or before T")
    p.add_argument("--what", required=True, choices=tuple(TABLES))
    p.add_argument("--format", default="csv", choices=FORMATS,
                   help="csv (header row, units in names) or json (JSON Lines)")
    p.add_argument("-o", "--output", help="output file, written atomically (default: stdout)")
    p.set_defaults(func=run)


def select_runs(store: TelemetryStore, args: argparse.Namespace) -> list[int] | None:
    """Run ids chosen by --run / --since / --until; None means every row."""
    if args.run is not None:
        if args.since is not None or args.until is not None:
            raise StoreError("--run cannot be combined with --since/--until")
        if store.run(args.run) is None:
            raise StoreError(f"{store.path}: no run {args.run}")
        return [args.run]
    if args.since is None and args.until is None:
        return None
    return store.run_ids(args.since, args.until)


def run(args: argparse.Namespace) -> int:
    try:
        store = open_store(args.db)
    except StoreError as exc:
        print(f"mowerctl export: {exc}", file=sys.stderr)
        return 2
    with store:
        try:
            run_ids = select_runs(store, args)
        except StoreError as exc:
            print(f"mowerctl export: {exc}", file=sys.stderr)
            return 2
        if args.output:
            try:
                with atomic_output(args.output) as out:
                    write_export(store, args.what, args.format, out, run_ids)
            except OSError as exc:
                print(f"mowerctl export: {args.output}: {exc.strerror or exc}", file=sys.stderr)
                return 2
        else:
            write_export(store, args.what, args.format, sys.stdout, run_ids)
    return 0
