"""Live SIL: the real mowerd service and the plant in threads of one process, in real time.

The plant (``hil.plant.__main__.run``) runs on a python-can ``virtual`` channel and writes
real NMEA into a pty; the service (``daemon.service.daemon.run``: the loop, the control
process and socket, the path store, telemetry) reads them as it reads the machine.  Used by
``mowerctl sil-live`` (an operator or the web and MQTT tests drive it through the control
socket) and by the tests' service rig (tests/service_rig.py).

Both share this process and its GIL on what may be a loaded machine, so the input-age and
stall limits are those of :data:`LIVE_LIMITS`; the physical limits are checked in the
in-process SIL on the simulated clock (tests/test_sil_safety.py), not here.
"""

from __future__ import annotations

import contextlib
import queue
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daemon.service.control_socket import ControlClientError, send_request
from daemon.service.daemon import Service, run
from hil.plant.__main__ import build_parser
from hil.plant.__main__ import run as run_plant
from hil.plant.gnss import GnssParams

PLANT_ORIGIN = GnssParams()  # the plant's default ENU origin (the paper's orchard)
PTY_WAIT_S = 30.0

LIVE_LIMITS: dict[str, dict[str, float]] = {
    "timeouts": {"imu_s": 0.5, "track_fb_s": 0.5, "gnss_s": 1.0, "gnss_stale_s": 1.0},
    "loop": {"max_stall_s": 1.0, "overrun_streak_limit": 50},
    "safety": {"motor_mode_grace_s": 1.0, "stop_within_s": 2.0},
}

# The plant's motor controller in a live SIL: a command timeout of 1 s (the stall limit
# above) and at least 10 of the loop's measured command periods, since the loop and the
# plant share one process on what may be a loaded laptop (the mower's 200 ms is checked on
# the simulated clock and on vcan0).
LIVE_PLANT_ARGS = ("--cmd-timeout", "1.0", "--cmd-timeout-periods", "10")


def sil_overrides(tmp: Path, *, interface: str, channel: str, gnss_port: Path,
                  **sections: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The config keys every SIL run changes (``{section: {key: value}}`` over
    daemon/examples/sil.toml): bus, pty, the plant's origin, state dir and socket in ``tmp``;
    ``sections`` adds more."""
    base: dict[str, dict[str, Any]] = {
        "can": {"interface": interface, "channel": channel},
        "gnss": {"port": str(gnss_port), "origin_lat_deg": PLANT_ORIGIN.origin_lat_deg,
                 "origin_lon_deg": PLANT_ORIGIN.origin_lon_deg,
                 "origin_alt_m": PLANT_ORIGIN.origin_alt_m},
        "files": {"state_dir": str(tmp / "state"), "control_socket": str(tmp / "control.sock")},
    }
    for section, values in sections.items():
        base.setdefault(section, {}).update(values)
    return base


def _wait_for(what: str, ready: Any, timeout_s: float = PTY_WAIT_S) -> None:
    end = time.monotonic() + timeout_s
    while not ready():
        if time.monotonic() > end:
            raise TimeoutError(f"{what} did not appear within {timeout_s:g} s")
        time.sleep(0.01)


class NotifyListener:
    """systemd's end of sd_notify for a live SIL: a datagram socket bound at ``path``, read by
    a thread of its own; each datagram in :attr:`notes`, its monotonic arrival in :attr:`times`.

    ``on_start`` runs first in that thread (a benchmark gives it a priority).  :meth:`close`
    ends the thread before it closes the socket: a socket closed under a thread that is
    reading it lets that read land on the next socket to take the descriptor -- the next
    rig's notify socket, whose READY=1 it would swallow.  The thread blocks in ``recv`` (no
    polling: in a benchmark every wake-up takes the GIL from the loop); an empty datagram
    from :meth:`close` wakes it.
    """

    def __init__(self, path: Path, on_start: Callable[[], None] | None = None) -> None:
        self.notes: list[str] = []
        self.times: list[float] = []
        self._path = str(path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(self._path)
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._collect, args=(on_start,), daemon=True,
                                        name="sd-notify")
        self._thread.start()

    def arrivals(self, note: str) -> list[float]:
        """When each ``note`` (e.g. ``"WATCHDOG=1"``) arrived, in order."""
        return [t for t, n in zip(self.times, self.notes, strict=False) if n == note]

    def close(self) -> None:
        self._closing.set()
        with contextlib.suppress(OSError), \
                socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as waker:
            waker.sendto(b"", self._path)
        self._thread.join(PTY_WAIT_S)
        self._sock.close()

    def _collect(self, on_start: Callable[[], None] | None) -> None:
        if on_start is not None:
            on_start()
        while True:
            data = self._sock.recv(4096)
            if self._closing.is_set():
                return
            self.times.append(time.monotonic())  # before the note: a reader sees both
            self.notes.append(data.decode(errors="replace"))


def start_plant(channel: str, pty: Path, *args: str,
                commands: queue.Queue[str] | None = None
                ) -> tuple[threading.Thread, threading.Event]:
    """The plant on the ``virtual`` bus ``channel``, its NMEA into ``pty`` (waited for), more
    plant options (``python -m hil.plant --help``) in ``args``, its fault-injection command
    lines from ``commands``; set the event to stop it."""
    stop = threading.Event()
    plant_args = build_parser().parse_args([
        "--can-interface", "virtual", "--can-channel", channel, "--nmea-pty", str(pty), *args])
    plant = threading.Thread(target=run_plant, daemon=True, name="sil-plant",
                             args=(plant_args, commands or queue.Queue(), stop))
    plant.start()
    _wait_for("the plant's pty", pty.exists)
    return plant, stop


def serve(service: Service) -> tuple[threading.Thread, list[int]]:
    """``run(service.cfg, service=service)`` in a started daemon thread; the list receives
    its exit code."""
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(run(service.cfg, service=service)),
                              daemon=True, name="mowerd-service")
    thread.start()
    return thread, result


def wait_for_socket(path: Path, service_thread: threading.Thread | None = None,
                    timeout_s: float = PTY_WAIT_S) -> None:
    """Until the control socket ``path`` exists; TimeoutError, also when the service's thread
    ended first (it failed to start: its log says why)."""
    def ready() -> bool:
        if service_thread is not None and not service_thread.is_alive():
            raise TimeoutError("the service ended before its control socket appeared")
        return path.exists()

    _wait_for("the control socket", ready, timeout_s)


def wait_for_status(path: Path, timeout_s: float = PTY_WAIT_S) -> None:
    """Until the service answers ``status`` on its socket (the control process is up)."""
    def answers() -> bool:
        try:
            return bool(send_request(path, {"cmd": "status"}, timeout_s=5.0).get("ok"))
        except ControlClientError:
            return False

    _wait_for("a status reply", answers, timeout_s)
