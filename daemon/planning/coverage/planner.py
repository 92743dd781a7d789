"""Coverage planning: a field and a machine in, a mission out.

1. the field model (:mod:`.region`): buffers, mowable and drivable regions, obstacle classes;
2. headland rings (:mod:`.headland`), as many as the turns need unless given;
3. what the rings leave is cut into cells (:mod:`.cells`): the alleys of each block of tree
   rows (lanes along the rows), and the open area around obstacles that split lanes, at the
   chosen angle (``auto``: brute force against :func:`.lanes.estimate_s`, then each cell
   may take its own long axis when that is estimated faster);
4. each cell's lanes (:mod:`.lanes`), clipped where the machine fits, small obstacles passed
   with a detour; ordered snake or boustrophedon (:mod:`.order`);
5. the cells ordered by the ant colony, the headland first or last;
6. every join a link that fits (:mod:`.links`): turns, detours, transits (IA*); a lane end
   whose turn does not fit is shortened step by step until one does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.config import VehicleConfig
from daemon.planning.coverage import cells as cellmod
from daemon.planning.coverage import headland, order
from daemon.planning.coverage.lanes import Lane, best_angle, cell_lanes, estimate_s
from daemon.planning.coverage.links import Link, Linker, Speeds, TurnPolicy
from daemon.planning.coverage.mission import Mission, Segment
from daemon.planning.coverage.motion import (
    Motion,
    Pose,
    Run,
    dubins,
    fishtail,
    pivot_link,
    s_curve,
    sample,
)
from daemon.planning.coverage.region import CLEAR_M, FieldModel, Machine
from daemon.planning.coverage.report import CoverageReport, evaluate, missed_patches
from daemon.planning.fields import Field
from daemon.planning.maps import rasterise
from daemon.planning.planner import PlanError, PlanOptions, compiling, warm_up

Point = tuple[float, float]
ORDERS = ("auto", "snake", "boustrophedon")
TURNS = ("auto", "omega", "fishtail", "pivot")
ENTRY_LEADS_M = (0.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0)  # entering a loop this far along it
TRIM_STEP_M = 0.5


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
    headland_first: bool = False  # mown last by default: the turns run over it first
    margin_m: float = 0.3  # keep-out buffer beyond obstacles for the deck's edge
    speed_mps: float = 0.5  # mowing
    turn_speed_mps: float = 0.5
    reverse_speed_mps: float = 0.3
    transit_speed_mps: float = 1.0
    yaw_rate_rps: float = 0.5  # on the spot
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


@dataclass
class _Lane:
    """A lane as driven: from ``start`` along ``heading``; mowable pieces [s0, s1]."""

    start: Point
    heading: float
    pieces: list[tuple[float, float]]

    def pose(self, s: float) -> Pose:
        c, n = math.cos(self.heading), math.sin(self.heading)
        return Pose(self.start[0] + s * c, self.start[1] + s * n, self.heading)

    @property
    def first(self) -> Pose:
        return self.pose(self.pieces[0][0])

    @property
    def last(self) -> Pose:
        return self.pose(self.pieces[-1][1])


@dataclass
class _Cell:
    index: int
    polygon: BaseGeometry
    angle: float
    lanes: list[Lane]
    sequence: list[int]


@dataclass
class _Loop:
    index: int
    ring: int
    x: np.ndarray  # closed: last point == first
    y: np.ndarray


@dataclass
class _Build:
    segments: list[Segment] = field(default_factory=list)
    links: int = 0
    warnings: list[str] = field(default_factory=list)
    turns_tried: int = 0
    turns_failed: int = 0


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
    report = evaluate(mission, planner.model)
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
        self.build = _Build()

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
        ring_list = headland.rings(self.model, passes)
        loops: list[_Loop] = []
        for ring in ring_list:
            for coords in ring.loops:
                if not self.model.all_inside(coords[:, 0], coords[:, 1]):
                    # squeezed between a keep-out and the boundary or another obstacle:
                    # the loop does not fit; what it would mow is left to the lanes
                    self.build.warnings.append(f"headland ring {ring.k}: a loop does not fit "
                                               "(too close to an obstacle): left to the lanes")
                    continue
                loops.append(_Loop(len(loops), ring.k, coords[:, 0], coords[:, 1]))
        if passes > 0 and not ring_list:
            raise InfeasibleError(
                f"no headland ring fits: a ring needs the field at least "
                f"{2 * (m.reach_m + m.radius_m):.1f} m wide everywhere it goes (turning radius "
                f"{m.radius_m:g} m from vehicle.min_turn_radius_m, footprint {m.reach_m:.2f} m); "
                "try --headlands 0 with vehicle.pivot_turns or vehicle.reverse_turns")
        rest = headland.remainder(self.model, ring_list[0].inside if ring_list else None,
                                  [np.column_stack((lp.x, lp.y)) for lp in loops])
        cells = self._cells(rest)
        self.passes = passes
        return self._assemble(loops, cells)

    def _global_angle(self, region: BaseGeometry) -> float:
        opt = self.opt
        if opt.angle == "deg":
            assert opt.angle_deg is not None
            return math.radians(opt.angle_deg) % math.pi
        if opt.angle == "rows":
            if not self.model.blocks:
                raise CoverageInputError(f"--angle rows: {self.field.source} has no tree rows "
                                         "(two or more parallel rows of trees or lines)")
            return max(self.model.blocks, key=lambda b: b.hull.area).direction
        if opt.angle == "edge":
            return cellmod.longest_edge(self.field.boundary)
        return best_angle(region, self.model, self.speeds.mow, self._angle_turn_s())

    def _angle_turn_s(self) -> float:
        jump = self._jump()
        if self.opt.order == "boustrophedon":
            return self._turn_time(1)
        return self._turn_time(jump)

    def _cells(self, rest: BaseGeometry) -> list[_Cell]:
        model = self.model
        out: list[_Cell] = []
        open_area = rest
        in_blocks = {id(z) for b in model.blocks for z in b.rows}
        walls = [z.area for z in model.zones
                 if z.kind == "wall" or (z.kind == "row" and id(z) not in in_blocks)]
        blocks = model.blocks
        if walls:
            open_area = open_area.difference(shapely.union_all(walls))
        for b in blocks:
            # the alleys of a block are one cell: its lanes in offset order across the rows,
            # so that the order can skip to another alley where a U-turn needs the room
            alleys = b.hull.difference(shapely.union_all([z.area for z in b.rows]))
            lanes = [ln for c in cellmod.decompose(alleys, b.direction)
                     for ln in cell_lanes(c, b.direction, self.machine)]
            out.append(self._cell(len(out), alleys, b.direction, lanes))
        theta = self._global_angle(open_area)
        self.angle = theta
        for c in cellmod.decompose(open_area, theta):
            for angle, sub in self._cell_angles(c, theta):
                out.append(self._cell(len(out), sub, angle))
        # a cell too small for one deck-wide pass is left (its area counts as missed)
        return [c for c in out if c.lanes and c.polygon.area >= 2.0 * self.machine.width_m ** 2]

    def _cell_angles(self, cell: BaseGeometry, theta: float
                     ) -> list[tuple[float, BaseGeometry]]:
        """The cell at the global angle, or (auto) at its own long axis when faster."""
        if self.opt.angle != "auto":
            return [(theta, cell)]
        turn_s = self._angle_turn_s()
        own = cellmod.long_axis(cell)
        best = min((theta, own, (theta + 0.5 * math.pi) % math.pi),
                   key=lambda a: estimate_s(cell, a, self.model, self.speeds.mow, turn_s))
        if best == theta:
            return [(theta, cell)]
        return [(best, sub) for sub in cellmod.decompose(cell, best)]

    def _cell(self, index: int, polygon: BaseGeometry, angle: float,
              lanes: list[Lane] | None = None) -> _Cell:
        if lanes is None:
            lanes = cell_lanes(polygon, angle, self.machine)
        # a lane shorter than the turning diameter (in a sharp corner of a cell) cannot be
        # joined to the next by a forward turn: left to the headland (counted as missed)
        shortest = 0.0 if self.policy.pivot else 2.0 * self.machine.radius_m
        lanes = [ln for ln in lanes if ln.length >= shortest]
        lanes.sort(key=lambda ln: (round(ln.offset, 6), ln.a[0]))
        name = self._order_name(len(lanes))
        seq = order.snake(len(lanes), self._jump()) if name == "snake" \
            else order.boustrophedon(len(lanes))
        return _Cell(index, polygon, angle, lanes, seq)

    # ------------------------------------------------------------------ lanes as driven

    def _oriented(self, lane: Lane, forward: bool) -> _Lane | None:
        a, b = (lane.a, lane.b) if forward else (lane.b, lane.a)
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
        line = shapely.LineString([a, b])
        inside = line.intersection(self.model.drivable_tolerant)
        pieces = []
        for part in getattr(inside, "geoms", [inside]):
            if part.geom_type != "LineString" or part.length < 0.05:
                continue
            s0, s1 = line.project(shapely.Point(part.coords[0])), \
                line.project(shapely.Point(part.coords[-1]))
            pieces.append((min(s0, s1), max(s0, s1)))
        if not pieces:
            return None
        pieces.sort()
        return _Lane(a, heading, pieces)

    # ------------------------------------------------------------------ assembly

    def _assemble(self, loops: list[_Loop], cells: list[_Cell]) -> Mission:
        opt = self.opt
        here: Pose | None = None
        start, end = opt.start or self.field.start, opt.end or self.field.goal
        order_cells = order.order_cells([(c.polygon.centroid.x, c.polygon.centroid.y)
                                         for c in cells], start, end)
        by_ring: list[_Loop] = sorted(loops, key=lambda lp: lp.ring)
        head_units: list[_Loop | _Cell] = list(by_ring)
        cell_units: list[_Loop | _Cell] = [cells[i] for i in order_cells]
        # headland first: from the boundary inwards; last: from the inside out to the boundary
        units = head_units + cell_units if opt.headland_first \
            else cell_units + head_units[::-1]
        if not units:
            raise InfeasibleError("nothing to mow: no headland ring and no lane fits")
        # a unit not reachable from where the machine is gets another try after the others
        # (from elsewhere); only what fails twice is left out
        todo = list(units)
        for attempt in range(2):
            later = []
            for unit in todo:
                origin = start if here is None else None
                reached, pose = self._drive_loop(unit, here, origin, attempt == 1) \
                    if isinstance(unit, _Loop) else \
                    self._drive_cell(unit, here, origin, attempt == 1)
                if reached:
                    here = pose
                else:
                    later.append(unit)
            todo = later
        if end is not None and here is not None:
            link = self.linker.transit(here, Pose(end[0], end[1], here.heading), free_end=True)
            if link is None:
                self.build.warnings.append(f"no transit to the end point {end}")
            else:
                self._emit_link("transit", link)
        if not any(s.deck for s in self.build.segments):
            raise InfeasibleError("no lane or headland pass could be joined to the mission")
        if self.build.turns_tried and self.build.turns_failed == self.build.turns_tried:
            raise InfeasibleError(self._no_turn_message())
        return Mission(tuple(self.build.segments), self.field.origin, self._field_info(),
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

    def _planner_info(self, cells: list[_Cell]) -> dict[str, Any]:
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

    # ------------------------------------------------------------------ emitting

    def _speed(self, kind: str, direction: str) -> float:
        s = self.speeds
        if direction == "pivot":
            return 0.0
        if direction == "reverse":
            return s.reverse
        return {"mow": s.mow, "headland": s.mow, "turn": s.turn, "transit": s.transit}[kind]

    def _emit_run(self, kind: str, run: Run, unit: int, shape: str = "",
                  deck: bool | None = None) -> None:
        if run.direction != "pivot" and run.length < 1e-3:
            return
        on = (kind in ("mow", "headland")) if deck is None else deck
        self.build.segments.append(Segment(
            kind, on and run.direction != "pivot", run.direction,
            self._speed(kind, run.direction), run, shape, unit,
            self.speeds.yaw_rate if run.direction == "pivot" else 0.0))

    def _emit_link(self, kind: str, link: Link, deck: bool = False) -> None:
        self.build.links += 1
        seg_kind = "mow" if deck else kind
        for run in link.runs:
            self._emit_run(seg_kind, run, self.build.links, link.shape, deck)

    def _link_to(self, here: Pose | None, start: Point | None, target: Pose,
                 iastar: bool = True) -> bool:
        """Transit from where the machine is (or the start point) to ``target``."""
        if here is None and start is None:
            return True
        if here is None:
            assert start is not None
            if not iastar:
                return False
            link = self.linker.transit(Pose(start[0], start[1], target.heading), target,
                                       free_start=True)
        else:
            if math.hypot(target.x - here.x, target.y - here.y) < 1e-6 and \
                    abs(math.remainder(target.heading - here.heading, 2 * math.pi)) < 1e-6:
                return True
            link = self.linker.transit(here, target, iastar=iastar)
        if link is None:
            return False
        self._emit_link("transit", link)
        return True

    # ------------------------------------------------------------------ a headland loop

    def _loop_run(self, lp: _Loop, entry: int) -> Run:
        x = np.concatenate((lp.x[entry:-1], lp.x[:entry + 1]))
        y = np.concatenate((lp.y[entry:-1], lp.y[:entry + 1]))
        return polyline_run(x, y)

    def _drive_loop(self, lp: _Loop, here: Pose | None, start: Point | None,
                    last: bool) -> tuple[bool, Pose | None]:
        xy = np.column_stack((lp.x[:-1], lp.y[:-1]))
        ref = (here.x, here.y) if here is not None else start
        nearest = 0 if ref is None else int(np.argmin(np.hypot(xy[:, 0] - ref[0],
                                                               xy[:, 1] - ref[1])))
        seg = np.hypot(np.diff(lp.x), np.diff(lp.y))
        along = np.concatenate(([0.0], np.cumsum(seg)))[:-1]
        perimeter = float(seg.sum())
        tries = [(lead, False) for lead in ENTRY_LEADS_M] + \
            [(lead, True) for lead in ENTRY_LEADS_M[::2]]
        for lead, iastar in tries:
            target_s = (along[nearest] + lead) % perimeter
            entry = int(np.searchsorted(along, target_s)) % len(xy)
            run = self._loop_run(lp, entry)
            if self._link_to(here, start, run.start, iastar):
                self._emit_pieces("headland", run, lp.index)
                return True, run.end
        if last:
            self.build.warnings.append(f"headland loop {lp.index} (ring {lp.ring}) is not "
                                       "reachable: left out")
        return False, here

    def _emit_pieces(self, kind: str, run: Run, unit: int) -> None:
        """A loop clipped where the machine does not fit, each piece ending CLEAR_M before
        the clip (room to link), the gaps bridged by transits."""
        ok = self.model.inside(run.x, run.y)
        if ok.all():
            self._emit_run(kind, run, unit)
            return
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            self.build.warnings.append(f"{kind} {unit}: no part of it fits")
            return
        breaks = np.flatnonzero(np.diff(idx) > 1)
        starts = np.concatenate(([idx[0]], idx[breaks + 1]))
        stops = np.concatenate((idx[breaks], [idx[-1]]))
        prev: Pose | None = None
        for a, b in zip(starts, stops, strict=True):
            s0, s1 = run.s[a], run.s[b]
            if a > 0:
                s0 += CLEAR_M
            if b < len(run.s) - 1:
                s1 -= CLEAR_M
            if s1 - s0 < 0.5:
                continue
            lo, hi = int(np.searchsorted(run.s, s0)), int(np.searchsorted(run.s, s1)) + 1
            piece = _slice(run, lo, min(hi, len(run.s)))
            if prev is not None:
                link = self.linker.transit(prev, piece.start)
                if link is None:
                    self.build.warnings.append(f"{kind} {unit}: a piece is not reachable")
                    continue
                self._emit_link("transit", link)
            self._emit_run(kind, piece, unit)
            prev = piece.end

    # ------------------------------------------------------------------ a cell

    def _variants(self, cell: _Cell) -> list[list[_Lane]]:
        out = []
        for seq in (cell.sequence, cell.sequence[::-1]):
            for first_forward in (True, False):
                driven = []
                for i, k in enumerate(seq):
                    ol = self._oriented(cell.lanes[k], first_forward == (i % 2 == 0))
                    if ol is not None:
                        driven.append(ol)
                if driven:
                    out.append(driven)
        return out

    def _escapable(self, p: Pose) -> bool:
        """A U-turn to one side or the other fits after ``p``: the machine can get away."""
        r = 2.0 * self.machine.radius_m
        for side in (1.0, -1.0):
            q = Pose(p.x - side * r * math.sin(p.heading), p.y + side * r * math.cos(p.heading),
                     p.heading + math.pi)
            if self.linker.turn(p, q) is not None:
                return True
        return False

    def _trim_ends(self, lanes: list[_Lane]) -> None:
        """Shorten the cell's first lane at its start and last lane at its end until the
        machine can arrive there and leave from there (an end against the boundary or an
        obstacle has no room for any turn)."""
        limit = self.machine.radius_m + self.machine.reach_m + 1.0
        first, last = lanes[0], lanes[-1]
        trim = 0.0
        while trim <= limit and first.pieces[0][1] - first.pieces[0][0] > 2 * TRIM_STEP_M:
            p = first.first
            if self._escapable(Pose(p.x, p.y, p.heading + math.pi)):
                break
            first.pieces[0] = (first.pieces[0][0] + TRIM_STEP_M, first.pieces[0][1])
            trim += TRIM_STEP_M
        trim = 0.0
        while trim <= limit and last.pieces[-1][1] - last.pieces[-1][0] > 2 * TRIM_STEP_M:
            if self._escapable(last.last):
                break
            last.pieces[-1] = (last.pieces[-1][0], last.pieces[-1][1] - TRIM_STEP_M)
            trim += TRIM_STEP_M

    def _drive_cell(self, cell: _Cell, here: Pose | None, start: Point | None,
                    last: bool) -> tuple[bool, Pose | None]:
        variants = self._variants(cell)
        for lanes in variants:
            self._trim_ends(lanes)
        ref = (here.x, here.y) if here is not None else start
        if ref is not None:
            variants.sort(key=lambda v: math.hypot(v[0].first.x - ref[0],
                                                   v[0].first.y - ref[1]))
        for lanes, iastar in [(v, False) for v in variants] + [(v, True) for v in variants]:
            if self._link_to(here, start, lanes[0].first, iastar):
                return True, self._lanes(cell, lanes)
        if last:
            self.build.warnings.append(f"cell {cell.index} is not reachable: left out")
        return False, here

    def _lanes(self, cell: _Cell, lanes: list[_Lane]) -> Pose:
        pending = lanes[0]
        for nxt in lanes[1:]:
            self.build.turns_tried += 1
            link = self._turn(pending, nxt)
            if link is None:
                link = self.linker.transit(pending.last, nxt.first)
                if link is None:
                    self.build.turns_failed += 1
                    self.build.warnings.append(f"cell {cell.index}: a lane could not be "
                                               "joined: left out")
                    continue
                self._emit_lane(pending, cell.index)
                self._emit_link("transit", link)
            else:
                self._emit_lane(pending, cell.index)
                self._emit_link("turn", link)
            pending = nxt
        self._emit_lane(pending, cell.index)
        return pending.last

    def _turn(self, a: _Lane, b: _Lane) -> Link | None:
        """The turn from lane a's end to lane b's start, shortening both ends if needed."""
        la, lb = a.pieces[-1][1] - a.pieces[-1][0], b.pieces[0][1] - b.pieces[0][0]
        limit = min(self.machine.radius_m + self.machine.reach_m + 1.0, 0.45 * min(la, lb))
        trim = 0.0
        while trim <= limit + 1e-9:
            pa = a.pose(a.pieces[-1][1] - trim)
            pb = b.pose(b.pieces[0][0] + trim)
            link = self.linker.turn(pa, pb)
            if link is not None:
                if trim > 0:
                    a.pieces[-1] = (a.pieces[-1][0], a.pieces[-1][1] - trim)
                    b.pieces[0] = (b.pieces[0][0] + trim, b.pieces[0][1])
                return link
            trim += TRIM_STEP_M
        return None

    def _emit_lane(self, lane: _Lane, unit: int) -> None:
        prev_end: float | None = None
        pieces = lane.pieces
        i = 0
        while i < len(pieces):
            s0, s1 = pieces[i]
            if prev_end is not None:
                link = self._detour(lane, prev_end, s0, s1)
                if link is not None:
                    bridge, resume = link
                    self._emit_link("mow", bridge, deck=True)
                    s0 = resume
                else:
                    t = self.linker.transit(lane.pose(prev_end), lane.pose(s0))
                    if t is None:
                        self.build.warnings.append(f"cell {unit}: a lane piece is not "
                                                   "reachable: left out")
                        i += 1
                        continue
                    self._emit_link("transit", t)
            if s1 - s0 > 1e-3:
                run = sample(lane.pose(s0), [Motion(s1 - s0)])[0]
                self._emit_run("mow", run, unit)
            prev_end = s1
            i += 1

    def _detour(self, lane: _Lane, gap_start: float, gap_end: float, piece_end: float
                ) -> tuple[Link, float] | None:
        """A bump from before the gap to after it: (link, where mowing resumes)."""
        last = self.build.segments[-1] if self.build.segments else None
        if last is None or last.kind != "mow" or last.run.length <= 0:
            return None
        r = self.machine.radius_m
        for shift in np.arange(0.5, 2.0 * r + 1e-9, 0.25):
            run_in = self._s_run(float(shift))
            begin = gap_start - run_in - 0.1
            resume = gap_end + run_in + 0.1
            if begin < gap_start - last.run.length or resume > piece_end:
                continue
            link = self.linker.detour(lane.pose(begin), resume - begin, float(shift))
            if link is not None:
                self._shorten_last(gap_start - begin)
                return link, resume
        return None

    def _s_run(self, shift: float) -> float:
        return s_curve(shift, self.machine.radius_m)[1]

    def _shorten_last(self, by: float) -> None:
        seg = self.build.segments[-1]
        run = seg.run
        keep = run.length - by
        n = max(2, int(np.searchsorted(run.s, keep)) + 1)
        cut = Run(run.direction, run.x[:n].copy(), run.y[:n].copy(), run.heading[:n].copy(),
                  run.curvature[:n].copy(), run.s[:n].copy())
        c, s = math.cos(run.heading[0]), math.sin(run.heading[0])
        cut.x[-1] = run.x[0] + keep * c
        cut.y[-1] = run.y[0] + keep * s
        cut.s[-1] = keep
        self.build.segments[-1] = Segment(seg.kind, seg.deck, seg.direction, seg.speed_mps,
                                          cut, seg.shape, seg.unit, seg.yaw_rate_rps)


def _slice(run: Run, a: int, b: int) -> Run:
    return Run(run.direction, run.x[a:b], run.y[a:b], run.heading[a:b], run.curvature[a:b],
               run.s[a:b] - run.s[a])


def polyline_run(x: np.ndarray, y: np.ndarray) -> Run:
    """A forward run along a polyline: headings from the neighbouring chords, curvature from
    the turn between chords over their mean length (as the path file's check recomputes it)."""
    pts = shapely.segmentize(shapely.LineString(np.column_stack((x, y))), 0.5)
    c = np.asarray(pts.coords)
    d = np.diff(c, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    keep = np.concatenate(([True], seg > 1e-6))
    c = c[keep]
    d = np.diff(c, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading = np.empty(len(c))
    heading[0], heading[-1] = ang[0], ang[-1]
    heading[1:-1] = 0.5 * (ang[:-1] + ang[1:])
    k = np.zeros(len(c))
    k[1:-1] = np.diff(ang) / (0.5 * (seg[:-1] + seg[1:]))
    s = np.concatenate(([0.0], np.cumsum(seg)))
    return Run("forward", c[:, 0], c[:, 1], heading, k, s)
