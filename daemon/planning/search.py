"""Grid search: exact A* and the IA* variant (weighted heuristic, line penalty), numba-compiled.

8-connected; straight step 1 cell, diagonal sqrt(2) cells; a diagonal step only
when both side cells are free (no corner cutting).  Open list: an exact priority
queue on arrays (f buckets drained into a small binary heap) keyed by (f, h, cell
index), so ties are broken deterministically (lower h first, then lower row-major
index); worse duplicates are never pushed, stale ones are skipped on pop (lazy
decrease-key).  Closed cells are never re-opened: with the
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


# Cell states in the padded state grid (one byte per cell, doubles as the obstacle map).
FREE, OPEN, CLOSED, BLOCKED = 0, 1, 2, 3

# The open list is an exact priority queue in two levels: entries whose f falls in the current
# bucket (f quantised to 1/KEY_SCALE cell) sit in a small binary heap ordered by (f, h, cell);
# later buckets are unordered linked lists in a circular window of N_BUCKETS; entries beyond
# the window (long jumps, inconsistent IA* weights) or beyond the entry pool go to an overflow
# heap. A bucket is only ever drained into the heap, so the pop order is exactly (f, h, cell).
KEY_SCALE = 64.0
N_BUCKETS = 1 << 12
QUEUE_CAPACITY = 1 << 16  # entries per part of the queue on the first try
# slots of the queue's scalar array
KC, SIZE, OSIZE, FREE_HEAD, TOP, BUCKETED, FULL = 0, 1, 2, 3, 4, 5, 6

# The helpers called from the search loops are compiled with _nrt=False: they never allocate,
# and then passing arrays to them costs no atomic reference counting (with it, NRT_incref /
# NRT_decref took about 60 % of the search time, measured with perf).  _nrt is one of
# numba's private options, which its type stubs do not list.
_njit_no_nrt = numba.njit(cache=True, _nrt=False)  # type: ignore[call-overload]


@_njit_no_nrt
def _less(heap: np.ndarray, i: int, f: float, h: float, n: float) -> bool:
    """Entry i orders before (f, h, n): by f, then h, then cell index."""
    fi, hi = heap[i, 0], heap[i, 1]
    # bitwise, not short-circuit: no branches for the CPU to mispredict
    return (fi < f) | ((fi == f) & ((hi < h) | ((hi == h) & (heap[i, 2] < n))))


@_njit_no_nrt
def _sift_up(heap: np.ndarray, i: int, f: float, h: float, n: float) -> None:
    """Put (f, h, n) into the hole at row i, moving greater parents down."""
    while i > 0:
        up = (i - 1) // 2
        if _less(heap, up, f, h, n):
            break
        heap[i, 0], heap[i, 1], heap[i, 2] = heap[up, 0], heap[up, 1], heap[up, 2]
        i = up
    heap[i, 0], heap[i, 1], heap[i, 2] = f, h, n


@_njit_no_nrt
def _heap_pop(heap: np.ndarray, size: int) -> int:
    """Remove the root; returns the new size. Bottom-up: the hole goes down to a leaf along
    the lesser children (one comparison per level), then the last entry rises from there.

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
            if best + 1 < size:
                best += _less(heap, best + 1, heap[best, 0], heap[best, 1], heap[best, 2])
            heap[i, 0], heap[i, 1], heap[i, 2] = heap[best, 0], heap[best, 1], heap[best, 2]
            i = best
        _sift_up(heap, i, lf, lh, ln)
    return size


@_njit_no_nrt
def _heap_push(heap: np.ndarray, size: int, f: float, h: float, n: float) -> int:
    """Insert (f, h, n) (the caller checks the capacity). Returns the new size."""
    _sift_up(heap, size, f, h, n)
    return size + 1


