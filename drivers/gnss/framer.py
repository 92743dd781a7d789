"""Incremental NMEA 0183 framer for a receiver byte stream.

The stream may mix NMEA with binary u-blox UBX and RTCM3 frames, noise, ``#``
comments (capture files: from a ``#`` at a line start to the next LF or ``$``, so that
noise never costs a sentence) and sentences split across reads.  ``feed``
returns the complete sentences with a valid ``*hh`` checksum, in stream order;
everything else is counted.  Byte accounting (see ``FramerCounters``)::

    bytes_total == bytes_sentence + bytes_binary + bytes_skipped

``bytes_sentence``: ``$`` through the checksum digits plus the line terminator
(CR LF, LF or CR) that directly follows.  ``bytes_binary``: whole UBX / RTCM3
frames whose checksum / CRC matched.  ``bytes_skipped``: everything else
(noise, comment lines, blank lines, rejected sentences with their terminator,
binary frames with a bad checksum, an unfinished tail at ``flush``).

Cost is linear in the bytes fed, with a small constant, whatever they are, and
nothing heavier than the C-level ``re`` and anycrc is imported (start-up counts for
``mowerctl gnss parse``):

* noise is skipped by one C-level regex (``_junk``), which also swallows runs
  of ``$`` that cannot start a sentence (no ``*`` before the next ``$`` or
  control byte), so a ``$`` flood is not one Python step per byte;
* binary frame candidates are found by C-level regex searches that encode the
  header rules of ``drivers.gnss.headers`` as byte tries (``rtcm_header_regex``,
  ``ubx_header_regex``): sync bytes, reserved bits, a message number / class and id
  with a structure rule, and a length that rule allows; any other ``0xD3`` / ``0xB5``
  is noise and costs no Python step, so RTCM- or UBX-like junk (a NAV-PVT or an RTCM3
  1005 header claiming the largest length, every few bytes) is skipped in C.  In a
  buffer dense with one sync byte, the search runs in windows and passes runs that
  repeat with a short period whole; where the bytes that must follow the sync byte are
  missing (``\xd3\x03`` or ``\xb5\x62`` repeated), it runs on key bytes instead
  (``_Headers``): no regex attempt per sync byte in such floods;
* a plausible header costs its structure check (masks, count fields, strings, text:
  ``rtcm_structure``, ``ubx_structure``), decided as soon as the bytes that tell are
  there, and only a header that passes it costs one checksum: CRC-24Q in C (anycrc)
  over at most 1026 bytes; the UBX Fletcher sum directly over the frame, or in O(1)
  from prefix sums of the buffer once the direct sums of one scan reach the buffer's
  length (numpy, imported then: candidates closer together than their claimed lengths);
* the NMEA checksum is anycrc's CRC of width 8 with polynomial 1, which is the XOR.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import NamedTuple

import anycrc

from drivers.gnss.headers import (
    RTCM_HEADER_BYTES,
    RTCM_RULES,
    RTCM_SYNC,
    UBX_CLASSES,
    UBX_HEADER_BYTES,
    UBX_MAX_PAYLOAD,
    UBX_RULES,
    UBX_SYNC1,
    UBX_SYNC2,
    Fixed,
    RtcmRule,
    UbxRule,
    rtcm_header_regex,
    rtcm_structure,
    ubx_header_regex,
    ubx_structure,
)

# CRC-24Q of RTCM 10403 is the catalogue's CRC-24/LTE-A (poly 0x864CFB, init 0, no
# reflection, no final XOR); anycrc computes it in C (crcany), ~5 GB/s here.
_CRC24Q = anycrc.Model("CRC24-LTE-A")
# NMEA's checksum, the XOR of the bytes, as a CRC in C: with polynomial x^8 + 1 a
# register shift is a rotation, eight of them the identity, so the register is the XOR.
_XOR8 = anycrc.CRC(width=8, poly=0x01, init=0x00, refin=False, refout=False, xorout=0x00)

# A whole well-formed sentence with its line end (the fast path: address, body without
# '$'/'*', checksum, LF or CR LF; groups 1 body, 2 address, 3 checksum, 4 line end).
# Possessive runs: neither can contain what follows it, and a long line fails in one pass.
_SENTENCE = re.compile(
    rb"\$(([A-Z0-9]{5}|P[A-Z0-9]{3,}+)(?=[,*])[\x20-\x23\x25-\x29\x2b-\x7e]*+)"
    rb"\*([0-9A-Fa-f]{2})(\r?\n)")
# Sentence candidate: '$' and the printable run after it (a '$' starts a new one).
_CANDIDATE = re.compile(rb"\$[\x20-\x23\x25-\x7e]*")
_CHECKSUMMED = re.compile(rb"\$([^*]*)\*([0-9A-Fa-f]{2})")
_ADDRESS = re.compile(rb"[A-Z0-9]{2,}")
_COMMENT_END = re.compile(rb"[\n$]")
_DOLLARS = re.compile(rb"\$+")


def _junk(max_line_bytes: int) -> re.Pattern[bytes]:
    """Bytes that start nothing, in one C-level match (``endpos``: the next binary candidate).

    Alternatives: any byte but LF, '#' and '$' (classes written as ranges, which sre scans
    several times faster than a negated set); an LF not followed by '#'; a '#' not at a line
    start; a '$' candidate without '*' of at most ``max_line_bytes`` that ends at a '$' or a
    control byte other than CR/LF -- exactly what ``_sentence`` counts as ``no_checksum``
    and skips (its bytes, no terminator).  Everything else is left to the general path.
    """
    return re.compile(
        rb"(?:[\x00-\x09\x0b-\x22\x25-\xff]++|\n(?!#)|(?<!\n)#"
        rb"|\$[\x20-\x23\x25-\x29\x2b-\x7e]{0,%d}+(?=[\x00-\x09\x0b\x0c\x0e-\x1f$\x7f-\xff]))++"
        % (max_line_bytes - 1))


MAX_TYPE_KEYS = 64  # distinct sentence-type counters kept; more fold into "other"
MAX_ADDRESS_CACHE = 256  # decoded address fields remembered


class Sentence(NamedTuple):
    """One checksum-valid NMEA sentence."""

    kind: str  # "GGA", "RMC", ... for talker sentences; "P" + maker ("PUBX") for proprietary
    talker: str  # "GP", "GN", ...; "" for proprietary
    text: str  # "$" + body, without "*hh" and line terminator


@dataclass
class FramerCounters:
    bytes_total: int = 0
    bytes_sentence: int = 0
    bytes_binary: int = 0
    bytes_skipped: int = 0
    bytes_comment: int = 0  # part of bytes_skipped
    sentences: int = 0  # checksum-valid sentences returned
    by_type: dict[str, int] = field(default_factory=dict)  # sentences per kind
    proprietary: int = 0  # part of sentences
    bad_checksum: int = 0
    no_checksum: int = 0  # '$' line without '*hh': rejected
    malformed: int = 0  # checksum ok but no valid address field, or bad '*' part
    overlong: int = 0  # candidate longer than max_line_bytes
    ubx_frames: int = 0
    ubx_bad_checksum: int = 0
    rtcm_frames: int = 0
    rtcm_bad_crc: int = 0
    comment_lines: int = 0

    def as_dict(self) -> dict[str, int]:
        out = {k: v for k, v in vars(self).items() if k != "by_type"}
        out.update({f"type_{k}": v for k, v in sorted(self.by_type.items())})
        return out


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes between '$' and '*' (NMEA 0183 checksum)."""
    return int(_XOR8.calc(body))


