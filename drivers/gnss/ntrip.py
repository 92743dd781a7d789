"""NTRIP 1.0 / 2.0, the client's side: requests, the caster's response head, HTTP chunked
transfer decoding, the sourcetable, the GGA sentence sent upstream.

Pure: bytes and text in, values out; nothing here opens a socket or reads a clock (the
client process, ``daemon.ntrip.client``, does).  Every parser takes whatever a caster or
a stranger on the network sends and either returns a value or raises
:class:`NtripProtocolError` with a one-line reason; nothing else escapes.

Written by hand because no library does it right for a client that must deliver the
stream byte-exact: pygnssutils' ``GNSSNTRIPClient`` (1.3.1) drops the first packet after
the response head (its read loop receives it and then starts a new reader on the socket),
re-frames the stream through its parser, gives up after five retries and reports state
only as free-text log lines (docs/ntrip.md, "Why not GNSSNTRIPClient").

References: NTRIP 1.0 (RTCM 10410.0) and 2.0 (RTCM 10410.1): ``GET /mountpoint``, basic
authentication, the ``Ntrip-Version: Ntrip/2.0`` and ``Ntrip-GGA`` request headers, the
``ICY 200 OK`` / ``SOURCETABLE 200 OK`` status lines of version 1, the STR / CAS / NET
sourcetable records; RFC 9112 section 7.1 for chunked transfer coding.
"""

from __future__ import annotations

import base64
import functools
import math
import operator
import re
from dataclasses import dataclass
from datetime import datetime

import pynmea2

MAX_HEAD_BYTES = 8192  # a response head longer than this is refused
MAX_CHUNK_LINE_BYTES = 256  # a chunk-size line (size, extensions) longer than this is refused
NTRIP_VERSIONS = ("1.0", "2.0")


class NtripProtocolError(ValueError):
    """What the caster sent is not NTRIP: the message says what was wrong, in one line."""


def _shown(data: bytes | str, limit: int = 60) -> str:
    text = data.decode("latin-1") if isinstance(data, bytes) else data
    return repr(text[:limit] + ("..." if len(text) > limit else ""))


# --------------------------------------------------------------------------- requests


def _authorization(user: str, password: str) -> str:
    token = base64.b64encode(f"{user}:{password}".encode()).decode("ascii")
    return f"Authorization: Basic {token}\r\n"


def _check_field(name: str, value: str) -> None:
    if not value or any(c in value for c in "\r\n") or not value.isprintable():
        raise ValueError(f"{name} must be printable text on one line, got {value!r}")


def request(host: str, port: int, mountpoint: str, *, version: str, agent: str,
            user: str | None = None, password: str | None = None,
            gga: bytes | None = None) -> bytes:
    """The request for ``mountpoint`` ("" asks for the sourcetable), with the GGA where the
    version puts it: NTRIP 2.0 in the ``Ntrip-GGA`` header, 1.0 as the first line after the
    head.  ``user`` None: no authorization (a sourcetable of a public caster)."""
    if version not in NTRIP_VERSIONS:
        raise ValueError(f"NTRIP version {version!r} is not one of {NTRIP_VERSIONS}")
    for name, value in (("host", host), ("agent", agent)):
        _check_field(name, value)
    if mountpoint:
        _check_field("mountpoint", mountpoint)
        if "/" in mountpoint or " " in mountpoint:
            raise ValueError(f"mountpoint must not hold '/' or spaces, got {mountpoint!r}")
    head = f"GET /{mountpoint} HTTP/{'1.1' if version == '2.0' else '1.0'}\r\n"
    head += f"Host: {host}:{port}\r\n" if version == "2.0" else ""
    head += "Ntrip-Version: Ntrip/2.0\r\n" if version == "2.0" else ""
    head += f"User-Agent: NTRIP {agent}\r\n"
    if user is not None:
        head += _authorization(user, password or "")
    body = b""
    if gga is not None:
        if version == "2.0":
            head += f"Ntrip-GGA: {gga.decode('ascii').strip()}\r\n"
        else:
            body = gga
    head += "Connection: close\r\n\r\n"
    return head.encode("latin-1") + body


# --------------------------------------------------------------------------- response head


@dataclass(frozen=True)
class ResponseHead:
    protocol: str  # "ICY" (NTRIP 1 stream), "SOURCETABLE" (NTRIP 1 table), "HTTP/1.x"
    code: int
    reason: str
    headers: dict[str, str]  # names lower-case; a repeated name keeps the last value

    @property
    def chunked(self) -> bool:
        return "chunked" in self.headers.get("transfer-encoding", "").lower()

    @property
    def content_type(self) -> str:
        return self.headers.get("content-type", "").split(";")[0].strip().lower()

    @property
    def is_sourcetable(self) -> bool:
        return self.protocol == "SOURCETABLE" or self.content_type == "gnss/sourcetable"

    @property
    def is_stream(self) -> bool:
        """A 200 that carries the mount point's data (not a sourcetable, not an HTML page)."""
        if self.code != 200 or self.is_sourcetable:
            return False
        return self.protocol == "ICY" or self.content_type in ("gnss/data", "")


