"""Grid search: exact A* and the IA* variant (weighted heuristic, line penalty), numba-compiled.

8-connected; straight step 1 cell, diagonal sqrt(2) cells; a diagonal step only
when both side cells are free (no corner cutting).  Open list: a binary heap on
arrays keyed by (f, h, cell index), so ties are broken deterministically (lower
h first, then lower row-major index).  Closed cells are never re-opened: with the
octile heuristic (consistent) this is exact A*; with IA*'s inadmissible weights it
is the usual weighted-A* trade (faster, not guaranteed shortest).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class SearchParams:
    """F = G + H + q with H = alpha*max(|dx|,|dy|) + beta*min(|dx|,|dy|), q = gamma*line dist.

    Exact A* is alpha = 1, beta = sqrt(2) - 1, gamma = 0 (octile, no penalty).
    """

    alpha: float = 1.0
    beta: float = SQRT2 - 1.0
    gamma: float = 0.0
    # pyastar2d's cost model, only to compare speed on the same problem (benchmarks/planning.py):
    diagonal_cost: float = SQRT2
    corner_cutting: bool = False


EXACT = SearchParams()


@dataclass(frozen=True)
class SearchResult:
    cells: np.ndarray  # int64 [k, 2] (row, col) from start to goal; empty if no path
    expanded: int

    @property
    def found(self) -> bool:
        return len(self.cells) > 0


@numba.njit(cache=True, inline="always")
def _less(f1: float, h1: float, n1: int, f2: float, h2: float, n2: int) -> bool:
    if f1 != f2:
        return f1 < f2
    if h1 != h2:
        return h1 < h2
    return n1 < n2


@numba.njit(cache=True)
def _search(blocked: np.ndarray, start: int, goal: int, alpha: float, beta: float,
            gamma: float, diagonal: float, cut_corners: bool) -> tuple[np.ndarray, int]:
    rows, cols = blocked.shape
    n = rows * cols
    occ = blocked.ravel()
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    cap = 1024
    hf = np.empty(cap)
    hh = np.empty(cap)
    hn = np.empty(cap, dtype=np.int64)
    size = 0
    gr, gc = goal // cols, goal % cols
    sr, sc = start // cols, start % cols
    # start-goal line a*x + b*y + c = 0 in (col, row) units, normalised
    la, lb = float(gr - sr), float(sc - gc)
    norm = math.sqrt(la * la + lb * lb)
    if norm > 0:
        la /= norm
        lb /= norm
    lc = -(la * sc + lb * sr)
    dr = np.array([-1, 1, 0, 0, -1, -1, 1, 1])
    dc = np.array([0, 0, -1, 1, -1, 1, -1, 1])
    step = np.array([1.0, 1.0, 1.0, 1.0, diagonal, diagonal, diagonal, diagonal])

    g[start] = 0.0
    dx0, dy0 = abs(sc - gc), abs(sr - gr)
    hf[0] = alpha * max(dx0, dy0) + beta * min(dx0, dy0)
    hh[0] = hf[0]
    hn[0] = start
    size = 1
    expanded = 0
    while size > 0:
        node = hn[0]
        size -= 1
        if size > 0:  # sift the last entry down from the root (hole method: fewer writes)
            lf, lh, ln = hf[size], hh[size], hn[size]
            i = 0
            while True:
                best = 2 * i + 1
                if best >= size:
                    break
                if best + 1 < size and _less(hf[best + 1], hh[best + 1], hn[best + 1],
                                             hf[best], hh[best], hn[best]):
                    best += 1
                if not _less(hf[best], hh[best], hn[best], lf, lh, ln):
                    break
                hf[i], hh[i], hn[i] = hf[best], hh[best], hn[best]
                i = best
            hf[i], hh[i], hn[i] = lf, lh, ln
        if closed[node]:
            continue
        closed[node] = True
        expanded += 1
        if node == goal:
            break
        r, c = node // cols, node % cols
        for k in range(8):
            nr, nc = r + dr[k], c + dc[k]
            if nr < 0 or nr >= rows or nc < 0 or nc >= cols:
                continue
            nb = nr * cols + nc
            if occ[nb] or closed[nb]:
                continue
            if k >= 4 and not cut_corners and (occ[r * cols + nc] or occ[nr * cols + c]):
                continue
            ng = g[node] + step[k]
            if ng >= g[nb]:
                continue
            g[nb] = ng
            parent[nb] = node
            dx, dy = abs(nc - gc), abs(nr - gr)
            h = alpha * max(dx, dy) + beta * min(dx, dy)
            f = ng + h
            if gamma > 0.0:
                f += gamma * abs(la * nc + lb * nr + lc)
            if size == cap:
                cap *= 2
                nf = np.empty(cap)
                nh = np.empty(cap)
                nn = np.empty(cap, dtype=np.int64)
                nf[:size] = hf[:size]
                nh[:size] = hh[:size]
                nn[:size] = hn[:size]
                hf, hh, hn = nf, nh, nn
            i = size
            size += 1
            while i > 0:  # sift up
                up = (i - 1) // 2
                if not _less(f, h, nb, hf[up], hh[up], hn[up]):
                    break
                hf[i], hh[i], hn[i] = hf[up], hh[up], hn[up]
                i = up
            hf[i], hh[i], hn[i] = f, h, nb
    if not closed[goal]:
        return np.empty((0, 2), dtype=np.int64), expanded
    length = 1
    node = goal
    while node != start:
        node = parent[node]
        length += 1
    out = np.empty((length, 2), dtype=np.int64)
    node = goal
    for i in range(length - 1, -1, -1):
        out[i, 0] = node // cols
        out[i, 1] = node % cols
        node = parent[node]
    return out, expanded


def grid_search(blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
                params: SearchParams = EXACT) -> SearchResult:
    """Search from ``start`` to ``goal`` given as (row, col); both must be free cells."""
    cols = blocked.shape[1]
    arr = np.ascontiguousarray(blocked, dtype=np.bool_)
    cells, expanded = _search(arr, start[0] * cols + start[1], goal[0] * cols + goal[1],
                              float(params.alpha), float(params.beta), float(params.gamma),
                              float(params.diagonal_cost), bool(params.corner_cutting))
    return SearchResult(cells, int(expanded))


def octile_length(cells: np.ndarray) -> float:
    """Length of an 8-connected cell path in cells: straight steps 1, diagonal sqrt(2)."""
    if len(cells) < 2:
        return 0.0
    d = np.abs(np.diff(cells, axis=0))
    diagonal = int(np.count_nonzero((d[:, 0] == 1) & (d[:, 1] == 1)))
    return (len(d) - diagonal) + diagonal * SQRT2


def turning_points(cells: np.ndarray) -> int:
    """Interior cells where the step direction changes."""
    if len(cells) < 3:
        return 0
    d = np.diff(cells, axis=0)
    return int(np.count_nonzero(np.any(d[1:] != d[:-1], axis=1)))
