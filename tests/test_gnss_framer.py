"""NMEA framing amid UBX / RTCM3 / noise (drivers.gnss.framer)."""

from __future__ import annotations

import functools
import itertools
import operator
import struct

import pytest
from crccheck.crc import Crc24LteA
from helpers import msm, nmea, rtcm, rtcm_frame, ubx

from drivers.gnss.framer import NmeaFramer

GGA = "GNGGA,101500.00,5200.0106,N,00500.0136,E,4,22,0.54,1.529,M,47.200,M,1.0,0402"
RMC = "GNRMC,101500.00,A,5200.0106,N,00500.0136,E,1.555,0.00,120526,,,R,S"


def run(data: bytes, chunk: int | None = None, **kw):
    framer = NmeaFramer(**kw)
    out = []
    if chunk is None:
        out += framer.feed(data)
    else:
        for i in range(0, len(data), chunk):
            out += framer.feed(data[i:i + chunk])
    out += framer.flush()
    return out, framer.counters


def balanced(c) -> bool:
    return c.bytes_total == c.bytes_sentence + c.bytes_binary + c.bytes_skipped


def test_crc24q_is_the_rtcm_crc():
    # RTCM 10403 check value of CRC-24Q over "123456789"
    assert Crc24LteA.calc(b"123456789") == 0xCDE703


def test_ubx_checksum_matches_manual_loop():
    # the framer's prefix-sum Fletcher against the manual's loop, at several offsets
    for lead in (b"", b"x", b"\xb5" * 7):
        frame = ubx(0x01, 0x07, bytes(range(92)))
        _, c = run(lead + frame)
        assert c.ubx_frames == 1 and c.bytes_binary == len(frame)


def test_sentences_in_order_with_types_and_bytes():
    data = nmea(GGA) + nmea(RMC) + nmea("GPHDT,123.4,T", b"\n")
    out, c = run(data)
    assert [s.kind for s in out] == ["GGA", "RMC", "HDT"]
    assert [s.talker for s in out] == ["GN", "GN", "GP"]
    assert out[0].text == "$" + GGA
    assert c.sentences == 3 and c.by_type == {"GGA": 1, "RMC": 1, "HDT": 1}
    assert c.bytes_sentence == len(data) and c.bytes_skipped == 0 and balanced(c)


def test_lowercase_checksum_hex_and_cr_only_endings():
    body = "GPHDT,1.0,T"
    ck = functools.reduce(operator.xor, body.encode(), 0)
    out, c = run(f"${body}*{ck:02x}\r${body}*{ck:02X}\r".encode())
    assert len(out) == 2 and c.bytes_skipped == 0


def test_proprietary_sentences_are_counted_as_proprietary():
    out, c = run(nmea("PUBX,00,081350.00,4717.113210,N") + nmea("PTNL,AVR,1,2") +
                 nmea("PASHR,085335.000,224.19,T"))
    assert [s.kind for s in out] == ["PUBX", "PTNL", "PASHR"]
    assert c.proprietary == 3 and c.by_type == {"proprietary": 3}


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64])
def test_split_feeds_give_the_same_sentences(chunk):
    data = nmea(GGA) + ubx(0x01, 0x07, bytes(92)) + nmea(RMC) + rtcm(1005, bytes(17))
    whole, c1 = run(data)
    split, c2 = run(data, chunk)
    assert split == whole and len(whole) == 2
    assert c1 == c2


def test_bad_checksum_is_counted_and_skipped():
    good = nmea(GGA)
    bad = good.replace(b"5200", b"5201")
    out, c = run(bad + good)
    assert len(out) == 1 and c.bad_checksum == 1
    assert c.bytes_skipped == len(bad) and balanced(c)


def test_sentence_without_checksum_is_rejected():
    out, c = run(b"$" + GGA.encode() + b"\r\n" + nmea(RMC))
    assert [s.kind for s in out] == ["RMC"] and c.no_checksum == 1


def test_truncated_sentence_followed_by_next():
    cut = nmea(GGA)[:30]
    out, c = run(cut + nmea(RMC))
    assert [s.kind for s in out] == ["RMC"] and c.no_checksum == 1
    assert c.bytes_skipped == 30


