"""The planning pipeline: inflate, search each leg, order vias (ACO), smooth, sample, evaluate."""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numba.core import event as numba_event

from daemon.config import VehicleConfig
from daemon.paths.model import ReferencePath
from daemon.planning.aco import AcoParams, order_visits
from daemon.planning.grid import OccupancyGrid
from daemon.planning.search import (
    EXACT,
    SearchParams,
    SearchResult,
    grid_search,
    octile_length,
    turning_points,
)
from daemon.planning.sight import first_collision, key_points, turning_indices
from daemon.planning.smoothing import SampledCurve, polyline_samples, smooth

Point = tuple[float, float]


class PlanError(ValueError):
    """Planning failed; the message says why."""


class PlanInputError(PlanError):
    """Start, goal or a via point is outside the map or blocked."""


class NoPathError(PlanError):
    """The search found no path between two points."""


@dataclass(frozen=True)
class PlanOptions:
    """What to run.  ``PlanOptions()`` is IA* with every part on; see :meth:`astar`."""

    name: str = "iastar"
    weights: bool = True  # (a) H = alpha*max + beta*min instead of octile
    penalty: bool = True  # (b) q = gamma * distance from the start-goal line
    bezier: bool = True  # (c) quintic G2 smoothing
    aco: bool = True  # (d) order the vias by ant colony (else: in the given order)
    line_of_sight: bool = True  # key points by line of sight (else: turning points only)
    alpha: float = 1.0
    beta: float = 0.8
    gamma: float = 0.3
    inflation_m: float = 0.0  # obstacles grown by this before the search
    min_turn_radius_m: float = 2.0
    via_tolerance_m: float = 1.0  # the smoothed curve passes at least this close to each via
    sample_step_m: float = 0.1
    nominal_speed_mps: float = 0.5
    max_lateral_accel_mps2: float = 0.3
    aco_params: AcoParams = field(default_factory=AcoParams)

    @classmethod
    def astar(cls, **kw: Any) -> PlanOptions:
        """The baseline: exact A*, raw grid path, vias in the given order."""
        return cls(name="astar", weights=False, penalty=False, bezier=False, aco=False, **kw)

    @classmethod
    def for_vehicle(cls, vehicle: VehicleConfig, speed_mps: float, margin_m: float = 0.3,
                    **kw: Any) -> PlanOptions:
        """IA* for a machine: inflation = half width + margin, its turning radius and limits."""
        return cls(inflation_m=vehicle.half_width_m + margin_m,
                   min_turn_radius_m=vehicle.min_turn_radius_m,
                   nominal_speed_mps=min(speed_mps, vehicle.max_speed_mps),
                   max_lateral_accel_mps2=vehicle.max_lateral_accel_mps2, **kw)

    @property
    def search_params(self) -> SearchParams:
        if not (self.weights or self.penalty):
            return EXACT
        return SearchParams(alpha=self.alpha if self.weights else EXACT.alpha,
                            beta=self.beta if self.weights else EXACT.beta,
                            gamma=self.gamma if self.penalty else 0.0)


@dataclass(frozen=True)
class PlanStats:
    algorithm: str
    length_m: float
    turning_points: int
    runtime_s: float  # inflation + search + ordering + smoothing, without JIT compilation
    expanded_nodes: int
    max_curvature: float  # 1/m; inf for a polyline with corners
    min_clearance_m: float  # to the un-inflated obstacles
    collision_free: bool  # sampled path clear of the inflated obstacles
    curvature_ok: bool  # max_curvature and every blend's analytic peak <= 1 / min_turn_radius
    visit_order: tuple[int, ...]  # indices into the given vias, in visiting order
    compile_s: float = 0.0  # numba compiling inside that time (not in runtime_s): first use
    #                          of a function on a machine, 0 once numba's disk cache has it

    def as_json(self) -> dict[str, Any]:
        keys = ("algorithm", "length_m", "turning_points", "runtime_s", "compile_s",
                "expanded_nodes", "max_curvature", "min_clearance_m", "collision_free")
        out = {k: getattr(self, k) for k in keys}
        for k in ("max_curvature", "min_clearance_m"):
            if not math.isfinite(out[k]):
                out[k] = None  # JSON has no infinity: null = unbounded
        return out


@dataclass(frozen=True)
class PlanResult:
    path: ReferencePath
    stats: PlanStats
    cells: np.ndarray  # the joined grid path (row, col)


