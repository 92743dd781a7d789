"""Line of sight on the grid (numba): segment checks and key-point reduction of cell paths.

Coordinates are continuous grid units (u = column, v = row; a cell's centre at
+0.5).  A segment is traced through every cell it crosses (Amanatides-Woo
traversal); where it passes exactly through a grid vertex both side cells must
be free, matching the search's no-corner-cutting rule.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _blocked_at(blocked: np.ndarray, r: int, c: int) -> bool:
    rows, cols = blocked.shape
    return r < 0 or r >= rows or c < 0 or c >= cols or blocked[r, c]


@numba.njit(cache=True)
def segment_free(blocked: np.ndarray, u0: float, v0: float, u1: float, v1: float) -> bool:
    cx, cy = math.floor(u0), math.floor(v0)
    du, dv = u1 - u0, v1 - v0
    sx = 1 if du > 0 else -1
    sy = 1 if dv > 0 else -1
    inf = np.inf
    tdx = abs(1.0 / du) if du != 0 else inf
    tdy = abs(1.0 / dv) if dv != 0 else inf
    if du > 0:
        tmx = (cx + 1 - u0) / du
    elif du < 0:
        tmx = (u0 - cx) / -du
    else:
        tmx = inf
    if dv > 0:
        tmy = (cy + 1 - v0) / dv
    elif dv < 0:
        tmy = (v0 - cy) / -dv
    else:
        tmy = inf
    while True:
        if _blocked_at(blocked, cy, cx):
            return False
        if tmx > 1.0 and tmy > 1.0:
            return True
        if tmx < tmy - 1e-12:
            cx += sx
            tmx += tdx
        elif tmy < tmx - 1e-12:
            cy += sy
            tmy += tdy
        else:  # through a vertex: no squeezing between diagonal neighbours
            if _blocked_at(blocked, cy, cx + sx) or _blocked_at(blocked, cy + sy, cx):
                return False
            cx += sx
            cy += sy
            tmx += tdx
            tmy += tdy


@numba.njit(cache=True)
def first_collision(blocked: np.ndarray, u: np.ndarray, v: np.ndarray) -> int:
    """Index i of the first polyline segment (i, i+1) that is not free, or -1."""
    for i in range(len(u) - 1):
        if not segment_free(blocked, u[i], v[i], u[i + 1], v[i + 1]):
            return i
    if len(u) == 1 and _blocked_at(blocked, math.floor(v[0]), math.floor(u[0])):
        return 0
    return -1


@numba.njit(cache=True)
def key_points(blocked: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Indices into ``cells`` (row, col) kept by greedy line-of-sight shortcutting.

    From each kept cell, the next kept cell is the furthest one along the path
    that is still visible (segment between centres free).
    """
    n = len(cells)
    out = np.empty(n, dtype=np.int64)
    out[0] = 0
    k = 1
    i = 0
    while i < n - 1:
        j = i + 1
        while j + 1 < n and segment_free(blocked, cells[i, 1] + 0.5, cells[i, 0] + 0.5,
                                         cells[j + 1, 1] + 0.5, cells[j + 1, 0] + 0.5):
            j += 1
        out[k] = j
        k += 1
        i = j
    return out[:k]


def turning_indices(cells: np.ndarray) -> np.ndarray:
    """Start, goal and every cell where the step direction changes (no shortcutting)."""
    if len(cells) < 3:
        return np.arange(len(cells))
    d = np.diff(cells, axis=0)
    turns = np.flatnonzero(np.any(d[1:] != d[:-1], axis=1)) + 1
    return np.concatenate(([0], turns, [len(cells) - 1]))
