"""Occupancy grid in metres, and obstacle inflation.

Convention (right-handed, north up): ``blocked[row, col]``, row 0 is the
*north* edge (the first text row of a ``.map`` file, the top row of an image).
A cell's centre in local metres is::

    x = origin_x + (col + 0.5) * res          (east)
    y = origin_y + (rows - row - 0.5) * res   (north)

so ``(origin_x, origin_y)`` is the south-west corner of the grid.  For ``.map``
files the origin is (0, 0): cell (x=col, y=row) lies at
((col + 0.5) * res, (height - row - 0.5) * res).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import ndimage

from drivers.gnss.enu import GeoOrigin


class MapError(ValueError):
    """A map that cannot be used; the message names the file and the line or feature."""


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    blocked: np.ndarray  # bool [rows, cols]; row 0 = north edge
    resolution_m: float
    origin_x_m: float = 0.0  # south-west corner, local metres
    origin_y_m: float = 0.0
    geo_origin: GeoOrigin | None = None
    source: str = ""

    def __post_init__(self) -> None:
        if self.blocked.ndim != 2 or self.blocked.size == 0:
            raise ValueError("blocked must be a non-empty 2-D array")
        if not (np.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution must be a positive number, got {self.resolution_m}")
        arr = np.ascontiguousarray(self.blocked, dtype=bool)
        arr.setflags(write=False)
        object.__setattr__(self, "blocked", arr)

    @property
    def rows(self) -> int:
        return int(self.blocked.shape[0])

    @property
    def cols(self) -> int:
        return int(self.blocked.shape[1])

    @property
    def checksum(self) -> str:
        """sha256 over shape, resolution, origin and the cells: identifies the map in a path."""
        h = hashlib.sha256()
        h.update(f"{self.rows}x{self.cols}@{self.resolution_m!r}".encode())
        h.update(f"+{self.origin_x_m!r},{self.origin_y_m!r}".encode())
        h.update(np.packbits(self.blocked).tobytes())
        return h.hexdigest()

    def cell_centre_m(self, row: float, col: float) -> tuple[float, float]:
        res = self.resolution_m
        return (self.origin_x_m + (col + 0.5) * res,
                self.origin_y_m + (self.rows - row - 0.5) * res)

    def cell_of_m(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing the point; may lie outside the grid."""
        res = self.resolution_m
        col = int(np.floor((x - self.origin_x_m) / res))
        row = int(np.floor(self.rows - (y - self.origin_y_m) / res))
        return row, col

    def to_grid_units(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Metres -> continuous (u, v) = (col, row) units, cell centres at +0.5."""
        res = self.resolution_m
        return (np.asarray(x) - self.origin_x_m) / res, self.rows - (np.asarray(y) -
                                                                     self.origin_y_m) / res

    def inside(self, row: int, col: int) -> bool:
        return 0 <= row < self.rows and 0 <= col < self.cols

    def inflated(self, radius_m: float) -> OccupancyGrid:
        """Block every cell whose centre is closer than ``radius_m`` to a blocked cell's edge.

        Distance to a blocked cell is its centre distance minus half a cell (a
        conservative stand-in for the distance to the square's edge).
        """
        if radius_m <= 0 or not self.blocked.any():
            return self
        dist = ndimage.distance_transform_edt(~self.blocked) * self.resolution_m
        grown = self.blocked | (dist - 0.5 * self.resolution_m < radius_m)
        return OccupancyGrid(grown, self.resolution_m, self.origin_x_m, self.origin_y_m,
                             self.geo_origin, self.source)

    @cached_property
    def _nearest_blocked(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of the nearest blocked cell to every cell (by centre distance;
        worked out once, the grid being read-only: the coverage planner measures many
        paths on one grid)."""
        _, (ir, ic) = ndimage.distance_transform_edt(~self.blocked, return_indices=True)
        return ir, ic

    def clearance_m(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance from each point to the nearest blocked cell (its square), in metres.

        The nearest blocked cell is found by centre distance (Euclidean distance
        transform); the distance is then measured to that cell's square, which is
        exact to within half a cell.  Points outside the grid get 0.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if not self.blocked.any():
            return np.full(x.shape, np.inf)
        ir, ic = self._nearest_blocked
        u, v = self.to_grid_units(x, y)
        col = np.floor(u).astype(np.int64)
        row = np.floor(v).astype(np.int64)
        ok = (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)
        out = np.zeros(x.shape)
        r, c = row[ok], col[ok]
        br, bc = ir[r, c], ic[r, c]
        du = np.maximum(np.maximum(bc - u[ok], u[ok] - (bc + 1)), 0.0)
        dv = np.maximum(np.maximum(br - v[ok], v[ok] - (br + 1)), 0.0)
        out[ok] = np.hypot(du, dv) * self.resolution_m
        return out