def warm_up() -> float:
    """Load (or compile) the search's numba functions now; the seconds spent compiling.

    Loading from numba's disk cache is not compiling (0 s of it once the cache is warm),
    but it is not free either: done here, it stays out of the next ``plan``'s runtime.
    """
    with compiling() as compiled_s:
        free = np.zeros((3, 3), dtype=bool)
        cells = grid_search(free, (0, 0), (2, 2)).cells
        key_points(free, cells)
        first_collision(free, np.array([0.5, 2.5]), np.array([0.5, 2.5]))
        return compiled_s()


@contextlib.contextmanager
def compiling() -> Iterator[Callable[[], float]]:
    """Count what numba compiles in the block: yields the seconds so far, when called.

    numba's own ``numba:compile`` events; a compilation inside another counts once.
    """
    listener = numba_event.TimingListener()  # type: ignore[no-untyped-call]
    with numba_event.install_listener("numba:compile", listener):
        yield lambda: float(listener.duration) if listener.done else 0.0


def _cell_of(grid: OccupancyGrid, search: OccupancyGrid, p: Point, name: str) -> tuple[int, int]:
    if not all(math.isfinite(c) for c in p):
        raise PlanInputError(f"{name} {p} is not a finite coordinate")
    r, c = grid.cell_of_m(*p)
    if not grid.inside(r, c):
        raise PlanInputError(f"{name} ({p[0]:g}, {p[1]:g}) is outside the map")
    if grid.blocked[r, c]:
        raise PlanInputError(f"{name} ({p[0]:g}, {p[1]:g}) lies in an obstacle")
    if search.blocked[r, c]:
        raise PlanInputError(f"{name} ({p[0]:g}, {p[1]:g}) is closer than the inflation "
                             f"margin to an obstacle")
    return r, c


def plan(grid: OccupancyGrid, start: Point, goal: Point, vias: tuple[Point, ...] = (),
         options: PlanOptions | None = None) -> PlanResult:
    """Plan from ``start`` via ``vias`` to ``goal`` (local metres) on ``grid``.

    ``stats.runtime_s`` leaves out the time numba spends compiling (``stats.compile_s``):
    numba's own compile events, nested compilations counted once.
    """
    with compiling() as compiled_s:
        return _plan(grid, start, goal, vias, options or PlanOptions(), compiled_s)


def _plan(grid: OccupancyGrid, start: Point, goal: Point, vias: tuple[Point, ...],
          opt: PlanOptions, compiled_s: Callable[[], float]) -> PlanResult:
    t0 = time.perf_counter()
    search = grid.inflated(opt.inflation_m)
    order, pieces, expanded = _route(grid, search, start, goal, vias, opt)
    joined = np.concatenate([pieces[0], *(p[1:] for p in pieces[1:])])
    curve = _shape(grid, search, pieces, opt)
    compile_s = compiled_s()
    runtime = time.perf_counter() - t0 - compile_s
    stats = _measure(grid, search, curve, joined, opt, order, runtime, expanded, compile_s)
    return PlanResult(_reference_path(grid, curve, start, goal, vias, opt, stats), stats, joined)


def _route(grid: OccupancyGrid, search: OccupancyGrid, start: Point, goal: Point,
           vias: tuple[Point, ...], opt: PlanOptions
           ) -> tuple[list[int], list[np.ndarray], int]:
    """The visiting order (ACO over the legs' lengths, or as given), the grid cells of each
    leg driven, and the nodes the searches expanded."""
    names = ["start", *(f"via {i + 1}" for i in range(len(vias))), "goal"]
    cells = [_cell_of(grid, search, p, n) for p, n in zip((start, *vias, goal), names,
                                                          strict=True)]
    params = opt.search_params
    legs: dict[tuple[int, int], SearchResult] = {}

    def leg(i: int, j: int) -> SearchResult:
        if (i, j) not in legs:
            if (j, i) in legs and params == EXACT:  # exact lengths are symmetric
                back = legs[(j, i)]
                legs[(i, j)] = SearchResult(back.cells[::-1].copy(), 0)
            else:
                legs[(i, j)] = grid_search(search.blocked, cells[i], cells[j], params)
        return legs[(i, j)]

    n = len(cells)
    order = list(range(n))
    if opt.aco and len(vias) >= 2:
        dist = np.full((n, n), np.inf)
        for i in range(n - 1):
            for j in range(1, n):
                if i != j and not (i == 0 and j == n - 1):
                    r = leg(i, j)
                    dist[i, j] = octile_length(r.cells) if r.found else 1e12
        order = order_visits(dist, opt.aco_params)
    pieces = []
    for a, b in itertools.pairwise(order):
        r = leg(a, b)
        if not r.found:
            raise NoPathError(f"no path from {names[a]} to {names[b]}")
        if len(r.cells) > 1:  # two consecutive points in one cell: nothing to drive
            pieces.append(r.cells)
    if not pieces:
        raise PlanInputError("start, goal and vias all lie in one cell: nothing to plan")
    return order, pieces, sum(r.expanded for r in legs.values())


