"""mowerd-web's logins: password hashes in a file, sessions, CSRF tokens, the failure limiter.

The users file (``--users``, one ``name:role:hash`` a line, ``#`` comments) holds scrypt
hashes (``hashlib.scrypt``: no extra dependency; N=2^14, r=8, p=1, 16 MB and ~50 ms per
check here) as ``scrypt$N$r$p$salt$hash`` (base64).  It must be readable by the service
only: a file that its group or others may read is refused at start.  Roles: ``operator``
(everything) and ``viewer`` (read-only: looks, and may stop).

Sessions live in the web process's memory (a restart logs everybody out): a random token in
the cookie, and per session a random CSRF token that every state-changing request must
carry.  Failed logins are counted per client address and per user name; after
:data:`MAX_FAILURES` within :data:`FAILURE_WINDOW_S` that address or name is refused for
:data:`LOCKOUT_S` without checking the password.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import secrets
import stat
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

ROLES = ("operator", "viewer")
SCRYPT_N, SCRYPT_R, SCRYPT_P = 2 ** 14, 8, 1
MAX_FAILURES = 5
FAILURE_WINDOW_S = 60.0
LOCKOUT_S = 60.0
SESSION_IDLE_S = 8 * 3600.0


class UsersFileError(Exception):
    """The users file cannot be used; the message says why."""


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def hash_password(password: str, salt: bytes | None = None) -> str:
    salt = salt or os.urandom(16)
    digest = hashlib.scrypt(password.encode(), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P,
                            dklen=32)
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(digest)}"


def verify_password(password: str, encoded: str) -> bool:
    try:
        scheme, n, r, p, salt, digest = encoded.split("$")
        if scheme != "scrypt":
            return False
        want = base64.b64decode(digest)
        got = hashlib.scrypt(password.encode(), salt=base64.b64decode(salt), n=int(n),
                             r=int(r), p=int(p), dklen=len(want), maxmem=2 ** 26)
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got, want)


@dataclass(frozen=True)
class User:
    name: str
    role: str
    password_hash: str


def parse_users(text: str, source: str) -> dict[str, User]:
    users: dict[str, User] = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(":")
        if len(parts) != 3 or not parts[0] or parts[1] not in ROLES \
                or not parts[2].startswith("scrypt$"):
            raise UsersFileError(f"{source}:{number}: expected name:role:scrypt$..., role one "
                                 f"of {', '.join(ROLES)}")
        users[parts[0]] = User(*parts)
    return users


def load_users(path: Path) -> dict[str, User]:
    """The users of ``path``; UsersFileError if it is unreadable, malformed, empty, or
    readable by its group or others."""
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as exc:
        raise UsersFileError(f"{path}: {exc.strerror or exc}") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise UsersFileError(f"{path}: readable by others (mode {stat.filemode(mode)}); "
                             f"chmod 600 {path}")
    users = parse_users(text, str(path))
    if not users:
        raise UsersFileError(f"{path}: no users (add one: mowerd-web passwd --users {path} "
                             "NAME)")
    return users


def set_user(path: Path, name: str, role: str, password: str) -> None:
    """Add or replace ``name`` in the users file (created mode 0600)."""
    if not name or ":" in name or role not in ROLES:
        raise UsersFileError(f"user name without ':' and role one of {', '.join(ROLES)}")
    users = parse_users(path.read_text(), str(path)) if path.exists() else {}
    users[name] = User(name, role, hash_password(password))
    text = "".join(f"{u.name}:{u.role}:{u.password_hash}\n" for u in users.values())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(text)
    os.chmod(path, 0o600)


@dataclass
class Session:
    user: str
    role: str
    csrf: str
    last_seen: float

    @property
    def may_operate(self) -> bool:
        return self.role == "operator"


class Sessions:
    """Session tokens -> :class:`Session`; idle ones expire."""

    def __init__(self, idle_s: float = SESSION_IDLE_S):
        self.idle_s = idle_s
        self._by_token: dict[str, Session] = {}

    def create(self, user: User, now: float) -> str:
        token = secrets.token_urlsafe(32)
        self._by_token[token] = Session(user.name, user.role, secrets.token_urlsafe(32), now)
        return token

    def get(self, token: str | None, now: float) -> Session | None:
        session = self._by_token.get(token or "")
        if session is None:
            return None
        if now - session.last_seen > self.idle_s:
            del self._by_token[token or ""]
            return None
        session.last_seen = now
        return session

    def drop(self, token: str | None) -> None:
        self._by_token.pop(token or "", None)


def csrf_ok(session: Session, token: str | None) -> bool:
    return token is not None and same_token(session.csrf, token)


def same_token(a: str, b: str) -> bool:
    """Constant-time comparison of two tokens as a client may send them: compared as UTF-8
    bytes (``compare_digest`` refuses a str with non-ASCII characters: a TypeError)."""
    return hmac.compare_digest(a.encode("utf-8", "surrogateescape"),
                               b.encode("utf-8", "surrogateescape"))


@dataclass
class LoginLimiter:
    """Failed logins per key (client address, user name) in a sliding window."""

    max_failures: int = MAX_FAILURES
    window_s: float = FAILURE_WINDOW_S
    lockout_s: float = LOCKOUT_S
    _failures: dict[str, deque[float]] = field(default_factory=dict)
    _locked_until: dict[str, float] = field(default_factory=dict)

    def locked_for(self, keys: tuple[str, ...], now: float) -> float:
        """Seconds for which any of ``keys`` is still refused (0: may try)."""
        return max([0.0, *(self._locked_until.get(k, 0.0) - now for k in keys)])

    def failed(self, keys: tuple[str, ...], now: float) -> bool:
        """Count one failure for each key; True if that locked one of them out."""
        locked = False
        for key in keys:
            times = self._failures.setdefault(key, deque())
            times.append(now)
            while times and times[0] < now - self.window_s:
                times.popleft()
            if len(times) >= self.max_failures:
                self._locked_until[key] = now + self.lockout_s
                times.clear()
                locked = True
        return locked

    def succeeded(self, keys: tuple[str, ...]) -> None:
        for key in keys:
            self._failures.pop(key, None)
