"""mowerd-web's logins without a browser: hashes, the users file, sessions, the limiter."""

from __future__ import annotations

from pathlib import Path

import pytest

from daemon.web.auth import (
    LoginLimiter,
    Sessions,
    User,
    UsersFileError,
    csrf_ok,
    hash_password,
    load_users,
    set_user,
    verify_password,
)


def test_a_hash_verifies_its_password_only() -> None:
    encoded = hash_password("correct horse")
    assert encoded.startswith("scrypt$16384$8$1$")
    assert verify_password("correct horse", encoded)
    assert not verify_password("correct horsE", encoded)
    assert hash_password("correct horse") != encoded  # salted
    assert not verify_password("x", "scrypt$broken")
    assert not verify_password("x", "md5$1$1$1$AA==$AA==")


def test_the_users_file_is_written_0600_and_read_back(tmp_path: Path) -> None:
    users = tmp_path / "users"
    set_user(users, "alice", "operator", "pw-alice-1")
    set_user(users, "bob", "viewer", "pw-bob-12")
    set_user(users, "alice", "operator", "pw-alice-2")  # a new password replaces the old
    assert users.stat().st_mode & 0o777 == 0o600
    found = load_users(users)
    assert {u.name: u.role for u in found.values()} == {"alice": "operator", "bob": "viewer"}
    assert verify_password("pw-alice-2", found["alice"].password_hash)


def test_a_users_file_others_may_read_is_refused(tmp_path: Path) -> None:
    users = tmp_path / "users"
    set_user(users, "alice", "operator", "pw-alice-1")
    users.chmod(0o640)
    with pytest.raises(UsersFileError, match="chmod 600"):
        load_users(users)


@pytest.mark.parametrize(("text", "error"), [
    ("", "no users"),
    ("alice:admin:scrypt$x\n", "role one of operator, viewer"),
    ("alice:operator\n", "expected name:role:scrypt"),
])
def test_malformed_users_files_say_why(tmp_path: Path, text: str, error: str) -> None:
    users = tmp_path / "users"
    users.write_text(text)
    users.chmod(0o600)
    with pytest.raises(UsersFileError, match=error):
        load_users(users)


def test_sessions_carry_a_csrf_token_and_expire_when_idle() -> None:
    sessions = Sessions(idle_s=10.0)
    token = sessions.create(User("bob", "viewer", "h"), now=0.0)
    session = sessions.get(token, now=5.0)
    assert session is not None and not session.may_operate
    assert csrf_ok(session, session.csrf) and not csrf_ok(session, None)
    assert not csrf_ok(session, session.csrf[:-1] + "x")
    assert sessions.get(token, now=14.0) is not None  # seen at 5 s: idle for 9 s
    assert sessions.get(token, now=24.5) is None
    assert sessions.get("forged", now=0.0) is None


def test_the_limiter_locks_an_address_or_name_out_after_five_failures() -> None:
    limiter = LoginLimiter(max_failures=5, window_s=60.0, lockout_s=60.0)
    keys = ("addr:10.0.0.9", "user:alice")
    for k in range(4):
        assert not limiter.failed(keys, now=float(k))
    assert limiter.locked_for(keys, now=4.0) == 0.0
    assert limiter.failed(keys, now=4.0)  # the fifth
    assert limiter.locked_for(("addr:10.0.0.9", "user:carol"), now=5.0) == pytest.approx(59.0)
    assert limiter.locked_for(("addr:10.0.0.7", "user:alice"), now=5.0) == pytest.approx(59.0)
    assert limiter.locked_for(keys, now=64.5) == 0.0


def test_failures_spread_beyond_the_window_do_not_lock() -> None:
    limiter = LoginLimiter(max_failures=5, window_s=60.0, lockout_s=60.0)
    for k in range(10):
        assert not limiter.failed(("user:alice",), now=20.0 * k)
    limiter.succeeded(("user:alice",))
    assert limiter.locked_for(("user:alice",), now=200.0) == 0.0
