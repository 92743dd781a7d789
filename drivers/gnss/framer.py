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
nothing heavier than the C-level ``re`` and the framer's own C extension is imported
(start-up counts for ``mowerctl gnss parse``: no dataclasses, whose module brings inspect
and ast, ~40 M instructions; and no ``from __future__ import annotations`` here or in
``headers``, whose NamedTuples would then compile their string annotations one by one, the
first ``compile()`` building the AST types, ~9 M; tests/test_gnss_cli.py checks both):

* the C extension ``_binscan`` (``run``) scans everything that is not the NMEA side's to
  decide: it skips noise, finds every binary candidate (sync bytes and the header rules of
  ``drivers.gnss.headers``, from ``binscan_tables``: reserved bits, a message number /
  class and id with a rule, a length that rule allows) and decides it: the header's
  structure (masks, count fields, strings, text, as ``rtcm_structure`` /
  ``ubx_structure``) and only then one checksum, CRC-24Q or the UBX Fletcher sum, directly
  while the direct checksums of one scan stay within the buffer's length, then in O(1)
  from prefix states of the buffer (candidates closer together than their claimed
  lengths).  A ``$`` that cannot start a sentence (no ``*`` before the next ``$`` or
  control byte, within ``max_line_bytes``) is noise to it too.  It hands back at a ``$``
  that may start a sentence, a ``#`` at a line start, or a candidate the buffer cuts off
  (``_rtcm`` / ``_ubx`` then wait for more data or, at the end of input, skip it): noise,
  floods of sync bytes or of near-valid headers, valid frames back to back and hostile
  headers cost no Python step each;
* a well-formed sentence is one C-level regex match (``_SENTENCE``), anything else that
  starts with a ``$`` goes through ``_sentence``;
