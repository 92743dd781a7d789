"""Live coverage: the deck's sweep from pose samples as they come, bounded for a long run.

The post-run report (:mod:`daemon.planning.coverage.driven`) unions every sweep of a whole
recorded track at once.  Live, the same definition (:func:`daemon.core.metrics.deck_sweep`
along pieces of at most :data:`~daemon.planning.coverage.driven.PIECE_M` of the deck-on
track, against the mission's field as the planner modelled it) is applied incrementally:

- the field's bounding box is cut into square **tiles** (at most :data:`MAX_TILES`, at
  least :data:`TILE_M` on a side); each tile keeps its share of the field and of the
  mowable area and the union of what was mown inside it;
- a finished piece is swept once, and its sweep is clipped to and unioned into only the
  tiles its bounding box touches: the work per piece is bounded by the tile size, never by
  the history (a union with the whole mown area would grow with the run), and so is the
  memory (the tiles, and one open piece);
- a piece ends after ``PIECE_M`` of travel or :data:`COMMIT_S` (the figure stays live at a
  creep), when the deck goes off, or at a gap in the samples (:data:`MAX_GAP_S`,
  :data:`MAX_GAP_M`: the ground between is not counted);
- as in the report, a piece that continues the one before begins with its last chord, so
  their flat ends lie across the same chord (no wedge is left unswept at a cut); unlike the
  report, that chord's sweep is not counted twice in the overlap (live pieces are short,
  and the samples far apart: the joints would show as a few % of overlap).

Overlap is the ground swept more than once: (sum of the sweeps within the field - the mown
area) / the mown area, as in the report.  Pure: samples in, figures out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.core import metrics
from daemon.planning.coverage.driven import MIN_STEP_M, PIECE_M
from daemon.planning.coverage.region import FieldModel

TILE_M = 10.0  # the smallest tile side
MAX_TILES = 1024  # a larger field gets larger tiles
COMMIT_S = 2.0  # an open piece is swept at least this often
MAX_GAP_S = 1.0  # deck-on samples further apart than this (or MAX_GAP_M) are not joined
MAX_GAP_M = 2.0
SIMPLIFY_M = 0.005  # each tile's mown geometry is simplified by this much after a union: the
# jagged edges of many noisy passes would otherwise add vertices with every pass


@dataclass
class _Tile:
    field: BaseGeometry  # the tile's share of the field
    mowable: BaseGeometry  # ... and of the mowable area
    mown: BaseGeometry  # the union of the sweeps inside it
    mown_m2: float = 0.0
    covered_m2: float = 0.0  # mown and mowable


class LiveCoverage:
    """One run's driven coverage of ``model`` with a ``width_m`` deck, from samples."""

    def __init__(self, model: FieldModel, width_m: float) -> None:
        self.model = model
        self.width_m = width_m
        x0, y0, x1, y1 = model.boundary.bounds
        self.tile_m = max(TILE_M, math.sqrt((x1 - x0) * (y1 - y0) / MAX_TILES))
        self._origin = (x0, y0)
        self._tiles: dict[tuple[int, int], _Tile] = {}
        nx = max(1, math.ceil((x1 - x0) / self.tile_m))
        ny = max(1, math.ceil((y1 - y0) / self.tile_m))
        for i in range(nx):
            for j in range(ny):
                box = shapely.box(x0 + i * self.tile_m, y0 + j * self.tile_m,
                                  x0 + (i + 1) * self.tile_m, y0 + (j + 1) * self.tile_m)
                part = model.boundary.intersection(box)
                if part.area > 0:
                    self._tiles[(i, j)] = _Tile(part, model.mowable.intersection(box),
                                                shapely.Polygon())
        self.mowable_m2 = float(model.mowable.area)
        self.mown_m2 = 0.0
        self.covered_m2 = 0.0
        self.swept_m2 = 0.0  # the sweeps within the field, each counted
        self.deck_on_m = 0.0
        self.pieces = 0
        self.samples = 0
        self.as_of_t: float | None = None  # the time of the last sample in the figures
        self._px: list[float] = []  # the open piece
        self._py: list[float] = []
        self._piece_len = 0.0
        self._piece_t0 = 0.0
        self._joined = False  # the open piece begins with the last one's last chord
        self._last_t = -math.inf

    # ------------------------------------------------------------------ samples

    def add(self, t: float, e: float, n: float, deck_on: bool) -> None:
        """One pose sample (local ENU m) and whether the deck ran at ``t``."""
        self.samples += 1
        if not deck_on or not (math.isfinite(e) and math.isfinite(n)):
            self.flush(t)
            return
        if self._px:
            step = math.hypot(e - self._px[-1], n - self._py[-1])
            if t - self._last_t > MAX_GAP_S or step > MAX_GAP_M:
                self.flush(t)
            elif step < MIN_STEP_M:
                self._last_t = t
                return
        self._last_t = t
        if not self._px:
            self._px, self._py, self._piece_len = [e], [n], 0.0
            self._piece_t0, self._joined = t, False
            return
        self._piece_len += math.hypot(e - self._px[-1], n - self._py[-1])
        self._px.append(e)
        self._py.append(n)
        if self._piece_len >= PIECE_M or t - self._piece_t0 >= COMMIT_S:
            self._commit(t)
            self._px, self._py = self._px[-2:], self._py[-2:]  # the next begins on this chord
            self._piece_len = math.hypot(self._px[1] - self._px[0], self._py[1] - self._py[0])
            self._piece_t0, self._joined = t, True

    def flush(self, t: float) -> None:
        """End the open piece (the deck went off, a gap, the run's end): swept now."""
        if len(self._px) >= 2 and (self._piece_len > (
                math.hypot(self._px[1] - self._px[0], self._py[1] - self._py[0])
                if self._joined else 0.0)):
            self._commit(self._last_t)
        elif self.as_of_t is None or t > self.as_of_t:
            self.as_of_t = t
        self._px, self._py, self._piece_len, self._joined = [], [], 0.0, False

    def _commit(self, t: float) -> None:
        x, y = np.asarray(self._px), np.asarray(self._py)
        sweep = metrics.deck_sweep(x, y, self.width_m)
        self.swept_m2 += self._merge(sweep)
        if self._joined:  # the shared chord: already counted by the piece before
            self.swept_m2 -= self._within_field(metrics.deck_sweep(x[:2], y[:2], self.width_m))
        self.deck_on_m += self._piece_len - (
            math.hypot(x[1] - x[0], y[1] - y[0]) if self._joined else 0.0)
        self.pieces += 1
        self.as_of_t = t

    def _touched(self, g: BaseGeometry) -> list[_Tile]:
        x0, y0, x1, y1 = g.bounds
        ox, oy, size = self._origin[0], self._origin[1], self.tile_m
        tiles = self._tiles
        return [tiles[(i, j)]
                for i in range(math.floor((x0 - ox) / size), math.floor((x1 - ox) / size) + 1)
                for j in range(math.floor((y0 - oy) / size), math.floor((y1 - oy) / size) + 1)
                if (i, j) in tiles]

    def _within_field(self, g: BaseGeometry) -> float:
        return float(sum(g.intersection(tile.field).area for tile in self._touched(g)))

    def _merge(self, sweep: BaseGeometry) -> float:
        """Union ``sweep`` into the tiles it touches; its area within the field."""
        inside = 0.0
        for tile in self._touched(sweep):
            part = sweep.intersection(tile.field)
            if part.is_empty:
                continue
            inside += part.area
            tile.mown = shapely.union(tile.mown, part).simplify(SIMPLIFY_M)
            mown, covered = tile.mown.area, tile.mown.intersection(tile.mowable).area
            self.mown_m2 += mown - tile.mown_m2
            self.covered_m2 += covered - tile.covered_m2
            tile.mown_m2, tile.covered_m2 = mown, covered
        return inside

    # ------------------------------------------------------------------ figures

    @property
    def tiles(self) -> int:
        return len(self._tiles)

    @property
    def open_points(self) -> int:
        return len(self._px)

    def vertices(self) -> int:
        """Vertices of every tile's mown geometry (what the next unions work on)."""
        return int(sum(shapely.get_num_coordinates(t.mown) for t in self._tiles.values()))

    def figures(self) -> dict[str, Any]:
        mown = self.mown_m2
        return {"mowable_m2": round(self.mowable_m2, 2), "mown_m2": round(mown, 2),
                "coverage_pct": round(100.0 * self.covered_m2 / self.mowable_m2, 3)
                if self.mowable_m2 > 0 else 0.0,
                "overlap_pct": round(100.0 * max(self.swept_m2 - mown, 0.0) / mown, 3)
                if mown > 0 else 0.0,
                "deck_on_m": round(self.deck_on_m, 1), "pieces": self.pieces,
                "samples": self.samples}
