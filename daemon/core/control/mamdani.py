"""Mamdani fuzzy inference, precomputed into lookup tables.

scikit-fuzzy needs ~22 ms per inference here, far too slow for a 50 Hz loop, so
the inference is written out in vectorised numpy (min for AND and for the
implication, max aggregation, centroid defuzzification on a sampled output
universe: the same operators and the same exact piecewise-linear centroid as
``skfuzzy.defuzz(..., "centroid")``), evaluated once on a grid of inputs and
interpolated at run time with plain floats (~1 us).  ``tests/test_control_fuzzy.py``
checks the tables against scikit-fuzzy's control system.

Membership parameters (shared by F-SMC and FUZZY, paper section 4.3):

* inputs: seven triangular sets NB, NM, NS, ZE, PS, PM, PB (the paper's
  A-3..A3) with peaks at -3..3 and half-width 1 on the universe [-3, 3];
  inputs are normalised first (``s_n = lambda * s``) and clipped to the universe;
* epsilon: seven sets B-3..B3, peaks i/4, half-width 1/4 on [-3/4, 3/4];
  rule ``s_n is A_i -> epsilon is B_i``;
* kappa: three sets C1, C2, C3, peaks 0, 3/8, 3/4, half-width 3/8 on [0, 3/4];
  rule ``|s_n| is ZE -> C1, S -> C2, M or B -> C3`` (large far from the surface);
* FUZZY output u: seven sets on [-3, 3] like the inputs; PD rule base
  ``(e is i, de is j) -> u is clip(i + j, -3, 3)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

INPUT_RANGE = 3.0
_CHUNK = 1024  # input points per vectorised block: bounds the (sets, chunk, universe) array


@dataclass(frozen=True)
class TriangularSets:
    """Triangular fuzzy sets with the given peaks and a common half-width."""

    peaks: tuple[float, ...]
    half_width: float

    def memberships(self, x: np.ndarray) -> np.ndarray:
        """Membership degrees, shape (len(peaks),) + x.shape."""
        p = np.asarray(self.peaks).reshape((-1,) + (1,) * np.ndim(x))
        return np.clip(1.0 - np.abs(np.asarray(x) - p) / self.half_width, 0.0, 1.0)


INPUT_SETS = TriangularSets(tuple(float(i) for i in range(-3, 4)), 1.0)
EPSILON_SETS = TriangularSets(tuple(i / 4.0 for i in range(-3, 4)), 0.25)
KAPPA_SETS = TriangularSets((0.0, 0.375, 0.75), 0.375)
OUTPUT_SETS = INPUT_SETS

EPSILON_UNIVERSE = np.linspace(-0.75, 0.75, 301)
KAPPA_UNIVERSE = np.linspace(0.0, 0.75, 151)
OUTPUT_UNIVERSE = np.linspace(-INPUT_RANGE, INPUT_RANGE, 601)

EPSILON_RULES = (0, 1, 2, 3, 4, 5, 6)  # input set i -> epsilon set i
KAPPA_RULES = (2, 2, 1, 0, 1, 2, 2)  # input set i -> kappa set (C1=0, C2=1, C3=2)
PD_RULES = tuple(tuple(min(max(i + j - 3, 0), 6) for j in range(7)) for i in range(7))


def centroid(x: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Centroid of piecewise-linear membership curves ``mu[..., len(x)]`` (exact integral)."""
    dx = np.diff(x)
    y1, y2 = mu[..., :-1], mu[..., 1:]
    area = 0.5 * dx * (y1 + y2)
    moment = dx * (x[:-1] * 0.5 * (y1 + y2) + dx * (y1 + 2.0 * y2) / 6.0)
    total = area.sum(axis=-1)
    return moment.sum(axis=-1) / np.maximum(total, np.finfo(float).eps)


def mamdani(
    strengths: np.ndarray,
    rule_outputs: Sequence[int],
    out_sets: TriangularSets,
    universe: np.ndarray,
) -> np.ndarray:
    """Crisp outputs of a Mamdani system.

    ``strengths[r, p]`` is the firing degree of rule r at input point p;
    ``rule_outputs[r]`` the index of its output set.  Implication is min,
    aggregation max, defuzzification centroid.
    """
    out_mf = out_sets.memberships(universe)  # (n_out, U)
    n_points = strengths.shape[1]
    per_set = np.zeros((len(out_sets.peaks), n_points))
    for r, k in enumerate(rule_outputs):
        np.maximum(per_set[k], strengths[r], out=per_set[k])
    result = np.empty(n_points)
    for lo in range(0, n_points, _CHUNK):  # chunks bound the (n_out, chunk, U) temporary
        w = per_set[:, lo:lo + _CHUNK, None]
        aggregated = np.minimum(w, out_mf[:, None, :]).max(axis=0)
        result[lo:lo + _CHUNK] = centroid(universe, aggregated)
    return result