* the NMEA checksum is the XOR of the bytes (``_binscan.xor8``).
"""

import itertools
import re
from types import SimpleNamespace
from typing import NamedTuple

from drivers.gnss import _binscan
from drivers.gnss.headers import (
    RTCM_HEADER_BYTES,
    RTCM_RULES,
    UBX_CLASSES,
    UBX_HEADER_BYTES,
    UBX_MAX_PAYLOAD,
    UBX_RULES,
    UBX_SYNC1,
    UBX_SYNC2,
    Fixed,
    RtcmRule,
    UbxRule,
    binscan_tables,
    rtcm_structure,
    ubx_structure,
)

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


_SCANS = itertools.count()  # every scan of every framer: its own number
MAX_TYPE_KEYS = 64  # distinct sentence-type counters kept; more fold into "other"
MAX_ADDRESS_CACHE = 256  # decoded address fields remembered


class Sentence(NamedTuple):
    """One checksum-valid NMEA sentence."""

    kind: str  # "GGA", "RMC", ... for talker sentences; "P" + maker ("PUBX") for proprietary
    talker: str  # "GP", "GN", ...; "" for proprietary
    text: str  # "$" + body, without "*hh" and line terminator


class FramerCounters(SimpleNamespace):
    """What the framer did, in bytes and in sentences (``==`` and repr: SimpleNamespace's;
    not a dataclass, whose import and creation would double the start-up of
    ``mowerctl gnss parse``)."""

    def __init__(self) -> None:
        super().__init__()
        self.bytes_total = 0
        self.bytes_sentence = 0
        self.bytes_binary = 0
        self.bytes_skipped = 0
        self.bytes_comment = 0  # part of bytes_skipped
        self.sentences = 0  # checksum-valid sentences returned
        self.by_type: dict[str, int] = {}  # sentences per kind
        self.proprietary = 0  # part of sentences
        self.bad_checksum = 0
        self.no_checksum = 0  # '$' line without '*hh': rejected
        self.malformed = 0  # checksum ok but no valid address field, or bad '*' part
        self.overlong = 0  # candidate longer than max_line_bytes
        self.ubx_frames = 0
        self.ubx_bad_checksum = 0
        self.rtcm_frames = 0
        self.rtcm_bad_crc = 0
        self.comment_lines = 0

    def as_dict(self) -> dict[str, int]:
        out = {k: v for k, v in vars(self).items() if k != "by_type"}
        out.update({f"type_{k}": v for k, v in sorted(self.by_type.items())})
        return out


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes between '$' and '*' (NMEA 0183 checksum)."""
    return _binscan.xor8(body)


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
        scan = next(_SCANS)  # the C scanner's per-buffer state belongs to this number
        c = self.counters
        max_line, max_payload = self.max_line_bytes, self.max_ubx_payload
        sentence, xor8, binscan = _SENTENCE.match, _binscan.xor8, _binscan.run
        while pos < end and not self._in_comment:
            lead = buf[pos]
            if lead == 0x24:  # '$'
                m = sentence(buf, pos)
                if m is not None:
                    body = m.group(1)
                    if m.start(3) + 2 - pos <= max_line and xor8(body) == int(m.group(3), 16):
                        self._accept(m.group(2), body, m.end() - pos, out)
                        pos = m.end()
                        continue
            elif lead == 0x23 and (buf[pos - 1] == 0x0A if pos else self._line_start):
                pos = self._comment(buf, pos + 1, final, started=True)
                continue
            # C: the noise, every binary candidate and each '$' that starts nothing (no '*'
            # before the next '$' or control byte), up to what only Python decides
            stop, ubx_ok, ubx_bad, rtcm_ok, rtcm_bad, binary, skipped, unsummed = binscan(
                buf, pos, max_payload, max_line, scan, pos == 0 and self._line_start)
            if stop > pos:
                c.no_checksum += unsummed
                c.ubx_frames += ubx_ok
                c.ubx_bad_checksum += ubx_bad
                c.rtcm_frames += rtcm_ok
                c.rtcm_bad_crc += rtcm_bad
                c.bytes_binary += binary
                self._skip(skipped)
                pos = stop
                continue
            # what C leaves at pos: a '$' that may start a sentence, or a binary candidate
            # that the end of the buffer cuts off
            if lead == 0x24:
                nxt = self._sentence(buf, pos, final, out)
            elif lead == UBX_SYNC1:
                nxt = self._ubx(buf, pos, final)
            else:
                nxt = self._rtcm(buf, pos, final)
            if nxt is None:  # needs more data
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
        """A UBX candidate ``_binscan.run`` left undecided: the buffer ends before its header,
        the bytes its structure check needs or its frame.  Wait for more data (None) unless
        this is the end of input or what is there already cannot be a frame."""
        end = len(buf)
        if start + UBX_HEADER_BYTES > end:
            # (A whole header here is one _binscan.run found plausible.)
            head = buf[start:end]
            if final or (len(head) > 1 and head[1] != UBX_SYNC2) or (
                    len(head) > 2 and head[2] not in UBX_CLASSES):
                return self._reject(start)
            return None
        length = buf[start + 4] | buf[start + 5] << 8
        rule = _UBX_CHECKED.get(buf[start + 2] << 8 | buf[start + 3])
        if rule is not None:  # the length a count field implies, text
            ok = ubx_structure(rule, buf, start + UBX_HEADER_BYTES, length, end)
            if not ok:
                return None if ok is None and not final else self._reject(start)
        assert start + 8 + length > end, "a whole frame is _binscan's to decide"
        return self._reject(start) if final else None

    def _rtcm(self, buf: bytes, start: int, final: bool) -> int | None:
        """An RTCM3 candidate ``_binscan.run`` left undecided (see ``_ubx``)."""
        end = len(buf)
        head = buf[start + 1:start + RTCM_HEADER_BYTES]
        # Wait for a header the end of the buffer cuts off unless it cannot be one.  (A
        # whole header here is one _binscan.run found plausible.)
        if len(head) < RTCM_HEADER_BYTES - 1:
            if final or (head and head[0] & 0xFC):
                return self._reject(start)
            if len(head) < 2 or (head[0] & 0x03) << 8 | head[1]:
                return None  # (length 0, the empty frame, needs no message number)
        length = (buf[start + 1] & 0x03) << 8 | buf[start + 2]
        rule = _RTCM_CHECKED[buf[start + 3] << 4 | buf[start + 4] >> 4] if length else None
        if rule is not None:  # the length its count fields, masks or strings imply
            ok = rtcm_structure(rule, buf, start + 3, length, end)
            if not ok:
                return None if ok is None and not final else self._reject(start)
        assert start + 6 + length > end, "a whole frame is _binscan's to decide"
        return self._reject(start) if final else None


# Rules that the header alone cannot decide: what _ubx / _rtcm check before waiting.
_RTCM_CHECKED: list[RtcmRule | None] = [None] * 4096
for _number, _rule in RTCM_RULES.items():
    if not isinstance(_rule, Fixed):
        _RTCM_CHECKED[_number] = _rule
_UBX_CHECKED: dict[int, UbxRule] = {
    cls << 8 | mid: rule for (cls, mid), rule in UBX_RULES.items() if not isinstance(rule, Fixed)}
_binscan.configure(*binscan_tables())
