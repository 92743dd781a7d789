"""Ant colony ordering of via points (paper section 2.3), as an open-path TSP.

The paper closes the tour (x_rho back to x_1); a mowing run starts at the
machine and ends at the goal, so here node 0 (start) is fixed first, node n-1
(goal) fixed last, and the ants order only the vias in between.  Ant System:
transition probability ~ tau^alpha * (1/d)^beta over unvisited vias, pheromone
evaporates by rho and each ant deposits Q / L_k on the edges it used.  Seeded,
so a given matrix and seed always give the same order.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AcoParams:
    ants: int = 20  # m
    iterations: int = 60
    evaporation: float = 0.5  # rho1
    deposit: float = 1.0  # Q
    alpha: float = 1.0  # pheromone exponent
    beta: float = 3.0  # visibility (1/d) exponent
    seed: int = 0
    patience: int | None = None  # stop after this many iterations without a shorter route


def route_length(dist: np.ndarray, order: list[int]) -> float:
    return float(sum(dist[a, b] for a, b in itertools.pairwise(order)))


def order_visits(dist: np.ndarray, params: AcoParams = AcoParams()) -> list[int]:
    """Node order [0, ..., n-1] over an n x n leg-length matrix minimising the open path."""
    n = len(dist)
    if n <= 3:
        return list(range(n))
    rng = np.random.default_rng(params.seed)
    eta = np.zeros_like(dist, dtype=float)
    positive = dist > 0
    eta[positive] = 1.0 / dist[positive]
    tau = np.ones((n, n))
    best = list(range(n))
    best_len = route_length(dist, best)
    vias = np.arange(1, n - 1)
    stale = 0
    for _ in range(params.iterations):
        if params.patience is not None and stale >= params.patience:
            break
        stale += 1
        delta = np.zeros((n, n))
        weight = tau ** params.alpha * eta ** params.beta  # the ants' step weights
        for _ant in range(params.ants):
            order = [0]
            todo = list(vias)
            while todo:
                cur = order[-1]
                cum = np.cumsum(weight[cur, todo])
                # roulette wheel (cheaper than Generator.choice, which re-validates p)
                pick = int(np.searchsorted(cum, rng.random() * cum[-1], side="right"))
                order.append(int(todo.pop(min(pick, len(todo) - 1))))
            order.append(n - 1)
            length = route_length(dist, order)
            if length < best_len - 1e-12:
                best, best_len, stale = order, length, 0
            if length > 0:  # (an open path uses each edge once)
                delta[order[:-1], order[1:]] += params.deposit / length
        tau = (1.0 - params.evaporation) * tau + delta
    return best
