"""The mission: an ordered list of segments, and the path file (version 2) the daemon
follows it by (:func:`to_path`).

Each :class:`Segment` is one stretch driven one way with one deck state and speed limit:
``kind`` says what it is for (``mow``: a lane, ``headland``: a headland pass, ``turn``:
lane to lane, ``transit``: between cells, to the first lane, back to the end), ``direction``
how it is driven (``forward``, ``reverse``, or ``pivot``: on the spot, heading progress
only), ``deck`` whether the cutter runs.  Points carry x, y (local ENU metres), the
machine's heading (rad; in reverse it faces against the travel), the curvature along the
travel (1/m, + = left) and s (m travelled since the segment's start; a pivot's s stays 0) —
all of which can be recomputed from the points, as the path file's upload check does.
The file format is documented in docs/planning.md ("Mission file").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from daemon.config import FilesConfig
from daemon.paths.codec import dump_path
from daemon.paths.model import PathSegment, ReferencePath
from daemon.planning.coverage.motion import Run
from drivers.gnss.enu import GeoOrigin


@dataclass(frozen=True, eq=False)
class Segment:
    kind: str
    deck: bool
    direction: str
    speed_mps: float  # limit on |travel speed|; 0 for a pivot (see yaw_rate_rps)
    run: Run
    shape: str = ""  # turns, transits: u, omega, via, fishtail, pivot, bump, dubins, iastar;
    # mow: patch (a pass over ground the lanes and rings left)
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


def to_path(m: Mission, max_curvature: float) -> ReferencePath:
    """The mission as the path the daemon follows (a version-2 path file,
    :mod:`daemon.paths.codec`): the runs joined point to point (each run's first point is
    the last one's end), heading as the direction of travel (a reversing run's machine
    faces the other way), s along the whole mission, each point's speed its segment's
    limit (a point two segments share: the lower, and the heading of the segment leaving
    it); a pivot is a segment at the point where
    it turns, by its heading change.  The field, the planner's choices and the planned
    coverage go into ``planner``.  The declared
    curvature is clipped to ``max_curvature`` (the vehicle's: the planner's arcs meet it to
    within rounding; the upload check recomputes the true one from the points)."""
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("x", "y", "heading", "curvature",
                                                           "s", "speed")}
    segments: list[PathSegment] = []
    n, s0 = 0, 0.0
    for g in m.segments:
        r = g.run
        if g.direction == "pivot":
            if n and r.turned > 0:
                segments.append(PathSegment(g.kind, False, "pivot", 0.0, n - 1, n - 1,
                                            float(r.heading[-1] - r.heading[0]),
                                            g.yaw_rate_rps))
            continue
        if len(r.x) < 2 or r.length <= 0:
            continue
        keep = _spaced(r.x, r.y)
        skip = 1 if n else 0
        travel = r.heading + (math.pi if g.direction == "reverse" else 0.0)
        if n:  # the shared point: the slower of the two segments' limits, the heading of
            # the segment that leaves it (a cusp's or a pivot's differs from the last one's)
            cols["speed"][-1][-1] = min(cols["speed"][-1][-1], g.speed_mps)
            cols["heading"][-1][-1] = math.remainder(float(travel[0]), 2.0 * math.pi)
        kappa = np.clip(r.curvature, -max_curvature, max_curvature)
        for name, values in (("x", r.x), ("y", r.y), ("heading", np.angle(np.exp(1j * travel))),
                             ("curvature", kappa), ("s", s0 + r.s - r.s[0]),
                             ("speed", np.full(len(r.x), g.speed_mps))):
            cols[name].append(np.asarray(values, dtype=float)[keep][skip:])
        start = max(n - 1, 0)
        n += len(keep) - skip
        s0 = float(cols["s"][-1][-1])
        segments.append(PathSegment(g.kind, g.deck, g.direction, g.speed_mps, start, n - 1))
    if not segments:
        raise ValueError("the mission has no segment to drive")
    a = {k: np.round(np.concatenate(v), 6) for k, v in cols.items()}
    kinds = [g.kind for g in segments for _ in range(g.end - g.start)]
    return ReferencePath(a["x"], a["y"], a["heading"], a["curvature"], a["s"], a["speed"],
                         kind=(*kinds, kinds[-1]), origin=m.origin,
                         planner={**m.planner, "field": m.field, "summary": m.summary},
                         segments=tuple(segments))


MIN_SPACING_M = 2.0 * FilesConfig().min_point_spacing_m  # closest two points written


def _spaced(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The indices of a run's points without those closer than MIN_SPACING_M to the last
    kept one (the run's ends are kept: a short last chord drops the point before it)."""
    keep = [0]
    for i in range(1, len(x)):
        if math.hypot(x[i] - x[keep[-1]], y[i] - y[keep[-1]]) >= MIN_SPACING_M:
            keep.append(i)
    if keep[-1] != len(x) - 1:
        keep[-1 if len(keep) > 1 else len(keep):] = [len(x) - 1]
    return np.asarray(keep)


def dump_mission(m: Mission, max_curvature: float) -> bytes:
    """The mission's path file (version 2)."""
    return dump_path(to_path(m, max_curvature))
