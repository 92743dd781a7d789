"""mowerd-mqtt's configuration (``/etc/mowerd/mqtt.toml``).

No secret lives here: the broker login (``user:password``, one line) is a credentials file
only the service may read (daemon/credentials.py; the unit hands it over with
``LoadCredential=mqtt:/etc/mowerd/mqtt-credentials``), used when ``broker.login`` is true.
"""

from __future__ import annotations

import re
import socket
from dataclasses import dataclass
from pathlib import Path

from daemon.config import ConfigError, load_settings, setting

HOSTNAME = "@hostname"  # machine.id's default: the host name
MACHINE_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
TOPIC_PREFIX = re.compile(r"[A-Za-z0-9_-]{1,64}(/[A-Za-z0-9_-]{1,64}){0,7}")


@dataclass(frozen=True)
class BrokerConfig:
    host: str = setting("localhost", "MQTT broker host name or address")
    port: int = setting(1883, "broker TCP port (8883 is the usual one with TLS)",
                        lo=1, hi=65535)
    login: bool = setting(False, "log in with the user:password of credentials_file "
                          "(false: anonymous)")
    credentials_file: str = setting("mqtt", "user:password file for the broker's login; a "
                                    "bare name is looked up in $CREDENTIALS_DIRECTORY "
                                    "(systemd LoadCredential=)")
    keepalive_s: int = setting(30, "MQTT keep-alive; the broker publishes the last will "
                               "(availability offline) about 1.5 times this after the bridge "
                               "went silent", lo=5, hi=3600)
    backoff_s: float = setting(1.0, "first wait before reconnecting after a failure",
                               lo=0.1, hi=600.0)
    backoff_max_s: float = setting(60.0, "longest wait (doubling from backoff_s)",
                                   lo=0.1, hi=3600.0)
    max_queued: int = setting(200, "messages held for the broker while it is slow or away "
                              "(then dropped: state is republished on reconnect)",
                              lo=10, hi=100_000)


@dataclass(frozen=True)
class TlsConfig:
    enabled: bool = setting(False, "connect with TLS (certificate and host name checked)")
    ca_file: str = setting("/etc/ssl/certs/ca-certificates.crt", "CA certificates (PEM) the "
                           "broker's certificate must chain to (default: Debian's bundle)")


@dataclass(frozen=True)
class MachineConfig:
    id: str = setting(HOSTNAME, f"this machine's name in the topics, 1-64 of A-Z a-z 0-9 _ - "
                      f"({HOSTNAME}: the host name); unique on the broker")
    name: str = setting("Mower", "Home Assistant names the device <name> <id>")
    topic_prefix: str = setting("mowerd", "first topic levels; the contract lives under "
                                "<topic_prefix>/v1/<id>/")


@dataclass(frozen=True)
class DaemonConfig:
    control_socket: str = setting("/run/mowerd/control.sock", "mowerd's control socket "
                                  "(files.control_socket of mowerd.toml)")
    request_timeout_s: float = setting(5.0, "longest wait for one control socket reply",
                                       lo=0.2, hi=60.0)
    run_summaries: bool = setting(True, "publish the last finished run's summary from "
                                  "telemetry_db")
    telemetry_db: str = setting("/var/lib/mowerd/telemetry.sqlite",
                                "mowerd's telemetry database (telemetry.db under "
                                "files.state_dir), opened read only")
    runs_poll_s: float = setting(5.0, "how often the telemetry database is asked for a newly "
                                 "finished run", lo=0.5, hi=600.0)


@dataclass(frozen=True)
class PublishConfig:
    pose_rate_hz: float = setting(2.0, "pose messages per second (and the control socket's "
                                  "status poll rate)", lo=0.1, hi=10.0)
    status_interval_s: float = setting(5.0, "status republished this often (and at once on "
                                       "a state change)", lo=0.5, hi=600.0)


@dataclass(frozen=True)
class CommandConfig:
    enabled: bool = setting(True, "accept commands on <base>/cmd/<name>")
    max_age_s: float = setting(10.0, "a command whose ts is older (or later than now by "
                               "more) is refused as stale; a stop is carried out however "
                               "late", lo=0.5, hi=600.0)


@dataclass(frozen=True)
class DiscoveryConfig:
    enabled: bool = setting(True, "publish Home Assistant MQTT discovery configs")
    prefix: str = setting("homeassistant", "Home Assistant's discovery prefix")


@dataclass(frozen=True)
class MqttConfig:
    broker: BrokerConfig = BrokerConfig()
    tls: TlsConfig = TlsConfig()
    machine: MachineConfig = MachineConfig()
    daemon: DaemonConfig = DaemonConfig()
    publish: PublishConfig = PublishConfig()
    commands: CommandConfig = CommandConfig()
    discovery: DiscoveryConfig = DiscoveryConfig()


def load_mqtt_config(path: str | Path) -> MqttConfig:
    """Raises daemon.config.ConfigError naming every bad key."""
    cfg = load_settings(MqttConfig, path)
    errors = []
    if cfg.broker.backoff_max_s < cfg.broker.backoff_s:
        errors.append("broker.backoff_max_s: must be >= broker.backoff_s")
    if cfg.machine.id != HOSTNAME and not MACHINE_ID.fullmatch(cfg.machine.id):
        errors.append(f"machine.id: {cfg.machine.id!r} must be 1-64 of A-Z a-z 0-9 _ -")
    for key, value in (("machine.topic_prefix", cfg.machine.topic_prefix),
                       ("discovery.prefix", cfg.discovery.prefix)):
        if not TOPIC_PREFIX.fullmatch(value):
            errors.append(f"{key}: {value!r} must be topic levels of A-Z a-z 0-9 _ - "
                          "joined by /")
    if errors:
        raise ConfigError(str(path), errors)
    return cfg


def machine_id(cfg: MqttConfig, hostname: str | None = None) -> str:
    """``machine.id``; for :data:`HOSTNAME` the host name, every character a topic may not
    hold as ``_``."""
    if cfg.machine.id != HOSTNAME:
        return cfg.machine.id
    name = (hostname or socket.gethostname()).split(".")[0]
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)[:64] or "mower"
