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
    # exact parameters only: search by jump points (same lengths, far fewer heap operations)
    jump_points: bool = False

    def __post_init__(self) -> None:
        if self.jump_points and (self.alpha, self.beta, self.gamma, self.diagonal_cost,
                                 self.corner_cutting) != (1.0, SQRT2 - 1.0, 0.0, SQRT2, False):
            raise ValueError("jump point search needs the exact octile parameters")


EXACT = SearchParams(jump_points=True)
PLAIN_EXACT = SearchParams()  # the same search without jump points


@dataclass(frozen=True)
class SearchResult:
    cells: np.ndarray  # int64 [k, 2] (row, col) from start to goal; empty if no path
    expanded: int

    @property
    def found(self) -> bool:
        return len(self.cells) > 0


@numba.njit(cache=True, inline="always")
def _less(heap: np.ndarray, i: int, f: float, h: float, n: float) -> bool:
    """Entry i orders before (f, h, n): by f, then h, then cell index."""
    if heap[i, 0] != f:
        return heap[i, 0] < f
    if heap[i, 1] != h:
        return heap[i, 1] < h
    return heap[i, 2] < n


@numba.njit(cache=True)
def _heap_pop(heap: np.ndarray, size: int) -> int:
    """Remove the root; sift the last entry down from it (hole method). Returns the new size.

    The heap is one (capacity, 3) float64 array of rows (f, h, cell): one cache line per
    comparison; cell indices below 2**53 are exact as floats.
    """
    size -= 1
    if size > 0:
        lf, lh, ln = heap[size, 0], heap[size, 1], heap[size, 2]
        i = 0
        while True:
            best = 2 * i + 1
            if best >= size:
                break
            if best + 1 < size and _less(heap, best + 1, heap[best, 0], heap[best, 1],
                                         heap[best, 2]):
                best += 1
            if not _less(heap, best, lf, lh, ln):
                break
            heap[i, 0], heap[i, 1], heap[i, 2] = heap[best, 0], heap[best, 1], heap[best, 2]
            i = best
        heap[i, 0], heap[i, 1], heap[i, 2] = lf, lh, ln
    return size


@numba.njit(cache=True)
def _heap_push(heap: np.ndarray, size: int, f: float, h: float,
               n: int) -> tuple[np.ndarray, int]:
    """Insert (f, h, n), growing the array when full. Returns the array and the new size."""
    if size == len(heap):
        grown = np.empty((2 * size, 3))
        grown[:size] = heap[:size]
        heap = grown
    i = size
    nf = float(n)
    while i > 0:
        up = (i - 1) // 2
        if _less(heap, up, f, h, nf):
            break
        heap[i, 0], heap[i, 1], heap[i, 2] = heap[up, 0], heap[up, 1], heap[up, 2]
        i = up
    heap[i, 0], heap[i, 1], heap[i, 2] = f, h, nf
    return heap, size + 1


@numba.njit(cache=True)
def _search(blocked: np.ndarray, start: int, goal: int, alpha: float, beta: float,
            gamma: float, diagonal: float, cut_corners: bool) -> tuple[np.ndarray, int]:
    rows, cols = blocked.shape
    n = rows * cols
    occ = blocked.ravel()
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    heap = np.empty((1024, 3))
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
    h0 = alpha * max(dx0, dy0) + beta * min(dx0, dy0)
    heap[0, 0], heap[0, 1], heap[0, 2] = h0, h0, start
    size = 1
    expanded = 0
    while size > 0:
        node = int(heap[0, 2])
        size = _heap_pop(heap, size)
        if closed[node]:
            continue
        closed[node] = True
        expanded += 1
        if node == goal:
            break
        r, c = node // cols, node % cols
        for k in range(8):
            nr, nc = r + dr[k], c + dc[k]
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
            heap, size = _heap_push(heap, size, f, h, nb)
    if not closed[goal]:
        return np.empty((0, 2), dtype=np.int64), expanded
    return _trace(parent, start, goal, cols), expanded


