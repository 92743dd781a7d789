"""The NTRIP client: caster in, RTCM3 out to the receiver's correction port, state published.

One thread, one loop (``NtripClient.run``), nothing in it blocks for long: the caster's
socket is non-blocking (connect included, with ``caster.connect_timeout_s``), the
receiver's port is read without waiting, each wait is at most :data:`TICK_S`.  Per turn:

* the receiver's port (``[receiver]``): opened (re-opened after ``reopen_backoff_s`` when it
  vanishes), its NMEA read for the last GGA with a position, which is what goes upstream;
* the caster (``[caster]``): connect, request, response head, then every payload byte is
  written to the receiver as it came (byte-exact; NTRIP 2's chunked coding removed) and
  counted by ``drivers.gnss.framer`` (complete CRC-valid RTCM3 frames: the correction
  age); GGA every ``gga.interval_s`` when the caster wants it;
* a failure closes the connection, logs one event (named after the reason, with what to
  check) and waits: ``backoff_s`` doubling to ``backoff_max_s``, reset by the first RTCM3
  frame of a stream; refused credentials wait ``backoff_max_s`` (casters lock accounts
  that retry fast);
* the state file (``drivers.gnss.corrections``) every ``status.publish_interval_s`` and on
  each change.

Whether the caster wants GGA (``gga.send = "auto"``): the NMEA flag of the mount point's
STR record in the caster's sourcetable, fetched once before the first stream request
(unavailable: GGA is sent; a caster that does not want it ignores it).
"""

from __future__ import annotations

import contextlib
import errno
import os
import selectors
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import serial

from daemon import __version__
from daemon.ntrip.config import Credentials, NtripConfig
from drivers.gnss import ntrip
from drivers.gnss.corrections import CorrectionState
from drivers.gnss.framer import NmeaFramer
from drivers.gnss.parser import NmeaParser
from drivers.values import GnssFix

TICK_S = 0.1  # longest wait of one turn of the loop
READ_BYTES = 16384  # caster bytes taken per turn at most
RECEIVER_READ_BYTES = 4096
MAX_TABLE_BYTES = 1 << 20  # a sourcetable longer than this is cut
REPEAT_LOG_S = 60.0  # the same failure again is logged at most this often
AGENT = f"mowerd-ntrip/{__version__}"


class Backoff:
    """``first`` doubling to ``most``; ``reset`` after a success."""

    def __init__(self, first: float, most: float) -> None:
        self.first, self.most, self._next = first, most, first

    def failed(self) -> float:
        delay, self._next = self._next, min(self._next * 2.0, self.most)
        return delay

    def reset(self) -> None:
        self._next = self.first


class ReceiverPort:
    """The receiver's correction port: RTCM3 written, NMEA read for the GGA upstream."""

    def __init__(self, cfg: NtripConfig, log: Any) -> None:
        self.cfg = cfg.receiver
        self.log = log
        self.serial: serial.SerialBase | None = None
        self.retry_at = 0.0
        self.error: str | None = None
        self._logged_error: str | None = None
        self.framer = NmeaFramer()
        self.parser = NmeaParser()
        self.gga: bytes | None = None  # the last GGA with a position, as it goes on the wire
        self.write_timeouts = 0

    @property
    def connected(self) -> bool:
        return self.serial is not None

    def service(self, now: float) -> None:
        """Open when due, then take what the receiver sent (never waits)."""
        if self.serial is None:
            if now < self.retry_at:
                return
            try:
                self.serial = serial.serial_for_url(
                    self.cfg.port, baudrate=self.cfg.baud, timeout=0,
                    write_timeout=self.cfg.write_timeout_s)
            except (serial.SerialException, OSError, ValueError) as exc:
                self._failed(now, f"open failed: {exc}")
                return
            self.error = self._logged_error = None
            self.log.info("ntrip_receiver_port_open", port=self.cfg.port, baud=self.cfg.baud)
        try:
            data = self.serial.read(RECEIVER_READ_BYTES)
        except (serial.SerialException, OSError) as exc:
            self._failed(now, f"read failed: {exc}")
            return
        for sentence in self.framer.feed(data):
            if sentence.kind != "GGA":
                continue
            record = self.parser.parse(sentence, now)
            if isinstance(record, GnssFix) and record.has_position:
                self.gga = ntrip.nmea_line(sentence.text)

    def write(self, now: float, data: bytes) -> None:
        if self.serial is None:
            return  # lost: corrections are only worth something now
        try:
            self.serial.write(data)
        except serial.SerialTimeoutException:
            self.write_timeouts += 1
        except (serial.SerialException, OSError) as exc:
            self._failed(now, f"write failed: {exc}")

    def _failed(self, now: float, error: str) -> None:
        self.close()
        self.error = error
        self.retry_at = now + self.cfg.reopen_backoff_s
        if error != self._logged_error:
            self._logged_error = error
            self.log.warning("ntrip_receiver_port_unavailable", port=self.cfg.port, error=error,
                             retry_in_s=self.cfg.reopen_backoff_s)

    def close(self) -> None:
        if self.serial is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self.serial.close()
            self.serial = None


