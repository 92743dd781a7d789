"""Binary header rules (drivers.gnss.headers): the tables against pyrtcm's and pyubx2's field
tables, the C scanner's header rules against the tables, and the structure checks on
real-shaped frames."""

from __future__ import annotations

import itertools
import math
import random
import struct

import pytest
from helpers import Bits, msm, nmea, rtcm_frame, rtcm_payload, ubx
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.gnss import _binscan
from drivers.gnss.framer import NmeaFramer
from drivers.gnss.headers import (
    RTCM_RULES,
    UBX_CLASSES,
    UBX_RULES,
    Count,
    Fixed,
    Msm,
    Repeat,
    Strings,
    Text,
    rtcm_bounds,
    rtcm_structure,
    ubx_lengths,
)

GGA = "GNGGA,101500.00,5200.0106,N,00500.0136,E,4,22,0.54,1.529,M,47.200,M,1.0,0402"


def run(data: bytes):
    framer = NmeaFramer()
    out = framer.feed(data) + framer.flush()
    return out, framer.counters


# ------------------------------------------------------------- the tables against libraries


def test_rtcm_rules_are_pyrtcms_field_tables():
    """For random payloads of every number with a rule, the one length the rule accepts is the
    number of bytes pyrtcm's definition reads (its bit offset after parsing, rounded up)."""
    pyrtcm = pytest.importorskip("pyrtcm")
    rng = random.Random(2)
    for number, rule in sorted(RTCM_RULES.items()):
        least, most = rtcm_bounds(rule)
        checked = 0
        for _ in range(25):
            body = bytearray(rng.randbytes(2000))
            if isinstance(rule, Msm):  # masks of at most 64 cells
                sats, signals = rng.randint(0, 10), rng.randint(0, 6)
                v = int.from_bytes(body[9:30], "big") & ~(((1 << 96) - 1) << 71)
                v |= sum(1 << 166 - s for s in rng.sample(range(64), sats))
                v |= sum(1 << 102 - s for s in rng.sample(range(32), signals))
                body[9:30] = v.to_bytes(21, "big")
            if isinstance(rule, Strings):  # strings of at most most_each
                at = 0
                for step in rule.steps:
                    if not step:
                        body[at] = rng.randint(0, rule.most_each)
                    at += step or 1 + body[at]
            body[0:2] = struct.pack(">H", number << 4 | body[1] & 15)
            if isinstance(rule, Msm) and number % 10 == 2:
                break  # pyrtcm 1.2.1's MSM2 cell table has a broken entry (a set for DF420)
            theirs = math.ceil(pyrtcm.RTCMMessage(payload=bytes(body))._offset / 8)
            if isinstance(rule, Fixed):
                assert rule.lengths == (theirs,), number
                break
            ours = [n for n in range(least, most + 1)
                    if rtcm_structure(rule, bytes(body), 0, n, len(body))]
            assert ours == ([theirs] if theirs <= 1023 else []), (number, rule)
            checked += 1
        assert checked or isinstance(rule, Fixed) or number % 10 == 2


def _pyubx2_layout(definition: dict) -> tuple[int, list[tuple[str, int | None, int]]]:
    """(bytes before the first group, [(count field, its offset, bytes per group)])."""
    from pyubx2.ubxhelpers import attsiz

    offset, offsets, groups = 0, {}, []
    for name, attribute in definition.items():
        if isinstance(attribute, tuple) and isinstance(attribute[1], dict) and (
                not isinstance(attribute[0], str) or attribute[0] in offsets
                or attribute[0] == "None"):
            size, _ = _pyubx2_layout(attribute[1])
            groups.append((str(attribute[0]), offsets.get(attribute[0]), size))
            continue
        kind = attribute[0] if isinstance(attribute, tuple) else attribute
        size = attsiz(kind)
        if size < 0:
            groups.append(("text", offset, 1))
            continue
        offsets[name] = offset
        offset += size
    return offset, groups


def test_ubx_rules_are_pyubx2s_field_tables():
    pyubx2 = pytest.importorskip("pyubx2")
    written_out = {"MON-HW": Fixed((60,)), "MON-COMMS": Count(8, 40, 1)}  # nested bit fields
    for (cls, mid), rule in UBX_RULES.items():
        name = pyubx2.UBX_MSGIDS[bytes((cls, mid))]
        if name in written_out:
            assert rule == written_out[name]
            continue
        base, groups = _pyubx2_layout(pyubx2.UBX_PAYLOADS_GET[name])
        if isinstance(rule, Fixed):
            assert groups == [] and base in rule.lengths, name
        elif isinstance(rule, Count):
            assert groups == [(groups[0][0], rule.at, rule.per)] and base == rule.base, name
        elif isinstance(rule, Repeat):
            assert base == rule.base and groups[0][2] == rule.per, name
        else:
            assert isinstance(rule, Text) and groups == [("text", 0, 1)], name


# ------------------------------------------------------------- C header rules against tables


