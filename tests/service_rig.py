"""The mowerd service (daemon.service.daemon) in a thread, against the in-process plant loop.

The plant runs ``hil.plant.__main__.run`` in another thread of this process on the
same python-can ``virtual`` channel and writes real NMEA into a pty.  Everything
the service talks to is real: the notify datagram socket, the control socket,
the path store and telemetry in ``tmp_path``.  Time is the monotonic clock, so
the checks wait for conditions (bounded), never for a fixed duration.

The ``rig`` fixture (conftest.py) is :func:`running_rig`; tests/test_service_*.py use both.
"""

from __future__ import annotations

import base64
import contextlib
import os
import threading
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from helpers import WAIT_S, wait_until
from vcan.silproc import TruthTail, sil_overrides, sil_toml

from daemon.config import load_config
from daemon.service.control_socket import send_request
from daemon.service.daemon import Service, run
from hil.live import LIVE_LIMITS, NotifyListener, serve, start_plant


@dataclass
class Rig:
    tmp: Path
    config: Path
    service: Service
    thread: threading.Thread
    result: list[int]
    notify: NotifyListener
    truth: TruthTail

    @property
    def notes(self) -> list[str]:
        """Every sd_notify datagram received so far."""
        return self.notify.notes

    def ask(self, **request: Any) -> dict[str, Any]:
        return send_request(self.tmp / "control.sock", request, timeout_s=10.0)

    def state(self) -> str:
        return self.ask(cmd="status")["state"]


@contextlib.contextmanager
def running_rig(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                before_start: Callable[[Path], None] | None = None) -> Iterator[Rig]:
    """The service and the plant running in ``tmp_path`` (the ``rig`` fixture's body);
    ``before_start(tmp_path)`` prepares the state directory first."""
    channel = f"svc-{uuid.uuid4().hex}"
    pty = tmp_path / "gnss.pty"
    truth = tmp_path / "truth.jsonl"
    notify = NotifyListener(tmp_path / "notify.sock")
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify.sock"))
    monkeypatch.setenv("WATCHDOG_USEC", "400000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))

    plant, plant_stop = start_plant(channel, pty, "--truth-log", str(truth), "--hdt",
                                    "--seed", "3")
    config = tmp_path / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(tmp_path, interface="virtual", channel=channel,
                                             gnss_port=pty, **LIVE_LIMITS)))
    if before_start is not None:
        before_start(tmp_path)
    service = Service(load_config(config), config_path=str(config))
    thread, result = serve(service)
    r = Rig(tmp_path, config, service, thread, result, notify, TruthTail(truth))
    try:
        wait_until("the control socket", (tmp_path / "control.sock").exists)
        yield r
    finally:
        service.flags.stop = True
        thread.join(WAIT_S)
        plant_stop.set()
        plant.join(WAIT_S)
        notify.close()


def upload(r: Rig, data: bytes, select: bool = True) -> dict[str, Any]:
    return r.ask(cmd="upload", data_b64=base64.b64encode(data).decode(), select=select)


def wait_fix(r: Rig) -> dict[str, Any]:
    """The first status with an RTK fix and no active condition."""
    return wait_until("a GNSS fix and fresh links",
                      lambda: (s := r.ask(cmd="status"))["fix_quality"] == 4
                      and not s["active_conditions"] and s)


def ready_to_start(r: Rig) -> dict[str, Any]:
    """READY=1 sent, then :func:`wait_fix`."""
    wait_until("READY=1", lambda: "READY=1" in r.notes)
    return wait_fix(r)


@contextlib.contextmanager
def service_thread(config: Path) -> Iterator[Service]:
    """The real service (``run``) on the config file in a thread; stopped at the end, and
    its exit code 0."""
    service = Service(load_config(config), config_path=str(config))
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(run(service.cfg, service=service)),
                              daemon=True)
    thread.start()
    try:
        yield service
    finally:
        service.flags.stop = True
        thread.join(WAIT_S)
    assert result == [0]
