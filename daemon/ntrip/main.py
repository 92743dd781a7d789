"""mowerd-ntrip: RTK corrections from an NTRIP caster to the receiver's correction port.

``mowerd-ntrip --config FILE`` validates the config and the credentials file and runs the
client until SIGTERM / SIGINT (exit 0); a config or credentials problem is one line per
error on stderr and exit 2 (the unit does not restart on it: RestartPreventExitStatus=2).
``--check-config FILE`` only validates the config (not the credentials: they exist only
inside the service's sandbox).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from daemon import __version__
from daemon.atomicfile import atomic_write
from daemon.config import ConfigError
from daemon.ntrip.config import (
    CredentialsError,
    NtripConfig,
    credentials_path,
    load_ntrip_config,
    read_credentials,
)
from daemon.service.logs import add_log_arguments, configure_logging, get_logger
from drivers.gnss.corrections import CorrectionState

EXIT_OK, EXIT_CONFIG = 0, 2
DEFAULT_CONFIG = "/etc/mowerd/ntrip.toml"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mowerd-ntrip", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mowerd-ntrip {__version__}")
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--config", metavar="FILE", default=DEFAULT_CONFIG,
                      help=f"run with this TOML config (default {DEFAULT_CONFIG})")
    what.add_argument("--check-config", metavar="FILE",
                      help="validate this TOML config and exit (0 ok, 2 errors)")
    add_log_arguments(parser)
    return parser


class StateFile:
    """Publishes the client's state atomically; a failure is logged once per kind, never
    raised (mowerd then shows the state as stale)."""

    def __init__(self, path: str, log: Any) -> None:
        self.path = Path(path)
        self.log = log
        self._error: str | None = None

    def __call__(self, state: CorrectionState) -> None:
        try:
            atomic_write(self.path, state.to_json())
        except OSError as exc:
            error = f"{exc.strerror or exc}"
            if error != self._error:
                self._error = error
                self.log.error("ntrip_state_unwritable", file=str(self.path),
                               error=error)
            return
        self._error = None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    path = args.check_config or args.config
    try:
        cfg: NtripConfig = load_ntrip_config(path)
    except ConfigError as exc:
        for error in exc.errors:
            print(f"{exc.source}: {error}", file=sys.stderr)
        return EXIT_CONFIG
    if args.check_config:
        print(f"{args.check_config}: ok")
        return EXIT_OK
    configure_logging(args.log_level, args.log_json)
    log = get_logger("mowerd.ntrip")
    try:
        credentials = read_credentials(credentials_path(cfg.caster.credentials_file))
    except CredentialsError as exc:
        log.error("ntrip_credentials_refused", error=str(exc))
        print(f"mowerd-ntrip: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    stop = False

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    from daemon.ntrip.client import NtripClient  # the sockets only once the files are good

    client = NtripClient(cfg, credentials, log=log, publish=StateFile(cfg.status.state_file, log))
    log.info("ntrip_start", caster=client.caster, version=cfg.caster.version,
             receiver=cfg.receiver.port, gga=cfg.gga.send, user=credentials.user,
             credentials=credentials.source)
    client.run(lambda: stop)
    log.info("ntrip_stopped", caster=client.caster, rtcm_bytes=client.rtcm_bytes)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
