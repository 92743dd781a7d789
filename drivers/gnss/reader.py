"""Non-blocking serial reader for the RTK receiver.

``poll(now)`` is called once per control tick: it reads what the port has, decodes
it and returns the records.  When the device vanishes (``SerialException``/
``OSError``) the port is closed, the loss counted and re-opened with exponential
back-off; all timing comes from ``now``.

The work of one poll is bounded whatever the receiver sends, at any rate:

* at most ``read_cap`` bytes are read and framed (one ``read``; the framer's cost
  is linear in them, see ``drivers.gnss.framer``);
* what is left in the OS buffer waits for the next poll, unless more than
  ``max_backlog`` bytes are waiting: then that backlog is discarded
  (``reset_input_buffer``, counted in ``bytes_dropped``), because the reader is
  falling behind and those bytes are old by the time they would be read; the
  framer is flushed, so nothing is joined across the gap;
* at most ``max_records`` sentences are parsed into records (the newest; the
  older ones are counted in ``sentences_dropped``).

``last_error`` names why the port is not open (open failure or read error); the
service logs each change of ``(connected, last_error)`` once -- nothing here logs.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Protocol

import serial

from drivers.gnss.decoder import GnssDecoder
from drivers.values import GnssRecord


class PortSettings(Protocol):
    """What :meth:`GnssReader.from_config` reads (the daemon's ``[gnss]`` section has it)."""

    @property
    def port(self) -> str: ...
    @property
    def baud(self) -> int: ...
    @property
    def max_line_bytes(self) -> int: ...
    @property
    def reopen_backoff_s(self) -> float: ...
    @property
    def reopen_backoff_max_s(self) -> float: ...
    @property
    def max_read_bytes(self) -> int: ...
    @property
    def max_backlog_bytes(self) -> int: ...
    @property
    def max_records_per_poll(self) -> int: ...


class ByteDecoder(Protocol):
    """Where the reader's bytes go: a :class:`GnssDecoder` (or the recording tap's wrapper)."""

    def decode(self, data: bytes, t_rx: float) -> list[GnssRecord]: ...

    def flush(self, t_rx: float) -> list[GnssRecord]: ...

    @property
    def counters(self) -> dict[str, int]: ...


@dataclass
class ReaderCounters:
    opens: int = 0
    open_failures: int = 0
    disconnects: int = 0  # read errors that closed an open port
    bytes_read: int = 0
    capped_reads: int = 0  # polls that hit read_cap (a backlog is building)
    backlog_flushes: int = 0  # polls that found more than max_backlog bytes still waiting
    bytes_dropped: int = 0  # bytes discarded from the OS buffer by those flushes


class GnssReader:
    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        max_line_bytes: int = 120,
        backoff_s: float = 0.5,
        backoff_max_s: float = 5.0,
        read_cap: int = 2048,
        max_backlog: int = 2048,
        max_records: int = 32,
    ):
        if not 0 < backoff_s <= backoff_max_s:
            raise ValueError(f"need 0 < backoff_s {backoff_s} <= backoff_max_s {backoff_max_s}")
        if read_cap < 1 or max_backlog < 0:
            raise ValueError(f"need read_cap {read_cap} >= 1 and max_backlog {max_backlog} >= 0")
        self.port = port
        self.baud = baud
        self.backoff_s = backoff_s
        self.backoff_max_s = backoff_max_s
        self.read_cap = read_cap
        self.max_backlog = max_backlog
        decoder = GnssDecoder(max_line_bytes=max_line_bytes, max_records=max_records)
        decoder.framer.prepare()  # not in the loop period that reads the first binary byte
        self.decoder: ByteDecoder = decoder
        self.reader_counters = ReaderCounters()
        self.last_error: str | None = None  # why the port is not open; None while it is
        self._serial: serial.Serial | None = None
        self._next_open_at = float("-inf")  # open on the first poll
        self._delay = backoff_s

    @classmethod
    def from_config(cls, cfg: PortSettings) -> GnssReader:
        return cls(cfg.port, cfg.baud, max_line_bytes=cfg.max_line_bytes,
                   backoff_s=cfg.reopen_backoff_s, backoff_max_s=cfg.reopen_backoff_max_s,
                   read_cap=cfg.max_read_bytes, max_backlog=cfg.max_backlog_bytes,
                   max_records=cfg.max_records_per_poll)

    @property
    def connected(self) -> bool:
        return self._serial is not None

    @property
    def next_open_at(self) -> float:
        """When the next open is attempted (``-inf``: at the next poll)."""
        return self._next_open_at

    @property
    def counters(self) -> dict[str, int]:
        return vars(self.reader_counters) | self.decoder.counters

    def poll(self, now: float) -> list[GnssRecord]:
        if self._serial is None and not self._open(now):
            return []
        port = self._serial
        assert port is not None  # open, or just opened by _open()
        try:
            data = port.read(self.read_cap)
            waiting = port.in_waiting if len(data) >= self.read_cap else 0
        except (serial.SerialException, OSError) as exc:
            self.reader_counters.disconnects += 1
            self.last_error = f"read failed: {exc}"
            self.close()
            self._schedule(now)
            # What the device sent before it vanished still counts; a partial tail is skipped.
            return self.decoder.flush(now)
        if not data:
            return []
        c = self.reader_counters
        c.bytes_read += len(data)
        self._delay = self.backoff_s  # the link works: the next loss starts afresh
        if len(data) < self.read_cap:
            return self.decoder.decode(data, now)
        c.capped_reads += 1
        if waiting <= self.max_backlog:
            return self.decoder.decode(data, now)
        with contextlib.suppress(serial.SerialException, OSError):  # shows at the next read
            port.reset_input_buffer()
        c.backlog_flushes += 1
        c.bytes_dropped += waiting
        records = self.decoder.decode(data, now)
        return records + self.decoder.flush(now)

    def close(self) -> None:
        if self._serial is not None:
            # closing a vanished device may fail: nothing is left to release then
            with contextlib.suppress(serial.SerialException, OSError):
                self._serial.close()
            self._serial = None

    def _open(self, now: float) -> bool:
        if now < self._next_open_at:
            return False
        try:
            self._serial = serial.serial_for_url(self.port, baudrate=self.baud, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            self.reader_counters.open_failures += 1
            self.last_error = f"open failed: {exc}"
            self._schedule(now)
            return False
        self.reader_counters.opens += 1
        self.last_error = None
        return True

    def _schedule(self, now: float) -> None:
        self._next_open_at = now + self._delay
        self._delay = min(self._delay * 2.0, self.backoff_max_s)