@numba.njit(cache=True)
def _trace(parent: np.ndarray, start: int, goal: int, cols: int) -> np.ndarray:
    """Cells from start to goal; consecutive parents may be several cells apart along one of
    the 8 directions (jump points), the cells between them are filled in."""
    length = 1
    node = goal
    while node != start:
        prev = parent[node]
        length += max(abs(node // cols - prev // cols), abs(node % cols - prev % cols))
        node = prev
    out = np.empty((length, 2), dtype=np.int64)
    i = length - 1
    node = goal
    out[i, 0], out[i, 1] = node // cols, node % cols
    while node != start:
        prev = parent[node]
        r, c = node // cols, node % cols
        pr, pc = prev // cols, prev % cols
        sr = (pr > r) - (pr < r)
        sc = (pc > c) - (pc < c)
        while r != pr or c != pc:
            r += sr
            c += sc
            i -= 1
            out[i, 0], out[i, 1] = r, c
        node = prev
    return out


@numba.njit(cache=True, inline="always")
def _open(blocked: np.ndarray, r: int, c: int) -> bool:
    return not blocked[r, c]  # the grid has a blocked border: no bounds checks needed


@numba.njit(cache=True)
def _jump_straight(blocked: np.ndarray, r: int, c: int, dr: int, dc: int, gr: int,
                   gc: int) -> int:
    """Scan from cell (r, c), entered along (dr, dc) with one of them 0; the jump point or -1.

    A cell is a jump point when a side cell is open but the side cell behind it is blocked:
    without corner cutting that side cell cannot be reached diagonally from behind.
    """
    cols = blocked.shape[1]
    while True:
        if not _open(blocked, r, c):
            return -1
        if r == gr and c == gc:
            return r * cols + c
        if dr == 0:
            if ((_open(blocked, r - 1, c) and not _open(blocked, r - 1, c - dc))
                    or (_open(blocked, r + 1, c) and not _open(blocked, r + 1, c - dc))):
                return r * cols + c
        elif ((_open(blocked, r, c - 1) and not _open(blocked, r - dr, c - 1))
                or (_open(blocked, r, c + 1) and not _open(blocked, r - dr, c + 1))):
            return r * cols + c
        r += dr
        c += dc


@numba.njit(cache=True)
def _jump(blocked: np.ndarray, r: int, c: int, dr: int, dc: int, gr: int, gc: int) -> int:
    """Jump from cell (r, c) entered along (dr, dc) (the step into it was legal)."""
    if dr == 0 or dc == 0:
        return _jump_straight(blocked, r, c, dr, dc, gr, gc)
    cols = blocked.shape[1]
    while True:
        if not _open(blocked, r, c):
            return -1
        if r == gr and c == gc:
            return r * cols + c
        if (_jump_straight(blocked, r, c + dc, 0, dc, gr, gc) >= 0
                or _jump_straight(blocked, r + dr, c, dr, 0, gr, gc) >= 0):
            return r * cols + c
        if not (_open(blocked, r, c + dc) and _open(blocked, r + dr, c)):
            return -1  # the next diagonal step would cut a corner
        r += dr
        c += dc


@numba.njit(cache=True)
def _jps(blocked: np.ndarray, start: int, goal: int) -> tuple[np.ndarray, int]:
    """Exact A* with jump point search (octile costs, no corner cutting): same lengths as
    ``_search`` with the octile heuristic, far fewer heap operations."""
    rows, cols = blocked.shape
    n = rows * cols
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    heap = np.empty((1024, 3))
    gr, gc = goal // cols, goal % cols
    cand_r = np.empty(8, dtype=np.int64)
    cand_c = np.empty(8, dtype=np.int64)
    g[start] = 0.0
    dx0, dy0 = abs(start % cols - gc), abs(start // cols - gr)
    h0 = max(dx0, dy0) + (SQRT2 - 1.0) * min(dx0, dy0)
    heap[0, 0], heap[0, 1], heap[0, 2] = h0, h0, start
    size = 1
    expanded = 0
    while size > 0:
        node = int(heap[0, 2])
        size = _heap_pop(heap, size)
        if closed[node]:
            continue
        closed[node] = True
        expanded += 1
        if node == goal:
            break
        r, c = node // cols, node % cols
        k = 0
        if parent[node] < 0:  # the start: every direction
            for ddr in (-1, 0, 1):
                for ddc in (-1, 0, 1):
                    if ddr != 0 or ddc != 0:
                        cand_r[k], cand_c[k] = ddr, ddc
                        k += 1
        else:
            pr, pc = parent[node] // cols, parent[node] % cols
            dr = (r > pr) - (r < pr)
            dc = (c > pc) - (c < pc)
            if dr != 0 and dc != 0:
                cand_r[0], cand_c[0] = 0, dc
                cand_r[1], cand_c[1] = dr, 0
                cand_r[2], cand_c[2] = dr, dc
                k = 3
            elif dr == 0:
                cand_r[0], cand_c[0] = 0, dc
                k = 1
                for side in (-1, 1):  # forced: the side cell behind is blocked
                    if _open(blocked, r + side, c) and not _open(blocked, r + side, c - dc):
                        cand_r[k], cand_c[k] = side, 0
                        cand_r[k + 1], cand_c[k + 1] = side, dc
                        k += 2
            else:
                cand_r[0], cand_c[0] = dr, 0
                k = 1
                for side in (-1, 1):
                    if _open(blocked, r, c + side) and not _open(blocked, r - dr, c + side):
                        cand_r[k], cand_c[k] = 0, side
                        cand_r[k + 1], cand_c[k + 1] = dr, side
                        k += 2
        for j in range(k):
            ddr, ddc = cand_r[j], cand_c[j]
            if ddr != 0 and ddc != 0 and not (_open(blocked, r, c + ddc)
                                              and _open(blocked, r + ddr, c)):
                continue
            jp = _jump(blocked, r + ddr, c + ddc, ddr, ddc, gr, gc)
            if jp < 0 or closed[jp]:
                continue
            steps = max(abs(jp // cols - r), abs(jp % cols - c))
            ng = g[node] + steps * (SQRT2 if ddr != 0 and ddc != 0 else 1.0)
            if ng >= g[jp]:
                continue
            g[jp] = ng
            parent[jp] = node
            dx, dy = abs(jp % cols - gc), abs(jp // cols - gr)
            h = max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)
            heap, size = _heap_push(heap, size, ng + h, h, jp)
    if not closed[goal]:
        return np.empty((0, 2), dtype=np.int64), expanded
    return _trace(parent, start, goal, cols), expanded


def grid_search(blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
                params: SearchParams = EXACT) -> SearchResult:
    """Search from ``start`` to ``goal`` given as (row, col); both must be free cells."""
    rows, cols = blocked.shape
    # a one-cell blocked border lets the compiled loops skip every bounds check
    arr = np.ones((rows + 2, cols + 2), dtype=np.bool_)
    arr[1:-1, 1:-1] = blocked
    s = (start[0] + 1) * (cols + 2) + start[1] + 1
    g = (goal[0] + 1) * (cols + 2) + goal[1] + 1
    if params.jump_points:
        cells, expanded = _jps(arr, s, g)
    else:
        cells, expanded = _search(arr, s, g, float(params.alpha), float(params.beta),
                                  float(params.gamma), float(params.diagonal_cost),
                                  bool(params.corner_cutting))
    return SearchResult(cells - 1, int(expanded))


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