def fletcher8(data: bytes) -> tuple[int, int]:
    """UBX's 8-bit Fletcher checksum ``(ck_a, ck_b)`` of ``data`` (class through payload).

    Hand-written: no library implements UBX's checksum.  ck_b is the sum of the running
    sums ck_a takes.
    """
    return sum(data) & 0xFF, sum(itertools.accumulate(data)) & 0xFF


# One mark per byte value for the key bytes of binary headers, so that a buffer's marks
# (bytes.translate, ~1 ns a byte) can be searched for them with memchr-fast literals: the
# sync bytes D (RTCM3), B and b (UBX), M a high byte of an RTCM3 message number, C a UBX
# class, Z zero (the empty RTCM3 frame), "." anything else.  Each byte value has one mark.
_MARK_BYTES = {
    b"D": [RTCM_SYNC], b"B": [UBX_SYNC1], b"b": [UBX_SYNC2], b"Z": [0],
    b"M": sorted({number >> 4 for number in RTCM_RULES}),
    b"C": sorted(UBX_CLASSES),
}
_MARKS = bytes(next((m[0] for m, values in _MARK_BYTES.items() if v in values), 0x2E)
               for v in range(256))
# (regex over the marks, offset of its match from the header start): every plausible
# header has one of its protocol's keys (RTCM3: a message number three bytes after the
# sync byte, or the empty frame).  The first key's mark is the one counted (see keyed).
_Key = tuple[re.Pattern[bytes], int]
_RTCM_KEYS: tuple[_Key, ...] = ((re.compile(rb"M(?<=D..M)"), 3), (re.compile(rb"DZZ"), 0))
_UBX_KEYS: tuple[_Key, ...] = ((re.compile(rb"C(?<=BbC)"), 2),)
# Noise matched by the junk regex in one step at most; a longer run goes on by memchr.
JUNK_RUN = 256
# Keys instead of the header regex when a buffer has at least one sync byte in DENSE_SYNC
# and fewer than one key byte per KEY_RATIO sync bytes (floods of one sync byte): the
# number of regex attempts is then that of keys, not of sync bytes.
DENSE_SYNC, KEY_RATIO = 64, 16
# In a buffer dense with sync bytes but not searched by keys: header searches in windows of
# at least WINDOW bytes, and periods tried from the window's first sync byte to the next ones.
WINDOW, PERIOD_TRIES = 256, 8


