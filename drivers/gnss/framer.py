"""Incremental NMEA 0183 framer for a receiver byte stream.

The stream may mix NMEA with binary u-blox UBX and RTCM3 frames, noise, ``#``
comment lines (capture files) and sentences split across reads.  ``feed``
returns the complete sentences with a valid ``*hh`` checksum, in stream order;
everything else is counted.  Byte accounting (see ``FramerCounters``)::

    bytes_total == bytes_sentence + bytes_binary + bytes_skipped

``bytes_sentence``: ``$`` through the checksum digits plus the line terminator
(CR LF, LF or CR) that directly follows.  ``bytes_binary``: whole UBX / RTCM3
frames whose checksum / CRC matched.  ``bytes_skipped``: everything else
(noise, comment lines, blank lines, rejected sentences with their terminator,
binary frames with a bad checksum, an unfinished tail at ``flush``).

Cost is linear in the bytes fed, with a small constant, whatever they are:

* noise is skipped by one C-level regex (``_JUNK``), which also swallows runs
  of ``$`` that cannot start a sentence (no ``*`` before the next ``$`` or
  control byte), so a ``$`` flood is not one Python step per byte;
* binary frame candidates are found for the whole buffer at once with numpy
  (``_binary_candidates``): only a header whose sync bytes, reserved bits,
  message number / class and length are plausible is ever looked at, so RTCM-
  or UBX-like junk (``\xd3\x03`` repeated, ``\xb5\x62`` floods) costs no
  Python work per byte;
* a plausible candidate costs one checksum: CRC-24Q in C (anycrc), the UBX
  Fletcher sum in O(1) from prefix sums of the buffer; its frame is at most
  1029 (RTCM3) or ``8 + max_ubx_payload`` (UBX) bytes;
* the NMEA checksum of a sentence comes from a running XOR of the buffer,
  computed (in numpy) once per feed and only if a sentence needs it.
"""

from __future__ import annotations

import functools
import operator
import re
from dataclasses import dataclass, field
from typing import NamedTuple

import anycrc
import numpy as np

# CRC-24Q of RTCM 10403 is the catalogue's CRC-24/LTE-A (poly 0x864CFB, init 0, no
# reflection, no final XOR); anycrc computes it in C (crcany), ~5 GB/s here.
_CRC24Q = anycrc.Model("CRC24-LTE-A")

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
_COMMENT_END = re.compile(rb"\n")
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


UBX_SYNC1, UBX_SYNC2 = 0xB5, 0x62
# UBX classes a receiver emits (NAV RXM INF ACK CFG UPD MON AID TIM ESF MGA LOG SEC HNR NAV2).
UBX_CLASSES = frozenset((0x01, 0x02, 0x04, 0x05, 0x06, 0x09, 0x0A, 0x0B, 0x0D, 0x10, 0x13,
                         0x21, 0x27, 0x28, 0x29))
_UBX_CLASS_LUT = np.zeros(256, bool)
_UBX_CLASS_LUT[list(UBX_CLASSES)] = True
UBX_MAX_PAYLOAD = 4096  # larger than any periodic UBX output (RXM-RAWX with 64 SVs: 2064)
RTCM_SYNC = 0xD3
# RTCM 10403.x message numbers: 1001-1399 (observations, station data, ephemerides, MSM,
# SSR, biases, transformations) and 4001-4095 (proprietary).  A frame of length 0 is the
# empty keep-alive frame some casters send; length 1 cannot hold a message number.
RTCM_MESSAGES = ((1001, 1399), (4001, 4095))
MAX_TYPE_KEYS = 64  # distinct sentence-type counters kept; more fold into "other"
MAX_ADDRESS_CACHE = 256  # decoded address fields remembered