_STATUS = re.compile(r"(ICY|SOURCETABLE|HTTP/1\.[01]) ([0-9]{3})(?: (.*))?")
_LINE_END = re.compile(rb"\r?\n")


def _status_line(line: bytes) -> tuple[str, int, str]:
    match = _STATUS.fullmatch(line.decode("latin-1"))
    if match is None:
        raise NtripProtocolError(f"not an NTRIP response: first line {_shown(line)}")
    return match.group(1), int(match.group(2)), (match.group(3) or "").strip()


def parse_head(buffer: bytes, *, final: bool = False) -> tuple[ResponseHead, int] | None:
    """The response head at the start of ``buffer`` and its length in bytes, or None while
    it is incomplete.  ``final``: the caster closed the connection, so whatever is there is
    all of it (RTKLIB answers a refused login with the status line alone and closes).

    An NTRIP 1 ``ICY 200 OK`` may be followed directly by the stream
    (RTKLIB's caster sends exactly that line): header lines are read after it only while
    the next byte starts one, so the head ends at the first byte that cannot (RTCM3's 0xD3)
    and is decided once that byte is there."""
    first = _LINE_END.search(buffer)
    if first is None and final and buffer:
        raise NtripProtocolError(f"connection closed within the status line {_shown(buffer)}")
    if first is None:
        if len(buffer) > MAX_HEAD_BYTES:
            raise NtripProtocolError(f"no line end in the first {MAX_HEAD_BYTES} bytes")
        return None
    protocol, code, reason = _status_line(buffer[:first.start()])
    headers: dict[str, str] = {}
    pos = first.end()
    while True:
        if pos > MAX_HEAD_BYTES:
            raise NtripProtocolError(f"response head longer than {MAX_HEAD_BYTES} bytes")
        if final and pos >= len(buffer):
            return ResponseHead(protocol, code, reason, headers), pos
        if protocol == "ICY":
            if pos >= len(buffer):
                return None  # the stream or header lines: decided by the next byte
            if buffer[pos] not in b"\r\n" and not buffer[pos:pos + 1].isalpha():
                return ResponseHead(protocol, code, reason, headers), pos
        end = _LINE_END.search(buffer, pos)
        if end is None and final:
            raise NtripProtocolError(f"connection closed within a header line "
                                     f"{_shown(buffer[pos:])}")
        if end is None:
            if len(buffer) > MAX_HEAD_BYTES:
                raise NtripProtocolError(f"response head longer than {MAX_HEAD_BYTES} bytes")
            return None
        line = buffer[pos:end.start()]
        pos = end.end()
        if not line:
            return ResponseHead(protocol, code, reason, headers), pos
        name, colon, value = line.decode("latin-1").partition(":")
        if not colon or not name.strip() or " " in name.strip():
            raise NtripProtocolError(f"malformed header line {_shown(line)}")
        headers[name.strip().lower()] = value.strip()


# --------------------------------------------------------------------------- chunked coding


