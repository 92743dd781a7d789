"""Recording in the loop: what the daemon receives and sends, written off the loop thread.

The composition root wraps its edges once at start-up::

    tap = RecordingTap.for_config(cfg, clock.now())      # None unless [recording] enabled
    if tap is not None:
        bus = tap.wrap_bus(bus)                          # every frame polled or sent
        tap.tap_gnss(reader)                             # every serial read, before framing
    ...
    tap.close()                                          # at shutdown: drains the queue

Loop-side calls only append a tuple to a bounded deque (a full queue drops the
item and counts it in ``dropped``); a writer thread feeds python-can's logger
(:class:`~drivers.recording.CanRecorder`) and the GNSS byte log
(:class:`~drivers.recording.GnssRecorder`).  Measured here
(``benchmarks/recording_tap.py``), python-can's loggers cost 4-5 µs per frame
on average, with stalls of 0.1-1 ms (a BLF container compressed, a file
rotated; up to 8 ms and 180 ms seen on the loaded machine), so they do not run
on the loop thread; the tap costs ~0.7 µs per frame there.

**Time base.**  Both recordings carry *recording time* = the loop's monotonic
``now`` + ``time_offset_s``, an offset captured once at start
(``wall_clock() - now``).  It is epoch-like, as BLF needs, and never jumps
(NTP steps do not move it); CAN frames are stamped with the loop time that
polled or sent them, not the kernel's receive stamp, so a replay delivers each
frame at the very tick that saw it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from drivers.recording import CanRecorder, GnssRecorder
from drivers.values import GnssRecord

if TYPE_CHECKING:
    from daemon.config import Config
    from drivers.canbus import BusCounters, ManagedBus
    from drivers.gnss.reader import GnssReader
    from drivers.serialport import ByteDecoder

WRITER_WAKE_S = 0.05  # the writer thread drains the queue this often
DEFAULT_QUEUE_SIZE = 16384  # ~30 s of a G33's traffic (~500 frames/s) if the disk stalls


def session_stamp(wall_s: float) -> str:
    """The recording session name for a wall-clock start, e.g. ``20261212T134000``."""
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime(wall_s))


@dataclass
class TapCounters:
    can_frames: int = 0  # frames queued (received + sent)
    gnss_reads: int = 0  # serial reads queued
    gnss_bytes: int = 0
    dropped: int = 0  # items not recorded: queue full, or the recording had stopped
    written: int = 0  # items handed to the recorders by the writer thread


class RecordingTap:
    """Owns the CAN and GNSS recorders and their writer thread (started at construction)."""

    def __init__(self, directory: str | Path, session: str, *, time_offset_s: float,
                 fmt: str = "blf", max_bytes: int = 50_000_000,
                 queue_size: int = DEFAULT_QUEUE_SIZE, channel: str = "can0") -> None:
        self.directory = Path(directory)
        self.session = session
        self.time_offset_s = time_offset_s
        self.channel = channel
        self.counters = TapCounters()
        self.last_error: str | None = None
        self._queue: deque[tuple[Any, ...]] = deque()
        self._queue_size = queue_size
        self._wake = threading.Event()
        self._stopping = False
        self._recording = False  # both recorders open; cleared for good by any write failure
        self.can_recorder: CanRecorder | None = None
        self.gnss_recorder: GnssRecorder | None = None
        try:
            self.can_recorder = CanRecorder(directory, session, fmt, max_bytes)
            self.gnss_recorder = GnssRecorder(directory, session, max_bytes)
            self._recording = self.gnss_recorder.healthy
        except (OSError, ValueError) as exc:  # an unwritable directory must not stop the daemon
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._close_recorders()
        self._thread = threading.Thread(target=self._run, name="mowerd-recording", daemon=True)
        self._thread.start()

    @classmethod
    def for_config(cls, cfg: Config, now: float, *,
                   wall_clock: Callable[[], float] = time.time) -> RecordingTap | None:
        """The tap ``[recording]`` asks for (None when disabled); ``now``: the loop's clock."""
        rec = cfg.recording
        if not rec.enabled:
            return None
        directory = Path(rec.directory)
        if not directory.is_absolute():
            directory = Path(cfg.files.state_dir) / directory
        return cls.starting(directory, now, fmt=rec.format, max_bytes=rec.max_bytes,
                            channel=cfg.can.channel, wall_clock=wall_clock)

    @classmethod
    def starting(cls, directory: str | Path, now: float, *, fmt: str = "blf",
                 max_bytes: int = 50_000_000, channel: str = "can0",
                 wall_clock: Callable[[], float] = time.time) -> RecordingTap:
        """A new session named after the wall clock; the offset maps ``now`` onto it."""
        wall = wall_clock()
        return cls(directory, session_stamp(wall), time_offset_s=wall - now, fmt=fmt,
                   max_bytes=max_bytes, channel=channel)

    @property
    def healthy(self) -> bool:
        """Both recordings are being written (an I/O error on either stops both)."""
        return self._recording

    @property
    def queued(self) -> int:
        return len(self._queue)

    # ------------------------------------------------------------------ loop side

    def _put(self, item: tuple[Any, ...]) -> bool:
        # deque.append and len are atomic under the GIL: no lock on the loop thread
        if not self._recording or self._stopping or len(self._queue) >= self._queue_size:
            self.counters.dropped += 1
            return False
        self._queue.append(item)
        return True

    def record_frame(self, msg: can.Message, now: float, received: bool) -> None:
        """Queue one frame the loop received (``received``) or sent, at loop time ``now``."""
        if self._put((now, msg, received)):
            self.counters.can_frames += 1

    def record_gnss(self, now: float, data: bytes) -> None:
        """Queue the bytes of one serial read, received at loop time ``now``."""
        if data and self._put((now, data)):
            self.counters.gnss_reads += 1
            self.counters.gnss_bytes += len(data)

    def wrap_bus(self, bus: ManagedBus) -> RecordingCanBus:
        return RecordingCanBus(bus, self)

    def tap_gnss(self, reader: GnssReader) -> None:
        """Record every read of ``reader`` by wrapping its (public) decoder."""
        reader.decoder = RecordingGnssDecoder(reader.decoder, self)

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        while True:
            stopping = self._stopping
            self._drain()
            if self.gnss_recorder is not None:
                self.gnss_recorder.flush()
            if stopping:
                break
            self._wake.wait(WRITER_WAKE_S)

    def _drain(self) -> None:
        queue, offset = self._queue, self.time_offset_s
        while queue:
            item = queue.popleft()
            try:
                if len(item) == 3:
                    now, msg, received = item
                    self._write_frame(msg, now + offset, received)
                else:
                    self._write_gnss(item[0] + offset, item[1])
            except Exception as exc:  # a recorder bug must not kill the thread silently
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._close_recorders()
            self.counters.written += 1
        if self._recording and not self._both_open():
            self._close_recorders()

    def _both_open(self) -> bool:
        return (self.can_recorder is not None and self.can_recorder.healthy
                and self.gnss_recorder is not None and self.gnss_recorder.healthy)

    def _write_frame(self, msg: can.Message, t: float, received: bool) -> None:
        assert self.can_recorder is not None
        self.can_recorder.record(can.Message(
            timestamp=t, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
            is_fd=msg.is_fd, dlc=msg.dlc, data=msg.data, channel=self.channel,
            is_rx=received, check=False))

    def _write_gnss(self, t: float, data: bytes) -> None:
        assert self.gnss_recorder is not None
        self.gnss_recorder.write(t, data)

    def _close_recorders(self) -> None:
        self._recording = False
        for rec in (self.can_recorder, self.gnss_recorder):
            if rec is not None:
                rec.close()
                self.last_error = self.last_error or rec.last_error

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is queued, close the files.  Later calls to ``record_*`` are dropped."""
        self._stopping = True
        self._wake.set()
        self._thread.join(timeout_s)
        if not self._thread.is_alive():
            self._close_recorders()

    def __enter__(self) -> RecordingTap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RecordingCanBus:
    """A :class:`~drivers.canbus.ManagedBus` that also records every frame polled or sent.

    Only frames that went on the wire are recorded (``send`` returned True).
    Everything else (``bus_fault``, counters, ``clear_fault``, ``shutdown``) is the
    wrapped bus's.
    """

    def __init__(self, bus: ManagedBus, tap: RecordingTap) -> None:
        self.wrapped = bus
        self._tap = tap

    @property
    def bus_fault(self) -> bool:
        return self.wrapped.bus_fault

    @property
    def counters(self) -> BusCounters:
        return self.wrapped.counters

    @property
    def healthy(self) -> bool:
        return self.wrapped.healthy

    @property
    def last_error(self) -> str | None:
        return self.wrapped.last_error

    def open(self, now: float) -> bool:
        return self.wrapped.open(now)

    def poll(self, now: float, max_frames: int = 256) -> list[can.Message]:
        frames = self.wrapped.poll(now, max_frames)
        for msg in frames:
            self._tap.record_frame(msg, now, True)
        return frames

    def send(self, msg: can.Message, now: float) -> bool:
        ok = self.wrapped.send(msg, now)
        if ok:
            self._tap.record_frame(msg, now, False)
        return ok

    def clear_fault(self) -> None:
        self.wrapped.clear_fault()

    def shutdown(self) -> None:
        self.wrapped.shutdown()


class RecordingGnssDecoder:
    """The reader's :class:`~drivers.serialport.ByteDecoder`, recording each read first."""

    def __init__(self, decoder: ByteDecoder[GnssRecord], tap: RecordingTap) -> None:
        self.wrapped = decoder
        self._tap = tap

    def decode(self, data: bytes, t_rx: float) -> list[GnssRecord]:
        self._tap.record_gnss(t_rx, data)
        return self.wrapped.decode(data, t_rx)

    def flush(self, t_rx: float) -> list[GnssRecord]:
        return self.wrapped.flush(t_rx)

    @property
    def counters(self) -> dict[str, int]:
        return self.wrapped.counters
