"""One poller of mowerd's ``status`` for all browsers: a bounded rate whatever the clients.

A thread sends ``status`` over the control socket every ``1 / rate_hz`` seconds (a reply
is waited for two periods at most, 0.2 s at least; a late poll is not caught up), encodes
the snapshot once, and hands it to the event loop.  Each WebSocket sends the newest snapshot
when it can: a slow client skips snapshots, it never queues them, and nothing it does
reaches the poller or mowerd.  The trail (the poses driven, thinned to one per
:data:`TRAIL_STEP_M`) is kept here so that a page opened late draws it whole, and so is the
mown trail: the poses where the deck was on, one per :data:`MOWN_STEP_M`, each with whether
the deck ran since the one before (the browser sweeps the deck's width along those chords);
it is emptied when the active path changes.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from daemon.service.control_socket import ControlClientError, send_request

TRAIL_POINTS = 5000
TRAIL_STEP_M = 0.05
MOWN_POINTS = 25_000  # 5 km of deck-on track at MOWN_STEP_M
MOWN_STEP_M = 0.2


class StatusPoller:
    def __init__(self, socket_path: str | Path, rate_hz: float = 10.0):
        self.socket_path = socket_path
        self.period_s = 1.0 / rate_hz
        self.latest: dict[str, Any] = {"type": "status", "seq": 0, "reachable": False,
                                       "error": "not polled yet", "status": None}
        self.latest_text = json.dumps(self.latest)
        self.trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        # (e, n, 1 if the deck ran from the point before to this one, else 0: a run starts)
        self.mown: deque[tuple[float, float, int]] = deque(maxlen=MOWN_POINTS)
        self.mown_path: str | None = None  # the active path the mown trail belongs to
        self.deck_was_on = False  # at the last snapshot: the next point joins the last
        self.polls = 0
        self.failures = 0
        self._changed: asyncio.Event | None = None  # set (and replaced) by each snapshot
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="status-poller")

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._changed = asyncio.Event()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        deadline = time.monotonic()
        while not self._stop.is_set():
            self._poll_once()
            deadline += self.period_s
            if deadline < time.monotonic():  # fell behind (a slow reply): no catching up
                deadline = time.monotonic()
            self._stop.wait(max(0.0, deadline - time.monotonic()))

    def _poll_once(self) -> None:
        self.polls += 1
        try:
            status: dict[str, Any] | None = send_request(
                self.socket_path, {"cmd": "status"}, timeout_s=max(0.2, self.period_s * 2))
            error = None
        except ControlClientError as exc:
            status, error = None, str(exc)
            self.failures += 1
        snapshot = {"type": "status", "seq": self.polls, "wall": time.time(),
                    "reachable": status is not None, "error": error, "status": status}
        text = json.dumps(snapshot)
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._publish, snapshot, text)

    def _extend_trail(self, pose: dict[str, Any] | None) -> None:
        if pose is None:
            return
        point = (pose["e_m"], pose["n_m"])
        if not self.trail or math.dist(self.trail[-1], point) >= TRAIL_STEP_M:
            self.trail.append(point)

    def _extend_mown(self, status: dict[str, Any]) -> None:
        if status.get("active_path_id") != self.mown_path:
            self.mown_path = status.get("active_path_id")
            self.mown.clear()
            self.deck_was_on = False
        pose, deck = status.get("pose"), bool(status.get("deck_on"))
        if pose is None or not deck:
            self.deck_was_on = False
            return
        point = (pose["e_m"], pose["n_m"])
        if not self.deck_was_on:
            self.mown.append((*point, 0))
        elif math.dist(self.mown[-1][:2], point) >= MOWN_STEP_M:
            self.mown.append((*point, 1))
        self.deck_was_on = True

    def _publish(self, snapshot: dict[str, Any], text: str) -> None:
        """Event loop thread: the new snapshot, the trails, the waiting clients woken."""
        self.latest, self.latest_text = snapshot, text
        if snapshot["status"] is not None:
            self._extend_trail(snapshot["status"].get("pose"))
            self._extend_mown(snapshot["status"])
        changed = self._changed
        if changed is not None:
            self._changed = asyncio.Event()
            changed.set()

    async def next_after(self, seq: int) -> tuple[int, str]:
        """The newest snapshot (its seq and text) once there is one newer than ``seq``."""
        while self.latest["seq"] <= seq:
            changed = self._changed
            assert changed is not None, "start() first"
            await changed.wait()
        return self.latest["seq"], self.latest_text
