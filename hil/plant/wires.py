"""The plant's ends of the wires outside the CAN bus: the GNSS serial line and the remote."""

from __future__ import annotations

import os
import tty
from pathlib import Path

from hil.plant.plant import Plant


class NmeaPty:
    """A pty whose slave path is symlinked at ``link``; NMEA bytes go into the master."""

    def __init__(self, link: Path):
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

    def write(self, data: bytes) -> None:
        """Like a UART with nobody listening: bytes that do not fit are lost."""
        try:
            written = os.write(self.master, data)
        except (BlockingIOError, OSError):
            written = 0
        self.dropped_bytes += len(data) - written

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
