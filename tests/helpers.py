"""What many test modules build the same way (after opendbc's safety/tests/common.py): NMEA,
UBX and RTCM3 bytes (MSM payloads with their masks) with their checksums and layouts
computed here from the standards, independently of the framer; CAN frames through
the DBC codec; path files; the example SIL configuration; a bounded wait for a condition.

The fixtures that several modules share are in conftest.py; the in-process service rig is
service_rig.py, the in-process SIL harness sil_rig.py.
"""

from __future__ import annotations

import functools
import json
import math
import operator
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import can
import numpy as np
from crccheck.crc import Crc24LteA
from vcan.silproc import SIL_TOML as SIL_TOML  # re-exported: the tests' one definition

from daemon.paths.codec import dump_path
from daemon.paths.model import PathSegment, ReferencePath
from daemon.paths.store import Activation, PathStore, path_request
from dbc import load_database
from drivers.e2e import E2ECodec
from drivers.gnss.enu import GeoOrigin
from drivers.trackport import TrackDrive
from drivers.values import DriveMode, FaultCode, MachineState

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


def rtcm_payload(message_number: int, body: bytes) -> bytes:
    return struct.pack(">H", message_number << 4) + body


def rtcm_frame(payload: bytes) -> bytes:
    head = bytes((0xD3, len(payload) >> 8, len(payload) & 0xFF)) + payload
    return head + Crc24LteA.calc(head).to_bytes(3, "big")


def rtcm(message_number: int, body: bytes) -> bytes:
    return rtcm_frame(rtcm_payload(message_number, body))