def _measure(grid: OccupancyGrid, search: OccupancyGrid, curve: SampledCurve,
             joined: np.ndarray, opt: PlanOptions, order: list[int], runtime: float,
             expanded: int, compile_s: float) -> PlanStats:
    """Length, turning points, curvature, clearance and the checks of the planned curve."""
    u, v = search.to_grid_units(curve.x, curve.y)
    collision_free = first_collision(search.blocked, u, v) < 0 and curve.collision_free
    kmax = math.inf if curve.pivots else float(np.abs(curve.curvature).max())
    curvature_ok = curve.curvature_ok and (
        opt.min_turn_radius_m <= 0 or kmax <= 1.0 / opt.min_turn_radius_m + 1e-9)
    if opt.bezier:
        length = float(curve.s[-1])
        tps = curve.turning_points
    else:
        length = octile_length(joined) * grid.resolution_m
        tps = turning_points(joined)
    clearance = float(grid.clearance_m(curve.x, curve.y).min())
    return PlanStats(opt.name, length, tps, runtime, expanded, kmax, clearance,
                     bool(collision_free), bool(curvature_ok),
                     tuple(i - 1 for i in order[1:-1]), compile_s)


def _reference_path(grid: OccupancyGrid, curve: SampledCurve, start: Point, goal: Point,
                    vias: tuple[Point, ...], opt: PlanOptions,
                    stats: PlanStats) -> ReferencePath:
    """The curve as a path: the speed profile (lateral acceleration limit in bends) and
    the planner's record (options, map, start, goal, vias, visiting order)."""
    speed = np.full(len(curve.x), opt.nominal_speed_mps)
    bend = np.abs(curve.curvature) > 0
    speed[bend] = np.minimum(speed[bend],
                             np.sqrt(opt.max_lateral_accel_mps2 / np.abs(curve.curvature[bend])))
    parameters = {k: v for k, v in asdict(replace(opt, aco_params=AcoParams())).items()
                  if k not in ("name", "aco_params")}
    parameters["aco_params"] = asdict(opt.aco_params)
    planner = {"name": opt.name, "parameters": parameters, "map_sha256": grid.checksum,
               "map_source": grid.source, "map_resolution_m": grid.resolution_m,
               "start": list(start), "goal": list(goal),
               "vias": [list(v) for v in vias], "visit_order": list(stats.visit_order)}
    return ReferencePath(curve.x, curve.y, curve.heading, curve.curvature, curve.s, speed,
                         curve.kind, grid.geo_origin, planner)


def _shape(grid: OccupancyGrid, search: OccupancyGrid, pieces: list[np.ndarray],
           opt: PlanOptions) -> SampledCurve:
    """Key points of every leg (vias kept), converted to metres, then smoothed or sampled."""
    keys = []
    via_flags = []
    for k, cells in enumerate(pieces):
        if opt.bezier and opt.line_of_sight:
            idx = key_points(search.blocked, cells)
        else:
            idx = turning_indices(cells)
        if k > 0:
            idx = idx[1:]
        keys.append(cells[idx])
        flags = np.zeros(len(idx), dtype=bool)
        flags[-1] = k < len(pieces) - 1
        via_flags.append(flags)
    key_cells = np.concatenate(keys)
    is_via = np.concatenate(via_flags)
    res = grid.resolution_m
    pts = np.column_stack((grid.origin_x_m + (key_cells[:, 1] + 0.5) * res,
                           grid.origin_y_m + (grid.rows - key_cells[:, 0] - 0.5) * res))
    if not opt.bezier:
        return polyline_samples(pts, opt.sample_step_m)
    pushes = tuple(res * k for k in (0.5, 1, 1.5, 2, 3, 4))
    return smooth(pts, is_via, (search.blocked, search.to_grid_units), opt.min_turn_radius_m,
                  opt.via_tolerance_m, opt.sample_step_m, pushes)
