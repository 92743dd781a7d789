"""Receiver frames for the GNSS tests, built the way the standards describe them (not the
way the framer checks them): NMEA sentences, UBX frames, RTCM3 frames and MSM payloads."""

from __future__ import annotations

import functools
import operator
import struct

from crccheck.crc import Crc24LteA


def nmea(body: str, end: bytes = b"\r\n") -> bytes:
    return f"${body}*{functools.reduce(operator.xor, body.encode(), 0):02X}".encode() + end


def ubx(cls: int, msg_id: int, payload: bytes) -> bytes:
    # reference Fletcher-8 written as the u-blox manual's loop, not as the framer computes it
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
