"""A worker handler for tests of the control worker (imported by the worker process).

``gated(setup)``: every request is appended to ``setup["log"]`` (one JSON line: its
``who``) when the worker starts it; one with ``"gate": true`` then blocks until the test
writes a byte to the FIFO ``setup["release"]``, *holding the GIL* all the while (libc
``read`` called through ``ctypes.PyDLL``), as a big ``json.loads`` or a validation does:
work like that in the control process itself would stall its selectors thread.  ``select``
answers with a :class:`~daemon.service.control_worker.Forward` of ``set_path``.
"""

from __future__ import annotations

import ctypes
import json
import os
from typing import Any

from daemon.service.control_worker import Forward, WorkerContext


def gated(setup: dict[str, str]) -> Any:
    libc = ctypes.PyDLL(None)  # PyDLL: the GIL is held during the call

    def handle(request: dict[str, Any], ctx: WorkerContext) -> dict[str, Any] | Forward:
        with open(setup["log"], "a") as log:
            log.write(json.dumps(request.get("who")) + "\n")
        if request.get("gate"):
            fd = os.open(setup["release"], os.O_RDWR)  # never waits: read() does, for a byte
            try:
                libc.read(fd, ctypes.create_string_buffer(1), 1)
            finally:
                os.close(fd)
        if request["cmd"] == "select":
            return Forward({"cmd": "set_path", "who": request.get("who")})
        return {"ok": True, "cmd": request["cmd"], "who": request.get("who"),
                "pid": os.getpid(), "deadline": ctx.deadline}

    return handle
