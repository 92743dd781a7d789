"""Coverage planning: a field and a machine in, a mission out.

1. the field model (:mod:`.region`): buffers, mowable and drivable regions, obstacle classes;
2. headland rings (:mod:`.headland`), as many as the turns need unless given;
3. what the rings leave is cut into cells (:mod:`.cells`): the alleys of each block of tree
   rows (lanes along the rows), and the open area around obstacles that split lanes, at the
   chosen angle (``auto``: the whole mission planned at the best angles of a brute force
   against :func:`.lanes.estimate_s` (each cell on its own long axis where faster) and at
   the fixed ones, 0 degrees, the longest edge and the rows; the fastest kept);
4. each cell's lanes (:mod:`.lanes`), clipped where the machine fits, small obstacles passed
   with a detour; ordered snake or boustrophedon (:mod:`.order`);
5. the route (:mod:`.route`): every unit from a variant the machine can reach and leave, the
   cells in the ant colony's order, the headland first or last, every join a link that fits
   (:mod:`.links`: turns, detours, transits by IA*), then passes over what is left unmown.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.config import ControlConfig, VehicleConfig
from daemon.planning.coverage import cells as cellmod
from daemon.planning.coverage import headland, order
from daemon.planning.coverage.lanes import (
    Lane,
    Layouts,
    angle_candidates,
    boxed_in,
    lanes_s,
)
from daemon.planning.coverage.links import Linker, Speeds, TurnPolicy
from daemon.planning.coverage.mission import Mission
from daemon.planning.coverage.motion import Pose, dubins, fishtail, pivot_link
from daemon.planning.coverage.region import FieldModel, Machine
from daemon.planning.coverage.report import (
    CoverageReport,
    evaluate,
    missed_patches,
    time_s,
)
from daemon.planning.coverage.route import (
    Build,
    Cell,
    Loop,
    Pass,
    Router,
    Shared,
    SlowerError,
)
from daemon.planning.fields import Field
from daemon.planning.maps import rasterise
from daemon.planning.planner import PlanError, PlanOptions, compiling, warm_up

Point = tuple[float, float]
ORDERS = ("auto", "snake", "boustrophedon")
TURNS = ("auto", "omega", "fishtail", "pivot")
CORNERS = ("auto", "pivot", "round")
ALLEY_SLIVER_M = 0.1
CORRIDOR_DEG = 30.0  # a corridor whose long axis is within this of the lanes keeps them
AUTO_CANDIDATES = 2  # angles of the search planned as whole missions (with the fixed ones)
AUTO_WITHIN = 0.02  # ... those whose estimate is within this of the search's best


class CoverageError(PlanError):
    """Coverage planning failed; the message says why."""


class CoverageInputError(CoverageError):
    """Bad input: options that contradict each other or the field (exit 2)."""


class InfeasibleError(CoverageError):
    """Valid input, but no mission the vehicle may drive exists (exit 3)."""


@dataclass(frozen=True)
class CoverageOptions:
    width_m: float  # deck width
    overlap_m: float = 0.05
    headlands: int | None = None  # None: as many as the turns need
    angle_deg: float | None = None  # None: see ``angle``
    angle: str = "auto"  # "auto", "rows" (along the tree rows), "deg" (angle_deg)
    order: str = "auto"  # "auto", "snake", "boustrophedon"
    turn: str = "auto"  # close-lane turn: "auto", "omega", "fishtail", "pivot"
    corners: str = "auto"  # headland corners: "pivot" (reached, turning on the spot),
    # "round" (bent with the turning radius), "auto" (pivot where the vehicle may)
    headland_first: bool = False  # mown last by default: the turns run over it first
    margin_m: float = 0.3  # keep-out buffer beyond obstacles for the deck's edge
    speed_mps: float = 0.5  # mowing
    turn_speed_mps: float = 0.5
    reverse_speed_mps: float = 0.3
    transit_speed_mps: float = 1.0
    yaw_rate_rps: float = ControlConfig().max_yaw_rate_rps  # on the spot (mowerctl passes the
    # config's control.max_yaw_rate_rps)
    direction_change_s: float = 2.0
    start: Point | None = None
    end: Point | None = None
    grid_resolution_m: float = 0.25  # IA* transits


@dataclass(frozen=True)
class CoveragePlan:
    mission: Mission
    model: FieldModel
    report: CoverageReport
    runtime_s: float  # planning (wall), without JIT compilation and without the report
    compile_s: float
    cpu_s: float  # the process's CPU time for the same (the figure a loaded machine keeps)
    warnings: tuple[str, ...] = ()


# --------------------------------------------------------------------------- entry point


def plan_coverage(fld: Field, vehicle: VehicleConfig, opt: CoverageOptions) -> CoveragePlan:
    """Plan a coverage mission; raises CoverageInputError (bad input) or InfeasibleError."""
    warm_compile = warm_up()
    with compiling() as compiled_s:
        t0, c0 = time.perf_counter(), time.process_time()
        planner = _Planner(fld, vehicle, opt)
        mission = planner.plan()
        compile_s = compiled_s()
        runtime = time.perf_counter() - t0 - compile_s
        cpu = max(0.0, time.process_time() - c0 - compile_s)
    report = evaluate(mission, planner.model,
                      forward_only=not (vehicle.pivot_turns or vehicle.reverse_turns))
    summary = {**report.as_json(), "missed_patches": missed_patches(mission, planner.model),
               "buffer_m": opt.margin_m, "turns_failed": planner.build.turns_failed}
    mission = Mission(mission.segments, mission.origin, mission.field, mission.planner, summary)
    return CoveragePlan(mission, planner.model, report, runtime, compile_s + warm_compile,
                        cpu, tuple(planner.build.warnings))


def _check(opt: CoverageOptions, vehicle: VehicleConfig, fld: Field) -> None:
    if not (math.isfinite(opt.width_m) and opt.width_m > 0):
        raise CoverageInputError(f"width {opt.width_m:g} m: the deck width must be > 0")
    if not (math.isfinite(opt.overlap_m) and 0 <= opt.overlap_m < opt.width_m):
        raise CoverageInputError(f"overlap {opt.overlap_m:g} m: must be >= 0 and below the "
                                 f"deck width {opt.width_m:g} m")
    size = 2.0 * float(shapely.minimum_bounding_radius(fld.boundary))
    inner = fld.boundary.buffer(-0.5 * opt.width_m)
    if opt.width_m > size or inner.is_empty:
        raise CoverageInputError(f"width {opt.width_m:g} m is larger than the field "
                                 f"{fld.source} (no deck-wide strip fits in it)")
    if opt.order not in ORDERS:
        raise CoverageInputError(f"order {opt.order!r}: one of {', '.join(ORDERS)}")
    if opt.turn not in TURNS:
        raise CoverageInputError(f"turn {opt.turn!r}: one of {', '.join(TURNS)}")
    if opt.turn == "fishtail" and not vehicle.reverse_turns:
        raise CoverageInputError("--turn fishtail reverses: the vehicle config does not allow "
                                 "it (vehicle.reverse_turns = false)")
    if opt.turn == "pivot" and not vehicle.pivot_turns:
        raise CoverageInputError("--turn pivot turns on the spot: the vehicle config does not "
                                 "allow it (vehicle.pivot_turns = false)")
    if opt.corners not in CORNERS:
        raise CoverageInputError(f"corners {opt.corners!r}: one of {', '.join(CORNERS)}")
    if opt.corners == "pivot" and not vehicle.pivot_turns:
        raise CoverageInputError("--corners pivot turns on the spot: the vehicle config does "
                                 "not allow it (vehicle.pivot_turns = false)")
    if opt.headlands is not None and not 0 <= opt.headlands <= 100:
        raise CoverageInputError(f"headlands {opt.headlands}: 0..100")
    for name, p in (("start", opt.start), ("end", opt.end)):
        if p is not None and not fld.boundary.contains(shapely.Point(p)):
            raise CoverageInputError(f"{name} ({p[0]:g}, {p[1]:g}) is outside the field")


class _Planner:
    def __init__(self, fld: Field, vehicle: VehicleConfig, opt: CoverageOptions):
        _check(opt, vehicle, fld)
        self.field = fld
        self.vehicle = vehicle
        self.opt = opt
        self.machine = Machine(opt.width_m, opt.overlap_m, vehicle.half_width_m,
                               vehicle.min_turn_radius_m, opt.margin_m)
        self.model = FieldModel(fld, self.machine)
        if self.model.drivable.is_empty:
            raise InfeasibleError(
                f"the machine does not fit anywhere in the field: its footprint needs "
                f"{2 * self.machine.reach_m:.2f} m clear (vehicle half width "
                f"{vehicle.half_width_m:g} m, deck {opt.width_m:g} m)")
        self.speeds = Speeds(opt.speed_mps, min(opt.turn_speed_mps, self._curve_speed()),
                             opt.reverse_speed_mps, opt.transit_speed_mps, opt.yaw_rate_rps,
                             opt.direction_change_s)
        self.policy = TurnPolicy(opt.turn, vehicle.reverse_turns, vehicle.pivot_turns)
        grid = rasterise(fld.boundary, [z.area for z in self.model.zones],
                         opt.grid_resolution_m, fld.origin, fld.source)
        inflation = max(0.0, self.machine.reach_m - 0.5 * opt.grid_resolution_m)
        options = PlanOptions(inflation_m=0.0, min_turn_radius_m=vehicle.min_turn_radius_m,
                              nominal_speed_mps=opt.transit_speed_mps,
                              max_lateral_accel_mps2=vehicle.max_lateral_accel_mps2)
        self.linker = Linker(self.model, self.policy, self.speeds, grid.inflated(inflation),
                             options)
        self.build = Build()
        self.shared = Shared()  # by the routes of every angle tried
        self.laid = Layouts(self.machine)  # the cells and lanes of every angle tried

    def _curve_speed(self) -> float:
        r = self.vehicle.min_turn_radius_m
        return math.sqrt(self.vehicle.max_lateral_accel_mps2 * r) if r > 0 else 0.2

    # ------------------------------------------------------------------ turn estimates

    def _jump(self) -> int:
        """Fewest lanes apart that a plain U-turn joins (lanes 2R apart)."""
        return max(1, math.ceil(2.0 * self.machine.radius_m / self.machine.spacing_m - 1e-9))

    def _turn_time(self, lanes_apart: int) -> float:
        """Time of the turn between antiparallel lanes ``lanes_apart`` apart, in free space."""
        off = lanes_apart * self.machine.spacing_m
        a, b = Pose(0.0, 0.0, 0.0), Pose(0.0, off, math.pi)
        r = self.machine.radius_m
        s = self.speeds
        options = [t.motions for t in dubins(a, b, r)]
        if self.policy.reverse and self.policy.close in ("auto", "fishtail"):
            ft = fishtail(a, b, r)
            if ft is not None:
                options.append(ft.motions)
        if self.policy.pivot and self.policy.close in ("auto", "pivot") and off < 2 * r:
            options.append(pivot_link(a, b).motions)
        if self.policy.close == "omega":
            options = [t.motions for t in dubins(a, b, r)]
        return min(self.linker.time(m, s.turn) for m in options)

    def _turn_depth(self, order_name: str) -> float:
        """How far beyond a lane end the turns of this order reach (centre line + reach)."""
        m = self.machine
        r, p, reach = m.radius_m, m.spacing_m, m.reach_m
        if order_name == "snake" or p >= 2 * r:
            return r + reach
        if self.policy.pivot and self.policy.close in ("auto", "pivot"):
            return reach
        if self.policy.reverse and self.policy.close in ("auto", "fishtail"):
            return r + reach
        h = math.sqrt(max(0.0, 4 * r * r - (0.5 * p + r) ** 2))
        return h + r + reach

    def _order_name(self, n: int) -> str:
        if self.opt.order != "auto":
            return self.opt.order
        jump = self._jump()
        if jump <= 1 or n <= 1:
            return "boustrophedon"
        snake_t = sum(self._turn_time(j) for j in order.jumps(order.snake(n, jump)))
        bous_t = (n - 1) * self._turn_time(1)
        return "snake" if snake_t <= bous_t else "boustrophedon"

    # ------------------------------------------------------------------ plan

    def plan(self) -> Mission:
        m = self.machine
        order_hint = "snake" if self.opt.order == "auto" else self.opt.order
        if self.opt.headlands is not None:
            passes = self.opt.headlands
        else:
            passes = max(1, math.ceil(self._turn_depth(order_hint) / m.spacing_m - 1e-9))
        pivots = self.vehicle.pivot_turns and self.opt.corners != "round"
        ring_list = headland.rings(self.model, passes, pivots)
        loops: list[Loop | Pass] = []
        for ring in ring_list:
            for coords, corners in zip(ring.loops, ring.pivots, strict=True):
                if self.model.all_inside(coords[:, 0], coords[:, 1]):
                    loops.append(Loop(len(loops), ring.k, coords[:, 0], coords[:, 1],
                                      corners))
                    continue
                # squeezed between a keep-out and the boundary or another obstacle: the
                # parts that fit are open passes; what the rest would mow is left to the lanes
                for piece in headland.open_passes(self.model, coords):
                    loops.append(Pass(len(loops), ring.k, piece[:, 0], piece[:, 1]))
        if passes > 0 and not ring_list:
            raise InfeasibleError(
                f"no headland ring fits: a ring needs the field at least "
                f"{2 * (m.reach_m + m.radius_m):.1f} m wide everywhere it goes (turning radius "
                f"{m.radius_m:g} m from vehicle.min_turn_radius_m, footprint {m.reach_m:.2f} m); "
                "try --headlands 0 with vehicle.pivot_turns or vehicle.reverse_turns")
        rest = headland.remainder(self.model, ring_list[0].inside if ring_list else None,
                                  [np.column_stack((lp.x, lp.y)) for lp in loops])
        self.passes = passes
        alleys, open_area = self._alley_cells(rest)
        best: tuple[float, Mission, Build, float] | None = None
        failed: InfeasibleError | None = None
        planned: set[tuple[tuple[float, bytes], ...]] = set()
        own = self.build  # the planner's warnings, before any route's
        for theta, own_axes in self._angles(open_area):
            self.angle, self.build = theta, own
            cells = self._cells(alleys, open_area, theta, own_axes)
            same = tuple((c.angle, c.polygon.wkb) for c in cells)
            if same in planned:  # (no cell took its own axis: the same cells again)
                continue
            planned.add(same)
            try:  # (given up as soon as it takes longer than the best so far)
                mission = self._assemble(loops, cells, None if best is None else best[0])
            except InfeasibleError as e:
                failed = failed or e
                continue
            except SlowerError:
                continue
            # the objective: the whole mission's time, as the report computes it
            t = time_s(mission.segments)
            if best is None or t < best[0]:
                best = (t, mission, self.build, theta)
        if best is None:
            assert failed is not None
            raise failed
        _, mission, self.build, self.angle = best
        return mission

    def _angles(self, region: BaseGeometry) -> list[tuple[float, bool]]:
        """The open cells' angles to plan the whole mission with, and whether each cell may
        take its own long axis: the one fixed angle asked for, or (``auto``) the
        AUTO_CANDIDATES best of the angle search (those within AUTO_WITHIN of its best;
        cells on their own axes where faster) and the fixed alternatives (0 degrees, the
        longest edge, the rows), so that ``auto`` is never slower than any of those."""
        opt = self.opt
        if opt.angle == "deg":
            assert opt.angle_deg is not None
            return [(math.radians(opt.angle_deg) % math.pi, False)]
        if opt.angle == "rows":
            if not self.model.blocks:
                raise CoverageInputError(f"--angle rows: {self.field.source} has no tree rows "
                                         "(two or more parallel rows of trees or lines)")
            return [(self._rows_angle(), False)]
        if opt.angle == "edge":
            return [(cellmod.longest_edge(self.field.boundary), False)]
        searched = angle_candidates(region, self.model, self.speeds.mow, self._angle_turn_s(),
                                    self.laid)
        fixed = [0.0, cellmod.longest_edge(self.field.boundary)]
        if self.model.blocks:
            fixed.append(self._rows_angle())
        out: list[tuple[float, bool]] = []
        # the search's best first: a candidate is given up once it is slower than the best
        # (a later one only where the search finds it about as fast: a whole mission costs)
        tried = [(a, True) for a, t in searched[:AUTO_CANDIDATES]
                 if t <= searched[0][1] * (1.0 + AUTO_WITHIN)]
        for cand in tried[:1] + [(a, False) for a in fixed] + tried[1:]:
            if all(abs(cand[0] - a) > 1e-9 or cand[1] != own for a, own in out):
                out.append(cand)
        return out

    def _rows_angle(self) -> float:
        return max(self.model.blocks, key=lambda b: b.hull.area).direction

    def _angle_turn_s(self) -> float:
        jump = self._jump()
        if self.opt.order == "boustrophedon":
            return self._turn_time(1)
        return self._turn_time(jump)

    def _alley_cells(self, rest: BaseGeometry) -> tuple[list[Cell], BaseGeometry]:
        """The blocks' alley cells (lanes along the rows, whatever the angle) and the open
        area left for lanes at the chosen angle."""
        model = self.model
        out: list[Cell] = []
        open_area = rest
        in_blocks = {id(z) for b in model.blocks for z in b.rows}
        walls = [z.area for z in model.zones
                 if z.kind == "wall" or (z.kind == "row" and id(z) not in in_blocks)]
        if walls:
            open_area = open_area.difference(shapely.union_all(walls))
        for b in model.blocks:
            # the alleys of a block are one cell: its lanes in offset order across the rows,
            # so that the order can skip to another alley where a U-turn needs the room
            # opened by ALLEY_SLIVER_M: the hull's edges pass the rows' ends, which differ
            # by centimetres, and the slivers between would join the alleys into cells that
            # span rows (with lanes placed across the rows, not in the alleys)
            alleys = b.hull.difference(shapely.union_all([z.area for z in b.rows])) \
                .buffer(-ALLEY_SLIVER_M).buffer(ALLEY_SLIVER_M)
            lanes = [ln for c in self.laid.cells(alleys, b.direction)
                     for ln in self.laid.lanes(c, b.direction)]
            out.append(self._cell(len(out), alleys, b.direction, lanes))
        return out, open_area

    def _cells(self, alleys: list[Cell], open_area: BaseGeometry, theta: float,
               own_axes: bool) -> list[Cell]:
        out = list(alleys)
        for c in self.laid.cells(open_area, theta):
            for along, piece in self._corridors(c, theta):
                for angle, sub in (self._cell_angles(piece, along) if own_axes and
                                   along == theta else [(along, piece)]):
                    out.append(self._cell(len(out), sub, angle))
        # a cell too small for one deck-wide pass is left (its area counts as missed)
        return [c for c in out if c.lanes and c.polygon.area >= 2.0 * self.machine.width_m ** 2]

    def _corridors(self, cell: BaseGeometry, theta: float
                   ) -> list[tuple[float, BaseGeometry]]:
        """The cell at ``theta``, but its corridors across the lanes taken out: where the
        lanes at ``theta`` have no room for a turn at either end (a corridor between the
        boundary's headland and an obstacle's, narrower than the rings both want), the
        lanes run along the corridor (its own long axis) instead of being left."""
        lanes = self.laid.lanes(cell, theta)
        boxed = [ln for ln, b in zip(lanes, boxed_in(self.model, lanes), strict=True) if b]
        if not boxed:
            return [(theta, cell)]
        half = 0.5 * self.machine.width_m
        strips = shapely.union_all([shapely.LineString([ln.a, ln.b]).buffer(
            half, cap_style="flat") for ln in boxed])
        out: list[tuple[float, BaseGeometry]] = []
        taken = []
        for piece in cellmod.polygons(cell.intersection(strips)):
            along = cellmod.long_axis(piece)
            if abs(math.remainder(along - theta, math.pi)) < math.radians(CORRIDOR_DEG) or \
                    piece.area < 2.0 * self.machine.width_m ** 2:
                continue
            taken.append(piece)
            out += [(along, sub) for sub in self.laid.cells(piece, along)]
        if not taken:
            return [(theta, cell)]
        rest = cell.difference(shapely.union_all(taken))
        return [(theta, sub) for sub in self.laid.cells(rest, theta)] + out

    def _cell_angles(self, cell: BaseGeometry, theta: float
                     ) -> list[tuple[float, BaseGeometry]]:
        """The cell at the global angle, or at its own long axis when faster."""
        turn_s = self._angle_turn_s()
        own = cellmod.long_axis(cell)
        best = min((theta, own, (theta + 0.5 * math.pi) % math.pi),
                   key=lambda a: lanes_s(cell, a, self.model, self.speeds.mow, turn_s,
                                         self.laid))
        if best == theta:
            return [(theta, cell)]
        return [(best, sub) for sub in self.laid.cells(cell, best)]

    def _cell(self, index: int, polygon: BaseGeometry, angle: float,
              lanes: list[Lane] | None = None) -> Cell:
        if lanes is None:
            lanes = self.laid.lanes(polygon, angle)
        # a lane shorter than the turning diameter (in a sharp corner of a cell) cannot be
        # joined to the next by a forward turn: left to the headland (counted as missed)
        shortest = 0.0 if self.policy.pivot else 2.0 * self.machine.radius_m
        lanes = [ln for ln in lanes if ln.length >= shortest]
        lanes.sort(key=lambda ln: (round(ln.offset, 6), ln.a[0]))
        name = self._order_name(len(lanes))
        seq = order.snake(len(lanes), self._jump()) if name == "snake" \
            else order.boustrophedon(len(lanes))
        return Cell(index, polygon, angle, lanes, seq)

    # ------------------------------------------------------------------ assembly

    def _assemble(self, loops: list[Loop | Pass], cells: list[Cell],
                  bound_s: float | None = None) -> Mission:
        opt = self.opt
        if not loops and not cells:
            raise InfeasibleError("nothing to mow: no headland ring and no lane fits")
        start, end = opt.start or self.field.start, opt.end or self.field.goal
        rings: dict[int, list[Loop | Pass]] = {}
        for lp in loops:
            rings.setdefault(lp.ring, []).append(lp)
        # headland first: from the boundary inwards; last: from the inside out to the boundary
        headland = [rings[k] for k in sorted(rings, reverse=not opt.headland_first)]
        router = Router(self.model, self.linker, self.speeds, start, end, self.shared)
        build = router.route(cells, headland, opt.headland_first, bound_s)
        build.warnings[:0] = self.build.warnings
        self.build = build
        if not any(s.deck for s in build.segments):
            raise InfeasibleError("no lane or headland pass could be joined to the mission")
        if build.turns_tried and build.turns_failed == build.turns_tried:
            raise InfeasibleError(self._no_turn_message())
        return Mission(tuple(build.segments), self.field.origin, self._field_info(),
                       self._planner_info(cells), {})

    def _no_turn_message(self) -> str:
        m = self.machine
        return (f"no allowed turn fits between the lanes: a U-turn of radius {m.radius_m:g} m "
                f"(vehicle.min_turn_radius_m) reaches {m.radius_m + m.reach_m:.1f} m beyond the "
                f"lane ends and joins lanes {2 * m.radius_m:g} m apart; allow turning on the "
                "spot (vehicle.pivot_turns) or reversing (vehicle.reverse_turns), or give more "
                "headland passes (--headlands)")

    def _field_info(self) -> dict[str, Any]:
        f, model = self.field, self.model
        return {"source": f.source, "sha256": f.sha256, "name": f.name,
                "area_m2": round(f.area_m2, 3), "mowable_m2": round(model.mowable.area, 3),
                "buffers_m2": round(model.buffers.area, 3), "gaps_m2": round(model.gaps.area, 3)}

    def _planner_info(self, cells: list[Cell]) -> dict[str, Any]:
        opt, m = self.opt, self.machine
        return {"name": "coverage", "deck_width_m": m.width_m, "overlap_m": m.overlap_m,
                "spacing_m": m.spacing_m, "headlands": self.passes,
                "headland_first": opt.headland_first, "angle": opt.angle,
                "angle_deg": round(math.degrees(self.angle), 3),
                "cell_angles_deg": [round(math.degrees(c.angle), 3) for c in cells],
                "order": opt.order, "turn": opt.turn, "min_turn_radius_m": m.radius_m,
                "reach_m": m.reach_m, "margin_m": m.margin_m,
                "pivot_turns": self.vehicle.pivot_turns,
                "reverse_turns": self.vehicle.reverse_turns,
                "speeds_mps": {"mow": self.speeds.mow, "turn": self.speeds.turn,
                               "reverse": self.speeds.reverse,
                               "transit": self.speeds.transit},
                "cells": len(cells)}
