"""mowerd-mqtt: mowerd on an MQTT broker (state, pose, faults, runs; commands with results).

``mowerd-mqtt --config FILE`` validates the config and the credentials file and runs the
bridge until SIGTERM / SIGINT (exit 0); a config or credentials problem is one line per
error on stderr and exit 2 (the unit does not restart on it: RestartPreventExitStatus=2).
A broker that is away or refuses the login is a log event and a retry, never an exit.
``--check-config FILE`` only validates the config.
"""

from __future__ import annotations

import argparse
import sys

from daemon.credentials import Credentials
from daemon.mqtt.config import load_mqtt_config
from daemon.service.companion import (
    EXIT_CONFIG,
    EXIT_OK,
    companion_parser,
    load_or_report,
    login,
    stop_on_signals,
)
from daemon.service.logs import configure_logging, get_logger

DEFAULT_CONFIG = "/etc/mowerd/mqtt.toml"


def build_parser() -> argparse.ArgumentParser:
    return companion_parser("mowerd-mqtt", __doc__.splitlines()[0], DEFAULT_CONFIG)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = load_or_report(load_mqtt_config, args)
    if isinstance(cfg, int):
        return cfg
    configure_logging(args.log_level, args.log_json)
    log = get_logger("mowerd.mqtt")
    credentials: Credentials | None = None
    if cfg.broker.login:
        credentials = login(cfg.broker.credentials_file, "broker.credentials_file",
                            "mowerd-mqtt", log)
        if credentials is None:
            return EXIT_CONFIG
    stop = stop_on_signals()
    from daemon.mqtt.bridge import Bridge  # paho only once the files are good

    bridge = Bridge(cfg, credentials, log)
    log.info("mqtt_start", broker=bridge.broker, base=bridge.topics.base,
             tls=cfg.tls.enabled, user=None if credentials is None else credentials.user,
             socket=cfg.daemon.control_socket, pose_rate_hz=cfg.publish.pose_rate_hz)
    bridge.run(stop)
    log.info("mqtt_stopped", **bridge.counters)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