@numba.njit(cache=True)
def _new_queue(f0: float, capacity: int) -> tuple:
    """The queue's arrays: scalars, bucket heads, entry pool + links, current and overflow heap.

    Nothing grows (returning a regrown array from the hot loop costs atomic reference counts
    on every call): when a part is full the FULL flag is set and the caller retries with a
    larger capacity.
    """
    q = np.zeros(7, dtype=np.int64)
    q[KC] = np.int64(f0 * KEY_SCALE)
    q[FREE_HEAD] = -1
    heads = np.full(N_BUCKETS, -1, dtype=np.int64)
    return (q, heads, np.empty((capacity, 3)), np.empty(capacity, dtype=np.int64),
            np.empty((capacity, 3)), np.empty((capacity, 3)))


@_njit_no_nrt
def _push(q: np.ndarray, heads: np.ndarray, pool: np.ndarray, link: np.ndarray,
          heap: np.ndarray, over: np.ndarray, f: float, h: float, n: int) -> None:
    """Insert (f, h, n), or set q[FULL]."""
    k = np.int64(f * KEY_SCALE)
    if k <= q[KC]:
        if q[SIZE] == len(heap):
            q[FULL] = 1
        else:
            q[SIZE] = _heap_push(heap, q[SIZE], f, h, float(n))
        return
    if k - q[KC] < N_BUCKETS:
        e = q[FREE_HEAD]
        if e >= 0:
            q[FREE_HEAD] = link[e]
        elif q[TOP] < len(link):
            e = q[TOP]
            q[TOP] = e + 1
        if e >= 0:
            pool[e, 0], pool[e, 1], pool[e, 2] = f, h, float(n)
            b = k & (N_BUCKETS - 1)
            link[e] = heads[b]
            heads[b] = e
            q[BUCKETED] += 1
            return
    if q[OSIZE] == len(over):
        q[FULL] = 1
    else:
        q[OSIZE] = _heap_push(over, q[OSIZE], f, h, float(n))


@_njit_no_nrt
def _pop(q: np.ndarray, heads: np.ndarray, pool: np.ndarray, link: np.ndarray,
         heap: np.ndarray, over: np.ndarray) -> int:
    """Remove the least (f, h, cell) entry and return its cell; -1 when empty (or q[FULL])."""
    if q[SIZE] == 0:
        if q[BUCKETED] == 0 and q[OSIZE] == 0:
            return -1
        kb = np.int64(2**62)
        if q[BUCKETED] > 0:
            kb = q[KC] + 1
            while heads[kb & (N_BUCKETS - 1)] < 0:
                kb += 1
        kc = kb
        if q[OSIZE] > 0:
            kc = min(kc, np.int64(over[0, 0] * KEY_SCALE))
        q[KC] = kc
        if kb == kc:
            b = kc & (N_BUCKETS - 1)
            e = heads[b]
            heads[b] = -1
            while e >= 0:
                if q[SIZE] == len(heap):
                    q[FULL] = 1
                    return -1
                q[SIZE] = _heap_push(heap, q[SIZE], pool[e, 0], pool[e, 1], pool[e, 2])
                nxt = link[e]
                link[e] = q[FREE_HEAD]
                q[FREE_HEAD] = e
                e = nxt
                q[BUCKETED] -= 1
        while q[OSIZE] > 0 and np.int64(over[0, 0] * KEY_SCALE) <= kc:
            if q[SIZE] == len(heap):
                q[FULL] = 1
                return -1
            q[SIZE] = _heap_push(heap, q[SIZE], over[0, 0], over[0, 1], over[0, 2])
            q[OSIZE] = _heap_pop(over, q[OSIZE])
    node = int(heap[0, 2])
    q[SIZE] = _heap_pop(heap, q[SIZE])
    return node


@_njit_no_nrt
def _split(n: int, cols: int) -> tuple[int, int]:
    """(row, col) of cell n: a float division with a correction, a few times cheaper than the
    64-bit integer division in the hot loops."""
    r = int(n / cols)
    c = n - r * cols
    if c < 0:
        r -= 1
        c += cols
    elif c >= cols:
        r += 1
        c -= cols
    return r, c


