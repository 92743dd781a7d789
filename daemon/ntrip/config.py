"""mowerd-ntrip's configuration (``/etc/mowerd/ntrip.toml``).

The config holds no secret and may be world-readable; the credentials (``user:password``,
one line) live in their own file that only the service may read (daemon/credentials.py).
Under systemd that file is handed over with
``LoadCredential=ntrip:/etc/mowerd/ntrip-credentials``: systemd copies it, readable by the
service alone, into ``$CREDENTIALS_DIRECTORY``, where a bare name in
``caster.credentials_file`` is looked up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from daemon.config import ConfigError, load_settings, setting
from drivers.gnss.ntrip import NTRIP_VERSIONS


@dataclass(frozen=True)
class CasterConfig:
    host: str = setting("localhost", "NTRIP caster host name or address")
    port: int = setting(2101, "caster TCP port", lo=1, hi=65535)
    mountpoint: str = setting("MOUNT", "the mount point (stream) to receive")
    version: str = setting("2.0", "NTRIP protocol version", choices=NTRIP_VERSIONS)
    credentials_file: str = setting("ntrip", "user:password file; a bare name is looked up "
                                    "in $CREDENTIALS_DIRECTORY (systemd LoadCredential=)")
    connect_timeout_s: float = setting(10.0, "TCP connect and response head limit",
                                       lo=0.5, hi=120.0)
    data_timeout_s: float = setting(15.0, "no byte from the caster for this long: reconnect",
                                    lo=1.0, hi=600.0)
    backoff_s: float = setting(1.0, "first wait before reconnecting after a failure",
                               lo=0.1, hi=600.0)
    backoff_max_s: float = setting(60.0, "longest wait (doubling from backoff_s); also the "
                                   "wait after refused credentials", lo=0.1, hi=3600.0)


@dataclass(frozen=True)
class GgaConfig:
    send: str = setting("auto", "GGA upstream: auto (when the sourcetable's STR record of "
                        "the mount point asks for NMEA), always, never",
                        choices=("auto", "always", "never"))
    interval_s: float = setting(10.0, "GGA sent this often while streaming", lo=1.0, hi=600.0)
    fixed_lat_deg: float = setting(math.nan, "position sent until the receiver has one "
                                   "(nan: none, wait for the receiver)", lo=-90.0, hi=90.0)
    fixed_lon_deg: float = setting(math.nan, "its longitude", lo=-180.0, hi=180.0)
    fixed_alt_m: float = setting(0.0, "its altitude above mean sea level", lo=-500.0, hi=9000.0)


@dataclass(frozen=True)
class ReceiverConfig:
    port: str = setting("/dev/ttyUSB1", "the receiver's correction port (F9P UART2): RTCM3 "
                        "in, GGA out (pyserial URL ok)")
    baud: int = setting(115200, "its baud rate",
                        choices=(9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600))
    write_timeout_s: float = setting(1.0, "a write that takes longer is dropped (counted)",
                                     lo=0.05, hi=30.0)
    reopen_backoff_s: float = setting(1.0, "wait before re-opening a vanished port",
                                      lo=0.1, hi=60.0)


@dataclass(frozen=True)
class StatusConfig:
    state_file: str = setting("/run/mowerd-ntrip/state.json", "the published state "
                              "(mowerd's gnss.corrections_state_file reads it)")
    publish_interval_s: float = setting(1.0, "state written this often (and on each change)",
                                        lo=0.1, hi=10.0)


@dataclass(frozen=True)
class NtripConfig:
    caster: CasterConfig = CasterConfig()
    gga: GgaConfig = GgaConfig()
    receiver: ReceiverConfig = ReceiverConfig()
    status: StatusConfig = StatusConfig()


def load_ntrip_config(path: str | Path) -> NtripConfig:
    """Raises daemon.config.ConfigError naming every bad key."""
    cfg = load_settings(NtripConfig, path)
    errors = []
    if cfg.caster.backoff_max_s < cfg.caster.backoff_s:
        errors.append("caster.backoff_max_s: must be >= caster.backoff_s")
    if math.isnan(cfg.gga.fixed_lat_deg) != math.isnan(cfg.gga.fixed_lon_deg):
        errors.append("gga.fixed_lat_deg / gga.fixed_lon_deg: give both or neither")
    if errors:
        raise ConfigError(str(path), errors)
    return cfg
