"""A missing GNSS port is logged, once per change of condition (issue 10, "also seen").

The observed daemon logged ``ready`` and nothing else while ``open_failures`` climbed
in ``status``.  Here the real service runs in a thread on a ``virtual`` CAN channel
with its GNSS port pointing at a path that does not exist; then a pty appears there.
"""

from __future__ import annotations

import os
import time
import tty
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from helpers import WAIT_S, wait_until
from service_rig import serve
from vcan.silproc import sil_overrides, sil_toml

from daemon.config import load_config
from daemon.service.control_socket import send_request
from daemon.service.daemon import Service


class Recorder:
    """Wraps the service's logger and keeps every (level, event, fields)."""

    def __init__(self, log: Any) -> None:
        self._log = log
        self.events: list[tuple[str, str, dict[str, Any]]] = []

    def __getattr__(self, level: str) -> Callable[..., None]:
        def emit(event: str, **fields: Any) -> None:
            self.events.append((level, event, fields))
            getattr(self._log, level)(event, **fields)
        return emit

    def named(self, prefix: str) -> list[tuple[str, str, dict[str, Any]]]:
        return [e for e in self.events if e[1].startswith(prefix)]


def test_missing_gnss_port_is_logged_once_with_port_and_reason(tmp_path: Path) -> None:
    port = tmp_path / "gnss"  # does not exist yet
    config = tmp_path / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(
        tmp_path, interface="virtual", channel=f"gnsslog-{uuid.uuid4().hex}", gnss_port=port,
        gnss={"reopen_backoff_s": 0.05, "reopen_backoff_max_s": 0.1})))
    service = Service(load_config(config), config_path=str(config))
    log = Recorder(service.log)
    service.log = log
    thread, result = serve(service)
    master = -1
    try:
        sock = tmp_path / "control.sock"
        wait_until("the control socket", sock.exists)

        def failures() -> int:
            return send_request(sock, {"cmd": "status"}, timeout_s=10.0)["gnss"]["open_failures"]
        wait_until("seven failed opens", lambda: failures() >= 7)
        lines = log.named("gnss_port")
        assert [(lvl, ev) for lvl, ev, _ in lines] == [("warning", "gnss_port_unavailable")]
        fields = lines[0][2]
        assert fields["port"] == str(port) and str(port) in fields["error"]
        assert fields["error"].startswith("open failed")

        master, slave = os.openpty()  # the receiver is plugged in
        tty.setraw(slave)
        port.symlink_to(os.ttyname(slave))
        os.close(slave)
        wait_until("the port to open", lambda: log.named("gnss_port_open"))
        time.sleep(0.3)  # more loop periods: no further line while the condition holds
        assert [ev for _, ev, _ in log.named("gnss_port")] == [
            "gnss_port_unavailable", "gnss_port_open"]
    finally:
        service.flags.stop = True
        thread.join(WAIT_S)
        if master >= 0:
            os.close(master)
    assert result == [0]
