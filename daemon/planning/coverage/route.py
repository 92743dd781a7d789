"""The route: every unit (a cell's lanes, a headland loop, an open headland pass) driven
once, in an order in which each can be reached and left.

A unit can be driven in several ways, its *variants*: a cell's lanes in their order or the
reverse, the first lane one way or the other (four entry corners); an open pass either way;
a loop entered anywhere.  Before anything is ordered, every variant's entry and exit are
checked: the machine must be able to leave the exit, that is a forward U-turn of the
turning radius fits there to one side or the other (or the vehicle may turn on the spot),
and, time reversed, to arrive at the entry.  Lane and pass ends are shortened in 0.5 m
steps until they can be (a lane that never can is left out of that variant), and a cell is
emitted only if the machine can leave where it really ends.  So no unit ends in a dead end,
which would leave every later unit unreachable.

Order: the cells by the ant colony (:func:`.order.order_units`) over the distances from each
cell's exits to the next one's entries, then each cell's variant by dynamic programming
along that order (the shortest sum of straight-line links); the headland ring by ring (from
the inside out when it is mown last), each ring's loops and passes nearest first.  Each unit
is then linked from where the machine is to its entry, by a Dubins link when one fits, else
by IA*; a unit none of whose variants can be linked is tried again after the others, and
what fails twice is left out with a warning.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import shapely
import shapely.affinity
from shapely.geometry.base import BaseGeometry

from daemon.core import metrics
from daemon.planning.coverage import order
from daemon.planning.coverage.cells import long_axis, polygons
from daemon.planning.coverage.lanes import Lane, cell_lanes, lane_offsets
from daemon.planning.coverage.links import Link, Linker, Speeds
from daemon.planning.coverage.mission import Segment
from daemon.planning.coverage.motion import Motion, Pose, Run, polyline_run, s_curve, sample
from daemon.planning.coverage.region import FieldModel
from daemon.planning.coverage.report import time_s

Point = tuple[float, float]
ENTRY_LEADS_M = (0.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0)  # entering a loop this far along it
TRIM_STEP_M = 0.5
TURN_LEADS = (0.5, 1.0, 2.0, 3.0)  # x R: straight on beyond a lane end before its turn
FAR_JOIN_R = 4.0  # x R: lanes this far apart that no turn joins may be joined by IA*
LOOKAHEAD = 3  # a unit's exit must lead to one of this many next units
MIN_PASS_M = 1.0  # an open pass shorter than this after its ends are trimmed is not driven
PATCH_MIN_M2 = 0.1  # unmown patches at least this large get a pass of their own
PATCH_THIN_M = 0.05  # slivers thinner than twice this are not worth one
PATCH_PASS_M = 0.5  # shortest pass over a patch
PATCH_WORTH = 0.25  # a patch pass mows at least this much new ground per m² it mows again
PATCH_KEEP_M2 = 1.0  # ... unless it mows at least this much new ground (m²)


@dataclass
class DrivenLane:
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
class Cell:
    index: int
    polygon: BaseGeometry
    angle: float
    lanes: list[Lane]
    sequence: list[int]


@dataclass
class Loop:
    """A closed headland loop (last point == first); ``pivots``: the vertices where the
    machine turns on the spot (a ring's corners, :mod:`.corners`)."""

    index: int
    ring: int
    x: np.ndarray
    y: np.ndarray
    pivots: tuple[int, ...] = ()


@dataclass
class Pass:
    """An open headland pass: the part of a loop that fits where the whole loop does not."""

    index: int
    ring: int
    x: np.ndarray
    y: np.ndarray


@dataclass
class Build:
    """Segments in driving order, and what went wrong while planning them."""

    segments: list[Segment] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    turns_tried: int = 0
    turns_failed: int = 0

    def add(self, other: Build) -> None:
        self.segments += other.segments
        self.warnings += other.warnings
        self.turns_tried += other.turns_tried
        self.turns_failed += other.turns_failed


@dataclass
class _Variant:
    """One way to drive a unit: its entry and exit, and (planned when it is chosen) the
    segments in between; ``exit`` is where the machine really ends."""

    entry: Pose
    exit: Pose
    make: Callable[[], tuple[Build, Pose]]
    mown: Run | None = None  # an open pass: what it drives


@dataclass
class _Unit:
    name: str
    variants: Callable[[Pose | None, Point | None], list[_Variant]]


@dataclass
class Shared:
    """What routes over the same field and loops can share (the planner's candidate
    angles): the headland loops' entries, where the machine fits along a lane, a cell's
    variants as they are driven (keyed by the cell: the alleys' cell is that of every
    angle, most open cells those of an angle tried with and without the cells' own axes),
    and the passes chosen over an unmown patch (keyed by the patch's and its nearest ring's
    exact geometry: most patches, in corners and between rings, are those of every angle);
    the links' ids, so that those of shared builds stay unique in a mission."""

    entries: dict[tuple[int, int], _Variant | None] = field(default_factory=dict)
    pieces: dict[tuple[Point, Point], list[tuple[float, float]]] = field(
        default_factory=dict)
    patches: dict[tuple[bytes, bytes], list[list[_Variant]]] = field(default_factory=dict)
    cells: dict[tuple, list[_Variant]] = field(default_factory=dict)  # a cell's variants
    links: itertools.count = field(default_factory=itertools.count)  # their ids (unique)


class SlowerError(Exception):
    """The route planned so far already takes longer than the bound (Router.route)."""


class Router:
    def __init__(self, model: FieldModel, linker: Linker, speeds: Speeds,
                 start: Point | None, end: Point | None, shared: Shared | None = None):
        """``shared``: what routes over the same loops share."""
        self.model = model
        self.machine = model.machine
        self.linker = linker
        self.speeds = speeds
        self.start = start
        self.end = end
        shared = Shared() if shared is None else shared
        self.link_ids = shared.links
        self._cells = shared.cells
        self._entries = shared.entries
        self._pieces = shared.pieces
        self._patches = shared.patches
        self.bound_s: float | None = None

    # ------------------------------------------------------------------ reachability

    def leaves(self, p: Pose) -> bool:
        """The machine can get away from ``p``."""
        return self.linker.turns_around(p)

    def arrives(self, p: Pose) -> bool:
        """The machine can get to ``p`` (time reversed: it could get away from there)."""
        return self.linker.turns_around(Pose(p.x, p.y, p.heading + math.pi))

    # ------------------------------------------------------------------ the route

    def route(self, cells: list[Cell], headland: list[list[Loop | Pass]],
              headland_first: bool, bound_s: float | None = None) -> Build:
        """Drive the cells and the headland rings (``headland``: ring by ring, in the order
        they are mown) into one build.  Raises SlowerError as soon as what is planned takes
        longer than ``bound_s`` (a route of another angle that is faster is known)."""
        self.bound_s = bound_s
        out = Build()
        variants = {c.index: self._shared_variants(c) for c in cells}
        for c in cells:
            if not variants[c.index]:
                out.warnings.append(f"cell {c.index}: no lane of it can be both reached and "
                                    "left: left out")
        usable = [c for c in cells if variants[c.index]]
        cell_units = [self._cell_unit(c, variants[c.index], k)
                      for c, k in self._cell_order(usable, variants)]
        rings = [([self._headland_unit(u) for u in ring], True) for ring in headland]
        cell_stage = [(cell_units, False)]
        stages = rings + cell_stage if headland_first else cell_stage + rings
        here: Pose | None = None
        deferred: list[_Unit] = []
        for i, (units, nearest_first) in enumerate(stages):
            later = [u for following, _ in stages[i + 1:] for u in following]
            here = self._drive_stage(out, units, here, nearest_first, deferred, later,
                                     last=False)
        here = self._drive_stage(out, deferred, here, False, [], [], last=True)
        here = self._patch_up(out, here)
        if self.end is not None and here is not None:
            link = self.linker.transit(here, Pose(self.end[0], self.end[1], here.heading),
                                       free_end=True)
            if link is None:
                out.warnings.append(f"no transit to the end point {self.end}")
            else:
                self._emit_link(out, "transit", link)
        return out

    def _drive_stage(self, out: Build, units: list[_Unit], here: Pose | None,
                     nearest_first: bool, deferred: list[_Unit], later: list[_Unit],
                     last: bool) -> Pose | None:
        """Drive ``units`` (the nearest first, or in their order); ``later``: the units of
        the stages after this one."""
        todo = list(units)
        while todo:
            if nearest_first and here is not None:
                at = here
                todo.sort(key=lambda u: _nearest(u.variants(at, None), at))
            unit = todo.pop(0)
            reached = self._drive(out, unit, here, todo + later)
            if self.bound_s is not None and time_s(out.segments) > self.bound_s:
                raise SlowerError
            if reached is None:
                if last:
                    out.warnings.append(f"{unit.name} is not reachable: left out")
                else:
                    deferred.append(unit)
            else:
                here = reached
        return here

    def _drive(self, out: Build, unit: _Unit, here: Pose | None, rest: list[_Unit]
               ) -> Pose | None:
        """Link to the first variant of ``unit`` that can be reached and left, drive it;
        the pose it ends in, or None.  ``rest``: the units still to drive, in order."""
        start = self.start if here is None else None
        options = unit.variants(here, start)
        for iastar in (False, True):
            for v in options:
                ok, link = self._reach(here, start, v.entry, iastar)
                if not ok:
                    continue
                build, end = v.make()
                # never emitted where it would end in a dead end: the machine must be able
                # to turn round there, and to get to one of the next units (or the end)
                if not build.segments or not self.leaves(end) or not self._goes_on(end, rest):
                    continue
                if link is not None:
                    self._emit_link(out, "transit", link)
                out.add(build)
                return end
        return None

    def _goes_on(self, p: Pose, rest: list[_Unit]) -> bool:
        """From ``p`` the machine can get to one of the next LOOKAHEAD units (their two
        nearest entries), or to the end point when none is left."""
        if not rest:
            return self.end is None or self.linker.transit(
                p, Pose(self.end[0], self.end[1], p.heading), free_end=True) is not None
        targets = [v.entry for u in rest[:LOOKAHEAD] for v in u.variants(p, None)[:2]]
        # a Dubins link to any first, IA* (which costs) to the nearest two
        return not targets or any(self._reach(p, None, t, False)[0] for t in targets) \
            or any(self._reach(p, None, t, True)[0] for t in targets[:2])

    def _reach(self, here: Pose | None, start: Point | None, target: Pose,
               iastar: bool) -> tuple[bool, Link | None]:
        """Whether ``target`` can be reached from where the machine is (or the start point),
        and the transit that does (None: none needed)."""
        if here is None:
            if start is None:
                return True, None
            if not iastar:
                return False, None
            link = self.linker.transit(Pose(start[0], start[1], target.heading), target,
                                       free_start=True)
            return link is not None, link
        if math.hypot(target.x - here.x, target.y - here.y) < 1e-6 and \
                abs(math.remainder(target.heading - here.heading, 2 * math.pi)) < 1e-6:
            return True, None
        link = self.linker.transit(here, target, iastar=iastar)
        return link is not None, link

    # ------------------------------------------------------------------ cells

    def _shared_variants(self, cell: Cell) -> list[_Variant]:
        """The cell's variants, worked out (and each driven) once for all routes."""
        key = (cell.index, cell.polygon.wkb, cell.angle, tuple(cell.lanes),
               tuple(cell.sequence))
        if key not in self._cells:
            self._cells[key] = self._cell_variants(cell)
        return self._cells[key]

    def _cell_variants(self, cell: Cell) -> list[_Variant]:
        out = []
        for seq in (cell.sequence, cell.sequence[::-1]):
            for first_forward in (True, False):
                lanes = []
                for i, k in enumerate(seq):
                    driven = self._oriented(cell.lanes[k], first_forward == (i % 2 == 0))
                    if driven is not None:
                        lanes.append(driven)
                count = len(lanes)
                if self._trim_ends(lanes):
                    out.append(_Variant(lanes[0].first, lanes[-1].last, _once(partial(
                        self._lanes, cell, lanes, count - len(lanes)))))
        return out

    def _cell_unit(self, cell: Cell, variants: list[_Variant], preferred: int) -> _Unit:
        def ranked(here: Pose | None, start: Point | None) -> list[_Variant]:
            rest = [v for i, v in enumerate(variants) if i != preferred]
            ref = (here.x, here.y) if here is not None else start
            if ref is not None:
                rest.sort(key=lambda v: math.hypot(v.entry.x - ref[0], v.entry.y - ref[1]))
            return [variants[preferred], *rest]
        return _Unit(f"cell {cell.index}", ranked)

    def _cell_order(self, cells: list[Cell], variants: dict[int, list[_Variant]]
                    ) -> list[tuple[Cell, int]]:
        """The cells' order (ant colony over exit-to-entry distances) and each one's
        variant (dynamic programming along that order)."""
        if not cells:
            return []
        entries = [np.array([(v.entry.x, v.entry.y) for v in variants[c.index]])
                   for c in cells]
        exits = [np.array([(v.exit.x, v.exit.y) for v in variants[c.index]]) for c in cells]
        n = len(cells)
        dist = np.full((n + 2, n + 2), 1e-3)
        for i in range(n):
            for j in range(n):
                if i != j:
                    dist[i + 1, j + 1] = _gap(exits[i], entries[j]).min()
            if self.start is not None:
                dist[0, i + 1] = _gap(np.array([self.start]), entries[i]).min()
            if self.end is not None:
                dist[i + 1, n + 1] = _gap(exits[i], np.array([self.end])).min()
        seq = order.order_units(dist)
        # dynamic programming over the variants along ``seq``
        first = entries[seq[0]]
        cost = _gap(np.array([self.start]), first)[0] if self.start is not None \
            else np.zeros(len(first))
        back: list[np.ndarray] = []
        for a, b in itertools.pairwise(seq):
            step = cost[:, None] + _gap(exits[a], entries[b])
            back.append(np.argmin(step, axis=0))
            cost = step.min(axis=0)
        if self.end is not None:
            cost = cost + _gap(exits[seq[-1]], np.array([self.end]))[:, 0]
        picks = [int(np.argmin(cost))]
        for b in reversed(back):
            picks.append(int(b[picks[-1]]))
        picks.reverse()
        return [(cells[i], k) for i, k in zip(seq, picks, strict=True)]

    def _oriented(self, lane: Lane, forward: bool) -> DrivenLane | None:
        """The lane driven one way (a cell's four variants drive each lane each way
        twice, and every candidate angle the alleys' lanes: worked out once)."""
        a, b = (lane.a, lane.b) if forward else (lane.b, lane.a)
        key = (a, b)
        if key not in self._pieces:
            self._pieces[key] = self._drivable_pieces(a, b)
        pieces = self._pieces[key]
        if not pieces:
            return None
        return DrivenLane(a, math.atan2(b[1] - a[1], b[0] - a[0]), list(pieces))

    def _drivable_pieces(self, a: Point, b: Point) -> list[tuple[float, float]]:
        """Where the machine fits along a to b: (from, to) distances from a."""
        line = shapely.LineString([a, b])
        inside = line.intersection(self.model.drivable_tolerant)
        pieces = []
        for part in getattr(inside, "geoms", [inside]):
            if part.geom_type != "LineString" or part.length < 0.05:
                continue
            s0, s1 = line.project(shapely.Point(part.coords[0])), \
                line.project(shapely.Point(part.coords[-1]))
            pieces.append((min(s0, s1), max(s0, s1)))
        return sorted(pieces)

    def _trim_ends(self, lanes: list[DrivenLane]) -> bool:
        """Shorten the first lane at its start until the machine can arrive there, and the
        last lane at its end until it can leave from there (an end against the boundary or
        an obstacle has no room for a turn); a lane that never can is left out."""
        while lanes and not self._trim(lanes[0], at_start=True):
            lanes.pop(0)
        while lanes and not self._trim(lanes[-1], at_start=False):
            lanes.pop()
        return bool(lanes)

    def _trim(self, lane: DrivenLane, at_start: bool) -> bool:
        pieces = lane.pieces
        while pieces:
            s0, s1 = pieces[0] if at_start else pieces[-1]
            while s1 - s0 > 2 * TRIM_STEP_M:
                if at_start and self.arrives(lane.pose(s0)):
                    pieces[0] = (s0, s1)
                    return True
                if not at_start and self.leaves(lane.pose(s1)):
                    pieces[-1] = (s0, s1)
                    return True
                if at_start:
                    s0 += TRIM_STEP_M
                else:
                    s1 -= TRIM_STEP_M
            pieces.pop(0 if at_start else -1)
        return False

    def _lanes(self, cell: Cell, lanes: list[DrivenLane], dropped: int
               ) -> tuple[Build, Pose]:
        """The cell's lanes joined by turns (a transit where no turn fits); the build and
        the pose the machine ends in.  ``dropped``: lanes left out at the ends."""
        out = Build()
        if dropped:
            out.warnings.append(f"cell {cell.index}: {dropped} lane(s) at its first or last "
                                "end cannot be both reached and left: left out")
        pending = lanes[0]
        for nxt in lanes[1:]:
            out.turns_tried += 1
            link, kind = self._turn(pending, nxt), "turn"
            a, b = pending.last, nxt.first
            if link is None:  # IA* only where the lanes are far apart (it cannot turn round)
                link = self.linker.transit(a, b, iastar=math.hypot(b.x - a.x, b.y - a.y)
                                           >= FAR_JOIN_R * self.machine.radius_m)
                kind = "transit"
            if link is None:
                out.turns_failed += 1
                out.warnings.append(f"cell {cell.index}: a lane could not be joined: left out")
                continue
            end = self._emit_lane(out, pending, cell.index)
            if end != pending.last:  # its last piece could not be reached: link from here
                link, kind = self.linker.transit(end, nxt.first), "transit"
                if link is None:
                    out.turns_failed += 1
                    out.warnings.append(f"cell {cell.index}: the lanes after a lane piece "
                                        "that could not be reached: left out")
                    return out, end
            self._emit_link(out, kind, link)
            pending = nxt
        return out, self._emit_lane(out, pending, cell.index)

    def _turn(self, a: DrivenLane, b: DrivenLane) -> Link | None:
        """The turn from lane a's end to lane b's start: as they are, else driven straight
        on beyond a's end (and into b's start) first, else through a waypoint in the open
        ground, else with both ends shortened."""
        m = self.machine
        link = self.linker.turn(a.last, b.first,
                                (0.0, *(lead * m.radius_m for lead in TURN_LEADS)))
        if link is not None:
            return link
        link = self.linker.turn_via(a.last, b.first)
        la, lb = a.pieces[-1][1] - a.pieces[-1][0], b.pieces[0][1] - b.pieces[0][0]
        limit = min(m.radius_m + m.reach_m + 1.0, 0.45 * min(la, lb))
        if link is not None:
            return link
        trims = [TRIM_STEP_M * k for k in range(1, int((limit + 1e-9) / TRIM_STEP_M) + 1)]
        found = self.linker.first_turn([(a.pose(a.pieces[-1][1] - t), b.pose(b.pieces[0][0] + t))
                                        for t in trims])
        if found is None:
            return None
        k, link = found
        a.pieces[-1] = (a.pieces[-1][0], a.pieces[-1][1] - trims[k])
        b.pieces[0] = (b.pieces[0][0] + trims[k], b.pieces[0][1])
        return link

    def _emit_lane(self, out: Build, lane: DrivenLane, unit: int) -> Pose:
        """The lane's pieces, bridged by bumps or transits; the pose it really ends in (a
        piece that cannot be reached is left out)."""
        prev_end = lane.pieces[0][0]
        for i, (s0, s1) in enumerate(lane.pieces):
            if i > 0:
                bump = self._detour(out, lane, prev_end, s0, s1)
                if bump is not None:
                    link, s0 = bump
                    self._emit_link(out, "mow", link, deck=True)
                else:
                    t = self.linker.transit(lane.pose(prev_end), lane.pose(s0))
                    if t is None:
                        out.warnings.append(f"cell {unit}: a lane piece is not reachable: "
                                            "left out")
                        continue
                    self._emit_link(out, "transit", t)
            if s1 - s0 > 1e-3:
                run = sample(lane.pose(s0), [Motion(s1 - s0)])[0]
                self._emit_run(out, "mow", run, unit)
            prev_end = s1
        return lane.pose(prev_end)

    def _detour(self, out: Build, lane: DrivenLane, gap_start: float, gap_end: float,
                piece_end: float) -> tuple[Link, float] | None:
        """A bump from before the gap to after it: (link, where mowing resumes)."""
        last = out.segments[-1] if out.segments else None
        if last is None or last.kind != "mow" or last.run.length <= 0:
            return None
        r = self.machine.radius_m
        for shift in np.arange(0.5, 2.0 * r + 1e-9, 0.25):
            run_in = s_curve(float(shift), r)[1]
            begin = gap_start - run_in - 0.1
            resume = gap_end + run_in + 0.1
            if begin < gap_start - last.run.length or resume > piece_end:
                continue
            link = self.linker.detour(lane.pose(begin), resume - begin, float(shift))
            if link is not None:
                _shorten_last(out, gap_start - begin)
                return link, resume
        return None

    # ------------------------------------------------------------------ headland

    def _headland_unit(self, u: Loop | Pass) -> _Unit:
        if isinstance(u, Loop):
            return _Unit(f"headland loop {u.index} (ring {u.ring})",
                         partial(self._loop_variants, u))
        variants = self._pass_variants(u.x, u.y, "headland", u.index)
        return _Unit(f"headland pass {u.index} (ring {u.ring})", _by_distance(variants))

    def _loop_variants(self, lp: Loop, here: Pose | None, start: Point | None
                       ) -> list[_Variant]:
        xy = np.column_stack((lp.x[:-1], lp.y[:-1]))
        ref = (here.x, here.y) if here is not None else start
        nearest = 0 if ref is None else int(np.argmin(np.hypot(xy[:, 0] - ref[0],
                                                               xy[:, 1] - ref[1])))
        seg = np.hypot(np.diff(lp.x), np.diff(lp.y))
        along = np.concatenate(([0.0], np.cumsum(seg)))[:-1]
        perimeter = float(seg.sum())
        out = []
        for lead in ENTRY_LEADS_M:
            entry = int(np.searchsorted(along, (along[nearest] + lead) % perimeter)) % len(xy)
            variant = self._loop_entry(lp, entry)
            if variant is not None:
                out.append(variant)
        return out

    def _loop_entry(self, lp: Loop, entry: int) -> _Variant | None:
        """The loop driven from vertex ``entry`` round to it, if the machine can arrive
        and leave there (remembered: the nearest-first order asks again and again; its run
        sampled only when it is driven)."""
        key = (lp.index, entry)
        if key not in self._entries:
            start, end = _loop_ends(lp, entry)
            self._entries[key] = _Variant(start, end, _once(partial(
                self._loop_pass, lp, entry))) \
                if self.arrives(start) and self.leaves(end) else None
        return self._entries[key]

    def _loop_pass(self, lp: Loop, entry: int) -> tuple[Build, Pose]:
        return self._passes(_loop_runs(lp, entry), "headland", lp.index)

    def _pass_variants(self, x: np.ndarray, y: np.ndarray, kind: str, unit: int,
                       shortest: float = MIN_PASS_M, shape: str = "") -> list[_Variant]:
        """An open pass along the polyline, either way, its ends shortened until the
        machine can arrive and leave (not driven if that leaves less than ``shortest``)."""
        out = []
        for xs, ys in ((x, y), (x[::-1], y[::-1])):
            run = polyline_run(xs, ys)
            lo, hi = 0.0, run.length
            while hi - lo >= shortest and not self.arrives(_at(run, lo)):
                lo += TRIM_STEP_M
            while hi - lo >= shortest and not self.leaves(_at(run, hi)):
                hi -= TRIM_STEP_M
            if hi - lo >= shortest:
                piece = _between(run, lo, hi)
                out.append(_Variant(piece.start, piece.end,
                                    _once(partial(self._pass, piece, kind, unit, shape)),
                                    piece))
        return out

    def _pass(self, run: Run, kind: str, unit: int, shape: str = "") -> tuple[Build, Pose]:
        return self._passes([run], kind, unit, shape)

    def _passes(self, runs: list[Run], kind: str, unit: int, shape: str = ""
                ) -> tuple[Build, Pose]:
        out = Build()
        for run in runs:
            self._emit_run(out, kind, run, unit, shape)
        return out, runs[-1].end

    # ------------------------------------------------------------------ what is left

    def _patch_up(self, out: Build, here: Pose | None) -> Pose | None:
        """Passes over the patches the mission still leaves unmown (a lane end shortened
        for its turn, a crescent between headland rings at a corner, a cell no turn
        joined): the nearest ring moved across the patch or straight lanes along its long
        axis (:meth:`_patch_lines`), whichever mow more of it where the machine can
        arrive and leave, clipped where the machine fits, driven either way from wherever
        the machine is, nearest first."""
        m = self.machine
        deck = [metrics.deck_sweep(sg.run.x, sg.run.y, m.width_m) for sg in out.segments
                if sg.deck and sg.direction != "pivot" and sg.length > 0]
        if not deck:
            return here
        missed = self.model.mowable.difference(shapely.union_all(deck))
        missed = missed.buffer(-PATCH_THIN_M).buffer(PATCH_THIN_M)
        rings = [sg for sg in out.segments if sg.kind == "headland" and sg.length > 0]
        ring_lines = np.array([shapely.LineString(np.column_stack((sg.run.x, sg.run.y)))
                               for sg in rings], dtype=object)
        units = []
        for patch in polygons(missed):
            if patch.area < PATCH_MIN_M2:
                continue
            ring = rings[int(np.argmin(shapely.distance(ring_lines, patch.centroid)))] \
                if rings else None
            key = (patch.wkb, b"" if ring is None else ring.run.x.tobytes()
                   + ring.run.y.tobytes())
            if key not in self._patches:
                self._patches[key] = self._patch_units(patch, ring)
            units += [_Unit("patch", _by_distance(vs)) for vs in self._patches[key]]
        skipped: list[_Unit] = []
        here = self._drive_stage(out, units, here, True, skipped, [], last=False)
        if skipped:
            out.warnings.append(f"{len(skipped)} of {len(units)} passes over unmown patches "
                                "could not be reached: left out")
        return here

    def _patch_units(self, patch: shapely.Polygon, ring: Segment | None
                     ) -> list[list[_Variant]]:
        """The passes beside the nearest ring or the straight ones, whichever mow more of
        the patch where the machine can arrive and leave, less PATCH_WORTH times what they
        mow again: each pass's variants."""
        best: tuple[float, list[list[_Variant]]] = (0.0, [])
        for lines in self._patch_lines(patch, ring):
            passes = [v for v in (self._pass_variants(x, y, "mow", -1, PATCH_PASS_M, "patch")
                                  for x, y in self._patch_passes(lines)) if v]
            mown, overlap, needed = self._needed(patch, passes)
            if mown - PATCH_WORTH * overlap > best[0]:
                best = (mown - PATCH_WORTH * overlap, needed)
        return best[1]

    def _needed(self, patch: shapely.Polygon, passes: list[list[_Variant]]
                ) -> tuple[float, float, list[list[_Variant]]]:
        """The passes worth driving over the patch, greedily: the one that mows most of
        what is left of it first, as long as that is at least PATCH_MIN_M2 and either at
        least PATCH_WORTH times the ground it mows again (the rest of its sweep in the
        field: mostly the patch's neighbours, mown already, and what the passes chosen
        before mow) or at least PATCH_KEEP_M2; (the area they mow, the area they mow again, those
        passes).  A pass mows what its least variant does."""
        w, field = self.machine.width_m, self.model.boundary
        todo = []
        for vs in passes:
            sweeps = [metrics.deck_sweep(v.mown.x, v.mown.y, w).intersection(field)
                      for v in vs if v.mown is not None]
            if sweeps:
                g = min(sweeps, key=lambda g: g.intersection(patch).area)
                todo.append((g.intersection(patch), g.area, vs))
        left: BaseGeometry = patch
        chosen = []
        again = 0.0
        while todo:
            gains = np.array([g.intersection(left).area for g, _, _ in todo])
            costs = np.array([area for _, area, _ in todo]) - gains
            worth = (gains >= PATCH_MIN_M2) & ((gains >= PATCH_WORTH * costs)
                                               | (gains >= PATCH_KEEP_M2))
            if not worth.any():
                break
            i = int(np.argmax(np.where(worth, gains, -1.0)))
            g, _, vs = todo.pop(i)
            left = left.difference(g)
            again += float(costs[i])
            chosen.append(vs)
        return patch.area - left.area, again, chosen

    def _patch_lines(self, patch: shapely.Polygon, ring: Segment | None
                     ) -> list[list[BaseGeometry]]:
        """Two candidate sets of passes over one patch: the nearest ring (``ring``, a
        headland segment) moved across it (a translated curve bends as the ring does: the
        crescent between two rings at a corner), and straight lanes along its long axis."""
        m = self.machine
        out: list[list[BaseGeometry]] = []
        c = patch.centroid
        if ring is not None:
            xy = np.column_stack((ring.run.x, ring.run.y))
            if np.allclose(xy[0], xy[-1]):  # a loop: its seam away from the patch
                far = int(np.argmax(np.hypot(xy[:, 0] - c.x, xy[:, 1] - c.y)))
                xy = np.vstack((xy[far:-1], xy[:far + 1]))
            line = shapely.LineString(xy)
            q = line.interpolate(line.project(c))
            v = np.array([c.x - q.x, c.y - q.y])
            if float(np.hypot(*v)) > 1e-6:
                u = v / float(np.hypot(*v))
                across = [float(np.dot(np.asarray(p) - np.array([q.x, q.y]), u))
                          for p in patch.exterior.coords]
                near = patch.buffer(0.5 * m.width_m)
                lines: list[BaseGeometry] = []
                for t in lane_offsets(min(across), max(across), m):
                    moved = shapely.line_merge(
                        shapely.affinity.translate(line, *(t * u)).intersection(near))
                    lines += [g for g in getattr(moved, "geoms", [moved])
                              if g.geom_type == "LineString"]
                out.append(lines)
        out.append([shapely.LineString([ln.a, ln.b])
                    for ln in cell_lanes(patch, long_axis(patch), m)])
        return out

    def _patch_passes(self, lines: list[BaseGeometry]) -> list[tuple[np.ndarray, np.ndarray]]:
        """The candidate lines as polylines where the machine fits."""
        out = []
        for g in lines:
            inside = g.intersection(self.model.drivable_tolerant)
            for part in getattr(inside, "geoms", [inside]):
                if part.geom_type == "LineString" and part.length >= PATCH_PASS_M:
                    xy = _whole_end_chords(np.asarray(part.coords))
                    out.append((xy[:, 0], xy[:, 1]))
        return out

    # ------------------------------------------------------------------ emitting

    def _speed(self, kind: str, direction: str) -> float:
        s = self.speeds
        if direction == "pivot":
            return 0.0
        if direction == "reverse":
            return s.reverse
        return {"mow": s.mow, "headland": s.mow, "turn": s.turn, "transit": s.transit}[kind]

    def _emit_run(self, out: Build, kind: str, run: Run, unit: int, shape: str = "",
                  deck: bool | None = None) -> None:
        if run.direction != "pivot" and run.length < 1e-3:
            return
        on = (kind in ("mow", "headland")) if deck is None else deck
        out.segments.append(Segment(
            kind, on and run.direction != "pivot", run.direction,
            self._speed(kind, run.direction), run, shape, unit,
            self.speeds.yaw_rate if run.direction == "pivot" else 0.0))

    def _emit_link(self, out: Build, kind: str, link: Link, deck: bool = False) -> None:
        unit = next(self.link_ids)
        for run in link.runs:
            self._emit_run(out, "mow" if deck else kind, run, unit, link.shape, deck)


def _loop_runs(lp: Loop, entry: int) -> list[Run]:
    """The loop driven from vertex ``entry`` round to it: forward runs between its pivot
    vertices, a turn on the spot at each (none where it is entered and left)."""
    n = len(lp.x) - 1
    x = np.concatenate((lp.x[entry:-1], lp.x[:entry + 1]))
    y = np.concatenate((lp.y[entry:-1], lp.y[:entry + 1]))
    cuts = sorted({0, n, *((p - entry) % n for p in lp.pivots)})
    runs: list[Run] = []
    for a, b in itertools.pairwise(cuts):
        run = polyline_run(x[a:b + 1], y[a:b + 1])
        if runs:
            turn = math.remainder(float(run.heading[0] - runs[-1].heading[-1]), 2 * math.pi)
            runs += sample(runs[-1].end, [Motion(0.0, pivot=turn)])
        runs.append(run)
    return runs


def _whole_end_chords(xy: np.ndarray) -> np.ndarray:
    """A clipped curve without end pieces shorter than 0.9 of the chord they were cut from:
    the turn at the vertex before a cut piece is the whole chord's, over a shorter mean
    chord, so the curvature recomputed from the points (the upload check) would exceed the
    curve's (up to 2x)."""
    chord = np.hypot(*np.diff(xy, axis=0).T)
    lo, hi = 0, len(xy)
    if len(chord) > 2 and chord[0] < 0.9 * chord[1]:
        lo = 1
    if len(chord) > 2 and chord[-1] < 0.9 * chord[-2]:
        hi -= 1
    return xy[lo:hi]


def _once(make: Callable[[], tuple[Build, Pose]]) -> Callable[[], tuple[Build, Pose]]:
    """``make``, planned on the first call only (a variant is planned when it is chosen)."""
    done: list[tuple[Build, Pose]] = []

    def get() -> tuple[Build, Pose]:
        if not done:
            done.append(make())
        return done[0]
    return get


def _by_distance(variants: list[_Variant]
                 ) -> Callable[[Pose | None, Point | None], list[_Variant]]:
    """The variants, the one whose entry is nearest to where the machine is first."""
    def ranked(here: Pose | None, start: Point | None) -> list[_Variant]:
        ref = (here.x, here.y) if here is not None else start
        if ref is None:
            return variants
        return sorted(variants, key=lambda v: math.hypot(v.entry.x - ref[0],
                                                         v.entry.y - ref[1]))
    return ranked


def _nearest(variants: list[_Variant], here: Pose) -> float:
    return min((math.hypot(v.entry.x - here.x, v.entry.y - here.y) for v in variants),
               default=math.inf)


def _gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances between the rows of a (n, 2) and of b (m, 2): (n, m)."""
    return np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])


def _loop_ends(lp: Loop, entry: int) -> tuple[Pose, Pose]:
    """Where :func:`_loop_runs` starts and ends, without sampling them: on a loop without
    pivots, closed exactly, whose chords polyline_run neither splits (<= its 0.5 m) nor
    drops (<= 1e-6 m) its headings are the chords' directions from the entry on,
    unwrapped; else from the runs."""
    d = np.column_stack((np.diff(lp.x), np.diff(lp.y)))
    chord = np.hypot(d[:, 0], d[:, 1])
    if lp.pivots or lp.x[0] != lp.x[-1] or lp.y[0] != lp.y[-1] or len(d) < 2 or \
            chord.max() >= 0.5 or chord.min() <= 1e-6:
        runs = _loop_runs(lp, entry)
        return runs[0].start, runs[-1].end
    ang = np.unwrap(np.roll(np.arctan2(d[:, 1], d[:, 0]), -entry))
    x, y = float(lp.x[entry]), float(lp.y[entry])
    return Pose(x, y, float(ang[0])), Pose(x, y, float(ang[-1]))


def _at(run: Run, s: float) -> Pose:
    i = min(int(np.searchsorted(run.s, s)), len(run.s) - 1)
    return Pose(float(run.x[i]), float(run.y[i]), float(run.heading[i]))


def _between(run: Run, s0: float, s1: float) -> Run:
    a = min(int(np.searchsorted(run.s, s0)), len(run.s) - 2)
    b = max(int(np.searchsorted(run.s, s1, side="right")), a + 2)
    return Run(run.direction, run.x[a:b], run.y[a:b], run.heading[a:b], run.curvature[a:b],
               run.s[a:b] - run.s[a])


def _shorten_last(out: Build, by: float) -> None:
    seg = out.segments[-1]
    run = seg.run
    keep = run.length - by
    n = max(2, int(np.searchsorted(run.s, keep)) + 1)
    cut = Run(run.direction, run.x[:n].copy(), run.y[:n].copy(), run.heading[:n].copy(),
              run.curvature[:n].copy(), run.s[:n].copy())
    c, s = math.cos(run.heading[0]), math.sin(run.heading[0])
    cut.x[-1] = run.x[0] + keep * c
    cut.y[-1] = run.y[0] + keep * s
    cut.s[-1] = keep
    out.segments[-1] = Segment(seg.kind, seg.deck, seg.direction, seg.speed_mps, cut,
                               seg.shape, seg.unit, seg.yaw_rate_rps)
