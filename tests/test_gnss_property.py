"""Property tests: garbage and mutated receiver streams never raise, counts add up, and
the way the stream is chunked does not change the result.

``HYPOTHESIS_PROFILE=long`` runs every property with 10,000 fresh examples (the profile
is registered in tests/conftest.py).
"""

from __future__ import annotations

import os

from helpers import nmea, rtcm_frame, ubx
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.gnss.decoder import GnssDecoder
from drivers.gnss.framer import NmeaFramer
from drivers.gnss.headers import RTCM_RULES, UBX_RULES, rtcm_bounds, ubx_lengths

LONG = os.environ.get("HYPOTHESIS_PROFILE") == "long"


def examples(n: int) -> settings:
    return settings(max_examples=settings.get_profile("long").max_examples if LONG else n,
                    deadline=None, suppress_health_check=[HealthCheck.too_slow])


PIECES = [
    nmea("GNGGA,101500.00,5200.0106,N,00500.0136,E,4,22,0.54,1.529,M,47.200,M,1.0,0402"),
    nmea("GPGGA,,,,,,0,,,,,,,,"),
    nmea("GNRMC,083559.00,A,4717.11437,N,00833.91522,E,0.004,77.52,091202,,,A,V"),
    nmea("GNVTG,77.52,T,,M,0.004,N,0.008,K,A"),
    nmea("GPHDT,123.456,T"),
    nmea("GNTHS,77.52,A"),
    nmea("GNGST,082356.00,1.0,,,,1.7,1.3,2.2"),
    nmea("GNGSA,A,3,05,12,14,19,25,29,,,,,,,1.21,0.66,1.01,1"),
    nmea("PUBX,00,081350.00,4717.113210,N"),
    b"# a comment line\n",
    ubx(0x01, 0x07, bytes(range(92))),  # NAV-PVT
    b"\xd3\x00\x13" + bytes(19) + b"\x00\x00\x00",  # RTCM-shaped, CRC wrong
]

streams = st.lists(st.sampled_from(PIECES), max_size=25).map(b"".join)


@st.composite
def mutated(draw) -> bytes:
    data = bytearray(draw(streams))
    for _ in range(draw(st.integers(0, 6))):
        op = draw(st.sampled_from(["flip", "insert", "delete"]))
        i = draw(st.integers(0, len(data)))
        if op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif data and i < len(data):
            if op == "flip":
                data[i] ^= 1 << draw(st.integers(0, 7))
            else:
                del data[i]
    return bytes(data)


any_stream = st.one_of(st.binary(max_size=600), streams, mutated())


def decode_in_chunks(data: bytes, cuts: list[int], max_line: int = 120):
    decoder = GnssDecoder(max_line_bytes=max_line)
    records = []
    last = 0
    for cut in sorted(c % (len(data) + 1) for c in cuts):
        records += decoder.decode(data[last:cut], 1.0)
        last = cut
    records += decoder.decode(data[last:], 1.0)
    records += decoder.flush(1.0)
    return records, decoder.counters


@examples(150)
@given(data=any_stream, cuts=st.lists(st.integers(0, 10_000), max_size=12),
       max_line=st.integers(11, 200))
def test_chunking_never_changes_the_result_and_bytes_add_up(data, cuts, max_line):
    whole, c_whole = decode_in_chunks(data, [], max_line)
    split, c_split = decode_in_chunks(data, cuts, max_line)
    assert split == whole
    assert c_split == c_whole
    c = c_whole
    assert c["bytes_total"] == len(data)
    assert c["bytes_total"] == c["bytes_sentence"] + c["bytes_binary"] + c["bytes_skipped"]
    assert c["bytes_comment"] <= c["bytes_skipped"]
    assert c["sentences"] == sum(v for k, v in c.items() if k.startswith("type_"))
    parsed = sum(v for k, v in c.items() if k.startswith("records_"))
    assert parsed + c["unparsed"] + c["no_data"] + c["ignored"] == c["sentences"]
    assert len(whole) == parsed


