"""WitMotion serial IMU (WT901, HWT901B, WT61, JY901, ...): bytes -> IMU records.

The WitMotion standard protocol (WitMotion's own SDK, ``WitProtocolResolver``; the
unified protocol notes of the witmotion_ros driver): every packet is 11 bytes::

    0x55, type, d0 d1 d2 d3 d4 d5 d6 d7, sum

``type`` 0x50..0x5F (0x51 acceleration, 0x52 angular velocity, 0x53 angle, 0x54 magnetic
field, ...), four little-endian int16 in the eight data bytes, ``sum`` the low byte of the
sum of the ten bytes before it.  Scales: acceleration ``raw / 32768 * 16 g``, angular
velocity ``raw / 32768 * 2000 deg/s``, angle ``raw / 32768 * 180 deg`` (roll, pitch, yaw);
the fourth word is the temperature (0x51) or the voltage / version.

:class:`WitFramer` finds packets amid noise in time linear in the bytes fed (a ``0x55``
costs one type test and at most one 10-byte sum; a failed candidate skips one byte);
:class:`WitDecoder` pairs each acceleration packet with the angular-velocity packet that
follows it into an :class:`~drivers.values.ImuSample`, and an angle packet into an
:class:`~drivers.values.ImuAttitude`.  What the CAN path checks, this checks too, as
:class:`ImuEvent` verdicts the caller gives the IMU monitors:

* ``corrupt``: a packet that starts where the previous one ended and fails its sum (a
  damaged packet, as a bad CRC on CAN; noise elsewhere, e.g. at start-up, is only skipped);
* ``range``: a value outside the DBC signal's range (IMU_ACCEL +-32 m/s^2, IMU_GYRO
  +-3.2 rad/s; ``attitude_range``: the roll / pitch of IMU_ATTITUDE), as cantools' strict
  decode refuses;
* ``frozen``: the same acceleration and angular-velocity words ``frozen_samples`` times in
  a row (a sensor stuck on one reading; a live MEMS sensor's noise changes its LSBs every
  sample), as a repeated E2E counter on CAN.  Its data is refused.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

from drivers.values import ImuAttitude, ImuSample

SYNC = 0x55
PACKET_BYTES = 11
ACCEL, GYRO, ANGLE = 0x51, 0x52, 0x53
TYPES = range(0x50, 0x60)  # the standard protocol's packet types (0x5F: register read)
GRAVITY = 9.80665
ACCEL_LSB = 16.0 * GRAVITY / 32768.0  # m/s^2
GYRO_LSB = math.radians(2000.0) / 32768.0  # rad/s
ANGLE_LSB = 180.0 / 32768.0  # deg
# The DBC's signal ranges (dbc/mowerd.dbc IMU_ACCEL, IMU_GYRO, IMU_ATTITUDE)
ACCEL_MAX, GYRO_MAX, ROLL_MAX, PITCH_MAX = 32.0, 3.2, 180.0, 90.0
_WORDS = struct.Struct("<4h")


class Packet(NamedTuple):
    kind: int  # 0x50..0x5F
    words: tuple[int, int, int, int]  # the four int16


@dataclass
class FramerCounters:
    bytes_total: int = 0
    bytes_packet: int = 0
    bytes_skipped: int = 0
    packets: int = 0
    bad_sum: int = 0  # candidates (0x55 + a type) whose sum failed, aligned or not
    corrupt: int = 0  # of those, packets right after a good one: reported


class WitFramer:
    """``feed(bytes) -> (packets, corrupt)``: the checksum-valid packets, in stream order,
    and how many packets arrived damaged (see the module doc)."""

    def __init__(self) -> None:
        self.counters = FramerCounters()
        self._buf = b""
        self._aligned = False  # the next byte is where the previous good packet ended

    def feed(self, data: bytes) -> tuple[list[Packet], int]:
        c = self.counters
        c.bytes_total += len(data)
        buf = self._buf + data if self._buf else bytes(data)
        end, pos, corrupt = len(buf), 0, 0
        out: list[Packet] = []
        while pos < end:
            at = buf.find(b"\x55", pos)
            if at < 0:
                at = end
            if at > pos:  # noise up to the next sync byte
                c.bytes_skipped += at - pos
                pos, self._aligned = at, False
                continue
            typed = pos + 1 < end and buf[pos + 1] in TYPES
            if end - pos < PACKET_BYTES and (typed or pos + 1 == end):
                break  # a packet's start: the rest waits for the next read
            if typed:
                if sum(buf[pos:pos + 10]) & 0xFF == buf[pos + 10]:
                    out.append(Packet(buf[pos + 1], _WORDS.unpack_from(buf, pos + 2)))
                    c.packets += 1
                    c.bytes_packet += PACKET_BYTES
                    pos, self._aligned = pos + PACKET_BYTES, True
                    continue
                c.bad_sum += 1
                if self._aligned:
                    c.corrupt += 1
                    corrupt += 1
            c.bytes_skipped += 1  # not a packet: its sync byte is noise, scanning goes on
            pos, self._aligned = pos + 1, False
        self._buf = buf[pos:]
        return out, corrupt

    def flush(self) -> None:
        """End of input, or a gap in it (a dropped backlog, a lost port): the tail is skipped."""
        self.counters.bytes_skipped += len(self._buf)
        self._buf = b""
        self._aligned = False


class ImuEvent(NamedTuple):
    """One outcome for the IMU monitors: a record, or a verdict (``corrupt``, ``range``,
    ``frozen``, ``attitude_range``) with ``record`` None."""

    verdict: str  # "sample", "attitude", "corrupt", "range", "frozen", "attitude_range"
    record: ImuSample | ImuAttitude | None


@dataclass
class DecoderCounters:
    samples: int = 0
    attitudes: int = 0
    unpaired: int = 0  # an acceleration packet without its angular velocity, or the reverse
    out_of_range: int = 0
    frozen: int = 0
    ignored: int = 0  # packet types without a record (time, magnetic field, quaternion, ...)


class WitDecoder:
    """Bytes in, :class:`ImuEvent` out (``decode``); :meth:`flush` at a gap in the stream
    (a :class:`~drivers.serialport.ByteDecoder`).

    Axes: the sensor mounted with x forward, y left, z up (the body frame of
    :class:`~drivers.values.ImuSample`).  Heading: ``(-yaw) mod 360`` (WitMotion's yaw is
    counter-clockwise positive; its zero is the device's: magnetic north on a 9-axis device
    with its magnetometer in use, the power-on direction otherwise).
    """

    def __init__(self, frozen_samples: int = 10):
        if frozen_samples < 2:
            raise ValueError(f"frozen_samples {frozen_samples} < 2")
        self.frozen_samples = frozen_samples
        self.framer = WitFramer()
        self.decoder_counters = DecoderCounters()
        self._accel: tuple[int, int, int] | None = None
        self._last: tuple[int, ...] | None = None  # the previous sample's six words
        self._same = 0  # samples in a row with those words

    @property
    def counters(self) -> dict[str, int]:
        return vars(self.framer.counters) | vars(self.decoder_counters)

    def decode(self, data: bytes, t_rx: float) -> list[ImuEvent]:
        packets, corrupt = self.framer.feed(data)
        out = [ImuEvent("corrupt", None)] * corrupt
        for p in packets:
            event = self._packet(p, t_rx)
            if event is not None:
                out.append(event)
        return out

    def flush(self, t_rx: float) -> list[ImuEvent]:
        """A gap in the stream (a dropped backlog, a lost port): nothing pairs across it."""
        self.framer.flush()
        self._accel = None
        return []

    def _packet(self, p: Packet, t_rx: float) -> ImuEvent | None:
        c = self.decoder_counters
        if p.kind == ACCEL:
            if self._accel is not None:
                c.unpaired += 1
            self._accel = p.words[:3]
            return None
        if p.kind == GYRO:
            accel, self._accel = self._accel, None
            if accel is None:
                c.unpaired += 1
                return None
            return self._sample(accel, p.words[:3], t_rx)
        if p.kind == ANGLE:
            roll, pitch, yaw = (w * ANGLE_LSB for w in p.words[:3])
            if abs(roll) > ROLL_MAX or abs(pitch) > PITCH_MAX:
                c.out_of_range += 1
                return ImuEvent("attitude_range", None)
            c.attitudes += 1
            heading = round(-yaw % 360.0, 6) % 360.0
            return ImuEvent("attitude", ImuAttitude(t_rx=t_rx, heading_deg=heading,
                                                    roll_deg=roll, pitch_deg=pitch, valid=True))
        c.ignored += 1
        return None

    def _sample(self, accel: tuple[int, ...], gyro: tuple[int, ...], t_rx: float) -> ImuEvent:
        c = self.decoder_counters
        words = accel + gyro
        self._same = self._same + 1 if words == self._last else 1
        self._last = words
        if self._same >= self.frozen_samples:
            c.frozen += 1
            return ImuEvent("frozen", None)
        a = tuple(w * ACCEL_LSB for w in accel)
        g = tuple(w * GYRO_LSB for w in gyro)
        if max(map(abs, a)) > ACCEL_MAX or max(map(abs, g)) > GYRO_MAX:
            c.out_of_range += 1
            return ImuEvent("range", None)
        c.samples += 1
        return ImuEvent("sample", ImuSample(t_rx=t_rx, accel=(a[0], a[1], a[2]),
                                            gyro=(g[0], g[1], g[2])))


def encode(kind: int, words: tuple[int, ...]) -> bytes:
    """One packet of four int16 words: what a WitMotion sensor sends (the SIL plant, tests)."""
    head = bytes((SYNC, kind)) + _WORDS.pack(*words)
    return head + bytes((sum(head) & 0xFF,))
