"""Orders: the lanes of a cell (boustrophedon, snake with row skipping) and the cells (ACO).

**Boustrophedon** drives the lanes in turn, 0, 1, 2, ...; where the lanes are closer than
twice the turning radius every turn is a close-lane turn (omega, fish-tail or pivot).
**Snake** skips rows so that every turn is a plain U-turn: with ``jump`` = the fewest lanes
2R apart, blocks of 2*jump + 1 lanes are driven in the order ``i * jump mod (2*jump + 1)``
(jumps of ``jump`` and ``jump + 1`` lanes; each block ends ``jump`` lanes before the next
block's first), and a last partial block greedily, nearest lane at least ``jump`` away first.

The cells are ordered with the planner's ant colony (:mod:`daemon.planning.aco`) over the
straight-line distances between their centroids, from the start to the end point; each
cell's entry corner is then chosen greedily, nearest to where the machine is.
"""

from __future__ import annotations

import itertools

import numpy as np

from daemon.planning.aco import AcoParams, order_visits


def boustrophedon(n: int) -> list[int]:
    return list(range(n))


def snake(n: int, jump: int) -> list[int]:
    """Every lane once; consecutive lanes at least ``jump`` apart wherever the count allows."""
    if jump <= 1 or n <= 1:
        return list(range(n))
    size = 2 * jump + 1
    out: list[int] = []
    base = 0
    while n - base >= size:
        out += [base + (i * jump) % size for i in range(size)]
        base += size
    todo = list(range(base, n))
    while todo:
        here = out[-1] if out else None
        far = [k for k in todo if here is None or abs(k - here) >= jump]
        pool = far or todo
        pick = min(pool, key=lambda k: (abs(k - here) if here is not None else k, k))
        out.append(pick)
        todo.remove(pick)
    return out


def jumps(sequence: list[int]) -> list[int]:
    return [abs(b - a) for a, b in itertools.pairwise(sequence)]


def order_cells(points: list[tuple[float, float]], start: tuple[float, float] | None,
                end: tuple[float, float] | None, params: AcoParams | None = None) -> list[int]:
    """Visiting order of cells at ``points`` (ACO over straight-line distances)."""
    n = len(points)
    if n <= 1:
        return list(range(n))
    nodes = [start or (np.nan, np.nan), *points, end or (np.nan, np.nan)]
    xy = np.asarray(nodes, dtype=float)
    dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    dist[np.isnan(dist)] = 1e-3  # no start (or end) given: every cell is as near
    np.fill_diagonal(dist, 0.0)
    dist = np.maximum(dist, 1e-3) - np.eye(len(nodes)) * 1e-3
    order = order_visits(dist, params or AcoParams())
    return [i - 1 for i in order[1:-1]]