def infer_one_input(sn: np.ndarray, rule_outputs: Sequence[int], out_sets: TriangularSets,
                    universe: np.ndarray) -> np.ndarray:
    """Single-input Mamdani system over the seven input sets."""
    mu = INPUT_SETS.memberships(np.clip(sn, -INPUT_RANGE, INPUT_RANGE))
    return mamdani(mu, rule_outputs, out_sets, universe)


def infer_pd(e: np.ndarray, de: np.ndarray) -> np.ndarray:
    """Two-input PD Mamdani system (AND = min) for points (e[p], de[p])."""
    mu_e = INPUT_SETS.memberships(np.clip(e, -INPUT_RANGE, INPUT_RANGE))
    mu_de = INPUT_SETS.memberships(np.clip(de, -INPUT_RANGE, INPUT_RANGE))
    strengths = np.minimum(mu_e[:, None, :], mu_de[None, :, :]).reshape(49, -1)
    outputs = [PD_RULES[i][j] for i in range(7) for j in range(7)]
    return mamdani(strengths, outputs, OUTPUT_SETS, OUTPUT_UNIVERSE)


class Table1D:
    """Linear interpolation in a uniform table over [lo, hi], inputs clipped."""

    __slots__ = ("_inv_step", "_last", "_lo", "_values")

    def __init__(self, lo: float, hi: float, values: np.ndarray) -> None:
        self._lo = lo
        self._last = len(values) - 1
        self._inv_step = self._last / (hi - lo)
        self._values = [float(v) for v in values]

    def __call__(self, x: float) -> float:
        f = (x - self._lo) * self._inv_step
        if not f > 0.0:  # also catches NaN
            return self._values[0]
        if f >= self._last:
            return self._values[self._last]
        i = int(f)
        a = self._values[i]
        return a + (f - i) * (self._values[i + 1] - a)


class Table2D:
    """Bilinear interpolation in a uniform square table over [lo, hi]^2."""

    __slots__ = ("_inv_step", "_last", "_lo", "_n", "_values")

    def __init__(self, lo: float, hi: float, values: np.ndarray) -> None:
        n = values.shape[0]
        self._lo = lo
        self._n = n
        self._last = n - 1
        self._inv_step = self._last / (hi - lo)
        self._values = values.astype(float).ravel().tolist()

    def _coord(self, x: float) -> tuple[int, float]:
        f = (x - self._lo) * self._inv_step
        if not f > 0.0:
            return 0, 0.0
        if f >= self._last:
            return self._last - 1, 1.0
        i = int(f)
        return i, f - i

    def __call__(self, x: float, y: float) -> float:
        i, fx = self._coord(x)
        j, fy = self._coord(y)
        v = self._values
        k = i * self._n + j
        a = v[k] + fy * (v[k + 1] - v[k])
        b = v[k + self._n] + fy * (v[k + self._n + 1] - v[k + self._n])
        return a + fx * (b - a)


TABLE_1D_POINTS = 601  # step 0.01 on [-3, 3]
TABLE_2D_POINTS = 121  # step 0.05 on [-3, 3]^2


@lru_cache(maxsize=1)
def epsilon_table() -> Table1D:
    grid = np.linspace(-INPUT_RANGE, INPUT_RANGE, TABLE_1D_POINTS)
    return Table1D(-INPUT_RANGE, INPUT_RANGE,
                   infer_one_input(grid, EPSILON_RULES, EPSILON_SETS, EPSILON_UNIVERSE))


@lru_cache(maxsize=1)
def kappa_table() -> Table1D:
    grid = np.linspace(-INPUT_RANGE, INPUT_RANGE, TABLE_1D_POINTS)
    return Table1D(-INPUT_RANGE, INPUT_RANGE,
                   infer_one_input(grid, KAPPA_RULES, KAPPA_SETS, KAPPA_UNIVERSE))


@lru_cache(maxsize=1)
def pd_table() -> Table2D:
    grid = np.linspace(-INPUT_RANGE, INPUT_RANGE, TABLE_2D_POINTS)
    e, de = np.meshgrid(grid, grid, indexing="ij")
    values = infer_pd(e.ravel(), de.ravel()).reshape(e.shape)
    return Table2D(-INPUT_RANGE, INPUT_RANGE, values)