class Bits:
    """Big-endian bit writer (RTCM3 fields)."""

    def __init__(self) -> None:
        self.value = 0
        self.size = 0

    def put(self, value: int, bits: int) -> Bits:
        assert 0 <= value < 1 << bits
        self.value = self.value << bits | value
        self.size += bits
        return self

    def bytes(self) -> bytes:
        pad = -self.size % 8
        return (self.value << pad).to_bytes((self.size + pad) // 8, "big")


# MSM type -> bits per satellite and per cell, added up from RTCM 10403.3's field list
MSM_FIELDS = {1: ((10,), (15,)), 2: ((10,), (22, 4, 1)), 3: ((10,), (15, 22, 4, 1)),
              4: ((8, 10), (15, 22, 4, 1, 6)), 5: ((8, 4, 10, 14), (15, 22, 4, 1, 6, 15)),
              6: ((8, 10), (20, 24, 10, 1, 10)), 7: ((8, 4, 10, 14), (20, 24, 10, 1, 10, 15))}


def msm(number: int, sats: list[int], signals: list[int], cells: list[bool],
        epoch_ms: int = 345_600_000, fill: int = 0x5A) -> bytes:
    """An MSM payload: the header with its masks (satellite ids 1-64, signal ids 1-32, one
    flag per satellite x signal), then the satellite and cell data as ``fill`` bits."""
    assert len(cells) == len(sats) * len(signals)
    bits = Bits().put(number, 12).put(7, 12).put(epoch_ms, 30).put(0, 1).put(0, 3).put(0, 7)
    bits.put(0, 2).put(0, 2).put(0, 1).put(0, 3)
    bits.put(sum(1 << 64 - s for s in sats), 64).put(sum(1 << 32 - s for s in signals), 32)
    for flag in cells:
        bits.put(int(flag), 1)
    sat_fields, cell_fields = MSM_FIELDS[number % 10]
    data = len(sats) * sum(sat_fields) + sum(cells) * sum(cell_fields)
    for _ in range(data):
        bits.put(fill >> (bits.size % 8) & 1, 1)
    return bits.bytes()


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


# ----------------------------------------------------------- the path store without a loop


def serve_path_request(
    store: PathStore,
    request: dict[str, Any],
    *,
    state: MachineState,
    fix_lat_lon: tuple[float, float] | None,
    following: str | None,
    activate: Callable[[str, ReferencePath], str | None],
    expired: Callable[[], bool] = lambda: False,
) -> tuple[dict[str, Any], ReferencePath | None]:
    """:func:`path_request`, with an activation handed over at once.

    ``activate(path_id, path)`` hands a path to the loop and returns its refusal or
    None (recording the change only when accepted).  Returns the reply and the path
    that became active (None otherwise).
    """
    result = path_request(store, request, state=state, fix_lat_lon=fix_lat_lon,
                          following=following, expired=expired)
    if not isinstance(result, Activation):
        return result, None
    refusal = activate(result.path_id, result.path)
    if refusal is not None:
        return result.refusal(refusal), None
    return result.accepted, result.path


def commit_directly(store: PathStore) -> Callable[[str, ReferencePath], None]:
    """An ``activate`` for a store without a loop: record at once."""

    def activate(path_id: str, _path: ReferencePath) -> None:
        store.commit_active(path_id)

    return activate


def unit_keys(name: str) -> dict[str, list[str]]:
    """systemd/<name>: every key with its values in file order (a key may repeat)."""
    keys: dict[str, list[str]] = {}
    for line in (Path(__file__).resolve().parents[1] / "systemd" / name).read_text().splitlines():
        if "=" in line and not line.startswith("#"):
            key, _, value = line.partition("=")
            keys.setdefault(key, []).append(value)
    return keys


def mission_path(turn: str = "u") -> ReferencePath:
    """A lane east, a half-circle turn (radius 2) and a lane west, as version 2: or, with
    ``turn="cusp"``, the lane east then backing up the same line, or ``"pivot"`` the lane
    east, a pivot by pi and the lane west back along it."""
    lane = np.linspace(0.0, 10.0, 51)
    t = np.linspace(0.0, np.pi, 32)[1:]
    if turn == "u":
        x = np.concatenate((lane, 10 + 2 * np.sin(t), lane[::-1][1:]))
        y = np.concatenate((np.zeros(51), 2 - 2 * np.cos(t), np.full(50, 4.0)))
        heading = np.concatenate((np.zeros(51), t, np.full(50, np.pi)))
        curvature = np.concatenate((np.zeros(51), np.full(31, 0.5), np.zeros(50)))
        cuts = [("mow", True, "forward", 0, 50), ("turn", False, "forward", 50, 81),
                ("mow", True, "forward", 81, 131)]
        assert len(x) == 132
    else:
        x = np.concatenate((lane, lane[::-1][1:]))
        y = np.zeros(101)
        heading = np.concatenate((np.zeros(50), np.full(51, np.pi)))  # point 50: leaving
        curvature = np.zeros(101)
        back = "reverse" if turn == "cusp" else "forward"
        cuts = [("mow", True, "forward", 0, 50), ("mow", True, back, 50, 100)]
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    segments = [PathSegment(k, d, direction, 0.5, a, b) for k, d, direction, a, b in cuts]
    if turn == "pivot":
        segments.insert(1, PathSegment("turn", False, "pivot", 0.0, 50, 50, np.pi, 0.5))
    kinds = tuple(g.kind for g in segments for _ in range(g.end - g.start))
    return ReferencePath(x, y, heading, curvature, s, np.full(len(x), 0.5),
                         (*kinds, kinds[-1]), None, {"name": "coverage"}, "",
                         tuple(segments))


def feed_garbage(drive: TrackDrive, frames: list[tuple[int, bytes, bool, str, float]],
                 left_mps: float, right_mps: float) -> None:
    """Frames (id, data, extended, "data" / "remote" / "error", time) into a track-drive
    adapter, then one command: nothing raises, the feedback stays finite, a problem names
    its fault, the counters are JSON."""
    for can_id, data, extended, kind, now in frames:
        drive.feed(can.Message(arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
                               data=data, is_extended_id=extended,
                               is_remote_frame=kind == "remote", is_error_frame=kind == "error"),
                   now)
        fb = drive.feedback
        assert fb is None or (math.isfinite(fb.left_mps) and math.isfinite(fb.right_mps))
        problem = drive.problem()
        assert problem is None or (isinstance(problem[0], FaultCode) and problem[1])
        drive.status(now)
    out = drive.command(left_mps, right_mps, DriveMode.DRIVE, 0.02)
    assert out is None or all(isinstance(f, can.Message) for f in out)
    json.dumps(drive.counters())


def json_locations(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path into a JSON document (array elements only near each array's ends):
    where a property test of a file format replaces or deletes a part."""
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += json_locations(v, (*prefix, k))
    elif isinstance(doc, list):
        for i in sorted({0, 1, len(doc) - 1}):
            if 0 <= i < len(doc):
                out += json_locations(doc[i], (*prefix, i))
    return out


def json_edited(base: Any, edits: list[tuple[tuple[Any, ...], Any, bool]]) -> Any:
    """A copy of ``base`` with each (location, value, delete) applied: the part replaced by
    the value or deleted (an edit whose part an earlier one removed is skipped)."""
    doc = json.loads(json.dumps(base))
    for where, value, delete in edits:
        target = doc
        try:
            for key in where[:-1]:
                target = target[key]
            if delete:
                del target[where[-1]]
            else:
                target[where[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    return doc