def rtcm_plausible(head: bytes) -> bool:
    """The RTCM3 header rules written out from the tables: the reference for the C scanner."""
    b1, b2, b3, b4 = head[1:5]
    if head[0] != 0xD3 or b1 & 0xFC:
        return False
    length = (b1 & 0x03) << 8 | b2
    if length == 0:
        return True
    rule = RTCM_RULES.get(b3 << 4 | b4 >> 4)
    if rule is None:
        return False
    least, most = rtcm_bounds(rule)
    return least <= length <= most


def ubx_plausible(head: bytes, max_payload: int) -> bool:
    rule = UBX_RULES.get((head[2], head[3]))
    if head[:2] != b"\xb5\x62" or rule is None:
        return False
    length = head[4] | head[5] << 8
    return length <= max_payload and length in ubx_lengths(rule)


def test_the_c_rtcm_header_rules_are_the_rule_table():
    lengths = sorted({0, 1, 2, 255, 256, 511, 512, 767, 768, 1023} | {
        n + d for rule in RTCM_RULES.values() for n in rtcm_bounds(rule) for d in (-1, 0, 1)})
    numbers = [0, 1000, 2000, 3999, *range(995, 1405), *range(3995, 4096)]
    for number in numbers:
        for length in lengths:
            if not 0 <= length <= 1023:
                continue
            for low in (0x0, 0xF):
                head = bytes((0xD3, length >> 8, length & 0xFF, number >> 4,
                              (number & 0xF) << 4 | low))
                assert _binscan.plausible(head, 4096) == rtcm_plausible(head), (number, length)


def test_the_c_ubx_header_rules_are_the_rule_table():
    classes = sorted(UBX_CLASSES | {0x00, 0x03, 0x06, 0x62, 0xB5, 0xFF})
    for max_payload in (0, 92, 4096):
        for cls, msg_id in itertools.product(classes, range(256)):
            rule = UBX_RULES.get((cls, msg_id))
            known = ubx_lengths(rule) if rule is not None else []
            for length in {0, 1, 2, 92, 255, 256, 257, 4095, 4096, 0xFFFF,
                           *(n + d for n in known[:3] + known[-3:] for d in (-1, 0, 1))}:
                if not 0 <= length <= 0xFFFF:
                    continue
                head = b"\xb5\x62" + struct.pack("<BBH", cls, msg_id, length)
                assert _binscan.plausible(head, max_payload) == ubx_plausible(
                    head, max_payload), (cls, msg_id, length, max_payload)


@settings(max_examples=300, deadline=None)
@given(rest=st.binary(min_size=5, max_size=5), max_payload=st.sampled_from([0, 92, 300, 4096]))
def test_the_c_header_rules_on_any_bytes(rest, max_payload):
    rtcm_head, ubx_head = b"\xd3" + rest[:4], b"\xb5" + rest
    assert _binscan.plausible(rtcm_head, max_payload) == rtcm_plausible(rtcm_head)
    assert _binscan.plausible(ubx_head, max_payload) == ubx_plausible(ubx_head, max_payload)


# ------------------------------------------------------------- structure on real-shaped frames


def msm_frames() -> list[bytes]:
    """MSM1-7 of every GNSS, masks of several shapes (none, one, a full 8 x 8, sparse)."""
    shapes = [([], [], []), ([5], [2], [True]), ([3, 9, 30], [2, 16], [True, False] * 3),
              (list(range(1, 9)), list(range(1, 9)), [True] * 64),
              ([1, 64], [1, 32], [True, True, False, True])]
    return [msm(base + kind, *shape) for base in range(1070, 1140, 10) for kind in range(1, 8)
            for shape in shapes]


def counted_frames() -> list[bytes]:
    """Legacy observations, 1013, SSR, network RTK and 1230 with several counts."""
    out = []
    for number, rule in RTCM_RULES.items():
        if isinstance(rule, Msm | Fixed | Strings):
            continue
        for count in {0, 1, 3, rule.width if rule.popcount else (1 << rule.width) - 1}:
            field = (1 << count) - 1 if rule.popcount else count  # popcount: that many bits
            bits = Bits().put(number, 12).put(0, rule.at - 12).put(field, rule.width)
            bits.put(0, rule.head_bits - rule.at - rule.width)
            bits.put(0, count * rule.per_bits)
            if bits.size <= 8 * 1023:  # what a frame holds (SSR: up to 7 satellites)
                out.append(bits.bytes())
    return out


def string_frames() -> list[bytes]:
    """1007, 1008, 1033 (station id 7, counted strings, setup ids) and 1029 text."""
    def strings(number: int, parts: list[bytes | int]) -> bytes:
        return rtcm_payload(number, b"\x07" + b"".join(
            bytes((len(p),)) + p if isinstance(p, bytes) else bytes((p,)) for p in parts))
    return [strings(1007, [b"TRM59800.00     NONE", 3]), strings(1007, [b"", 0]),
            strings(1008, [b"LEIAR25.R4", 1, b"12345"]),
            strings(1033, [b"ANT", 0, b"S/N", b"RX TYPE", b"5.12", b"RX S/N"]),
            rtcm_payload(1029, bytes(6) + b"\x05hello"), rtcm_payload(1029, bytes(6) + b"\x00")]