@examples(250)
@given(data=st.one_of(st.binary(max_size=2000), st.deferred(lambda: hostile)))
def test_random_bytes_one_at_a_time_equals_whole(data):
    a, b = NmeaFramer(), NmeaFramer()
    one = [s for i in range(len(data)) for s in a.feed(data[i:i + 1])] + a.flush()
    assert one == b.feed(data) + b.flush()
    assert a.counters == b.counters


@examples(150)
@given(data=streams)
def test_intact_streams_lose_nothing(data):
    framer = NmeaFramer()
    framer.feed(data)
    framer.flush()
    c = framer.counters
    comments, rtcm_bad = data.count(b"# a comment line\n"), data.count(b"\xd3\x00\x13")
    assert c.bytes_skipped == comments * 17 + rtcm_bad * 25
    assert c.bad_checksum == c.no_checksum == c.malformed == c.overlong == 0
    assert c.ubx_frames == data.count(b"\xb5\x62\x01\x07")


@examples(150)
@given(body=st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E,
                                           exclude_characters="$*"), max_size=100),
       kind=st.sampled_from(["GNGGA", "GPRMC", "GNVTG", "GPHDT", "GNTHS", "GPGST"]))
def test_checksum_valid_garbage_fields_never_raise(body, kind):
    decoder = GnssDecoder(max_line_bytes=200)
    decoder.decode(nmea(f"{kind},{body}"), 2.0)
    c = decoder.counters
    assert c["sentences"] == 1
    assert sum(v for k, v in c.items() if k.startswith("records_")) + c["unparsed"] + \
        c["no_data"] == 1


# Bytes that start or shape something: sync bytes, plausible RTCM3 / UBX header bytes,
# '$', '*', line ends, '#', hex digits, a letter; headers of every rule kind (a fixed
# length, UBX counts, INF text, MSM masks, RTCM3 counts and strings) and of types without
# a rule (ESF-MEAS, RTCM3 proprietary: noise), whose claimed frames overlap, so that
# checksums go past the direct Fletcher budget and structure checks meet buffer ends; runs
# of noise longer than the junk regex's step.  Streams drawn from these hit every path of
# the framer (header searches, keys, structure checks, the tail of a buffer, junk runs,
# '$' runs, comments, both Fletcher sums).
HOSTILE = st.sampled_from(b"\xd3\x00\x03\xff\x3e\xfa\xb5\x62\x01\x07\x10$*\r\n#AG0")
LONGER = st.sampled_from([b"\xb5\x62\x01\x35\x14\x00", b"\xb5\x62\x02\x15\x10\x00",
                          b"\xb5\x62\x04\x02\x08\x00", b"\xb5\x62\x10\x02\x0c\x00",
                          b"\xd3\x00\x30\x43\x50", b"\xd3\x00\x08\xfe\x80",
                          b"\xd3\x00\x08\x3e\xc0", b"\xd3\x00\x06\x3e\xf0",
                          b"A" * 300, b"\xd3\x03" * 200, b"#" * 257])
hostile = st.lists(st.one_of(HOSTILE.map(lambda b: bytes((b,))), st.sampled_from(PIECES),
                             LONGER), max_size=300).map(b"".join)


@examples(200)
@given(data=hostile, cuts=st.lists(st.integers(0, 10_000), max_size=12),
       max_line=st.integers(11, 120))
def test_hostile_streams_chunking_never_changes_the_result(data, cuts, max_line):
    whole, c_whole = decode_in_chunks(data, [], max_line)
    split, c_split = decode_in_chunks(data, cuts, max_line)
    assert split == whole and c_split == c_whole
    assert c_whole["bytes_total"] == len(data) == (
        c_whole["bytes_sentence"] + c_whole["bytes_binary"] + c_whole["bytes_skipped"])



FLOODS = [b"\xd3\x03", b"\xb5\x62", b"\xb5\x62\x01\x07\xff\x0f", b"\xd3\x03\xff\x3e",
          b"\xd3\x00\x30\x43\x50\xd3", b"\xb5\x62\x01\x35\x14\x00\x00\x00"]


