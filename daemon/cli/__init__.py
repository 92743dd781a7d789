"""``mowerctl``: the operator's tool.  One module per sub-command (cantools style).

Each sub-command module exposes ``add_parser(subparsers)`` which registers its
parser(s) and sets ``func`` to a callable ``(args) -> int`` (the exit code).
Only the module of the command being run is imported: planning pulls in numba,
reports matplotlib, and a quick ``mowerctl gnss parse`` or ``mowerctl status``
must not pay for them.

No traceback reaches the user: an error a command does not handle itself ends
in one line on stderr, exit 2 for an operating-system error (a file that cannot
be read or written, a full disk) and 70 (``EX_SOFTWARE``) for anything else;
``MOWERCTL_TRACEBACK=1`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import re
import sys
from typing import Any

from daemon import __version__
from daemon.commands import OperatorCommand

# command name -> module under daemon.cli (one module may serve several commands),
# in the order `mowerctl --help` lists them.
COMMANDS: dict[str, str] = {
    "gnss": "gnss",
    "receiver": "receiver",
    "plan": "plan",
    "field": "field",
    "sim": "sim",
    **{command.value: "ctl" for command in OperatorCommand},  # the daemon's, one each
    "export": "export",
    "report": "report",
    "replay": "replay",
    "bench": "bench",
}
EXIT_OS_ERROR = 2
EXIT_INTERNAL = 70  # sysexits.h EX_SOFTWARE

_ROLE = re.compile(r":\w+:`~?(?:[\w.]*\.)?([^`.]+)`")  # :class:`~a.b.C` -> C
_LITERAL = re.compile(r"``([^`]+)``|`([^`]+)`")


def plain(text: str | None) -> str | None:
    """Docstring text (reST) as the terminal should show it: no backticks, no roles."""
    if text is None:
        return None
    return _LITERAL.sub(lambda m: m.group(1) or m.group(2), _ROLE.sub(r"\1", text))


class Parser(argparse.ArgumentParser):
    """mowerctl's parsers: reST-free descriptions, negative coordinates as values.

    argparse takes ``-5,5`` (``--start -5,5``) for an unknown option because only a
    plain negative number counts as a value; no mowerctl option starts with a digit,
    so anything that starts with ``-`` and a digit (or ``-.`` and a digit) is a value.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["description"] = plain(kwargs.get("description"))
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")


def finite_number(text: str) -> float:
    """An argparse type: any finite number (ranges are checked where the value is used)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number")
    return value


def _modules_for(argv: list[str]) -> list[str]:
    """The module of the first positional argument if it names a command, else all."""
    first = next((a for a in argv if not a.startswith("-")), None)
    if first in COMMANDS:
        return [COMMANDS[first]]
    return list(dict.fromkeys(COMMANDS.values()))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    parser = Parser(
        prog="mowerctl", description="mowerd operator tool: plan, simulate, control, export.")
    parser.add_argument("--version", action="version", version=f"mowerctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=Parser)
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
    except Exception as exc:
        if os.environ.get("MOWERCTL_TRACEBACK") == "1":
            raise
        return _report(args.command, exc)


def _report(command: str, exc: Exception) -> int:
    """One line on stderr for an error the command did not handle; the exit code."""
    if isinstance(exc, OSError):
        where = next((str(f) for f in (exc.filename, exc.filename2) if f is not None), None)
        what = exc.strerror or str(exc)
        print(f"mowerctl {command}: {where + ': ' if where else ''}{what}", file=sys.stderr)
        return EXIT_OS_ERROR
    print(f"mowerctl {command}: internal error: {type(exc).__name__}: {exc} "
          "(MOWERCTL_TRACEBACK=1 shows where)", file=sys.stderr)
    return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