class _Headers:
    """Where the next plausible binary header of one protocol starts in one buffer."""

    __slots__ = ("buf", "dense", "found", "keys", "marks", "pattern", "size", "sync")

    def __init__(self, buf: bytes, pattern: re.Pattern[bytes], sync: int, size: int,
                 keys: tuple[_Key, ...]):
        self.buf = buf
        self.pattern = pattern
        self.sync = bytes((sync,))
        self.size = size  # header bytes the pattern needs
        self.found = -1  # the last answer of next(), the answer while pos does not pass it
        self.keys: list[list] | None = None  # [regex, offset, next header] per key
        self.marks = b""
        count = buf.count(self.sync)
        self.dense = count * DENSE_SYNC >= len(buf)
        if self.dense:
            self.marks = buf.translate(_MARKS)
            if self.keyed(count, self.marks.count(keys[0][0].pattern[:1])):
                self.keys = [[regex, offset, -1] for regex, offset in keys]

    @staticmethod
    def keyed(syncs: int, keys: int) -> bool:
        """Search by keys: fewer than one in KEY_RATIO sync bytes has one."""
        return keys * KEY_RATIO < syncs

    def next(self, pos: int) -> int:
        """The first start >= pos of a plausible header, or of a sync byte whose header the
        end of the buffer cuts off (``_rtcm`` / ``_ubx`` decide those); the end if none."""
        if self.found >= pos:
            return self.found
        buf, end = self.buf, len(self.buf)
        if self.keys is not None:
            start = min(self._keyed(key, pos) for key in self.keys)
        elif self.dense:
            start = self._windowed(pos)
        else:
            m = self.pattern.search(buf, pos)
            start = end if m is None else m.start()
        if start == end:
            cut = buf.find(self.sync, max(pos, end - self.size + 1))
            start = end if cut < 0 else cut
        self.found = start
        return start

    def _windowed(self, pos: int) -> int:
        """The first start >= pos of a plausible header in a buffer dense with sync bytes
        (``len(buf)`` if none): the regex searches windows, and after a window without one,
        a run of bytes from its first sync byte on that repeats with a period the window
        covers (a flood of one header, or of a few) is passed whole: a header that starts
        in the run at least ``size`` bytes before its end is the same bytes as one in the
        window's first period.
        """
        buf, end, size, sync = self.buf, len(self.buf), self.size, self.sync
        search = self.pattern.search
        window = WINDOW
        while pos < end:
            stop = min(end, pos + window)
            m = search(buf, pos, min(end, stop + size - 1))
            if m is not None:
                return m.start()
            first = at = buf.find(sync, pos, stop)  # no header starts in [pos, stop)
            window = min(window * 2, end)  # no period: fewer, longer searches
            for _ in range(PERIOD_TRIES if first >= 0 else 0):  # periods to the next syncs
                at = buf.find(sync, at + 1, stop - size)
                if at < 0:
                    break
                if buf[first:first + size] == buf[at:at + size]:
                    run = at - first + self._repeats(first, at - first)
                    stop = max(stop, first + run - size + 1)
                    window = WINDOW
                    break
            pos = stop
        return end

    def _repeats(self, pos: int, period: int) -> int:
        """How many bytes from ``pos + period`` on are known to equal those ``period`` bytes
        before them: compared in doubling steps up to the first step that differs (at most
        that step short of the truth, and twice the bytes compared)."""
        buf = self.buf
        most = len(buf) - pos - period
        same, step = 0, 256
        while same < most:
            k = min(most, same + step)
            if buf[pos + same:pos + k] != buf[pos + period + same:pos + period + k]:
                break
            same, step = k, step * 2
        return same

    def _keyed(self, key: list, pos: int) -> int:
        """The first start >= pos of a plausible header with this key (cached)."""
        if key[2] >= pos:
            return int(key[2])
        regex, offset = key[0], key[1]
        at = pos + offset
        while (m := regex.search(self.marks, at)) is not None:
            start = m.start() - offset
            if self.pattern.match(self.buf, start) is not None:
                key[2] = start
                return start
            at = m.start() + 1
        key[2] = len(self.buf)
        return len(self.buf)