@st.composite
def plausible_headers(draw) -> bytes:
    """A header that passes the header rules of a rule drawn from the tables (a length its
    rule allows), then drawn bytes, as a frame with a valid checksum or not: the structure
    checks and checksums meet every kind of rule and the ends of buffers."""
    if draw(st.booleans()):
        number = draw(st.sampled_from(sorted(RTCM_RULES)))
        least, most = rtcm_bounds(RTCM_RULES[number])
        length = draw(st.integers(least, most))
        payload = (number << 4 | draw(st.integers(0, 15))).to_bytes(2, "big") + draw(
            st.binary(min_size=length - 2, max_size=length - 2))
        frame = rtcm_frame(payload)
    else:
        cls, mid = draw(st.sampled_from(sorted(UBX_RULES)))
        lengths = [n for n in ubx_lengths(UBX_RULES[(cls, mid)]) if n <= 600]
        length = draw(st.sampled_from(lengths))
        frame = ubx(cls, mid, draw(st.binary(min_size=length, max_size=length)))
    if draw(st.booleans()):  # a checksum that fails, or the header alone, or part of a frame
        frame = frame[:draw(st.integers(1, len(frame)))]
    return frame


garbage = st.lists(st.one_of(plausible_headers(), st.binary(max_size=40),
                             st.sampled_from([*PIECES, *FLOODS])), max_size=30).map(b"".join)


@examples(300)
@given(data=garbage, cuts=st.lists(st.integers(0, 10_000), max_size=12),
       max_line=st.integers(11, 120))
def test_c_scan_and_python_at_buffer_ends_decide_the_same(data, cuts, max_line):
    """What ``_binscan.run`` decides in one buffer, the Python path (``_ubx`` / ``_rtcm``,
    for a candidate that the end of a buffer cuts off) decides the same when the bytes come
    in any chunks, one at a time included."""
    whole, c_whole = decode_in_chunks(data, [], max_line)
    split, c_split = decode_in_chunks(data, cuts, max_line)
    ones, c_ones = decode_in_chunks(data, list(range(len(data))), max_line)
    assert split == whole == ones and c_split == c_whole == c_ones
    assert c_whole["bytes_total"] == len(data) == (
        c_whole["bytes_sentence"] + c_whole["bytes_binary"] + c_whole["bytes_skipped"])


@examples(300)
@given(before=st.one_of(st.binary(max_size=300), hostile), after=st.sampled_from(PIECES[:9]))
def test_no_bytes_before_a_sentence_cost_it(before, after):
    """A live port's noise never costs a valid sentence: whatever comes before it (a '#'
    after a line feed included), a whole sentence is found.  (Only a binary frame whose
    checksum matches could hide it; noise has none.)"""
    framer = NmeaFramer()
    out = framer.feed(before + after) + framer.flush()
    assert out and out[-1].text == "$" + after[1:after.index(b"*")].decode()


# a '#' or '$' where a sync byte would be, before a plausible header's other bytes
IMPOSTORS = [b"#\x00\x13" + bytes(22), b"#\x02\xc2\x43\x50", b"$\x00\x13" + bytes(22),
             b"#b\x01\x07\x5c\x00" + bytes(94), b"\n#\x00\x13" + bytes(22)]


@examples(300)
@given(data=st.one_of(hostile, st.lists(st.one_of(
           st.sampled_from([*FLOODS, *PIECES, *IMPOSTORS]),
           st.tuples(st.sampled_from(FLOODS), st.integers(1, 120)).map(lambda f: f[0] * f[1])),
           max_size=60).map(b"".join)),
       cuts=st.lists(st.integers(0, 10_000), max_size=6), max_line=st.integers(11, 120))
def test_floods_and_impostors_chunking_never_changes_the_result(data, cuts, max_line):
    """Where the C stretch (``_binscan.run``) hands back to Python and where a read ends
    changes nothing: one buffer, any chunks."""
    whole, c_whole = decode_in_chunks(data, [], max_line)
    split, c_split = decode_in_chunks(data, cuts, max_line)
    assert split == whole and c_split == c_whole
    assert c_whole["bytes_total"] == len(data) == (
        c_whole["bytes_sentence"] + c_whole["bytes_binary"] + c_whole["bytes_skipped"])


@examples(200)
@given(data=st.binary(max_size=1100))
def test_the_c_crc24q_is_anycrcs(data):
    import anycrc

    from drivers.gnss import _binscan

    assert _binscan.crc24q(data) == anycrc.Model("CRC24-LTE-A").calc(data)