@pytest.mark.parametrize("kind", ["msm", "counted", "strings"])
def test_rtcm_frames_of_every_rule_are_framed_and_one_byte_off_is_noise(kind):
    payloads = {"msm": msm_frames, "counted": counted_frames, "strings": string_frames}[kind]()
    for payload in payloads:
        out, c = run(rtcm_frame(payload) + nmea(GGA))
        assert c.rtcm_frames == 1 and c.bytes_binary == len(payload) + 6, payload.hex()
        for wrong in (payload + b"\x00", payload[:-1]):  # a length the structure refuses
            out, c = run(rtcm_frame(wrong) + nmea(GGA))
            assert [s.kind for s in out] == ["GGA"], wrong.hex()
            assert c.rtcm_frames == c.rtcm_bad_crc == 0, wrong.hex()


def test_msm_masks_of_more_than_64_cells_are_noise():
    payload = msm(1077, list(range(1, 10)), list(range(1, 9)), [True] * 64 + [False] * 8)
    out, c = run(rtcm_frame(payload) + nmea(GGA))
    assert c.rtcm_frames == c.rtcm_bad_crc == 0 and len(out) == 1


def ubx_frames() -> list[tuple[bytes, bytes]]:
    """(valid frame, the same with a length its structure refuses) for the rule kinds."""
    def sat(n: int) -> bytes:
        return struct.pack("<IBBH", 1000, 1, n, 0) + bytes(12 * n)
    rawx = bytes(11) + b"\x02" + bytes(4) + bytes(64)
    return [
        (ubx(0x01, 0x35, sat(3)), ubx(0x01, 0x35, sat(3) + bytes(12))),  # NAV-SAT
        (ubx(0x29, 0x35, sat(0)), ubx(0x29, 0x35, sat(0)[:5] + b"\x01" + sat(0)[6:])),
        (ubx(0x02, 0x15, rawx), ubx(0x02, 0x15, rawx + bytes(32))),  # RXM-RAWX
        (ubx(0x04, 0x02, b"ANTSUPERV=AC SD PDoS SR"), ubx(0x04, 0x02, b"ANT\xb5\x62")),  # INF
        (ubx(0x0A, 0x04, b"ROM SPG 5.10 (7b202e)".ljust(30, b"\x00") + b"000A0000".ljust(
            10, b"\x00") + b"PROTVER=34.10".ljust(30, b"\x00")),
         ubx(0x0A, 0x04, bytes(30) + b"\x01" * 10 + bytes(30))),  # MON-VER
        (ubx(0x10, 0x10, bytes(15) + b"\x02" + bytes(8)), ubx(0x10, 0x10, bytes(16 + 8))),
        (ubx(0x01, 0x07, bytes(92)), ubx(0x01, 0x07, bytes(93))),  # NAV-PVT
        (ubx(0x01, 0x07, bytes(84)), ubx(0x01, 0x99, bytes(84))),  # an id without a rule
    ]


def test_ubx_frames_of_every_rule_kind_are_framed_and_refused_structure_is_noise():
    for good, bad in ubx_frames():
        out, c = run(good + nmea(GGA))
        assert c.ubx_frames == 1 and c.bytes_binary == len(good) and len(out) == 1
        out, c = run(bad + nmea(GGA))
        assert c.ubx_frames == c.ubx_bad_checksum == 0 and len(out) == 1, bad.hex()


def test_a_structure_refused_header_is_decided_before_its_frame_arrives():
    """A header whose masks or count fields already refuse it does not hold up the bytes
    after it until its claimed length has arrived."""
    framer = NmeaFramer()
    bad = msm(1077, list(range(1, 10)), list(range(1, 9)), [True] * 72)  # 72 cells
    head = rtcm_frame(bad)[:40]
    out = framer.feed(head + nmea(GGA))
    assert [s.kind for s in out] == ["GGA"]
    framer = NmeaFramer()
    sat = ubx(0x01, 0x35, struct.pack("<IBBH", 0, 1, 2, 0) + bytes(36))  # 2 svs, 3 sent
    out = framer.feed(sat[:20] + nmea(GGA))
    assert [s.kind for s in out] == ["GGA"]


def test_a_reference_stations_stream_is_framed_whole():
    """hil/plant/rtcm.py's station stream (1005, 1033, 1230, MSM4 of GPS and Galileo), encoded
    from pyrtcm's definitions, interleaved with NMEA: every frame is framed, none is noise."""
    from hil.plant import rtcm

    chunks = list(rtcm.station_stream(12))
    data = b"".join(chunk + nmea(GGA) for chunk in chunks)
    out, c = run(data)
    assert len(out) == len(chunks) and c.rtcm_bad_crc == 0
    assert c.rtcm_frames == sum(len(rtcm.parse_all(chunk)) for chunk in chunks)
    assert c.bytes_binary == sum(map(len, chunks)) and c.bytes_skipped == 0