def test_malformed_address_and_star_part():
    out, c = run(nmea("GPGG,1,2") + nmea("gpgga,1") + b"$GPGGA,1*4G\r\n" + nmea(",,,"))
    assert out == [] and c.malformed == 4 and balanced(c)


def test_overlong_line_is_skipped_and_next_sentence_kept():
    long_body = "GNTXT,01,01,02," + "X" * 200
    out, c = run(nmea(long_body) + nmea(GGA), max_line_bytes=120)
    assert [s.kind for s in out] == ["GGA"] and c.overlong == 1 and balanced(c)


@pytest.mark.parametrize("chunk", [None, 5])
def test_max_line_bytes_limit_is_inclusive(chunk):
    body = "GPTXT," + "A" * 10
    line = nmea(body, b"")
    exact, c = run(line + b"\r\n", chunk, max_line_bytes=len(line))
    assert len(exact) == 1
    over, c = run(line + b"\r\n", chunk, max_line_bytes=len(line) - 1)
    assert over == [] and c.overlong == 1


def test_overlong_run_is_bounded_in_memory():
    framer = NmeaFramer(max_line_bytes=100)
    framer.feed(b"$GPTXT," + b"A" * 10_000)
    assert len(framer._buf) == 0
    assert framer.feed(b"\r\n" + nmea(GGA))[0].kind == "GGA"


def test_ubx_frames_are_skipped_whole_even_with_dollars_inside():
    payload = (b"$GPHDT,1.0,T*00\r\n" + nmea("GPHDT,2.0,T")).ljust(92, b"\x00")  # a NAV-PVT
    frame = ubx(0x01, 0x07, payload)
    out, c = run(nmea(GGA) + frame + nmea(RMC))
    assert [s.kind for s in out] == ["GGA", "RMC"]
    assert c.ubx_frames == 1 and c.bytes_binary == len(frame) and c.bytes_skipped == 0


def test_ubx_with_bad_checksum_is_rescanned():
    frame = bytearray(ubx(0x01, 0x07, nmea("GPHDT,2.0,T").ljust(92, b"\x00")))
    frame[-1] ^= 0xFF
    out, c = run(bytes(frame) + nmea(GGA))
    # the frame is not trusted, so the sentence inside it is found
    assert [s.kind for s in out] == ["HDT", "GGA"]
    assert c.ubx_bad_checksum == 1 and c.ubx_frames == 0 and balanced(c)


def test_implausible_ubx_header_is_one_skipped_byte():
    out, c = run(b"\xb5\x62\x77\x01\x10\x00" + nmea(GGA))  # unknown class 0x77
    assert len(out) == 1 and c.bytes_skipped == 6 and c.ubx_bad_checksum == 0
    out, c = run(b"\xb5\x62\x01\x07\xff\xff" + nmea(GGA))  # 65535-byte payload
    assert len(out) == 1 and c.bytes_skipped == 6


def test_unfinished_ubx_frame_waits_then_is_skipped_at_flush():
    framer = NmeaFramer()
    frame = ubx(0x01, 0x07, bytes(92))
    assert framer.feed(frame[:50]) == []
    assert framer.counters.bytes_skipped == 0  # still pending
    framer.flush()
    assert framer.counters.bytes_skipped == 50 and balanced(framer.counters)


def test_rtcm_frames_are_skipped_whole():
    observations = bytearray(msm(1077, [3, 7, 12, 20], [2, 16], [True] * 8))
    observations[30:30 + 78] = b"$GPHDT,1*00\r\n" * 6  # satellite and cell data
    frames = rtcm(1005, bytes(17)) + rtcm_frame(bytes(observations))
    out, c = run(frames + nmea(GGA))
    assert len(out) == 1 and c.rtcm_frames == 2 and c.bytes_binary == len(frames)


def test_rtcm_with_bad_crc_is_rescanned():
    payload = bytearray(msm(1077, [3, 7], [2], [True, True]))  # 2 satellites, 2 cells: 48 bytes
    payload[24:24 + 17] = nmea("GPHDT,2.0,T")
    frame = bytearray(rtcm_frame(bytes(payload)))
    frame[-2] ^= 1
    out, c = run(bytes(frame))
    assert [s.kind for s in out] == ["HDT"] and c.rtcm_bad_crc == 1 and balanced(c)


