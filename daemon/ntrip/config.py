"""mowerd-ntrip's configuration (``/etc/mowerd/ntrip.toml``) and its credentials file.

The config holds no secret and may be world-readable; the credentials (``user:password``,
one line) live in their own file that only the service may read.  Under systemd that file
is handed over with ``LoadCredential=ntrip:/etc/mowerd/ntrip-credentials``: systemd copies
it, readable by the service alone, into ``$CREDENTIALS_DIRECTORY``, where a bare name in
``caster.credentials_file`` is looked up.
"""

from __future__ import annotations

import math
import os
import stat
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


# --------------------------------------------------------------------------- credentials


class CredentialsError(ValueError):
    """The credentials file cannot be used; the message says what to fix."""


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str
    source: str  # the file they came from

    def __repr__(self) -> str:  # never the password, in a log line or a traceback
        return f"Credentials(user={self.user!r}, source={self.source!r})"


def credentials_path(name: str, environ: dict[str, str] | None = None) -> Path:
    """Where ``caster.credentials_file`` points: an absolute or ./relative path as given, a
    bare name inside ``$CREDENTIALS_DIRECTORY``."""
    env = os.environ if environ is None else environ
    if os.sep in name:
        return Path(name)
    directory = env.get("CREDENTIALS_DIRECTORY")
    if not directory:
        raise CredentialsError(
            f"caster.credentials_file {name!r} is a bare name but $CREDENTIALS_DIRECTORY is "
            "not set (run under the unit, which has LoadCredential=, or give a path)")
    return Path(directory) / name


def read_credentials(path: Path) -> Credentials:
    """``user:password`` from the first line of ``path`` (the password may hold ':').

    Refused: a file other users may read or write (any permission for "other"), a file
    readable by a group that is not the service's own, a file that is not a regular file.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError as exc:
        raise CredentialsError(f"cannot read the credentials file {path}: "
                               f"{exc.strerror or exc}") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise CredentialsError(f"the credentials file {path} is not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & stat.S_IRWXO:
            raise CredentialsError(
                f"the credentials file {path} is readable or writable by every user (mode "
                f"{mode:04o}); refusing it. Fix: chmod 600 {path} (or 640 with the "
                "service's group), and change the password if others could read it")
        if mode & stat.S_IRWXG and st.st_gid not in (os.getgid(), *os.getgroups()):
            raise CredentialsError(
                f"the credentials file {path} is readable by group {st.st_gid}, which is not "
                f"this service's (mode {mode:04o}); refusing it. Fix: chmod 600 {path}")
        data = os.read(fd, 4097)
    finally:
        os.close(fd)
    if len(data) > 4096:
        raise CredentialsError(f"the credentials file {path} is longer than 4096 bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CredentialsError(f"the credentials file {path} is not UTF-8 text") from exc
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    user, colon, password = line.partition(":")
    if not colon or not user:
        raise CredentialsError(f"the credentials file {path} must hold one line "
                               "user:password")
    return Credentials(user, password, str(path))
