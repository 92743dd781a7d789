"""The mission: an ordered list of segments, and its JSON document (``mowerd-mission`` 1).

Each :class:`Segment` is one stretch driven one way with one deck state and speed limit:
``kind`` says what it is for (``mow``: a lane, ``headland``: a headland pass, ``turn``:
lane to lane, ``transit``: between cells, to the first lane, back to the end), ``direction``
how it is driven (``forward``, ``reverse``, or ``pivot``: on the spot, heading progress
only), ``deck`` whether the cutter runs.  Points carry x, y (local ENU metres), the
machine's heading (rad; in reverse it faces against the travel), the curvature along the
travel (1/m, + = left) and s (m travelled since the segment's start; a pivot's s stays 0) —
all of which can be recomputed from the points, as the path file's upload check does.
The format is documented in docs/planning.md ("Mission file").
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from daemon.planning.coverage.motion import Run
from drivers.gnss.enu import GeoOrigin

FORMAT = "mowerd-mission"
VERSION = 1
KINDS = ("mow", "headland", "turn", "transit")
DIRECTIONS = ("forward", "reverse", "pivot")
DECK_KINDS = frozenset({"mow", "headland"})


@dataclass(frozen=True, eq=False)
class Segment:
    kind: str
    deck: bool
    direction: str
    speed_mps: float  # limit on |travel speed|; 0 for a pivot (see yaw_rate_rps)
    run: Run
    shape: str = ""  # turns, transits: u, omega, via, fishtail, pivot, bump, dubins, iastar
    unit: int = -1  # the cell or headland loop (mow, headland) or link (turn, transit) index
    yaw_rate_rps: float = 0.0  # pivots: limit on the turn rate

    @property
    def length(self) -> float:
        return self.run.length


@dataclass(frozen=True, eq=False)
class Mission:
    segments: tuple[Segment, ...]
    origin: GeoOrigin | None
    field: dict[str, Any]
    planner: dict[str, Any]
    summary: dict[str, Any]  # the planned coverage report (report.CoverageReport)

    def of_kind(self, *kinds: str) -> list[Segment]:
        return [s for s in self.segments if s.kind in kinds]


def _points(run: Run) -> dict[str, list[float]]:
    out = {"x": np.round(run.x, 6).tolist(), "y": np.round(run.y, 6).tolist(),
           "heading": np.round(run.heading, 5).tolist(), "s": np.round(run.s, 4).tolist()}
    if run.direction != "pivot":
        out["curvature"] = np.round(run.curvature, 5).tolist()
    return out


def document(m: Mission) -> dict[str, Any]:
    origin = None if m.origin is None else {
        "lat_deg": m.origin.lat_deg, "lon_deg": m.origin.lon_deg, "alt_m": m.origin.alt_m}
    segments = []
    for s in m.segments:
        seg: dict[str, Any] = {"kind": s.kind, "deck": s.deck, "direction": s.direction,
                               "speed_mps": round(s.speed_mps, 4), "points": _points(s.run)}
        if s.shape:
            seg["shape"] = s.shape
        if s.direction == "pivot":
            seg["yaw_rate_rps"] = round(s.yaw_rate_rps, 4)
        segments.append(seg)
    doc = {"format": FORMAT, "version": VERSION,
           "frame": {"type": "local-enu", "units": "m", "origin": origin},
           "field": m.field, "planner": m.planner, "summary": m.summary,
           "segments": segments}
    body = json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")
    doc["checksum"] = "sha256:" + hashlib.sha256(body).hexdigest()
    return doc


def dump_mission(m: Mission) -> bytes:
    """The mission as a JSON document (sorted keys, one segment per line)."""
    doc = document(m)
    segments = doc.pop("segments")
    head = json.dumps(doc, sort_keys=True, indent=1, allow_nan=False)
    lines = ",\n".join("  " + json.dumps(s, sort_keys=True, allow_nan=False) for s in segments)
    return (head[:-2] + ',\n "segments": [\n' + lines + "\n ]\n}\n").encode("ascii")
