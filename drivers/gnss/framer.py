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

Framing is done with ``re`` over bytes; per-byte work is C-level only (a
running XOR of each fed buffer in numpy, ``reduce``/``sum``/``accumulate``).
"""

from __future__ import annotations

import functools
import itertools
import operator
import re
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from crccheck.crc import Crc24LteA  # CRC-24/LTE-A is CRC-24Q (poly 0x864CFB, init 0)

# The next token: either a whole well-formed sentence with its line end (the
# fast path: address, body without '$'/'*', checksum, LF or CR LF; groups 1 body,
# 2 address, 3 checksum, 4 line end), or a byte that may start something -- a
# sentence, a UBX or RTCM3 frame, a comment (a '#' right after a line feed; at
# buffer start see _line_start) -- for the general path.
_TOKEN = re.compile(
    rb"\$(([A-Z0-9]{5}|P[A-Z0-9]{3,})(?=[,*])[\x20-\x23\x25-\x29\x2b-\x7e]*)"
    rb"\*([0-9A-Fa-f]{2})(\r?\n)"
    rb"|[$\xb5\xd3]|(?<=\n)#")
# Sentence candidate: '$' and the printable run after it (a '$' starts a new one).
_CANDIDATE = re.compile(rb"\$[\x20-\x23\x25-\x7e]*")
_CHECKSUMMED = re.compile(rb"\$([^*]*)\*([0-9A-Fa-f]{2})")
_ADDRESS = re.compile(rb"[A-Z0-9]{2,}")
_COMMENT_END = re.compile(rb"\n")

UBX_SYNC2 = 0x62
# UBX classes a receiver emits (NAV RXM INF ACK CFG UPD MON AID TIM ESF MGA LOG SEC HNR NAV2).
UBX_CLASSES = frozenset((0x01, 0x02, 0x04, 0x05, 0x06, 0x09, 0x0A, 0x0B, 0x0D, 0x10, 0x13,
                         0x21, 0x27, 0x28, 0x29))
UBX_MAX_PAYLOAD = 4096  # larger than any periodic UBX output (RXM-RAWX with 64 SVs: 2064)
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
    return functools.reduce(operator.xor, body, 0)


def ubx_checksum(covered: bytes) -> tuple[int, int]:
    """UBX 8-bit Fletcher over class, id, length and payload.

    Hand-written: no installed library implements it; sums run in C.
    """
    return sum(covered) & 0xFF, sum(itertools.accumulate(covered)) & 0xFF


class NmeaFramer:
    """``feed(bytes) -> list[Sentence]``; ``flush()`` at end of input."""

    def __init__(self, max_line_bytes: int = 120, max_ubx_payload: int = UBX_MAX_PAYLOAD):
        if max_line_bytes < 11:
            raise ValueError(f"max_line_bytes {max_line_bytes} < 11")
        self.max_line_bytes = max_line_bytes  # '$' through the checksum digits
        self.max_ubx_payload = max_ubx_payload
        self.counters = FramerCounters()
        self._buf = b""
        self._line_start = True  # the byte before _buf[0] was a line feed (or none)
        self._in_comment = False  # inside a '#' line whose end has not arrived yet
        self._addresses: dict[bytes, tuple[str, str, str]] = {}  # address -> kind, talker, key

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
        max_line = self.max_line_bytes
        search = _TOKEN.search
        # Running XOR of the buffer, computed once per feed in numpy:
        # checksum of buf[i+1:j] == xor_upto[j-1] ^ xor_upto[i].
        xor_upto = np.bitwise_xor.accumulate(np.frombuffer(buf, np.uint8)).tobytes()
        while pos < end and not self._in_comment:
            m = search(buf, pos)
            if m is None:
                self._skip(end - pos)
                pos = end
                break
            start = m.start()
            self._skip(start - pos)
            body = m.group(1)
            if body is not None:
                star = m.start(3) - 1
                if (star + 3 - start <= max_line
                        and xor_upto[star - 1] ^ xor_upto[start] == int(m.group(3), 16)):
                    pos = m.end()
                    self._accept(m.group(2), body, pos - start, out)
                    continue
            lead = buf[start]
            if lead == 0x24:  # '$'
                nxt = self._sentence(buf, start, final, out)
            elif lead == 0x23:  # '#'
                nxt = self._comment(buf, start + 1, final, started=True)
            elif lead == 0xB5:
                nxt = self._ubx(buf, start, final)
            else:
                nxt = self._rtcm(buf, start, final)
            if nxt is None:  # needs more data
                pos = start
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

    def _ubx(self, buf: bytes, start: int, final: bool) -> int | None:
        end = len(buf)
        c = self.counters
        if start + 6 > end:
            # Not enough for a header: wait unless what is there already cannot be one.
            head = buf[start:end]
            if final or (len(head) > 1 and head[1] != UBX_SYNC2) or (
                    len(head) > 2 and head[2] not in UBX_CLASSES):
                self._skip(1)
                return start + 1
            return None
        length = buf[start + 4] | buf[start + 5] << 8
        if (buf[start + 1] != UBX_SYNC2 or buf[start + 2] not in UBX_CLASSES
                or length > self.max_ubx_payload):
            self._skip(1)
            return start + 1
        stop = start + 8 + length
        if stop > end:
            if final:
                self._skip(1)
                return start + 1
            return None
        ck_a, ck_b = ubx_checksum(buf[start + 2:stop - 2])
        if buf[stop - 2] != ck_a or buf[stop - 1] != ck_b:
            c.ubx_bad_checksum += 1
            self._skip(1)
            return start + 1
        c.ubx_frames += 1
        c.bytes_binary += stop - start
        return stop

    def _rtcm(self, buf: bytes, start: int, final: bool) -> int | None:
        end = len(buf)
        c = self.counters
        if start + 3 > end:
            if final or (start + 1 < end and buf[start + 1] & 0xFC):
                self._skip(1)
                return start + 1
            return None
        if buf[start + 1] & 0xFC:  # 6 reserved bits must be zero
            self._skip(1)
            return start + 1
        length = (buf[start + 1] & 0x03) << 8 | buf[start + 2]
        stop = start + 3 + length + 3
        if stop > end:
            if final:
                self._skip(1)
                return start + 1
            return None
        if Crc24LteA.calc(buf[start:stop - 3]) != int.from_bytes(buf[stop - 3:stop], "big"):
            c.rtcm_bad_crc += 1
            self._skip(1)
            return start + 1
        c.rtcm_frames += 1
        c.bytes_binary += stop - start
        return stop
