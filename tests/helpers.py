"""What many test modules build the same way (after opendbc's safety/tests/common.py): NMEA and
UBX bytes with their checksums computed here, independently of the framer; CAN frames through
the DBC codec; path files; the example SIL configuration; a bounded wait for a condition.

The fixtures that several modules share are in conftest.py; the in-process service rig is
service_rig.py, the in-process SIL harness sil_rig.py.
"""

from __future__ import annotations

import functools
import operator
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import can
import numpy as np
from vcan.silproc import SIL_TOML as SIL_TOML  # re-exported: the tests' one definition

from daemon.paths.codec import dump_path
from daemon.paths.model import ReferencePath
from dbc import load_database
from drivers.e2e import E2ECodec
from drivers.gnss.enu import GeoOrigin

CODEC = E2ECodec(load_database())

WAIT_S = 60.0  # generous bound for conditions on a loaded 2-core machine (READY waits for
#                 the control process, a Python child whose imports take seconds under load)


def nmea(body: str, end: bytes = b"\r\n") -> bytes:
    """``$body*CS`` + ``end``: the sentence with its XOR checksum."""
    return f"${body}*{functools.reduce(operator.xor, body.encode(), 0):02X}".encode() + end


def ubx(cls: int, msg_id: int, payload: bytes) -> bytes:
    """A UBX frame; the Fletcher-8 written as the u-blox manual's loop, not as the framer
    computes it."""
    covered = struct.pack("<BBH", cls, msg_id, len(payload)) + payload
    a = b = 0
    for byte in covered:
        a = (a + byte) & 0xFF
        b = (b + a) & 0xFF
    return b"\xb5\x62" + covered + bytes((a, b))


def can_frame(name: str, signals: dict[str, Any], counter: int | None = None) -> can.Message:
    """The frame ``name`` of dbc/mowerd.dbc as a sender puts it on the bus (CRC and counter
    for a protected message)."""
    data = CODEC.encode(name, signals, counter)
    return can.Message(arbitration_id=CODEC.frame_id(name), data=data, is_extended_id=False)


ORIGIN = GeoOrigin(52.0, 5.0, 10.0)  # of the path files path_bytes writes
AT_ORIGIN = (52.0, 5.0)  # a fix (lat, lon) there


def path_bytes(length_m: float = 20.0, *, origin: GeoOrigin | None = ORIGIN,
               speed: float = 0.5, name: str = "row-1") -> bytes:
    """A path file: a straight line east of ``origin``, 41 points."""
    x = np.linspace(0.0, length_m, 41)
    zeros = np.zeros_like(x)
    path = ReferencePath(x=x, y=zeros, heading=zeros, curvature=zeros, s=x.copy(),
                         speed=np.full_like(x, speed), kind=("line",) * len(x), origin=origin,
                         planner={"name": "test"}, path_id=name)
    return dump_path(path)


def connect(path: Path, timeout_s: float = WAIT_S) -> tuple[socket.socket, BinaryIO]:
    """A client of the control socket at ``path``: the socket (``timeout_s`` on every call)
    and a reader of its reply lines."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    sock.connect(str(path))
    return sock, sock.makefile("rb")


def wait_until(what: str, cond: Callable[[], Any], timeout_s: float = WAIT_S) -> Any:
    """``cond()``'s first truthy value, polled every 20 ms; AssertionError naming ``what``
    after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")
