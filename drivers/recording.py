"""Recording of every CAN frame and of the raw GNSS bytes, for replay and analysis.

CAN frames go through python-can's ``SizedRotatingLogger`` as BLF or candump
``.log`` (``(timestamp) channel ID#DATA``), rotating by size, so recordings
open in ``cantools decode dbc/mowerd.dbc < can-*.log`` / ``cantools plot`` and
in Vector tools.  The GNSS byte stream has no standard container, so it is
written in a small documented framing (python-can has none for serial data):

    file   := MAGIC record*
    MAGIC  := b"MOWERD-GNSS-1\\n"
    record := t (float64 LE, seconds, the caller's clock) | n (uint32 LE) | n bytes

Recorders never raise into the caller: an I/O error stops the recording,
clears ``healthy`` and keeps the message in ``last_error``.
File names: ``can-<session>.<ext>`` (rotated: python-can's
``can-<session>_<time>_#NNN.<ext>``), ``gnss-<session>-NNNN.bin``; ``session``
is the caller's wall-clock start stamp, e.g. ``20261212T134000``.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import can

MAGIC = b"MOWERD-GNSS-1\n"
_HEADER = struct.Struct("<dI")
CAN_FORMATS = ("blf", "log")
_ROTATED = re.compile(r"_#(\d+)\.[a-z]+$")


class RecordingError(ValueError):
    """A recording file that cannot be read (message names the file and offset)."""


class CanRecorder:
    """Size-rotating CAN frame log (python-can BLF or candump .log writer)."""

    def __init__(self, directory: str | Path, session: str, fmt: str = "blf",
                 max_bytes: int = 50_000_000):
        if fmt not in CAN_FORMATS:
            raise ValueError(f"CAN recording format {fmt!r} is not one of {CAN_FORMATS}")
        Path(directory).mkdir(parents=True, exist_ok=True)
        self.path = Path(directory) / f"can-{session}.{fmt}"
        self._logger: can.SizedRotatingLogger | None = can.SizedRotatingLogger(
            str(self.path), max_bytes=max_bytes)
        self.frames = 0
        self.last_error: str | None = None

    @property
    def healthy(self) -> bool:
        return self._logger is not None

    def record(self, msg: can.Message) -> None:
        """Log a received or sent frame as is.

        ``msg.timestamp`` must be epoch seconds (SocketCAN stamps received frames so;
        stamp sent ones likewise): BLF stores a calendar start time and python-can's
        reader turns pre-1980 times into offsets from 0.
        """
        if self._logger is None:
            return
        try:
            self._logger.on_message_received(msg)
            self.frames += 1
        except (OSError, ValueError) as exc:
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.close()

    def close(self) -> None:
        logger, self._logger = self._logger, None
        if logger is not None:
            try:
                logger.stop()
            except (OSError, ValueError) as exc:
                self.last_error = self.last_error or f"{type(exc).__name__}: {exc}"


class GnssRecorder:
    """Size-rotating raw GNSS byte log in the framing described in the module docstring."""

    def __init__(self, directory: str | Path, session: str, max_bytes: int = 50_000_000):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.session = session
        self.max_bytes = max_bytes
        self.index = 0
        self.last_error: str | None = None
        self._file: BinaryIO | None = None
        self._size = 0
        self._open_next()

    @property
    def healthy(self) -> bool:
        return self._file is not None

    @property
    def path(self) -> Path:
        return self.directory / f"gnss-{self.session}-{self.index:04d}.bin"

    def _open_next(self) -> bool:
        """Open the file at :attr:`path`; False (and ``healthy`` cleared) when it cannot be."""
        try:
            f = open(self.path, "wb")  # noqa: SIM115 (kept open across calls)
            f.write(MAGIC)
        except OSError as exc:
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._file = None
            return False
        self._file, self._size = f, len(MAGIC)
        return True

    def write(self, t: float, data: bytes) -> None:
        """Append the bytes read at time ``t`` (one serial read)."""
        if self._file is None or not data:
            return
        try:
            if self._size + _HEADER.size + len(data) > self.max_bytes and self._size > len(MAGIC):
                self._file.close()
                self.index += 1
                if not self._open_next():
                    return
            self._file.write(_HEADER.pack(t, len(data)))
            self._file.write(data)
        except OSError as exc:
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.close()
            return
        self._size += _HEADER.size + len(data)

    def flush(self) -> None:
        if self._file is not None:
            try:
                self._file.flush()
            except OSError as exc:
                self.last_error = f"{type(exc).__name__}: {exc}"
                self.close()

    def close(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError as exc:
                self.last_error = self.last_error or f"{type(exc).__name__}: {exc}"


def _can_order(p: Path) -> tuple[str, int]:
    """Session first; within one, rotated parts by counter and the active file last."""
    m = _ROTATED.search(p.name)
    session = p.name.split("_", 1)[0] if m else p.name.rsplit(".", 1)[0]
    return session, int(m.group(1)) if m else 1 << 30


def can_files(path: str | Path) -> list[Path]:
    """A recording file, or every CAN recording of a directory in time order."""
    p = Path(path)
    if p.is_dir():
        files = [f for f in p.iterdir() if f.name.startswith("can-") and
                 f.suffix.lstrip(".") in CAN_FORMATS]
        return sorted(files, key=_can_order)
    if not p.is_file():
        raise RecordingError(f"{p}: no such recording")
    return [p]


def iter_can(path: str | Path) -> Iterator[can.Message]:
    """Every frame of a CAN recording (file or directory), in recording order."""
    for f in can_files(path):
        yield from can.LogReader(str(f))


def gnss_files(path: str | Path) -> list[Path]:
    p = Path(path)
    if p.is_dir():
        return sorted(p.glob("gnss-*-[0-9][0-9][0-9][0-9].bin"))
    if not p.is_file():
        raise RecordingError(f"{p}: no such recording")
    return [p]


def iter_gnss_bytes(path: str | Path) -> Iterator[tuple[float, bytes]]:
    """(t, bytes) of a GNSS recording (file or directory); a torn last record is skipped."""
    for f in gnss_files(path):
        with open(f, "rb") as src:
            if src.read(len(MAGIC)) != MAGIC:
                raise RecordingError(f"{f}: not a mowerd GNSS recording (bad magic)")
            while True:
                head = src.read(_HEADER.size)
                if len(head) < _HEADER.size:
                    break  # end of file, or a record torn by a crash
                t, n = _HEADER.unpack(head)
                data = src.read(n)
                if len(data) < n:
                    break
                yield t, data