def test_rtcm_reserved_bits_must_be_zero():
    out, c = run(b"\xd3\xfc\x00" + nmea(GGA))
    assert len(out) == 1 and c.bytes_skipped == 3


@pytest.mark.parametrize("chunk", [None, 1, 4])
def test_comment_lines(chunk):
    first, late = b"# capture of 2026-05-12\n", b"#not at line start? yes, after CRLF it is\n"
    data = (first + b"# $GPHDT,1.0,T*00 commented out\n" + nmea(GGA) + late + nmea(RMC))
    out, c = run(data, chunk)
    assert [s.kind for s in out] == ["GGA", "RMC"]
    assert c.comment_lines == 3 and c.bytes_comment == len(first) + 2 + len(late)
    assert c.malformed == 1 and balanced(c)  # a '$' ends a comment: the HDT line is checked


@pytest.mark.parametrize("chunk", [None, 1, 3])
def test_a_comment_never_costs_a_sentence(chunk):
    """Noise on a live port holds a '#' after a line feed now and then; a comment used to
    run to the next line feed and swallow the sentence after it (same GGA as the reference
    on random bytes: NO).  A '$' ends a comment too."""
    for noise in (b"#", b"\n#", b"\r\n# junk \x07\x91 ", b"x\n#\n#"):
        out, c = run(noise + nmea(GGA) + b"\n#" + nmea(RMC), chunk)
        assert [s.kind for s in out] == ["GGA", "RMC"] and balanced(c), noise
        assert c.comment_lines == noise.count(b"#") + 1


def test_hash_inside_a_line_is_not_a_comment():
    out, c = run(b"xx#" + nmea(GGA))
    assert len(out) == 1 and c.comment_lines == 0 and c.bytes_skipped == 3


def test_noise_between_sentences_is_counted():
    noise = bytes(range(256)).replace(b"$", b"").replace(b"\xb5", b"").replace(b"\xd3", b"")
    out, c = run(noise + nmea(GGA) + noise)
    assert len(out) == 1 and c.bytes_skipped == 2 * len(noise) and balanced(c)


def test_pending_sentence_at_end_is_accepted_on_flush():
    framer = NmeaFramer()
    line = nmea(GGA, b"")
    assert framer.feed(line) == []  # could still continue
    assert [s.kind for s in framer.flush()] == ["GGA"]


def test_type_counters_are_bounded():
    data = b"".join(nmea(f"GP{a}{b}Z,1") for a, b in itertools.product("ABCDEFGHIJ", repeat=2))
    _, c = run(data)
    assert len(c.by_type) == 65 and c.by_type["other"] == 100 - 64


def test_a_feed_builds_no_regex(monkeypatch):
    """The header regexes of an earlier framer took ~10 ms to build, which fell on the loop
    period that read the first UBX or RTCM3 byte (a 5-7 ms iteration in
    benchmarks/fault_flood.py); the header rules are the C scanner's tables now, and
    nothing is built after the module is imported."""
    import re

    framer = NmeaFramer()

    def no_compile(*args, **kwargs):
        raise AssertionError("a regex built during feed")
    monkeypatch.setattr(re, "compile", no_compile)
    out = framer.feed(b"\xd3\x00\x13\x3e\xd0" + b"\xb5\x62\x01\x07\x5c\x00" + nmea(GGA))
    out += framer.flush()
    assert [s.kind for s in out] == ["GGA"]


def test_too_small_line_limit_is_refused():
    with pytest.raises(ValueError, match="max_line_bytes"):
        NmeaFramer(max_line_bytes=5)


# ------------------------------------------------------------- cost on hostile streams
# Deterministic measures of work (calls, checksum evaluations), never wall-clock time.


def _count_calls(monkeypatch, name: str) -> list[int]:
    calls = [0]
    method = getattr(NmeaFramer, name)

    def counted(self, *args, **kwargs):
        calls[0] += 1
        return method(self, *args, **kwargs)
    monkeypatch.setattr(NmeaFramer, name, counted)
    return calls


