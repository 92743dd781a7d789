"""Non-blocking serial reader: a pyserial port in front of a byte decoder.

``poll(now)`` is called once per control tick: it reads what the port has, decodes
it and returns the decoder's records.  When the device vanishes (``SerialException``/
``OSError``) the port is closed, the loss counted and re-opened with exponential
back-off; all timing comes from ``now``.  ``serial_for_url`` opens it, so ``loop://``,
ptys and ``/dev/tty*`` work.

The work of one poll is bounded whatever the device sends, at any rate:

* at most ``read_cap`` bytes are read and decoded (one ``read``; the decoders' cost is
  linear in them);
* what is left in the OS buffer waits for the next poll, unless more than
  ``max_backlog`` bytes are waiting: then that backlog is discarded
  (``reset_input_buffer``, counted in ``bytes_dropped``), because the reader is
  falling behind and those bytes are old by the time they would be read; the
  decoder is flushed, so nothing is joined across the gap.

On a tty a poll never asks the kernel for more than the line discipline already holds
(``in_waiting``, ``TIOCINQ``), and asks nothing when it holds nothing.  Linux's n_tty
``poll()`` and ``read()``, finding no input, first wait for the tty's flip-buffer work
(``tty_buffer_flush_work``), which runs in a kworker at normal priority: with nice-0
processes busy on both cores, that wait held the real-time loop for 20-250 ms per GNSS
epoch in the fault-and-flood benchmark.  Bytes still in the flip buffer are read at the
next poll.  A far end that closed (a pty's master, a receiver that hung up) fails the
``TIOCINQ`` ioctl itself (``EIO``), so it is seen as at a read.  Other URLs (``loop://``,
``socket://``) are read up to ``read_cap`` at every poll.

``last_error`` names why the port is not open (open failure or read error); the
service logs each change of ``(connected, last_error)`` once -- nothing here logs.
Used by the GNSS receiver (:class:`drivers.gnss.reader.GnssReader`) and the serial IMU
(:mod:`drivers.imu_serial`).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import serial

R = TypeVar("R")


class PortSettings(Protocol):
    """The port's part of a config section (``[gnss]``, ``[imu]``)."""

    @property
    def port(self) -> str: ...
    @property
    def baud(self) -> int: ...
    @property
    def reopen_backoff_s(self) -> float: ...
    @property
    def reopen_backoff_max_s(self) -> float: ...
    @property
    def max_read_bytes(self) -> int: ...


class ByteDecoder(Protocol[R]):
    """Where the reader's bytes go (a :class:`~drivers.gnss.decoder.GnssDecoder`, the
    recording tap's wrapper of one, a :class:`~drivers.witmotion.WitDecoder`)."""

    def decode(self, data: bytes, t_rx: float) -> list[R]: ...

    def flush(self, t_rx: float) -> list[R]: ...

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


class SerialReader(Generic[R]):
    def __init__(
        self,
        port: str,
        baud: int,
        decoder: ByteDecoder[R],
        *,
        backoff_s: float = 0.5,
        backoff_max_s: float = 5.0,
        read_cap: int = 2048,
        max_backlog: int = 2048,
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
        self.decoder: ByteDecoder[R] = decoder
        self.reader_counters = ReaderCounters()
        self.last_error: str | None = None  # why the port is not open; None while it is
        self._serial: serial.Serial | None = None
        self._tty = False  # the open port is a tty: in_waiting counts its bytes
        self._next_open_at = float("-inf")  # open on the first poll
        self._delay = backoff_s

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

    def poll(self, now: float) -> list[R]:
        if self._serial is None and not self._open(now):
            return []
        port = self._serial
        assert port is not None  # open, or just opened by _open()
        try:
            want = min(port.in_waiting, self.read_cap) if self._tty else self.read_cap
            data = port.read(want) if want else b""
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
        fd = getattr(self._serial, "fd", None)
        self._tty = isinstance(fd, int) and os.isatty(fd)
        return True

    def _schedule(self, now: float) -> None:
        self._next_open_at = now + self._delay
        self._delay = min(self._delay * 2.0, self.backoff_max_s)
