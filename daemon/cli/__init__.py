"""``mowerctl``: the operator's tool.  One module per sub-command (cantools style).

Each sub-command module exposes ``add_parser(subparsers)`` which registers its
parser(s) and sets ``func`` to a callable ``(args) -> int`` (the exit code).
Only the module of the command being run is imported: planning pulls in numba,
reports matplotlib, and a quick ``mowerctl gnss parse`` or ``mowerctl status``
must not pay for them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command name -> module under daemon.cli (one module may serve several commands),
# in the order `mowerctl --help` lists them.
COMMANDS: dict[str, str] = {
    "gnss": "gnss",
    "plan": "plan",
    "sim": "sim",
    "status": "ctl",
    "paths": "ctl",
    "upload": "ctl",
    "select": "ctl",
    "start": "ctl",
    "pause": "ctl",
    "resume": "ctl",
    "stop": "ctl",
    "reset": "ctl",
    "export": "export",
    "report": "report",
    "replay": "replay",
}


def _modules_for(argv: list[str]) -> list[str]:
    """The module of the first positional argument if it names a command, else all."""
    first = next((a for a in argv if not a.startswith("-")), None)
    if first in COMMANDS:
        return [COMMANDS[first]]
    return list(dict.fromkeys(COMMANDS.values()))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mowerctl", description="mowerd operator tool: plan, simulate, control, export.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in _modules_for(sys.argv[1:] if argv is None else argv):
        importlib.import_module(f"daemon.cli.{module}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args.func(args))
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