def test_rtcm_like_junk_costs_no_crc_and_no_python_per_candidate(monkeypatch):
    """Issue 10 case 5: one 4 KB read of ``\\xd3\\x03`` repeated took seconds, a pure-Python
    CRC-24Q on every 0xD3 (length 979, message number 61: not a plausible header)."""
    calls = _count_calls(monkeypatch, "_rtcm")
    framer = NmeaFramer()
    assert framer.feed(b"\xd3\x03" * 2048) == []
    framer.flush()
    c = framer.counters
    assert c.rtcm_bad_crc + c.rtcm_frames == 0  # no CRC evaluated at all
    assert calls[0] <= 3  # only the last bytes, where a header may be cut off
    assert c.bytes_skipped == 4096 and balanced(c)
    out, c = run(b"\xd3\x03" * 2048 + nmea(GGA))
    assert [s.kind for s in out] == ["GGA"]


def test_dollar_flood_is_not_a_python_step_per_byte(monkeypatch):
    calls = _count_calls(monkeypatch, "_sentence")
    out, c = run(b"$" * 100_000 + nmea(GGA) + b"$A" * 10_000 + b"\x00" + nmea(RMC))
    assert [s.kind for s in out] == ["GGA", "RMC"]
    assert c.no_checksum == 100_000 + 10_000 and balanced(c)  # the GGA has the last $
    assert calls[0] == 0


def test_sync_floods_and_long_lines_cost_no_python_per_byte(monkeypatch):
    ubx_calls = _count_calls(monkeypatch, "_ubx")
    sentence_calls = _count_calls(monkeypatch, "_sentence")
    data = (b"\xb5\x62" * 50_000 + nmea(GGA) + b"A" * 100_000 + b"\r\n"
            + b"$GPTXT," + b"X" * 100_000 + b"\r\n" + nmea(RMC))
    out, c = run(data)
    assert [s.kind for s in out] == ["GGA", "RMC"] and c.overlong == 1 and balanced(c)
    assert ubx_calls[0] == 0 and sentence_calls[0] == 1


def test_headers_whose_type_does_not_allow_their_length_cost_no_check(monkeypatch):
    """The near-valid floods of benchmarks/gnss_parse.py: a NAV-PVT header (92 bytes) claiming
    4095 every 6 bytes, an RTCM3 1005 (19 bytes) claiming 1023 every 4; main took one checksum
    each (36x and 95x the reference's time).  The same types claiming 255 too."""
    calls = [_count_calls(monkeypatch, "_ubx"), _count_calls(monkeypatch, "_rtcm")]
    for flood in (b"\xb5\x62\x01\x07\xff\x0f" * 2000, b"\xb5\x62\x01\x07\xff\x00" * 2000,
                  b"\xd3\x03\xff\x3e" * 4000, b"\xd3\x00\xff\x3e" * 4000):
        out, c = run(flood + nmea(GGA))
        assert [s.kind for s in out] == ["GGA"] and balanced(c)
        assert c.ubx_bad_checksum == c.rtcm_bad_crc == 0 and c.bytes_skipped == len(flood)
    assert calls[0][0] == calls[1][0] == 0  # rejected in the header search, in C


def test_headers_whose_structure_refuses_their_length_cost_no_checksum():
    """Headers every few bytes whose length is within their type's bounds but not what the
    payload implies: a GLONASS MSM5 claiming 816 bytes (its masks, from the flood's own
    bytes, hold more than 64 cells), a NAV-SAT claiming 2816 (numSvs 11, not 234), a 1004
    claiming 400 (its satellite count says otherwise), INF text with binary in it.  Before
    the structure checks each cost a checksum (MSM headers: 46-62x the reference's time);
    a checksum computed would have failed and been counted."""
    for flood in (b"\xd3\x03\x30\x43" * 4000, b"\xb5\x62\x01\x35\x00\x0b" * 2000,
                  b"\xd3\x01\x90\x3e\xc0" * 3000, b"\xb5\x62\x04\x02\x20\x00" * 2000):
        flood += bytes(40)  # (the last headers' payloads: not the GGA's text)
        out, c = run(flood + nmea(GGA))
        assert [s.kind for s in out] == ["GGA"] and balanced(c)
        assert c.rtcm_bad_crc == c.ubx_bad_checksum == 0 and c.bytes_skipped == len(flood)


