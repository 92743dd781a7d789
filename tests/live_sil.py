"""``mowerctl sil-live`` as a child process: the live SIL the web tests and benchmarks drive.

:class:`LiveSil` starts it in a directory, waits until its path is uploaded and selected,
and talks to it through the control socket as any operator would; ``close()`` sends SIGTERM
and returns its exit code.  Its output goes to ``DIR/sil-live.log`` (shown on failures).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from helpers import WAIT_S, wait_until
from vcan.silproc import TruthTail

from daemon.service.control_socket import send_request

ROOT = Path(__file__).resolve().parents[1]


class Child:
    """A child process whose output goes to ``log``; waited for until :meth:`ready`."""

    what = "the child"

    def __init__(self, command: list[str], log: Path, stdin: int = subprocess.DEVNULL):
        self.log = log
        with log.open("wb") as out:
            self.proc = subprocess.Popen(command, cwd=ROOT, stdout=out,
                                         stderr=subprocess.STDOUT, stdin=stdin,
                                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            wait_until(f"{self.what} ready", self._ready)
        except BaseException:
            self.close()
            raise

    def _ready(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"{self.what} exited {self.proc.returncode}:\n"
                                 f"{self.output()}")
        return self.ready()

    def ready(self) -> bool:
        raise NotImplementedError

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def close(self) -> int:
        """SIGTERM (SIGKILL if it does not end in time); the exit code."""
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(WAIT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


class LiveSil(Child):
    what = "sil-live (its path uploaded)"

    def __init__(self, directory: Path, *args: str):
        self.dir = directory
        self.socket = directory / "control.sock"
        self.config = directory / "mowerd.toml"
        self.db = directory / "state" / "telemetry.sqlite"
        self.truth = TruthTail(directory / "truth.jsonl")
        directory.mkdir(parents=True, exist_ok=True)
        super().__init__([str(Path(sys.executable).parent / "mowerctl"), "sil-live", "--dir",
                          str(directory), "--log-level", "warning", "--log-json", *args],
                         directory / "sil-live.log", stdin=subprocess.PIPE)

    def ready(self) -> bool:
        return "uploaded and selected" in self.output()

    def plant(self, line: str) -> None:
        """One fault-injection command line to the plant (``fault KIND [SECONDS]``, ...)."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(line.encode() + b"\n")
        self.proc.stdin.flush()

    def ask(self, **request: Any) -> dict[str, Any]:
        return send_request(self.socket, request, timeout_s=10.0)

    def status(self) -> dict[str, Any]:
        return self.ask(cmd="status")

    def wait_ready(self) -> dict[str, Any]:
        """The first status with an RTK fix and no active condition (start is allowed)."""
        return wait_until("a GNSS fix and fresh links",
                          lambda: (s := self.status())["fix_quality"] == 4
                          and not s["active_conditions"] and s)