@numba.njit(cache=True)
def _search(state: np.ndarray, start: int, goal: int, alpha: float, beta: float,
            gamma: float, diagonal: float, cut_corners: bool,
            capacity: int) -> tuple[np.ndarray, int]:
    """A* over the padded state grid (FREE / BLOCKED on entry; used as the open/closed map).

    Returns the cells and the number of expansions; -1 expansions when the queue's
    ``capacity`` ran out (retry with a larger one on a fresh grid).
    """
    rows, cols = state.shape
    st = state.ravel()
    g = np.empty(rows * cols)  # valid where st is OPEN or CLOSED
    move = np.empty(rows * cols, dtype=np.int8)  # direction k of the step into the cell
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
    off = dr * cols + dc
    step = np.array([1.0, 1.0, 1.0, 1.0, diagonal, diagonal, diagonal, diagonal])

    g[start] = 0.0
    st[start] = OPEN
    dx0, dy0 = abs(sc - gc), abs(sr - gr)
    h0 = alpha * max(dx0, dy0) + beta * min(dx0, dy0)
    q, heads, pool, link, heap, over = _new_queue(h0, capacity)
    _push(q, heads, pool, link, heap, over, h0, h0, start)
    expanded = 0
    while True:
        node = _pop(q, heads, pool, link, heap, over)
        if node < 0 or q[FULL]:
            break
        if st[node] == CLOSED:
            continue  # a stale duplicate (lazy decrease-key)
        st[node] = CLOSED
        expanded += 1
        if node == goal:
            break
        r, c = _split(node, cols)
        gn = g[node]
        for k in range(8):
            nb = node + off[k]
            s = st[nb]
            if s >= CLOSED:  # closed or blocked
                continue
            if k >= 4 and not cut_corners and (st[node + dc[k]] == BLOCKED
                                               or st[node + dr[k] * cols] == BLOCKED):
                continue
            ng = gn + step[k]
            if s == OPEN and ng >= g[nb]:
                continue
            g[nb] = ng
            move[nb] = k
            st[nb] = OPEN
            nr, nc = r + dr[k], c + dc[k]
            dx, dy = abs(nc - gc), abs(nr - gr)
            h = alpha * max(dx, dy) + beta * min(dx, dy)
            f = ng + h
            if gamma > 0.0:
                f += gamma * abs(la * nc + lb * nr + lc)
            _push(q, heads, pool, link, heap, over, f, h, nb)
    if q[FULL]:
        return np.empty((0, 2), dtype=np.int64), -1
    if st[goal] != CLOSED:
        return np.empty((0, 2), dtype=np.int64), expanded
    return _trace(np.empty(0), move, off, start, goal, cols), expanded


