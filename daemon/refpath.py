"""The reference path the daemon follows: densely sampled, in local ENU metres.

This is the in-memory form of a path file (``daemon.pathfile`` reads
and writes the JSON document).  Arrays are read-only numpy float64 arrays of
equal length N >= 2; ``s`` is strictly increasing from 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


@dataclass(frozen=True, eq=False)
class ReferencePath:
    x: np.ndarray  # east, m
    y: np.ndarray  # north, m
    heading: np.ndarray  # rad, ENU convention: 0 = east, counter-clockwise positive
    curvature: np.ndarray  # 1/m, positive = turning left
    s: np.ndarray  # cumulative distance, m
    speed: np.ndarray  # target speed, m/s
    kind: tuple[str, ...]  # per point segment kind, e.g. "line", "curve", "turn"
    origin: GeoOrigin | None = None
    planner: dict[str, Any] = field(default_factory=dict)  # name, parameters, map checksum
    # loaded from a file: its content id (daemon.pathfile.content_id); else a name in memory
    path_id: str = ""

    def __post_init__(self) -> None:
        n = len(self.x)
        for name in ("y", "heading", "curvature", "s", "speed"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: length {len(getattr(self, name))} != {n}")
        if len(self.kind) != n:
            raise ValueError(f"kind: length {len(self.kind)} != {n}")
        if n < 2:
            raise ValueError("a path needs at least two points")

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickled arrays are read-only again (pickle restores them writeable)."""
        for value in state.values():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
        self.__dict__.update(state)

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def __len__(self) -> int:
        return len(self.x)
