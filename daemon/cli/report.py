"""``mowerctl report``: plots and summary.json for one run of the telemetry store."""

from __future__ import annotations

import argparse
import sys

from daemon.telemetry.store import StoreError, open_store


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("report", help="PNG plots and summary.json for one run",
                              description=__doc__.splitlines()[0])
    p.add_argument("--db", required=True, help="telemetry database file")
    p.add_argument("--run", required=True, type=int, help="run id")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # imported here: matplotlib costs every other mowerctl command ~0.5 s at start-up
    from daemon.telemetry.report import write_report

    try:
        with open_store(args.db) as store:
            summary = write_report(store, args.run, args.output)
    except StoreError as exc:
        print(f"mowerctl report: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"mowerctl report: {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"run {args.run}: T = {summary['T_s']} s, G = {summary['G_percent']} %, "
          f"mean vibration {summary['mean_vibration_hz']} Hz -> {args.output}")
    return 0