class NmeaFramer:
    """``feed(bytes) -> list[Sentence]``; ``flush()`` at end of input."""

    def __init__(self, max_line_bytes: int = 120, max_ubx_payload: int = UBX_MAX_PAYLOAD):
        if max_line_bytes < 11:
            raise ValueError(f"max_line_bytes {max_line_bytes} < 11")
        if not 0 <= max_ubx_payload <= 0xFFFF:
            raise ValueError(f"max_ubx_payload {max_ubx_payload} outside [0, 65535]")
        self.max_line_bytes = max_line_bytes  # '$' through the checksum digits
        self.max_ubx_payload = max_ubx_payload
        self.counters = FramerCounters()
        self._junk = _junk(max_line_bytes)
        self._buf = b""
        self._line_start = True  # the byte before _buf[0] was a line feed (or none)
        self._in_comment = False  # inside a '#' line whose end has not arrived yet
        self._addresses: dict[bytes, tuple[str, str, str]] = {}  # address -> kind, talker, key
        # per scan (see _scan): bytes the direct Fletcher sums may still cover, and the
        # buffer's prefix sums once they are used up
        self._direct_budget = 0
        self._sums: tuple[memoryview, memoryview] | None = None

    def prepare(self) -> None:
        """Build the header regexes now (~10 ms, once per process) rather than at the first
        binary byte: a loop that frames in its periods calls this before it runs."""
        rtcm_header_regex()
        ubx_header_regex(self.max_ubx_payload)

    def feed(self, data: bytes) -> list[Sentence]:
        self.counters.bytes_total += len(data)
        self._buf = self._buf + data if self._buf else bytes(data)
        return self._scan(final=False)

    def flush(self) -> list[Sentence]:
        """End of input: decide what is still pending; an unfinished tail is skipped."""
        out = self._scan(final=True)
        self._skip(len(self._buf))
        self._consume(len(self._buf))
        self._in_comment = False
        return out

    # ------------------------------------------------------------------ internals

    def _skip(self, n: int) -> None:
        self.counters.bytes_skipped += n

    def _consume(self, n: int) -> None:
        if n:
            self._line_start = self._buf[n - 1] == 0x0A
            self._buf = self._buf[n:]

    def _scan(self, final: bool) -> list[Sentence]:
        buf = self._buf
        end = len(buf)
        out: list[Sentence] = []
        pos = 0
        if self._in_comment:
            pos = self._comment(buf, 0, final)
        elif end and buf[0] == 0x23 and self._line_start:  # '#' at a line start
            pos = self._comment(buf, 1, final, started=True)
        self._direct_budget = end
        self._sums = None
        headers = self._headers(buf)
        nb = min([h.next(pos) for h in headers], default=end)  # the next binary candidate
        c = self.counters
        max_line = self.max_line_bytes
        junk, sentence, xor8 = self._junk.match, _SENTENCE.match, _XOR8.calc
        dollar = lf = -1  # the next '$' / LF at or after a long junk run (see below)
        while pos < end and not self._in_comment:
            if nb < pos:  # the candidate was inside something already consumed
                nb = headers[0].next(pos) if len(headers) == 1 else min(
                    [h.next(pos) for h in headers])
            if pos == nb:
                nxt = self._ubx(buf, pos, final) if buf[pos] == UBX_SYNC1 else \
                    self._rtcm(buf, pos, final)
                if nxt is None:  # needs more data
                    break
                pos = nxt
                continue
            lead = buf[pos]
            if lead == 0x24:  # '$'
                m = sentence(buf, pos)
                if m is not None:
                    body = m.group(1)
                    if (m.start(3) + 2 - pos <= max_line
                            and xor8(body) == int(m.group(3), 16)):
                        self._accept(m.group(2), body, m.end() - pos, out)
                        pos = m.end()
                        continue
                if pos + 1 < end and buf[pos + 1] == 0x24:  # a run of '$': all empty but the last
                    dollars = _DOLLARS.match(buf, pos)
                    assert dollars is not None  # buf[pos] is '$'
                    run = dollars.end() - 1
                    c.no_checksum += run - pos
                    self._skip(run - pos)
                    pos = run
                    continue
            elif lead == 0x0A and pos + 1 < end and buf[pos + 1] == 0x23:  # '\n#'
                self._skip(1)
                pos = self._comment(buf, pos + 2, final, started=True)
                continue
            elif lead == 0x23 and (buf[pos - 1] == 0x0A if pos else self._line_start):
                pos = self._comment(buf, pos + 1, final, started=True)
                continue
            limit = min(nb, pos + JUNK_RUN)
            m = junk(buf, pos, limit)
            if m is not None:
                stop = m.end()
                if dollar < pos:  # the next '$' (memchr), cached: found once a scan
                    dollar = buf.find(b"$", pos) % (end + 1)  # not found: end
                if dollar < stop:
                    c.no_checksum += buf.count(b"$", dollar, stop)
                if stop == limit < nb and buf[stop - 1] != 0x0A:
                    # A long run: up to the next '$' or LF (memchr) it is noise too, a '#'
                    # in it not at a line start.  Both are cached: each found once a scan.
                    if dollar < stop:
                        dollar = buf.find(b"$", stop) % (end + 1)
                    if lf < stop:
                        lf = buf.find(b"\n", stop) % (end + 1)
                    stop = min(dollar, lf, nb)
                self._skip(stop - pos)
                pos = stop
                continue
            # a '$' the junk pattern does not decide (at the buffer end, '*', CR/LF, long)
            nxt = self._sentence(buf, pos, final, out)
            if nxt is None:
                break
            pos = nxt
        self._consume(pos)
        self._sums = None
        return out

    def _headers(self, buf: bytes) -> list[_Headers]:
        """A header search for each binary protocol whose sync byte ``buf`` holds."""
        out = []
        if b"\xd3" in buf:
            out.append(_Headers(buf, rtcm_header_regex(), RTCM_SYNC, RTCM_HEADER_BYTES,
                                _RTCM_KEYS))
        if b"\xb5" in buf:
            out.append(_Headers(buf, ubx_header_regex(self.max_ubx_payload), UBX_SYNC1,
                                UBX_HEADER_BYTES, _UBX_KEYS))
        return out

    def _comment(self, buf: bytes, pos: int, final: bool, started: bool = False) -> int:
        """Skip a comment line (``pos`` just after '#', or resuming at 0)."""
        c = self.counters
        if started:
            c.comment_lines += 1
            c.bytes_comment += 1
            self._skip(1)
        m = _COMMENT_END.search(buf, pos)  # a '$' ends it too: it may start a sentence
        stop = len(buf) if m is None else m.end() if buf[m.start()] == 0x0A else m.start()
        c.bytes_comment += stop - pos
        self._skip(stop - pos)
        self._in_comment = m is None and not final
        return stop

    def _sentence(self, buf: bytes, start: int, final: bool, out: list[Sentence]) -> int | None:
        c = self.counters
        candidate = _CANDIDATE.match(buf, start)
        assert candidate is not None  # buf[start] is '$'
        stop = candidate.end()
        if stop - start > self.max_line_bytes:
            c.overlong += 1
            self._skip(stop - start)
            return stop  # the rest of the over-long run holds no '$': skipped by _scan
        end = len(buf)
        if stop == end and not final:
            return None
        term = 0
        if stop < end and buf[stop] == 0x0D:
            if stop + 1 == end and not final:
                return None
            term = 2 if stop + 1 < end and buf[stop + 1] == 0x0A else 1
        elif stop < end and buf[stop] == 0x0A:
            term = 1
        m = _CHECKSUMMED.fullmatch(buf, start, stop)
        if m is None:
            if buf.find(b"*", start, stop) < 0:
                c.no_checksum += 1
            else:
                c.malformed += 1
            self._skip(stop + term - start)
            return stop + term
        body = m.group(1)
        if nmea_checksum(body) != int(m.group(2), 16):
            c.bad_checksum += 1
            self._skip(stop + term - start)
            return stop + term
        address = body.split(b",", 1)[0]
        if not _ADDRESS.fullmatch(address) or len(address) < 4 or (
                address[0] != 0x50 and len(address) != 5):
            c.malformed += 1
            self._skip(stop + term - start)
            return stop + term
        self._accept(address, body, stop + term - start, out)
        return stop + term

    def _accept(self, address: bytes, body: bytes, size: int, out: list[Sentence]) -> None:
        """Count and emit a checksum-valid sentence with a valid address."""
        c = self.counters
        known = self._addresses.get(address)
        if known is None:
            if address[0] == 0x50:  # "P" + maker [+ message]: PUBX, PTNL, PASHR, PSSN
                known = (address.decode(), "", "proprietary")
            else:
                kind = address[2:].decode()
                known = (kind, address[:2].decode(), kind)
            if len(self._addresses) < MAX_ADDRESS_CACHE:
                self._addresses[address] = known
        kind, talker, counted = known
        if counted == "proprietary":
            c.proprietary += 1
        by_type = c.by_type
        if counted in by_type:
            by_type[counted] += 1
        elif len(by_type) < MAX_TYPE_KEYS:
            by_type[counted] = 1
        else:
            by_type["other"] = by_type.get("other", 0) + 1
        c.sentences += 1
        c.bytes_sentence += size
        out.append(Sentence(kind, talker, "$" + body.decode()))

    def _reject(self, start: int) -> int:
        """A binary candidate that is not a frame: its first byte is skipped, scanning goes on."""
        self._skip(1)
        return start + 1

    def _ubx(self, buf: bytes, start: int, final: bool) -> int | None:
        end = len(buf)
        c = self.counters
        if start + UBX_HEADER_BYTES > end:
            # Not enough for a header: wait unless what is there already cannot be one.
            # (A whole header here is one ubx_header_regex found.)
            head = buf[start:end]
            if final or (len(head) > 1 and head[1] != UBX_SYNC2) or (
                    len(head) > 2 and head[2] not in UBX_CLASSES):
                return self._reject(start)
            return None
        length = buf[start + 4] | buf[start + 5] << 8
        stop = start + 8 + length
        rule = _UBX_CHECKED.get(buf[start + 2] << 8 | buf[start + 3])
        if rule is not None:  # the length a count field implies, text
            ok = ubx_structure(rule, buf, start + UBX_HEADER_BYTES, length, end)
            if not ok:
                return None if ok is None and not final else self._reject(start)
        if stop > end:
            return self._reject(start) if final else None
        if self._fletcher(buf, start + 2, stop - 2) != (buf[stop - 2], buf[stop - 1]):
            c.ubx_bad_checksum += 1
            return self._reject(start)
        c.ubx_frames += 1
        c.bytes_binary += stop - start
        return stop

    def _fletcher(self, buf: bytes, lo: int, hi: int) -> tuple[int, int]:
        """``fletcher8(buf[lo:hi])``: directly while this scan's direct sums stay within the
        buffer's length, then in O(1) from prefix sums of the buffer, computed once.

        With S1 = cumsum(buf) and S2 = cumsum(S1) (both wrap mod 2**32, a multiple of 256):
        ck_a = S1[hi-1] - S1[lo-1], ck_b = S2[hi-1] - S2[lo-1] - (hi-lo) * S1[lo-1].
        """
        if hi - lo <= self._direct_budget:
            self._direct_budget -= hi - lo
            return fletcher8(buf[lo:hi])
        if self._sums is None:
            import numpy as np  # only for candidates closer together than their lengths

            s1 = np.cumsum(np.frombuffer(buf, np.uint8), dtype=np.uint32)
            # memoryviews: indexing one gives a Python int, several times faster
            self._sums = (s1.data, np.cumsum(s1, dtype=np.uint32).data)
        sum1, sum2 = self._sums
        a0, b0 = (sum1[lo - 1], sum2[lo - 1]) if lo else (0, 0)
        ck_a = (sum1[hi - 1] - a0) & 0xFF
        ck_b = (sum2[hi - 1] - b0 - (hi - lo) * a0) & 0xFF
        return ck_a, ck_b

    def _rtcm(self, buf: bytes, start: int, final: bool) -> int | None:
        end = len(buf)
        c = self.counters
        head = buf[start + 1:start + RTCM_HEADER_BYTES]
        # Wait for a header the end of the buffer cuts off unless it cannot be one.  (A
        # whole header here is one rtcm_header_regex found.)
        if len(head) < RTCM_HEADER_BYTES - 1:
            if final or (head and head[0] & 0xFC):
                return self._reject(start)
            if len(head) < 2 or (head[0] & 0x03) << 8 | head[1]:
                return None  # (length 0, the empty frame, needs no message number)
        length = (buf[start + 1] & 0x03) << 8 | buf[start + 2]
        stop = start + 3 + length + 3
        rule = _RTCM_CHECKED[buf[start + 3] << 4 | buf[start + 4] >> 4] if length else None
        if rule is not None:  # the length its count fields, masks or strings imply
            ok = rtcm_structure(rule, buf, start + 3, length, end)
            if not ok:
                return None if ok is None and not final else self._reject(start)
        if stop > end:
            return self._reject(start) if final else None
        if _CRC24Q.calc(buf[start:stop - 3]) != (
                buf[stop - 3] << 16 | buf[stop - 2] << 8 | buf[stop - 1]):
            c.rtcm_bad_crc += 1
            return self._reject(start)
        c.rtcm_frames += 1
        c.bytes_binary += stop - start
        return stop


# Rules that the header regexes cannot decide alone: checked in Python before the checksum.
_RTCM_CHECKED: list[RtcmRule | None] = [None] * 4096
for _number, _rule in RTCM_RULES.items():
    if not isinstance(_rule, Fixed):
        _RTCM_CHECKED[_number] = _rule
_UBX_CHECKED: dict[int, UbxRule] = {
    cls << 8 | mid: rule for (cls, mid), rule in UBX_RULES.items() if not isinstance(rule, Fixed)}
