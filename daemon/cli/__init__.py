"""``mowerctl``: the operator's tool.  One module per sub-command (cantools style).

Each sub-command module exposes ``add_parser(subparsers)`` which registers its
parser and sets ``func`` to a callable ``(args) -> int`` (the exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Sub-command modules under daemon.cli, in the order `mowerctl --help` lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "gnss",
    "export",
    "report",
    "plan",
    "ctl",
    "sim",
)


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad arguments already; keep its message on stderr."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mowerctl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"daemon.cli.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