@dataclass
class _Session:
    """One connection to the caster."""

    sock: socket.socket
    purpose: str  # "stream" or "table"
    deadline: float  # connect + response head must be done by then
    stage: str = "connect"  # connect, head, body
    inbox: bytearray = field(default_factory=bytearray)
    head: ntrip.ResponseHead | None = None
    dechunker: ntrip.Dechunker | None = None
    last_byte_at: float = 0.0
    next_gga_at: float = 0.0
    body: bytearray = field(default_factory=bytearray)  # a sourcetable's


class _StreamError(Exception):
    def __init__(self, reason: str, detail: str, wait_s: float | None = None) -> None:
        super().__init__(detail)
        self.reason, self.detail, self.wait_s = reason, detail, wait_s


class NtripClient:
    def __init__(self, cfg: NtripConfig, credentials: Credentials, *, log: Any,
                 publish: Callable[[CorrectionState], None],
                 clock: Callable[[], float] = time.monotonic,
                 utc: Callable[[], datetime] = lambda: datetime.now(UTC)) -> None:
        self.cfg = cfg
        self.credentials = credentials
        self.log = log
        self._publish = publish
        self.clock = clock
        self.utc = utc
        c = cfg.caster
        self.caster = f"{c.host}:{c.port}/{c.mountpoint}"
        self.receiver = ReceiverPort(cfg, log)
        self.backoff = Backoff(c.backoff_s, c.backoff_max_s)
        self.selector = selectors.DefaultSelector()
        self.session: _Session | None = None
        self.rtcm = NmeaFramer()  # counts the RTCM3 frames of the payload (the bytes go as-is)
        self.gga_wanted: bool | None = {"always": True, "never": False}.get(cfg.gga.send)
        self.state = "connecting"
        self.reason: str | None = None
        self.detail: str | None = None
        self.since = self.clock()
        self.retry_at = 0.0
        self.last_rtcm: float | None = None
        self.rtcm_bytes = self.connects = self.gga_sent = 0
        self.gga_source: str | None = None
        self._gga_missing_logged = False
        self._next_publish = 0.0
        self._last_failure: tuple[str, str] | None = None
        self._last_failure_logged = -float("inf")
        self._failures = 0

    # ------------------------------------------------------------------ the loop

    def run(self, should_stop: Callable[[], bool]) -> None:
        try:
            while not should_stop():
                self.turn()
        finally:
            self._close()
            self._set_state("stopped", None)
            self.publish(self.clock())
            self.receiver.close()
            self.selector.close()

    def turn(self) -> None:
        now = self.clock()
        self.receiver.service(now)
        if self.session is None and now >= self.retry_at:
            self._open("table" if self.gga_wanted is None else "stream", now)
        if self.session is None:
            time.sleep(max(0.0, min(TICK_S, self.retry_at - now, self._next_publish - now)))
        else:
            wait = max(0.0, min(TICK_S, self._next_publish - now))
            events = self.selector.select(wait)
            now = self.clock()
            try:
                for key, _mask in events:
                    if self.session is not None and key.fileobj is self.session.sock:
                        self._on_socket(now)  # (not a socket closed earlier in this turn)
                self._check_time(now)
            except _StreamError as failure:
                self._fail(failure, now)
        if now >= self._next_publish:
            self.publish(now)

    # ------------------------------------------------------------------ the caster

    def _open(self, purpose: str, now: float) -> None:
        c = self.cfg.caster
        self._set_state("connecting", None)
        try:
            infos = socket.getaddrinfo(c.host, c.port, type=socket.SOCK_STREAM)
        except (socket.gaierror, UnicodeError) as exc:
            self._fail(_StreamError("unreachable", f"cannot resolve {c.host}: {exc}"), now)
            return
        family, kind, proto, _, address = infos[0]
        sock = socket.socket(family, kind, proto)
        sock.setblocking(False)
        err = sock.connect_ex(address)
        if err not in (0, errno.EINPROGRESS):
            sock.close()
            self._fail(_StreamError("unreachable", f"connect to {c.host}:{c.port} failed: "
                                f"{os.strerror(err)}"), now)
            return
        self.session = _Session(sock, purpose, now + c.connect_timeout_s, last_byte_at=now)
        self.selector.register(sock, selectors.EVENT_WRITE)
        if purpose == "stream":
            self.log.info("ntrip_connecting", caster=self.caster, version=c.version,
                          gga=self.gga_wanted)

    def _on_socket(self, now: float) -> None:
        s = self.session
        assert s is not None
        if s.stage == "connect":
            err = s.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                raise _StreamError("unreachable", f"connect to {self.cfg.caster.host}:"
                               f"{self.cfg.caster.port} failed: {os.strerror(err)}")
            self.selector.modify(s.sock, selectors.EVENT_READ)
            s.stage = "head"
            request, with_gga = self._request(s.purpose)
            self._send(s, request)
            # no position to send yet: the first one goes as soon as there is one (a VRS
            # caster may hold its answer until then)
            s.next_gga_at = now + self.cfg.gga.interval_s if with_gga else now
            return
        try:
            data = s.sock.recv(READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            raise _StreamError("caster_closed", f"connection lost: {exc.strerror or exc}") from exc
        if not data:
            self._closed_by_caster(s)
            return
        s.last_byte_at = now
        if s.stage == "head":
            s.inbox += data
            try:
                found = ntrip.parse_head(bytes(s.inbox))
            except ntrip.NtripProtocolError as exc:
                raise _StreamError("protocol_error", str(exc)) from exc
            if found is None:
                return
            head, used = found
            data = bytes(s.inbox[used:])
            s.inbox.clear()
            self._on_head(s, head, now)
        self._on_body(s, data, now)

    def _request(self, purpose: str) -> tuple[bytes, bool]:
        """The request for ``purpose``, and whether it carries a GGA."""
        c, cred = self.cfg.caster, self.credentials
        if purpose == "table":
            return ntrip.request(c.host, c.port, "", version=c.version, agent=AGENT,
                                 user=cred.user, password=cred.password), False
        gga = self._gga() if self.gga_wanted else None
        if gga is not None:
            self.gga_sent += 1
        return ntrip.request(c.host, c.port, c.mountpoint, version=c.version, agent=AGENT,
                             user=cred.user, password=cred.password, gga=gga), gga is not None

    def _on_head(self, s: _Session, head: ntrip.ResponseHead, now: float) -> None:
        s.head, s.stage = head, "body"
        s.dechunker = ntrip.Dechunker() if head.chunked else None
        status = f"{head.code} {head.reason}".strip()
        if head.code == 401:
            raise _StreamError("unauthorized", f"the caster refused the credentials of user "
                           f"{self.credentials.user!r} ({status}); check "
                           f"{self.credentials.source} and the account at the caster",
                           wait_s=self.cfg.caster.backoff_max_s)
        if s.purpose == "stream" and head.code == 200 and head.is_stream:
            self.connects += 1
            self._set_state("streaming", None)
            self.log.info("ntrip_streaming", caster=self.caster, status=status,
                          protocol=head.protocol, chunked=head.chunked, gga=self.gga_wanted)
            return
        if head.code == 200 and head.is_sourcetable:
            return  # the table (asked for, or the caster's answer to an unknown mount point)
        raise _StreamError("refused", f"the caster answered {head.protocol} {status}"
                       f"{' (' + head.content_type + ')' if head.content_type else ''} to "
                       f"GET /{self.cfg.caster.mountpoint if s.purpose == 'stream' else ''}")

    def _on_body(self, s: _Session, data: bytes, now: float) -> None:
        if s.dechunker is not None:
            try:
                data = s.dechunker.feed(data)
            except ntrip.NtripProtocolError as exc:
                raise _StreamError("protocol_error", str(exc)) from exc
        assert s.head is not None
        if s.head.is_stream and s.purpose == "stream":
            if data:
                self.receiver.write(now, data)
                self.rtcm_bytes += len(data)
                frames = self.rtcm.counters.rtcm_frames
                self.rtcm.feed(data)
                if self.rtcm.counters.rtcm_frames > frames:
                    self.last_rtcm = now
                    self.backoff.reset()
            if s.dechunker is not None and s.dechunker.done:
                self._closed_by_caster(s)
            return
        s.body += data[:MAX_TABLE_BYTES - len(s.body)]
        if b"ENDSOURCETABLE" in s.body[-len(data) - 16:] or len(s.body) >= MAX_TABLE_BYTES or \
                (s.dechunker is not None and s.dechunker.done):
            self._on_table(s, now)

    def _on_table(self, s: _Session, now: float) -> None:
        table = ntrip.parse_sourcetable(s.body.decode("latin-1"))
        mount = table.find(self.cfg.caster.mountpoint)
        if s.purpose == "stream":  # asked for the mount point, got the table: it has none
            offered = ", ".join(m.name for m in table.mountpoints[:20]) or "none"
            raise _StreamError("mountpoint_unknown", f"the caster has no mount point "
                           f"{self.cfg.caster.mountpoint!r} (it offers: {offered}); check "
                           "caster.mountpoint")
        self.gga_wanted = True if mount is None else mount.nmea
        self.log.info("ntrip_sourcetable", caster=self.caster, mountpoints=len(table.mountpoints),
                      listed=mount is not None, nmea=None if mount is None else mount.nmea,
                      gga=self.gga_wanted)
        self._close()
        self._open("stream", now)

    def _closed_by_caster(self, s: _Session) -> None:
        if s.stage == "head" and s.inbox:  # what came before the close is the whole answer
            try:
                found = ntrip.parse_head(bytes(s.inbox), final=True)
            except ntrip.NtripProtocolError as exc:
                raise _StreamError("protocol_error", str(exc)) from exc
            if found is not None:
                self._on_head(s, found[0], self.clock())
        if s.stage == "body" and s.purpose == "table":
            self._on_table(s, self.clock())
            return
        if s.stage == "body" and s.head is not None and s.head.is_sourcetable:
            self._on_table(s, self.clock())
            return
        raise _StreamError("caster_closed", "the caster closed the connection"
                       + (" before its response" if s.stage != "body" else
                          f" ({self.rtcm_bytes} bytes received since start)"))

    def _check_time(self, now: float) -> None:
        s = self.session
        if s is None:
            return
        c = self.cfg.caster
        if s.stage != "body" and now >= s.deadline:
            what = "connect" if s.stage == "connect" else "response"
            raise _StreamError("unreachable" if s.stage == "connect" else "no_data",
                           f"no {what} from {c.host}:{c.port} within {c.connect_timeout_s:g} s")
        if s.stage == "body" and now - s.last_byte_at >= c.data_timeout_s:
            raise _StreamError("no_data", f"no data from the caster for {c.data_timeout_s:g} s")
        if s.stage != "connect" and s.purpose == "stream" and self.gga_wanted and \
                now >= s.next_gga_at:
            s.next_gga_at = now + self.cfg.gga.interval_s
            gga = self._gga()
            if gga is not None:
                self._send(s, gga)
                self.gga_sent += 1

    def _gga(self) -> bytes | None:
        g = self.cfg.gga
        if self.receiver.gga is not None:
            self.gga_source = "receiver"
            return self.receiver.gga
        if g.fixed_lat_deg == g.fixed_lat_deg:  # not nan
            self.gga_source = "fixed"
            return ntrip.fixed_gga(g.fixed_lat_deg, g.fixed_lon_deg, g.fixed_alt_m, self.utc())
        if not self._gga_missing_logged:
            self._gga_missing_logged = True
            self.log.warning("ntrip_gga_unavailable", caster=self.caster,
                             port=self.cfg.receiver.port,
                             error="the caster wants the position (GGA) but the receiver has "
                                   "sent none with a position on its correction port and "
                                   "gga.fixed_lat_deg / fixed_lon_deg are not set; check that "
                                   "the receiver outputs GGA on that port")
        return None

    def _send(self, s: _Session, data: bytes) -> None:
        try:
            sent = s.sock.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            raise _StreamError("caster_closed", f"send failed: {exc.strerror or exc}") from exc
        if sent < len(data):  # a request or a GGA line does not fill a socket buffer
            raise _StreamError("caster_closed", "the caster does not take what is sent")

    def _fail(self, failure: _StreamError, now: float) -> None:
        s = self.session
        if s is not None and s.purpose == "table" and failure.reason != "unreachable":
            # the caster is there but its table is of no use: send GGA, ask for the stream
            self._close()
            self.gga_wanted = True
            self.log.warning("ntrip_sourcetable_unavailable", caster=self.caster,
                             error=failure.detail, gga=True)
            self._open("stream", now)
            return
        self._close()
        wait = failure.wait_s if failure.wait_s is not None else self.backoff.failed()
        self.retry_at = now + wait
        self._set_state("waiting", failure.reason, failure.detail)
        key = (failure.reason, failure.detail)
        self._failures += 1
        if key != self._last_failure or now - self._last_failure_logged >= REPEAT_LOG_S:
            level = "error" if failure.reason in ("unauthorized", "mountpoint_unknown",
                                                  "refused") else "warning"
            getattr(self.log, level)(f"ntrip_{_EVENT.get(failure.reason, failure.reason)}",
                                     caster=self.caster, error=failure.detail,
                                     retry_in_s=round(wait, 3), failures=self._failures)
            self._last_failure, self._last_failure_logged = key, now
        if failure.reason in ("unauthorized", "mountpoint_unknown", "refused"):
            self._failures = 0  # a caster's answer, not a run of network failures

    def _close(self) -> None:
        s, self.session = self.session, None
        if s is not None:
            with contextlib.suppress(KeyError, ValueError):
                self.selector.unregister(s.sock)
            s.sock.close()

    # ------------------------------------------------------------------ the state

    def _set_state(self, state: str, reason: str | None, detail: str | None = None) -> None:
        if (state, reason) != (self.state, self.reason):
            self.state, self.reason, self.since = state, reason, self.clock()
            self._next_publish = 0.0  # publish the change at once
            if state == "streaming":
                self._failures = 0
        if detail is not None:
            self.detail = detail

    def snapshot(self, now: float) -> CorrectionState:
        c = self.rtcm.counters
        return CorrectionState(
            state=self.state, reason=self.reason, detail=self.detail, caster=self.caster,
            ntrip_version=self.cfg.caster.version, since=self.since, published=now,
            last_rtcm=self.last_rtcm, rtcm_frames=c.rtcm_frames, rtcm_bytes=self.rtcm_bytes,
            rtcm_bad_crc=c.rtcm_bad_crc, connects=self.connects, gga_sent=self.gga_sent,
            gga_source=self.gga_source, receiver_port=self.cfg.receiver.port,
            receiver_connected=self.receiver.connected,
            receiver_write_timeouts=self.receiver.write_timeouts,
            retry_in_s=(round(max(0.0, self.retry_at - now), 3) if self.state == "waiting"
                        else None), pid=os.getpid())

    def publish(self, now: float) -> None:
        self._next_publish = now + self.cfg.status.publish_interval_s
        self._publish(self.snapshot(now))


# failure reason -> event name (ntrip_<name>)
_EVENT = {"unreachable": "caster_unreachable"}
