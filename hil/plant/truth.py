"""Ground-truth log of the plant: an in-memory row log with CSV/NPZ dump."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TRUTH_COLUMNS = ("t", "e", "n", "heading", "v_left", "v_right", "vx", "vy", "omega",
                 "cmd_left", "cmd_right", "mode", "fix_quality", "fuel_mm", "vib_z")


@dataclass(frozen=True, slots=True)
class TruthState:
    t: float
    e: float  # m east of the ENU origin (rotation centre)
    n: float  # m north
    heading: float  # rad, 0 = east, counter-clockwise positive
    v_left: float  # track belt speeds, m/s
    v_right: float
    vx: float  # body velocity over ground, m/s (forward, left) and rad/s
    vy: float
    omega: float
    cmd_left: float  # speeds the motor controller is commanded to follow
    cmd_right: float
    mode: int  # motor controller DriveMode
    fix_quality: int  # GGA quality of the latest GNSS epoch
    fuel_mm: float  # true mean fuel level
    vib_z: float  # latest vertical vibration acceleration, m/s^2

    def row(self) -> tuple[float, ...]:
        return (self.t, self.e, self.n, self.heading, self.v_left, self.v_right, self.vx,
                self.vy, self.omega, self.cmd_left, self.cmd_right, self.mode,
                self.fix_quality, self.fuel_mm, self.vib_z)


class TruthLog:
    """Rows of ``TRUTH_COLUMNS``; ``keep=False`` holds rows only until ``drain``ed."""

    def __init__(self, keep: bool = True):
        self.keep = keep
        self.rows: list[tuple[float, ...]] = []
        self._undrained: list[tuple[float, ...]] = []

    def append(self, state: TruthState) -> None:
        row = state.row()
        if self.keep:
            self.rows.append(row)
        self._undrained.append(row)
        if len(self._undrained) > 100_000:  # nobody drains: keep the newest only
            del self._undrained[:50_000]

    def drain(self) -> list[tuple[float, ...]]:
        """Rows appended since the previous drain (for streaming to a file)."""
        rows, self._undrained = self._undrained, []
        return rows

    def arrays(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(TRUTH_COLUMNS))
        return {name: data[:, i] for i, name in enumerate(TRUTH_COLUMNS)}

    def save(self, path: Path) -> None:
        """Dump to ``.npz`` (one array per column) or ``.csv`` (header row), by suffix."""
        if path.suffix == ".npz":
            # numpy's stubs match a **dict against allow_pickle: bool (numpy >= 2.2 only, so
            # not passed); the keys are TRUTH_COLUMNS
            np.savez_compressed(path, **self.arrays())  # type: ignore[arg-type]
            return
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(TRUTH_COLUMNS)
            writer.writerows(self.rows)
