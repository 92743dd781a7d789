"""Orders: the lanes of a cell (boustrophedon, snake with row skipping) and the cells (ACO).

**Boustrophedon** drives the lanes in turn, 0, 1, 2, ...; where the lanes are closer than
twice the turning radius every turn is a close-lane turn (omega, fish-tail or pivot).
**Snake** skips rows so that every turn is a plain U-turn: with ``jump`` = the fewest lanes
2R apart, blocks of 2*jump + 1 lanes are driven in the order ``i * jump mod (2*jump + 1)``
(jumps of ``jump`` and ``jump + 1`` lanes; each block ends ``jump`` lanes before the next
block's first), and a last partial block greedily, nearest lane at least ``jump`` away first.

The cells are ordered with the planner's ant colony (:mod:`daemon.planning.aco`) over a
matrix of leg lengths from the start to the end point (:mod:`.route` gives it the distances
from each cell's exits to the next one's entries).
"""

from __future__ import annotations

import itertools

import numpy as np

from daemon.planning.aco import AcoParams, order_visits

ACO_PATIENCE = 10  # the cells' ant colony stops after this many iterations without a gain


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


def order_units(dist: np.ndarray, params: AcoParams | None = None) -> list[int]:
    """Visiting order of the units 1..n of a leg-length matrix whose node 0 is the start
    and node n + 1 the end (ACO); returned as unit indices 0..n-1."""
    n = len(dist) - 2
    if n <= 1:
        return list(range(n))
    d = np.maximum(dist, 1e-3)
    np.fill_diagonal(d, 0.0)
    return [i - 1 for i in order_visits(d, params or AcoParams(patience=ACO_PATIENCE))[1:-1]]