def test_headers_whose_structure_agrees_cost_one_checksum_each():
    """Headers an attacker builds against the structure checks: NAV-SAT every 12 bytes whose
    numSvs gives the 2408 bytes they claim, MSM7 every 33 bytes whose masks give 706.  Each
    costs one checksum (directly while this scan's direct checksums stay within the buffer's
    length, then in O(1) from the buffer's prefix states), and a valid frame among them, past
    that budget, is still found."""
    ubx_headers = b"".join(struct.pack("<BBBBHIBB", 0xB5, 0x62, 0x01, 0x35, 8 + 12 * 200, i, 1,
                                       200) for i in range(2000))
    sat = ubx(0x01, 0x35, bytes(5) + b"\x02" + bytes(2) + bytes(range(24)))
    out, c = run(ubx_headers + sat + ubx_headers[:2400] + nmea(GGA))
    assert [s.kind for s in out] == ["GGA"] and balanced(c)
    assert 1000 < c.ubx_bad_checksum <= 2200 and c.ubx_frames == 1
    head = msm(1077, list(range(1, 9)), list(range(1, 9)), [True] * 64)[:30]
    rtcm_headers = (b"\xd3\x02\xc2" + head) * 1000  # 706 bytes claimed
    frame = rtcm_frame(msm(1077, list(range(1, 9)), list(range(1, 9)), [True] * 64))
    out, c = run(rtcm_headers + frame + rtcm_headers[:800] + nmea(GGA))
    assert [s.kind for s in out] == ["GGA"] and balanced(c)
    assert 900 < c.rtcm_bad_crc <= 1030 and c.rtcm_frames == 1


def test_sync_floods_and_near_valid_headers_are_one_c_call_per_run(monkeypatch):
    """``\\xd3\\x03`` and ``\\xb5\\x62`` floods and floods of headers whose type refuses
    their length (the near-valid floods of benchmarks/gnss_parse.py) are scanned in C from
    the first byte: one call of ``_binscan.run`` per run of junk, none per sync byte."""
    from drivers.gnss import framer as module

    calls: list[int] = []  # where each call starts
    scan = module._binscan.run

    def counted(*args):
        calls.append(args[1])
        return scan(*args)
    monkeypatch.setattr(module._binscan, "run", counted)
    for flood in (b"\xd3\x03" * 50_000, b"\xb5\x62" * 50_000,
                  b"\xb5\x62\x01\x07\xff\x0f" * 20_000, b"\xd3\x03\xff\x43" * 25_000):
        calls.clear()
        out, c = run(flood + nmea(GGA) + flood)
        assert [s.kind for s in out] == ["GGA"] and balanced(c)
        assert calls[0] == 0  # from the first byte
        assert len(calls) <= 8  # each flood, and a few for the last bytes (a header cut off)


def test_rtcm_message_number_and_length_are_checked_before_the_crc():
    for head in (b"\xd3\x00\x01\x3e\xd0",  # length 1: no room for a message number
                 b"\xd3\x00\x13\x00\x00",  # message number 0
                 b"\xd3\x00\x13\xf9\x00",  # 3984: between the standard and proprietary ranges
                 b"\xd3\x00\x13\x47\x40",  # 1140: no message RTCM 10403 defines
                 b"\xd3\x00\x13\x41\xa0",  # 1050: none either
                 b"\xd3\x00\x13\xfe\x80",  # 4072: proprietary, a length no rule tells
                 b"\xd3\x00\x13\x42\x60"):  # 1062: SSR of 7 satellites is 9, 12, ... bytes
        out, c = run(head + bytes(22) + nmea(GGA))
        assert len(out) == 1 and c.rtcm_bad_crc == 0 and balanced(c)
    empty = b"\xd3\x00\x00\x47\xea\x4b"  # the empty (keep-alive) frame
    out, c = run(empty + nmea(GGA))
    assert len(out) == 1 and c.rtcm_frames == 1 and c.bytes_binary == 6
    proprietary = rtcm(4072, nmea(GGA) + bytes(10))  # u-blox proprietary: noise
    out, c = run(proprietary)
    assert [s.kind for s in out] == ["GGA"] and c.rtcm_frames == c.rtcm_bad_crc == 0
