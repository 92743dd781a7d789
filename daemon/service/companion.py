"""What the command lines of mowerd's companion processes (mowerd-ntrip, mowerd-mqtt) share:
``--config`` / ``--check-config``, the config and credentials checks that exit 2, and the
stop flag SIGTERM / SIGINT set.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Callable
from types import FrameType
from typing import Any, TypeVar

from daemon import __version__
from daemon.config import ConfigError
from daemon.credentials import Credentials, CredentialsError, credentials_path, read_credentials
from daemon.service.logs import add_log_arguments

EXIT_OK, EXIT_CONFIG = 0, 2
T = TypeVar("T")


def companion_parser(prog: str, description: str, default_config: str
                     ) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"{prog} {__version__}")
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--config", metavar="FILE", default=default_config,
                      help=f"run with this TOML config (default {default_config})")
    what.add_argument("--check-config", metavar="FILE",
                      help="validate this TOML config and exit (0 ok, 2 errors)")
    add_log_arguments(parser)
    return parser


def load_or_report(load: Callable[[str], T], args: argparse.Namespace) -> T | int:
    """The config of ``--config`` / ``--check-config``; an exit code when there is nothing
    more to do: every error on stderr (2), or ``--check-config`` passed (0)."""
    path = args.check_config or args.config
    try:
        cfg = load(path)
    except ConfigError as exc:
        for error in exc.errors:
            print(f"{exc.source}: {error}", file=sys.stderr)
        return EXIT_CONFIG
    if args.check_config:
        print(f"{args.check_config}: ok")
        return EXIT_OK
    return cfg


def login(name: str, key: str, prog: str, log: Any) -> Credentials | None:
    """The credentials file the setting ``key`` names (``name``); None (logged as
    ``<prog>_credentials_refused`` and on stderr) when it cannot be used."""
    try:
        return read_credentials(credentials_path(name, key))
    except CredentialsError as exc:
        log.error(f"{prog.removeprefix('mowerd-')}_credentials_refused", error=str(exc))
        print(f"{prog}: {exc}", file=sys.stderr)
        return None


def stop_on_signals() -> Callable[[], bool]:
    """True once SIGTERM or SIGINT came."""
    stop = False

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return lambda: stop
