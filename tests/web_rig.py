"""mowerd-web as a child process against a :class:`live_sil.LiveSil`, and a browser for it.

:class:`WebProcess` writes a users file (an operator and a viewer), starts
``mowerd-web serve`` on a free localhost port and waits for it to answer;
:func:`chromium` launches Debian's chromium (``/usr/bin/chromium``, ``CHROMIUM`` to
override) through Playwright, which downloads no browser of its own here.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import sys
import urllib.error
import urllib.parse
import urllib.request
from http.cookiejar import CookieJar
from pathlib import Path
from typing import Any

from live_sil import Child, LiveSil

from daemon.web.auth import set_user

USERS = {"op": ("operator", "operator-pw-1"), "viewer": ("viewer", "viewer-pw-1")}
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def chromium_missing() -> str | None:
    """Why the browser tests cannot run here (None: they can)."""
    if shutil.which(CHROMIUM) is None:
        return f"{CHROMIUM} missing (apt-get install chromium; hil/vm/install-deps.sh)"
    try:
        import playwright  # noqa: F401
    except ImportError:
        return "playwright missing (pip install -e '.[dev]')"
    return None


class WebProcess(Child):
    what = "mowerd-web (answering)"

    def __init__(self, sil: LiveSil, directory: Path, *args: str):
        self.dir = directory
        directory.mkdir(parents=True, exist_ok=True)
        self.users = directory / "users"
        for name, (role, password) in USERS.items():
            set_user(self.users, name, role, password)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        super().__init__([str(Path(sys.executable).parent / "mowerd-web"), "serve", "--config",
                          str(sil.config), "--users", str(self.users), "--cache-dir",
                          str(directory / "cache"), "--port", str(self.port),
                          "--log-level", "warning", *args], directory / "mowerd-web.log")

    def ready(self) -> bool:
        try:
            with urllib.request.urlopen(self.url + "/login", timeout=2.0) as r:
                return r.status == 200
        except OSError:
            return False


class HttpClient:
    """A cookie-keeping HTTP client of the web app (no browser): for the protocol tests."""

    def __init__(self, base: str):
        self.base = base
        self.jar = CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(self.jar))

    def request(self, method: str, path: str, data: dict[str, str] | None = None,
                headers: dict[str, str] | None = None) -> tuple[int, str]:
        body = None if data is None else urllib.parse.urlencode(data).encode()
        req = urllib.request.Request(self.base + path, data=body, method=method,
                                     headers=headers or {})
        try:
            with self.opener.open(req, timeout=10.0) as r:
                return r.status, r.read().decode()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read().decode()

    def headers(self, path: str) -> dict[str, str]:
        with self.opener.open(self.base + path, timeout=10.0) as r:
            return {k.lower(): v for k, v in r.headers.items()}

    def login(self, name: str, password: str) -> int:
        _, page = self.request("GET", "/login")
        token = re.search(r'name="csrf" value="([^"]+)"', page)
        assert token is not None
        status, _ = self.request("POST", "/login", {"username": name, "password": password,
                                                   "csrf": token.group(1)})
        return status

    def csrf(self) -> str:
        _, page = self.request("GET", "/status")
        token = re.search(r'<meta name="csrf" content="([^"]+)"', page)
        assert token is not None, page[:300]
        return token.group(1)


def chromium(playwright: Any) -> Any:
    return playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
