"""mowerd-web's request bodies (hypothesis with garbage): login forms, path checks and
uploads, command and path names in the URL get an answer, never an exception (a 500).

The app is called as ASGI directly (no server, no browser, no mowerd: its control socket
is absent, so whatever reaches mowerd is answered "cannot be reached")."""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from helpers import mission_path, path_bytes
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from daemon.config import parse_config
from daemon.paths.codec import dump_path
from daemon.web.app import COOKIE, LOGIN_COOKIE, WebSettings, create_app
from daemon.web.auth import User, hash_password

STATE = Path(tempfile.mkdtemp(prefix="mowerd-web-requests-"))
CONFIG = parse_config({"files": {"state_dir": str(STATE),
                                 "control_socket": str(STATE / "absent.sock")},
                       "vehicle": {"reverse_turns": True, "pivot_turns": True}})
USER = User("op", "operator", hash_password("pw-op-123"))
APP = create_app(WebSettings(CONFIG, {USER.name: USER}, cache_dir=STATE / "web"))
WEB = APP.state.web
(STATE / "web" / "paths").mkdir(parents=True, exist_ok=True)


def call(method: str, path: str, headers: dict[str, str], body: bytes) -> tuple[int, bytes]:
    """One request through the ASGI app: (status, body)."""
    async def run() -> tuple[int, bytes]:
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
                 "method": method, "scheme": "http", "path": path,
                 "raw_path": path.encode("utf-8", "surrogateescape"), "query_string": b"",
                 "root_path": "", "client": ("127.0.0.1", 40000),
                 "server": ("testserver", 80),
                 "headers": [(k.lower().encode(), v.encode("latin-1")) for k, v in
                             headers.items()]}
        messages = [{"type": "http.request", "body": body, "more_body": False}]
        out: dict[str, Any] = {"status": None, "body": b""}

        async def receive() -> dict[str, Any]:
            return messages.pop(0) if messages else {"type": "http.disconnect"}

        async def send(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                out["status"] = message["status"]
            elif message["type"] == "http.response.body":
                out["body"] += message.get("body", b"")
        await APP(scope, receive, send)
        return out["status"], out["body"]
    return asyncio.run(run())


def session_headers(content_type: str | None, csrf: str | None = None) -> dict[str, str]:
    token = WEB.sessions.create(USER, time.monotonic())
    headers = {"cookie": f"{COOKIE}={token}",
               "x-csrf-token": csrf or WEB.sessions.get(token, time.monotonic()).csrf}
    if content_type is not None:
        headers["content-type"] = content_type
    return headers


def multipart(boundary: str, parts: list[tuple[str, str | None, bytes]]) -> bytes:
    out = b""
    for name, filename, data in parts:
        disposition = f'form-data; name="{name}"' + (
            f'; filename="{filename}"' if filename is not None else "")
        out += (f"--{boundary}\r\nContent-Disposition: {disposition}\r\n\r\n".encode()
                + data + b"\r\n")
    return out + f"--{boundary}--\r\n".encode()


VALID = [path_bytes(), dump_path(mission_path("u")), dump_path(mission_path("pivot"))]
file_bytes = st.one_of(
    st.binary(max_size=400), st.sampled_from(VALID),
    st.tuples(st.sampled_from(VALID), st.integers(0, 2000), st.binary(min_size=1, max_size=8))
    .map(lambda t: t[0][:t[1]] + t[2] + t[0][t[1] + len(t[2]):]))
names = st.text(alphabet=st.characters(codec="latin-1", exclude_characters='"\r\n'),
                max_size=12)
parts = st.lists(st.tuples(st.sampled_from(["file", "csrf", "select", "username", "password",
                                            "x"]) | names,
                           st.none() | names, file_bytes), max_size=4)
content_types = st.sampled_from([
    "multipart/form-data; boundary=b0undary", "multipart/form-data", "multipart/form-data; "
    "boundary=", "application/x-www-form-urlencoded", "text/plain", None])
bodies = st.one_of(st.binary(max_size=600), parts.map(lambda p: multipart("b0undary", p)),
                   st.dictionaries(names, names, max_size=4).map(
                       lambda d: "&".join(f"{k}={v}" for k, v in d.items()).encode("latin-1")))


def assert_answered(status: int, body: bytes) -> None:
    assert status in (200, 303, 400, 403, 404, 413, 429), (status, body[:200])
    if status == 200 and body.startswith(b"{"):
        assert isinstance(json.loads(body)["ok"], bool)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example("/api/paths/check", None, b"", "\xe9")  # a non-ASCII CSRF header: TypeError, a 500
@given(st.sampled_from(["/api/paths/check", "/api/paths/upload"]), content_types, bodies,
       st.none() | st.text(alphabet=st.characters(codec="latin-1"), max_size=8))
def test_garbage_path_checks_and_uploads_are_answered(route: str, content_type: str | None,
                                                      body: bytes, csrf: str | None) -> None:
    assert_answered(*call("POST", route, session_headers(content_type, csrf), body))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example("application/x-www-form-urlencoded", b"csrf=%C3%A9", True)  # TypeError: 500
@given(content_types, bodies, st.booleans())
def test_garbage_logins_are_answered(content_type: str | None, body: bytes,
                                     with_cookie: bool) -> None:
    headers = {} if content_type is None else {"content-type": content_type}
    if with_cookie:
        headers["cookie"] = f"{LOGIN_COOKIE}=tok"
    status, reply = call("POST", "/login", headers, body)
    assert_answered(status, reply)


@settings(max_examples=150, deadline=None)
@example(("GET", "/api/runs/{}"), "0")  # no telemetry database yet: StoreError, a 500
@example(("GET", "/api/runs/{}/export/track.csv"), "1")
@given(st.sampled_from([("POST", "/api/command/{}"), ("POST", "/api/paths/{}/select"),
                        ("GET", "/api/paths/{}/geometry"), ("GET", "/api/runs/{}"),
                        ("GET", "/api/runs/1/{}.png"), ("GET", "/api/runs/1/export/{}.csv"),
                        ("GET", "/api/runs/{}/export/track.csv")]),
       st.text(alphabet=st.characters(codec="utf-8", exclude_characters="/?#"), min_size=1,
               max_size=20))
def test_any_name_in_the_url_is_answered(route: tuple[str, str], name: str) -> None:
    method, template = route
    assert_answered(*call(method, template.format(name), session_headers(None), b""))