@numba.njit(cache=True)
def _trace(parent: np.ndarray, move: np.ndarray, off: np.ndarray, start: int, goal: int,
           cols: int) -> np.ndarray:
    """Cells from start to goal, following ``parent`` (cell numbers as floats) or, when it is
    empty, the single steps recorded in ``move``.

    A parent may be several cells away (jump points): the cells between are filled in as the
    octile path that goes diagonally first, then straight.
    """
    length = 1
    node = goal
    while node != start:
        prev = int(parent[node]) if len(parent) else node - off[move[node]]
        length += max(abs(node // cols - prev // cols), abs(node % cols - prev % cols))
        node = prev
    out = np.empty((length, 2), dtype=np.int64)
    i = length - 1
    node = goal
    out[i, 0], out[i, 1] = node // cols, node % cols
    while node != start:
        prev = int(parent[node]) if len(parent) else node - off[move[node]]
        r, c = node // cols, node % cols
        pr, pc = prev // cols, prev % cols
        while r != pr or c != pc:  # backwards: the straight part first
            vr, vc = pr - r, pc - c
            if abs(vr) >= abs(vc):
                r += (vr > 0) - (vr < 0)
            if abs(vc) >= abs(vr):
                c += (vc > 0) - (vc < 0)
            i -= 1
            out[i, 0], out[i, 1] = r, c
        node = prev
    return out


@_njit_no_nrt
def _open(state: np.ndarray, r: int, c: int) -> bool:
    return state[r, c] != BLOCKED  # the grid has a blocked border: no bounds checks needed


@_njit_no_nrt
def _jump_straight(state: np.ndarray, r: int, c: int, dr: int, dc: int, gr: int,
                   gc: int) -> int:
    """Scan from cell (r, c), entered along (dr, dc) with one of them 0: the number of steps
    from (r, c) to the jump point, or -1.

    A cell is a jump point when a side cell is open but the side cell behind it is blocked:
    without corner cutting that side cell cannot be reached diagonally from behind.
    """
    steps = 0
    while True:
        if not _open(state, r, c):
            return -1
        if r == gr and c == gc:
            return steps
        if dr == 0:
            if ((_open(state, r - 1, c) and not _open(state, r - 1, c - dc))
                    or (_open(state, r + 1, c) and not _open(state, r + 1, c - dc))):
                return steps
        elif ((_open(state, r, c - 1) and not _open(state, r - dr, c - 1))
                or (_open(state, r, c + 1) and not _open(state, r - dr, c + 1))):
            return steps
        r += dr
        c += dc
        steps += 1


@_njit_no_nrt
def _relax(st: np.ndarray, rec: np.ndarray, q: np.ndarray, heads: np.ndarray,
           pool: np.ndarray, link: np.ndarray, heap: np.ndarray, over: np.ndarray, node: int,
           jr: int, jc: int, ng: float, cols: int, gr: int, gc: int) -> None:
    """Offer jump point (jr, jc) at cost ``ng`` reached from ``node``."""
    jp = jr * cols + jc
    s = st[jp]
    if s == CLOSED or (s == OPEN and ng >= rec[jp, 0]):
        return
    st[jp] = OPEN
    rec[jp, 0], rec[jp, 1] = ng, float(node)
    dx, dy = abs(jc - gc), abs(jr - gr)
    h = max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)
    _push(q, heads, pool, link, heap, over, ng + h, h, jp)


@numba.njit(cache=True)
def _jps(state: np.ndarray, start: int, goal: int, capacity: int) -> tuple[np.ndarray, int]:
    """Exact A* with jump point search (octile costs, no corner cutting): same lengths as
    ``_search`` with the octile heuristic, far fewer heap operations.

    Diagonal jump points are not queued (Harabor & Grastien 2014, "Improving jump point
    search"): the straight scans from each diagonal step offer their jump points directly, as
    successors of the expanded node reached diagonally first, then straight.
    """
    rows, cols = state.shape
    st = state.ravel()
    rec = np.empty((rows * cols, 2))  # (g, parent cell), valid where st is OPEN or CLOSED
    gr, gc = goal // cols, goal % cols
    cand_r = np.empty(8, dtype=np.int64)
    cand_c = np.empty(8, dtype=np.int64)
    rec[start, 0], rec[start, 1] = 0.0, -1.0
    st[start] = OPEN
    dx0, dy0 = abs(start % cols - gc), abs(start // cols - gr)
    h0 = max(dx0, dy0) + (SQRT2 - 1.0) * min(dx0, dy0)
    q, heads, pool, link, heap, over = _new_queue(h0, capacity)
    _push(q, heads, pool, link, heap, over, h0, h0, start)
    expanded = 0
    while True:
        node = _pop(q, heads, pool, link, heap, over)
        if node < 0 or q[FULL]:
            break
        if st[node] == CLOSED:
            continue
        st[node] = CLOSED
        expanded += 1
        if node == goal:
            break
        r, c = _split(node, cols)
        gn, par = rec[node, 0], int(rec[node, 1])
        k = 0
        if par < 0:  # the start: every direction
            for ddr in (-1, 0, 1):
                for ddc in (-1, 0, 1):
                    if ddr != 0 or ddc != 0:
                        cand_r[k], cand_c[k] = ddr, ddc
                        k += 1
        else:
            # the last step into node: diagonal, or straight along the longer axis
            pr, pc = _split(par, cols)
            vr, vc = r - pr, c - pc
            dr = (vr > 0) - (vr < 0)
            dc = (vc > 0) - (vc < 0)
            if abs(vr) > abs(vc):
                dc = 0
            elif abs(vc) > abs(vr):
                dr = 0
            if dr != 0 and dc != 0:
                cand_r[0], cand_c[0] = 0, dc
                cand_r[1], cand_c[1] = dr, 0
                cand_r[2], cand_c[2] = dr, dc
                k = 3
            elif dr == 0:
                cand_r[0], cand_c[0] = 0, dc
                k = 1
                for side in (-1, 1):  # forced: the side cell behind is blocked
                    if _open(state, r + side, c) and not _open(state, r + side, c - dc):
                        cand_r[k], cand_c[k] = side, 0
                        cand_r[k + 1], cand_c[k + 1] = side, dc
                        k += 2
            else:
                cand_r[0], cand_c[0] = dr, 0
                k = 1
                for side in (-1, 1):
                    if _open(state, r, c + side) and not _open(state, r - dr, c + side):
                        cand_r[k], cand_c[k] = 0, side
                        cand_r[k + 1], cand_c[k + 1] = dr, side
                        k += 2
        for j in range(k):
            ddr, ddc = cand_r[j], cand_c[j]
            if ddr == 0 or ddc == 0:
                n = _jump_straight(state, r + ddr, c + ddc, ddr, ddc, gr, gc)
                if n >= 0:
                    _relax(st, rec, q, heads, pool, link, heap, over, node,
                           r + (n + 1) * ddr, c + (n + 1) * ddc, gn + (n + 1), cols, gr, gc)
                continue
            yr, yc, gy = r, c, gn
            while _open(state, yr, yc + ddc) and _open(state, yr + ddr, yc):
                yr += ddr
                yc += ddc
                if not _open(state, yr, yc):
                    break
                gy += SQRT2
                if yr == gr and yc == gc:
                    _relax(st, rec, q, heads, pool, link, heap, over, node, yr, yc, gy, cols,
                           gr, gc)
                    break
                n = _jump_straight(state, yr, yc + ddc, 0, ddc, gr, gc)
                if n >= 0:
                    _relax(st, rec, q, heads, pool, link, heap, over, node, yr,
                           yc + (n + 1) * ddc, gy + (n + 1), cols, gr, gc)
                n = _jump_straight(state, yr + ddr, yc, ddr, 0, gr, gc)
                if n >= 0:
                    _relax(st, rec, q, heads, pool, link, heap, over, node,
                           yr + (n + 1) * ddr, yc, gy + (n + 1), cols, gr, gc)
    if q[FULL]:
        return np.empty((0, 2), dtype=np.int64), -1
    if st[goal] != CLOSED:
        return np.empty((0, 2), dtype=np.int64), expanded
    return _trace(rec[:, 1], np.empty(0, dtype=np.int8), np.empty(0, dtype=np.int64), start,
                  goal, cols), expanded


def grid_search(blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
                params: SearchParams = EXACT) -> SearchResult:
    """Search from ``start`` to ``goal`` given as (row, col); both must be free cells."""
    rows, cols = blocked.shape
    # a one-cell blocked border lets the compiled loops skip every bounds check
    arr = np.full((rows + 2, cols + 2), BLOCKED, dtype=np.uint8)
    inner = arr[1:-1, 1:-1]
    inner[...] = blocked != 0
    inner *= BLOCKED  # FREE elsewhere
    s = (start[0] + 1) * (cols + 2) + start[1] + 1
    g = (goal[0] + 1) * (cols + 2) + goal[1] + 1
    capacity = QUEUE_CAPACITY
    while True:
        state = arr.copy()  # the search marks open and closed cells in it
        if params.jump_points:
            cells, expanded = _jps(state, s, g, capacity)
        else:
            cells, expanded = _search(state, s, g, float(params.alpha), float(params.beta),
                                      float(params.gamma), float(params.diagonal_cost),
                                      bool(params.corner_cutting), capacity)
        if expanded >= 0:
            return SearchResult(cells - 1, int(expanded))
        capacity *= 8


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
