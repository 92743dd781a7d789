"""Links between mown pieces: turns, detours and transits that stay where the machine fits.

Every candidate is sampled and checked point by point against the field's drivable region
(:meth:`FieldModel.inside`: the footprint in the field and out of every keep-out buffer);
only a candidate that passes is used.  This is the check whose absence lets turns leave the
headland or the field (Fields2Cover #122, AgOpenGPS #808) and routes cross obstacles
(Fields2Cover #194, #211).

- :meth:`Linker.turn`, lane to lane: the Dubins words (U-turns, and the omega where lanes
  are closer than 2R), the fish-tail when reversing is allowed, the pivot turn when turning
  on the spot is allowed; the allowed one of least time that fits, optionally after a lead
  straight on; :meth:`Linker.turn_via` out and back through a waypoint in the open ground.
- :meth:`Linker.escape`, how the machine turns round to get away from a pose (the route's
  test that no unit ends in a dead end).
- :meth:`Linker.detour`, past a small obstacle within a lane or ring: an S-curve bump aside
  and back with the deck on, else a forward Dubins link.
- :meth:`Linker.transit`, anywhere to anywhere (between cells, to the first lane, back to the
  end): a Dubins link if one fits, else IA* (:func:`daemon.planning.plan`) on the field's
  grid with the buffers grown by the footprint, joined to the poses at both ends by Dubins
  connectors that fit (or by pivots, where allowed), after turning round first where the
  connectors do not fit; remembered (the route asks again for what it tried ahead).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from daemon.planning.coverage.motion import (
    Motion,
    Pose,
    Run,
    Shapes,
    Turn,
    advance,
    advance_all,
    bump,
    cost_s,
    dubins,
    fishtail,
    pivot_link,
    probe,
    sample,
    shapes,
)
from daemon.planning.coverage.region import FieldModel
from daemon.planning.grid import OccupancyGrid
from daemon.planning.planner import PlanError, PlanOptions, plan

FREE_SEARCH_M = 1.0
TURN_AROUND_LEADS = (0.0, 1.0, 2.0, 4.0)  # x R: straight on before a U-turn away from a pose
VIA_AHEAD = (1.0, 2.0)  # x R: waypoints of a turn through the open ground, ahead of the lane
VIA_SIDE = (-2.0, -1.0, 1.0, 2.0)  # x R: and to the side
CONNECT_AT = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 11.0, 15.0)  # x R: where a Dubins
#                                    connector may join IA*'s path


@dataclass(frozen=True)
class Speeds:
    mow: float  # m/s on mown lanes and headland passes
    turn: float  # forward turns and detours
    reverse: float
    transit: float
    yaw_rate: float  # rad/s on the spot
    change_s: float  # a change of direction (stop, shift, start)


@dataclass(frozen=True)
class TurnPolicy:
    close: str  # lanes closer than 2R: "auto" | "omega" | "fishtail" | "pivot"
    reverse: bool  # reversing allowed
    pivot: bool  # turning on the spot allowed


@dataclass(frozen=True)
class Link:
    shape: str  # "u", "omega", "via", "fishtail", "pivot", "bump", "dubins", "iastar"
    runs: tuple[Run, ...]
    time_s: float

    @property
    def length(self) -> float:
        return sum(r.length for r in self.runs)


class Linker:
    def __init__(self, model: FieldModel, policy: TurnPolicy, speeds: Speeds,
                 grid: OccupancyGrid, options: PlanOptions):
        self.model = model
        self.policy = policy
        self.speeds = speeds
        self.grid = grid
        self.options = options
        self.r = model.machine.radius_m
        self.transits_planned = 0
        self._transits: dict[tuple[tuple[float, float, float], tuple[float, float, float],
                                   bool, bool, bool], Link | None] = {}
        self._escapes: dict[tuple[float, float, float], list[Motion] | None] = {}
        # the U-turns tried to get away from a pose, the shortest first (see escape)
        self._escapes_tried = [[Motion(lead * self.r), Motion(math.pi * self.r, k / self.r)]
                               for lead in TURN_AROUND_LEADS for k in (1.0, -1.0)]
        self._escape_shapes = shapes(self._escapes_tried)

    # ------------------------------------------------------------------ helpers

    def time(self, motions: list[Motion], speed: float) -> float:
        s = self.speeds
        return cost_s(motions, speed, s.reverse, s.yaw_rate, s.change_s)

    def _fits(self, runs: list[Run]) -> bool:
        return all(self.model.all_inside(r.x, r.y) for r in runs)

    def _may_fit(self, start: Pose | list[Pose], candidates: list[list[Motion]],
                 sh: Shapes | None = None) -> list[bool]:
        """Per candidate: whether the machine fits at a few of its samples (:func:`probe`),
        all candidates in one query: a necessary condition of :meth:`_fits`, without
        sampling them (most candidates tried do not fit).  ``start``: one for all, or each
        candidate's; ``sh``: their shapes, if known."""
        if not candidates:
            return []
        starts = start if isinstance(start, list) else [start] * len(candidates)
        x, y = probe(starts, shapes(candidates) if sh is None else sh)
        x = np.column_stack(([p.x for p in starts], x))
        y = np.column_stack(([p.y for p in starts], y))
        at = ~np.isnan(x)
        ok = np.ones(x.shape, dtype=bool)
        ok[at] = self.model.inside(x[at], y[at])
        return [bool(v) for v in np.all(ok, axis=1).tolist()]

    def _first_fit(self, start: Pose | list[Pose], candidates: list[list[Motion]],
                   sh: Shapes | None = None) -> tuple[int, list[Run]] | None:
        """The first of the candidates (from ``start``, or each from its own) that fits,
        and its samples."""
        starts = start if isinstance(start, list) else [start] * len(candidates)
        for i, may in enumerate(self._may_fit(starts, candidates, sh)):
            if may:
                runs = sample(starts[i], candidates[i])
                if runs and self._fits(runs):
                    return i, runs
        return None

    def _first_link(self, start: Pose, turns: list[Turn], speed: float) -> Link | None:
        found = self._first_fit(start, [t.motions for t in turns])
        if found is None:
            return None
        t = turns[found[0]]
        return Link(t.shape, tuple(found[1]), self.time(t.motions, speed))

    def _try(self, start: Pose, turns: list[Turn], speed: float) -> Link | None:
        """The turn of least time that fits."""
        return self._first_link(start, sorted(turns, key=lambda t: self.time(t.motions, speed)),
                                speed)

    # ------------------------------------------------------------------ turns

    def turn(self, a: Pose, b: Pose, leads: tuple[float, ...] = (0.0,)) -> Link | None:
        """Lane end ``a`` to lane start ``b``: the allowed turn of least time that fits;
        with a lead, driven that far straight on beyond ``a`` and straight into ``b`` (a
        lane that ends before the open ground where its turn fits): after the first of
        ``leads`` that has one."""
        # the first lead alone (most turns fit without one), then the others in one query
        for tried in (leads[:1], leads[1:]):
            link = self._first_link(a, [t for lead in tried for t in self._turns(a, b, lead)],
                                    self.speeds.turn)
            if link is not None:
                return link
        return None

    def first_turn(self, pairs: list[tuple[Pose, Pose]]) -> tuple[int, Link] | None:
        """The first of the (lane end, lane start) pairs that a turn joins (:meth:`turn`
        without a lead; all pairs' turns pre-checked in one query): its index, the turn."""
        groups = [self._turns(a, b, 0.0) for a, b in pairs]
        owner = [k for k, g in enumerate(groups) for _ in g]
        flat = [t for g in groups for t in g]
        found = self._first_fit([pairs[k][0] for k in owner], [t.motions for t in flat])
        if found is None:
            return None
        i, runs = found
        t = flat[i]
        return owner[i], Link(t.shape, tuple(runs), self.time(t.motions, self.speeds.turn))

    def _turns(self, a: Pose, b: Pose, lead: float) -> list[Turn]:
        """The allowed turns after ``lead``, in the order they are preferred."""
        p = self.policy
        if lead > 0:
            a2, b2 = advance(a, Motion(lead)), advance(b, Motion(lead, reverse=True))
            before, after = [Motion(lead)], [Motion(lead)]
        else:
            a2, b2, before, after = a, b, [], []
        forward = [Turn(t.shape, t.word, before + t.motions + after)
                   for t in dubins(a2, b2, self.r)]
        special: list[Turn] = []
        if p.reverse and p.close in ("auto", "fishtail") and lead == 0:
            ft = fishtail(a, b, self.r)
            if ft is not None:
                special.append(ft)
        lateral = abs(-(b.x - a.x) * math.sin(a.heading) + (b.y - a.y) * math.cos(a.heading))
        if p.pivot and p.close in ("auto", "pivot") and lateral < 2.0 * self.r and lead == 0:
            special.append(pivot_link(a, b))

        def by_time(turns: list[Turn]) -> list[Turn]:
            return sorted(turns, key=lambda t: self.time(t.motions, self.speeds.turn))
        if p.close in ("fishtail", "pivot") and special:
            return by_time(special) + by_time(forward)
        return by_time(forward + special)

    def turn_via(self, a: Pose, b: Pose) -> Link | None:
        """Lane end ``a`` to lane start ``b`` through a waypoint in the open ground beyond
        ``a``: out and across, then back (a turn the Dubins words cannot place, when the
        lanes are close and the ground on one side is taken, e.g. by the boundary)."""
        c, s = math.cos(a.heading), math.sin(a.heading)
        ways = []
        for ahead, side, facing in itertools.product(VIA_AHEAD, VIA_SIDE, (1.0, -1.0)):
            d, e = ahead * self.r, side * self.r
            ways.append(Pose(a.x + d * c - e * s, a.y + d * s + e * c,
                             a.heading + facing * math.pi / 2))
        free = self.model.inside(np.array([w.x for w in ways]), np.array([w.y for w in ways]))
        ways = [w for w, ok in zip(ways, free, strict=True) if ok]
        out = self._legs([a] * len(ways), ways)
        reached = [(w, m) for w, m in zip(ways, out, strict=True) if m is not None]
        back = self._legs([w for w, _ in reached], [b] * len(reached))
        best: tuple[float, list[Motion]] | None = None
        for (_, motions), home in zip(reached, back, strict=True):
            if home is None:
                continue
            t = self.time(motions + home, self.speeds.turn)
            if best is None or t < best[0]:
                best = (t, motions + home)
        if best is None:
            return None
        return Link("via", tuple(sample(a, best[1])), best[0])

    def _legs(self, froms: list[Pose], tos: list[Pose]) -> list[list[Motion] | None]:
        """Per pair: the shortest of the three shortest Dubins words that fits (all pairs'
        words pre-checked in one query)."""
        words = [[t.motions for t in dubins(a, b, self.r)[:3]]
                 for a, b in zip(froms, tos, strict=True)]
        flat = [w for ws in words for w in ws]
        may = iter(self._may_fit([a for a, ws in zip(froms, words, strict=True) for _ in ws],
                                 flat))
        out: list[list[Motion] | None] = []
        for a, ws in zip(froms, words, strict=True):
            checks = [next(may) for _ in ws]
            out.append(next((w for w, ok in zip(ws, checks, strict=True)
                             if ok and self._fits(sample(a, w))), None))
        return out

    def turns_around(self, p: Pose) -> bool:
        """The machine can get away from ``p``: the vehicle may turn on the spot, or a
        forward U-turn fits there (:meth:`escape`)."""
        return self.policy.pivot or self.escape(p) is not None

    def escape(self, p: Pose) -> list[Motion] | None:
        """The shortest forward U-turn of the turning radius (a half circle, straight
        ahead of ``p`` or after up to 4 R straight on, to one side or the other) that
        fits: how the machine turns round to get away from ``p``.  Remembered."""
        key = _key(p)
        if key not in self._escapes:
            self._escapes[key] = self._escape(p)
        return self._escapes[key]

    def _escape(self, p: Pose) -> list[Motion] | None:
        found = self._first_fit(p, self._escapes_tried, self._escape_shapes)
        return None if found is None else self._escapes_tried[found[0]]

    def detour(self, a: Pose, length: float, shift: float) -> Link | None:
        """Cover ``length`` m straight ahead of ``a`` stepping ``shift`` m aside (left first,
        then right) and back, if that fits."""
        for side in (1.0, -1.0):
            t = bump(a, length, side * shift, self.r)
            if t is None:
                continue
            runs = sample(a, t.motions)
            if self._fits(runs):
                return Link("bump", tuple(runs), self.time(t.motions, self.speeds.turn))
        return None

    # ------------------------------------------------------------------ transits

    def transit(self, a: Pose, b: Pose, free_start: bool = False, free_end: bool = False,
                iastar: bool = True) -> Link | None:
        """From ``a`` to ``b``; a free end's heading is whatever the path arrives with.
        ``iastar`` False: only a direct Dubins link (cheap to try).  Remembered: the route
        asks again for what it tried ahead."""
        key = (_key(a), _key(b), free_start, free_end, iastar)
        if key not in self._transits:
            self._transits[key] = self._transit(a, b, free_start, free_end, iastar)
        return self._transits[key]

    def _transit(self, a: Pose, b: Pose, free_start: bool, free_end: bool, iastar: bool
                 ) -> Link | None:
        if not (free_start or free_end):
            # (where the vehicle may turn on the spot, a pivot link too: a Dubins link
            # between poses close together is a loop of 2 pi R that crosses what the
            # machine just drove, where the tracker could match the wrong pass)
            pivots = [pivot_link(a, b)] if self.policy.pivot else []
            direct = self._try(a, dubins(a, b, self.r) + pivots, self.speeds.transit)
            if direct is not None:
                return Link("pivot" if direct.shape == "pivot" else "dubins", direct.runs,
                            direct.time_s)
        if not iastar:
            return None
        return self._iastar(a, b, free_start, free_end) or \
            self._turned(a, b, free_start, free_end)

    def _turned(self, a: Pose, b: Pose, free_start: bool, free_end: bool) -> Link | None:
        """IA* after the machine has turned round at ``a`` (:meth:`escape`), or before it
        turns round into ``b`` (the escape from ``b`` driven backwards in time), or both:
        where neither pose has room for IA*'s connectors to turn towards the path."""
        out = None if free_start else self.escape(a)
        into = None if free_end else self.escape(Pose(b.x, b.y, b.heading + math.pi))
        head = sample(a, out) if out else []
        after = advance_all(a, out) if out else a
        if into:
            back = [Motion(m.length, -m.curvature) for m in reversed(into)]
            end = advance_all(Pose(b.x, b.y, b.heading + math.pi), into)
            before = Pose(end.x, end.y, end.heading + math.pi)
            tail = sample(before, back)
        else:
            back, before, tail = [], b, []
        for use_head, use_tail in ((True, False), (False, True), (True, True)):
            if (use_head and not out) or (use_tail and not into):
                continue
            link = self._iastar(after if use_head else a, before if use_tail else b,
                                free_start, free_end)
            if link is not None:
                runs = (*(head if use_head else []), *link.runs, *(tail if use_tail else []))
                t = link.time_s + (self.time(out, self.speeds.transit) if use_head and out
                                   else 0.0) + (self.time(back, self.speeds.transit)
                                                if use_tail else 0.0)
                return Link("iastar", runs, t)
        return None

    def _iastar(self, a: Pose, b: Pose, free_start: bool, free_end: bool) -> Link | None:
        self.transits_planned += 1
        start, goal = self._free_cell(a, 1.0), self._free_cell(b, -1.0)
        if start is None or goal is None:
            return None
        try:
            result = plan(self.grid, start, goal, (), self.options)
        except PlanError:
            return None
        if not result.stats.collision_free:
            return None
        path = result.path
        x, y, h, s = (np.asarray(v) for v in (path.x, path.y, path.heading, path.s))
        if not self.model.all_inside(x, y):
            return None
        head = self._connect(a, x, y, h, s, at_start=True, free=free_start)
        tail = self._connect(b, x, y, h, s, at_start=False, free=free_end)
        if head is None or tail is None:
            return None
        (i, head_runs, head_s), (j, tail_runs, tail_s) = head, tail
        if j <= i:
            return None
        k = np.asarray(path.curvature)[i:j + 1]
        if np.abs(k).max() > 1.0 / self.r + 1e-6:  # a corner IA* could not blend: unusable
            return None
        mid = Run("forward", x[i:j + 1], y[i:j + 1], h[i:j + 1], k, s[i:j + 1] - s[i])
        t = head_s + tail_s + float(s[j] - s[i]) / self.speeds.transit
        return Link("iastar", (*head_runs, mid, *tail_runs), t)

    def _free_cell(self, p: Pose, sign: float) -> tuple[float, float] | None:
        """``p``, or the first point up to FREE_SEARCH_M ahead (sign +1) or behind (-1) of it,
        or else the nearest point within FREE_SEARCH_M, that is free in the search grid (lane
        ends lie on the edge of the drivable region, which the grid's conservative cells may
        count as blocked; the Dubins connectors join the real pose)."""
        g = self.grid
        c, s = math.cos(p.heading), math.sin(p.heading)
        for d in np.arange(0.0, FREE_SEARCH_M + 1e-9, 0.5 * g.resolution_m):
            x, y = p.x + sign * d * c, p.y + sign * d * s
            r, k = g.cell_of_m(x, y)
            if g.inside(r, k) and not g.blocked[r, k]:
                return x, y
        r0, k0 = g.cell_of_m(p.x, p.y)
        n = math.ceil(FREE_SEARCH_M / g.resolution_m)
        rows, cols = np.mgrid[r0 - n:r0 + n + 1, k0 - n:k0 + n + 1]
        ok = (rows >= 0) & (rows < g.rows) & (cols >= 0) & (cols < g.cols)
        rows, cols = rows[ok], cols[ok]
        free = ~g.blocked[rows, cols]
        if not free.any():
            return None
        d2 = (rows[free] - r0) ** 2 + (cols[free] - k0) ** 2
        i = int(np.argmin(d2))
        return g.cell_centre_m(int(rows[free][i]), int(cols[free][i]))

    def _connect(self, p: Pose, x: np.ndarray, y: np.ndarray, h: np.ndarray, s: np.ndarray,
                 at_start: bool, free: bool) -> tuple[int, list[Run], float] | None:
        """Join pose ``p`` to the IA* path: (index on the path, runs, their time)."""
        n = len(s)
        if free:
            return (0 if at_start else n - 1), [], 0.0
        total = float(s[-1])
        speed = self.speeds.transit
        # where on the path, nearest first: a Dubins connector (least time first), else
        # a pivot connector where allowed; all pre-checked in one query
        options: list[tuple[int, Pose, Turn]] = []
        for f in CONNECT_AT:
            d = min(f * self.r, 0.7 * total)
            i = int(np.searchsorted(s, d if at_start else total - d))
            i = min(max(i, 1), n - 2)
            q = Pose(float(x[i]), float(y[i]), float(h[i]))
            frm, to = (p, q) if at_start else (q, p)
            options += [(i, frm, t) for t in sorted(dubins(frm, to, self.r),
                                                    key=lambda t: self.time(t.motions, speed))]
            if self.policy.pivot:
                options.append((i, frm, pivot_link(frm, to)))
            if d >= 0.7 * total:
                break
        found = self._first_fit([frm for _, frm, _ in options], [t.motions for *_, t in options])
        if found is None:
            return None
        i, frm, t = options[found[0]]
        return i, found[1], self.time(t.motions, speed)


def _key(p: Pose) -> tuple[float, float, float]:
    return round(p.x, 6), round(p.y, 6), round(math.remainder(p.heading, 2 * math.pi), 6)
