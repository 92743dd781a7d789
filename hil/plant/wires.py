"""The plant's ends of the wires outside the CAN bus: the GNSS serial line and the remote."""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import time
import tty
from pathlib import Path

from hil.plant.plant import Plant

N_TTY_HOLDS = 4095  # bytes the line discipline's read buffer takes (N_TTY_BUF_SIZE - 1)
SETTLE_TIMEOUT_S = 2.0


class NmeaPty:
    """A pty whose slave path is symlinked at ``link``; NMEA bytes go into the master.

    The kernel moves written bytes to the line discipline, where a reader sees them, from
    a kworker, a moment later.  The GNSS reader reads only what is there (it never waits
    for that kworker: drivers/serialport.py), so the offline SIL, which steps the loop on
    simulated time right after the plant writes, passes ``settle=True``: each write then
    waits (wall clock, bounded) until the bytes are in the line discipline, and a run is
    the same whatever the machine's load.  The real-time plant does not wait: there the
    reader runs beside it, as beside a receiver.
    """

    def __init__(self, link: Path, *, settle: bool = False):
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation: bytes as the receiver sends
        os.set_blocking(self.master, False)
        self.link = link
        link.parent.mkdir(parents=True, exist_ok=True)
        tmp = link.with_name(f".{link.name}.{os.getpid()}")
        tmp.unlink(missing_ok=True)
        os.symlink(os.ttyname(self._slave), tmp)
        os.replace(tmp, link)
        self.dropped_bytes = 0
        self.settle = settle
        self.unsettled_writes = 0  # settle waits that timed out (a loaded machine's kworker)

    def write(self, data: bytes) -> None:
        """Like a UART with nobody listening: bytes that do not fit are lost."""
        before = self._held() if self.settle else 0
        try:
            written = os.write(self.master, data)
        except (BlockingIOError, OSError):
            written = 0
        self.dropped_bytes += len(data) - written
        if self.settle and written:
            self._wait_held(min(before + written, N_TTY_HOLDS))

    def _held(self) -> int:
        """Bytes in the line discipline, as a reader's ``in_waiting`` sees them."""
        raw = fcntl.ioctl(self._slave, termios.TIOCINQ, b"\0\0\0\0")
        return int(struct.unpack("I", raw)[0])

    def _wait_held(self, count: int) -> None:
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        while self._held() < count:
            if time.monotonic() > deadline:
                self.unsettled_writes += 1
                return
            time.sleep(0.0001)

    def close(self) -> None:
        if self.link.is_symlink():
            self.link.unlink()
        os.close(self.master)
        os.close(self._slave)


class Remote:
    """The operator remote: cyclic REMOTE_CMD, e-stop held while active, one-shot pause/resume."""

    def __init__(self) -> None:
        self.estop_windows: list[tuple[float, float]] = []
        self.pulses: set[str] = set()

    def estop(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.estop_windows)

    def frame(self, plant: Plant, t: float) -> tuple[float, int, bytes]:
        pause, resume = "pause" in self.pulses, "resume" in self.pulses
        self.pulses.clear()
        return plant.remote_frame(self.estop(t), pause, resume, t)
