"""Non-blocking serial reader for the RTK receiver.

``poll(now)`` is called once per control tick: it reads what the port has (at
most ``read_cap`` bytes), decodes it and returns the records.  When the device
vanishes (``SerialException``/``OSError``) the port is closed, the loss counted
and re-opened with exponential back-off; all timing comes from ``now``.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import serial

from drivers.gnss.decoder import GnssDecoder
from drivers.records import GnssRecord

if TYPE_CHECKING:
    from daemon.config import GnssConfig


@dataclass
class ReaderCounters:
    opens: int = 0
    open_failures: int = 0
    disconnects: int = 0  # read errors that closed an open port
    bytes_read: int = 0
    capped_reads: int = 0  # polls that hit read_cap (a backlog is building)


class GnssReader:
    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        max_line_bytes: int = 120,
        backoff_s: float = 0.5,
        backoff_max_s: float = 5.0,
        read_cap: int = 4096,
    ):
        if not 0 < backoff_s <= backoff_max_s:
            raise ValueError(f"need 0 < backoff_s {backoff_s} <= backoff_max_s {backoff_max_s}")
        self.port = port
        self.baud = baud
        self.backoff_s = backoff_s
        self.backoff_max_s = backoff_max_s
        self.read_cap = read_cap
        self.decoder = GnssDecoder(max_line_bytes=max_line_bytes)
        self.reader_counters = ReaderCounters()
        self._serial: serial.SerialBase | None = None
        self._next_open_at = float("-inf")  # open on the first poll
        self._delay = backoff_s

    @classmethod
    def from_config(cls, cfg: GnssConfig) -> GnssReader:
        return cls(cfg.port, cfg.baud, max_line_bytes=cfg.max_line_bytes,
                   backoff_s=cfg.reopen_backoff_s, backoff_max_s=cfg.reopen_backoff_max_s)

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
        try:
            data = self._serial.read(self.read_cap)
        except (serial.SerialException, OSError):
            self.reader_counters.disconnects += 1
            self.close()
            self._schedule(now)
            # What the device sent before it vanished still counts; a partial tail is skipped.
            return self.decoder.flush(now)
        if not data:
            return []
        c = self.reader_counters
        c.bytes_read += len(data)
        if len(data) >= self.read_cap:
            c.capped_reads += 1
        self._delay = self.backoff_s  # the link works: the next loss starts afresh
        return self.decoder.decode(data, now)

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
        except (serial.SerialException, OSError, ValueError):
            self.reader_counters.open_failures += 1
            self._schedule(now)
            return False
        self.reader_counters.opens += 1
        return True

    def _schedule(self, now: float) -> None:
        self._next_open_at = now + self._delay
        self._delay = min(self._delay * 2.0, self.backoff_max_s)