class Dechunker:
    """Incremental HTTP/1.1 chunked transfer decoding (RFC 9112 7.1): ``feed`` returns the
    payload bytes the data completes; ``done`` after the last (zero-size) chunk and its
    trailer.  Raises :class:`NtripProtocolError` at the first byte that breaks the coding."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._left = 0  # payload bytes still due in the current chunk
        self._stage = "size"  # size, data, crlf, trailer, done

    @property
    def done(self) -> bool:
        return self._stage == "done"

    def feed(self, data: bytes) -> bytes:
        if self._stage == "done":
            if data:
                raise NtripProtocolError("data after the last chunk")
            return b""
        self._buf += data
        out = bytearray()
        while True:
            if self._stage == "data":
                take = min(self._left, len(self._buf))
                out += self._buf[:take]
                del self._buf[:take]
                self._left -= take
                if self._left:
                    return bytes(out)
                self._stage = "crlf"
            if self._stage == "crlf" and len(self._buf) >= 2 and self._buf[:2] != b"\r\n":
                raise NtripProtocolError(f"chunk not followed by CRLF: "
                                         f"{_shown(bytes(self._buf))}")
            line = self._line()
            if line is None:
                return bytes(out)
            if self._stage == "crlf":  # (an empty line: anything else was refused above)
                self._stage = "size"
            elif self._stage == "size":
                self._left = self._size(line)
                self._stage = "data" if self._left else "trailer"
            elif not line:  # trailer: fields until an empty line
                self._stage = "done"
                if self._buf:
                    raise NtripProtocolError("data after the last chunk")
                return bytes(out)

    def _line(self) -> bytes | None:
        end = self._buf.find(b"\r\n")
        if end < 0:
            if len(self._buf) > MAX_CHUNK_LINE_BYTES:
                raise NtripProtocolError(f"chunk line longer than {MAX_CHUNK_LINE_BYTES} "
                                         f"bytes: {_shown(bytes(self._buf))}")
            return None
        if end > MAX_CHUNK_LINE_BYTES:
            raise NtripProtocolError(f"chunk line longer than {MAX_CHUNK_LINE_BYTES} bytes")
        line = bytes(self._buf[:end])
        del self._buf[:end + 2]
        return line

    @staticmethod
    def _size(line: bytes) -> int:
        digits = line.split(b";", 1)[0].strip()
        if not digits or len(digits) > 8 or not all(c in b"0123456789abcdefABCDEF"
                                                    for c in digits):
            raise NtripProtocolError(f"bad chunk size line {_shown(line)}")
        return int(digits, 16)


# --------------------------------------------------------------------------- sourcetable


@dataclass(frozen=True)
class Mountpoint:
    """One STR record (NTRIP 2.0, table 9): the fields a client decides on."""

    name: str
    identifier: str
    format: str
    format_details: str
    nav_system: str
    country: str
    lat_deg: float | None
    lon_deg: float | None
    nmea: bool  # the caster wants the client's position (GGA) upstream
    network_solution: bool  # a network (VRS) solution rather than a single base
    authentication: str  # N none, B basic, D digest


@dataclass(frozen=True)
class Sourcetable:
    mountpoints: tuple[Mountpoint, ...]
    casters: int  # CAS records
    networks: int  # NET records
    bad_lines: int  # STR records that could not be read, and lines of no known kind
    complete: bool  # ENDSOURCETABLE seen

    def find(self, name: str) -> Mountpoint | None:
        return next((m for m in self.mountpoints if m.name == name), None)


def _coordinate(text: str, limit: float) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) and abs(value) <= limit else None


def _mountpoint(fields: list[str]) -> Mountpoint | None:
    # STR;mountpoint;identifier;format;format-details;carrier;nav-system;network;country;
    # latitude;longitude;nmea;solution;generator;compr-encryp;authentication;fee;bitrate;misc
    if len(fields) < 12 or not fields[1].strip() or fields[11].strip() not in ("0", "1"):
        return None
    f = [x.strip() for x in fields] + [""] * (19 - len(fields))
    return Mountpoint(name=f[1], identifier=f[2], format=f[3], format_details=f[4],
                      nav_system=f[6], country=f[8], lat_deg=_coordinate(f[9], 90.0),
                      lon_deg=_coordinate(f[10], 360.0), nmea=f[11] == "1",
                      network_solution=f[12] == "1", authentication=f[15])


def parse_sourcetable(text: str) -> Sourcetable:
    """The records of a sourcetable body; never raises (a line it cannot read is counted)."""
    mountpoints: list[Mountpoint] = []
    casters = networks = bad = 0
    complete = False
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line == "ENDSOURCETABLE":
            complete = True
            break
        kind = line.split(";", 1)[0]
        if kind == "STR":
            found = _mountpoint(line.split(";"))
            if found is None:
                bad += 1
            else:
                mountpoints.append(found)
        elif kind == "CAS":
            casters += 1
        elif kind == "NET":
            networks += 1
        else:
            bad += 1
    return Sourcetable(tuple(mountpoints), casters, networks, bad, complete)


# --------------------------------------------------------------------------- GGA upstream


def nmea_line(text: str) -> bytes:
    """A sentence as ``drivers.gnss.framer`` hands it (``$`` + body, no checksum) on the
    wire again: ``$body*hh`` CR LF."""
    body = text.removeprefix("$")
    checksum = functools.reduce(operator.xor, body.encode("ascii"), 0)
    return f"${body}*{checksum:02X}\r\n".encode("ascii")


def fixed_gga(lat_deg: float, lon_deg: float, alt_m: float, utc: datetime) -> bytes:
    """A GGA of a configured position (a single fix, 12 satellites), rendered by pynmea2:
    what a VRS caster gets until the receiver reports a position of its own."""
    lat, lon = abs(lat_deg), abs(lon_deg)
    fields = (utc.strftime("%H%M%S.00"),
              f"{int(lat):02d}{(lat - int(lat)) * 60:010.7f}", "N" if lat_deg >= 0 else "S",
              f"{int(lon):03d}{(lon - int(lon)) * 60:010.7f}", "E" if lon_deg >= 0 else "W",
              "1", "12", "1.0", f"{alt_m:.3f}", "M", "0.000", "M", "", "")
    return (str(pynmea2.GGA("GP", "GGA", fields)) + "\r\n").encode("ascii")
