"""mowerd-ntrip: RTK corrections from an NTRIP caster to the receiver's correction port.

``mowerd-ntrip --config FILE`` validates the config and the credentials file and runs the
client until SIGTERM / SIGINT (exit 0); a config or credentials problem is one line per
error on stderr and exit 2 (the unit does not restart on it: RestartPreventExitStatus=2).
``--check-config FILE`` only validates the config (not the credentials: they exist only
inside the service's sandbox).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from daemon.atomicfile import atomic_write
from daemon.ntrip.config import load_ntrip_config
from daemon.service.companion import (
    EXIT_CONFIG,
    EXIT_OK,
    companion_parser,
    load_or_report,
    login,
    stop_on_signals,
)
from daemon.service.logs import configure_logging, get_logger
from drivers.gnss.corrections import CorrectionState

DEFAULT_CONFIG = "/etc/mowerd/ntrip.toml"


def build_parser() -> argparse.ArgumentParser:
    return companion_parser("mowerd-ntrip", __doc__.splitlines()[0], DEFAULT_CONFIG)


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
    cfg = load_or_report(load_ntrip_config, args)
    if isinstance(cfg, int):
        return cfg
    configure_logging(args.log_level, args.log_json)
    log = get_logger("mowerd.ntrip")
    credentials = login(cfg.caster.credentials_file, "caster.credentials_file", "mowerd-ntrip",
                        log)
    if credentials is None:
        return EXIT_CONFIG
    stop = stop_on_signals()
    from daemon.ntrip.client import NtripClient  # the sockets only once the files are good

    client = NtripClient(cfg, credentials, log=log, publish=StateFile(cfg.status.state_file, log))
    log.info("ntrip_start", caster=client.caster, version=cfg.caster.version,
             receiver=cfg.receiver.port, gga=cfg.gga.send, user=credentials.user,
             credentials=credentials.source)
    client.run(stop)
    log.info("ntrip_stopped", caster=client.caster, rtcm_bytes=client.rtcm_bytes)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
