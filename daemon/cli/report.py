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
    p.add_argument("--map", metavar="FILE",
                   help="the map the run's path was planned on, drawn under the path "
                        "(default: the map file named in the path file, if it is there)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # imported here: matplotlib costs every other mowerctl command ~0.5 s at start-up
    from daemon.telemetry.report import planned_field, write_report

    try:
        with open_store(args.db) as store:
            field, note = planned_field(store.path_planner(args.run), args.map)
            if note is not None:
                print(f"mowerctl report: {note}", file=sys.stderr)
            summary = write_report(store, args.run, args.output, field)
    except StoreError as exc:
        print(f"mowerctl report: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"mowerctl report: {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"run {args.run}: T = {_shown(summary['T_s'])} s, G = {_shown(summary['G_percent'])}"
          f" %, mean vibration {_shown(summary['mean_vibration_hz'])} Hz -> {args.output}")
    return 0


def _shown(value: float | None) -> str:
    """A figure for the terminal: 4 significant digits (summary.json keeps them all)."""
    return "n/a" if value is None else f"{value:.4g}"
