"""A credentials file (``user:password``, one line) that only the service may read.

mowerd-ntrip (the caster's login) and mowerd-mqtt (the broker's) keep their secrets out of
their configs this way.  Under systemd the file is handed over with
``LoadCredential=NAME:/etc/mowerd/...``: systemd copies it, readable by the service alone,
into ``$CREDENTIALS_DIRECTORY``, where a bare name in the config is looked up.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path


class CredentialsError(ValueError):
    """The credentials file cannot be used; the message says what to fix."""


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str
    source: str  # the file they came from

    def __repr__(self) -> str:  # never the password, in a log line or a traceback
        return f"Credentials(user={self.user!r}, source={self.source!r})"


def credentials_path(name: str, key: str, environ: dict[str, str] | None = None) -> Path:
    """Where the setting ``key`` (value ``name``) points: an absolute or ./relative path as
    given, a bare name inside ``$CREDENTIALS_DIRECTORY``."""
    env = os.environ if environ is None else environ
    if os.sep in name:
        return Path(name)
    directory = env.get("CREDENTIALS_DIRECTORY")
    if not directory:
        raise CredentialsError(
            f"{key} {name!r} is a bare name but $CREDENTIALS_DIRECTORY is "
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