def rtcm_header_ok(b1: int, b2: int, b3: int, b4: int) -> bool:
    """RTCM3 header after 0xD3 (and the first two payload bytes) is plausible."""
    if b1 & 0xFC:  # 6 reserved bits must be zero
        return False
    length = (b1 & 0x03) << 8 | b2
    if length == 0:
        return True
    msg = b3 << 4 | b4 >> 4
    return length >= 2 and any(lo <= msg <= hi for lo, hi in RTCM_MESSAGES)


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
    return functools.reduce(operator.xor, body, 0)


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
        # per-scan views of the buffer, computed on first use (see _scan)
        self._arr: np.ndarray = np.empty(0, np.uint8)
        self._xor: bytes | None = None
        self._sums: tuple[np.ndarray, np.ndarray] | None = None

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

    def _binary_candidates(self, buf: bytes) -> list[int]:
        """Start offsets of every plausible UBX / RTCM3 header in ``buf``, ascending.

        Vectorised over the whole buffer; the rules are those of ``_ubx`` / ``_rtcm``
        (which check again, and decide the headers too close to the end to judge here).
        """
        has_rtcm = buf.find(b"\xd3") >= 0
        has_ubx = buf.find(b"\xb5") >= 0
        if not (has_rtcm or has_ubx):
            return []
        a = self._arr
        n = len(a)
        found: list[np.ndarray] = []
        tail = max(n - 5, 0)  # from here on a header may be cut off: _rtcm/_ubx decide
        if has_rtcm and n > 5:
            b1, b2, b3 = a[1:n - 4], a[2:n - 3], a[3:n - 2]
            # cheap superset first (reserved bits, message number's high byte or length 0)
            m = (a[:n - 5] == RTCM_SYNC) & (b1 < 4) & (
                ((b3 >= 1001 >> 4) & (b3 <= 1399 >> 4)) | (b3 >= 4001 >> 4)
                | ((b1 == 0) & (b2 == 0)))
            idx = np.flatnonzero(m)
            if len(idx):
                length = (a[idx + 1].astype(np.int32) & 3) << 8 | a[idx + 2]
                msg = a[idx + 3].astype(np.int32) << 4 | a[idx + 4] >> 4
                ok = np.zeros(len(idx), bool)
                for lo, hi in RTCM_MESSAGES:
                    ok |= (msg >= lo) & (msg <= hi)
                found.append(idx[(length == 0) | ((length >= 2) & ok)])
        if has_ubx and n > 5:
            m = ((a[:n - 5] == UBX_SYNC1) & (a[1:n - 4] == UBX_SYNC2) & (a[2:n - 3] <= 0x29)
                 & (a[5:n] <= self.max_ubx_payload >> 8))
            idx = np.flatnonzero(m)
            if len(idx):
                length = a[idx + 4].astype(np.int32) | a[idx + 5].astype(np.int32) << 8
                found.append(idx[_UBX_CLASS_LUT[a[idx + 2]] & (length <= self.max_ubx_payload)])
        out = sorted(int(i) for f in found for i in f) if found else []
        out += [i for i in range(tail, n) if a[i] in (RTCM_SYNC, UBX_SYNC1)]
        return out

    def _xor_upto(self) -> bytes:
        """Running XOR of the buffer: checksum of buf[i+1:j] == x[j-1] ^ x[i]."""
        if self._xor is None:
            self._xor = np.bitwise_xor.accumulate(self._arr).tobytes()
        return self._xor

    def _scan(self, final: bool) -> list[Sentence]:
        buf = self._buf
        end = len(buf)
        out: list[Sentence] = []
        pos = 0
        if self._in_comment:
            pos = self._comment(buf, 0, final)
        elif end and buf[0] == 0x23 and self._line_start:  # '#' at a line start
            pos = self._comment(buf, 1, final, started=True)
        self._arr = np.frombuffer(buf, np.uint8)
        self._xor = self._sums = None
        binary = self._binary_candidates(buf) if pos < end else []
        bi, nb = 0, (binary[0] if binary else end)
        c = self.counters
        max_line = self.max_line_bytes
        junk, sentence = self._junk.match, _SENTENCE.match
        while pos < end and not self._in_comment:
            while nb < pos:  # candidates inside something already consumed
                bi += 1
                nb = binary[bi] if bi < len(binary) else end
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
                    star = m.start(3) - 1
                    xor = self._xor_upto()
                    if (star + 3 - pos <= max_line
                            and xor[star - 1] ^ xor[pos] == int(m.group(3), 16)):
                        self._accept(m.group(2), m.group(1), m.end() - pos, out)
                        pos = m.end()
                        continue
                if pos + 1 < end and buf[pos + 1] == 0x24:  # a run of '$': all empty but the last
                    run = _DOLLARS.match(buf, pos).end() - 1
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
            m = junk(buf, pos, nb)
            if m is not None:
                stop = m.end()
                c.no_checksum += buf.count(b"$", pos, stop)
                self._skip(stop - pos)
                pos = stop
                continue
            # a '$' the junk pattern does not decide (at the buffer end, '*', CR/LF, long)
            nxt = self._sentence(buf, pos, final, out)
            if nxt is None:
                break
            pos = nxt
        self._consume(pos)
        return out
    def _comment(self, buf: bytes, pos: int, final: bool, started: bool = False) -> int:
        """Skip a comment line (``pos`` just after '#', or resuming at 0)."""
        c = self.counters
        if started:
            c.comment_lines += 1
            c.bytes_comment += 1
            self._skip(1)
        m = _COMMENT_END.search(buf, pos)
        stop = len(buf) if m is None else m.end()
        c.bytes_comment += stop - pos
        self._skip(stop - pos)
        self._in_comment = m is None and not final
        return stop

    def _sentence(self, buf: bytes, start: int, final: bool, out: list[Sentence]) -> int | None:
        c = self.counters
        stop = _CANDIDATE.match(buf, start).end()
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
        if start + 6 > end:
            # Not enough for a header: wait unless what is there already cannot be one.
            head = buf[start:end]
            if final or (len(head) > 1 and head[1] != UBX_SYNC2) or (
                    len(head) > 2 and head[2] not in UBX_CLASSES):
                return self._reject(start)
            return None
        length = buf[start + 4] | buf[start + 5] << 8
        if (buf[start + 1] != UBX_SYNC2 or buf[start + 2] not in UBX_CLASSES
                or length > self.max_ubx_payload):
            return self._reject(start)
        stop = start + 8 + length
        if stop > end:
            return self._reject(start) if final else None
        ck_a, ck_b = self._fletcher(start + 2, stop - 2)
        if buf[stop - 2] != ck_a or buf[stop - 1] != ck_b:
            c.ubx_bad_checksum += 1
            return self._reject(start)
        c.ubx_frames += 1
        c.bytes_binary += stop - start
        return stop

    def _fletcher(self, lo: int, hi: int) -> tuple[int, int]:
        """UBX 8-bit Fletcher checksum of buf[lo:hi] in O(1), from prefix sums of the buffer.

        Hand-written: no library implements UBX's checksum.  With S1 = cumsum(buf) and
        S2 = cumsum(S1) (both wrap mod 2**32, a multiple of 256):
        ck_a = S1[hi-1] - S1[lo-1], ck_b = S2[hi-1] - S2[lo-1] - (hi-lo) * S1[lo-1].
        """
        if self._sums is None:
            s1 = np.cumsum(self._arr, dtype=np.uint32)
            self._sums = (s1, np.cumsum(s1, dtype=np.uint32))
        s1, s2 = self._sums
        a0, b0 = (int(s1[lo - 1]), int(s2[lo - 1])) if lo else (0, 0)
        ck_a = (int(s1[hi - 1]) - a0) & 0xFF
        ck_b = (int(s2[hi - 1]) - b0 - (hi - lo) * a0) & 0xFF
        return ck_a, ck_b

    def _rtcm(self, buf: bytes, start: int, final: bool) -> int | None:
        end = len(buf)
        c = self.counters
        head = buf[start + 1:start + 5]
        if len(head) < 4:  # wait for the header unless what is there cannot be one
            if final or (head and head[0] & 0xFC):
                return self._reject(start)
            if len(head) < 2 or (head[0] & 0x03) << 8 | head[1]:
                return None  # (length 0, the empty frame, needs no message number)
        elif not rtcm_header_ok(*head):
            return self._reject(start)
        length = (buf[start + 1] & 0x03) << 8 | buf[start + 2]
        stop = start + 3 + length + 3
        if stop > end:
            return self._reject(start) if final else None
        if _CRC24Q.calc(memoryview(buf)[start:stop - 3]) != int.from_bytes(
                buf[stop - 3:stop], "big"):
            c.rtcm_bad_crc += 1
            return self._reject(start)
        c.rtcm_frames += 1
        c.bytes_binary += stop - start
        return stop
