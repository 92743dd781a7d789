"""A mission driven in the SIL, segment by segment: the deck only on mowing segments, a
reversing leg backed down facing the way the machine came, a pivot turned on the spot with
heading progress (no NO_PROGRESS while the machine stands and turns); paused and resumed in
the middle of a pivot and of a reversing leg."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from helpers import mission_path
from sil_rig import BASE, Operator, S, configured, run

from daemon.core.guidance import PIVOT_HOLD_MAX_MPS
from daemon.core.loop import GuidanceCore
from daemon.paths.codec import load_path
from daemon.paths.model import PathSegment, ReferencePath
from daemon.planning.coverage.mission import dump_mission
from daemon.planning.coverage.planner import CoverageOptions, plan_coverage
from daemon.planning.fields import load_field
from hil import scenarios
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.sil_report import write_report

CFG = configured(BASE, vehicle={"reverse_turns": True, "pivot_turns": True})


def drive(turn: str, controller: str = "fsmc") -> tuple[dict[str, np.ndarray], list, str]:
    cfg = configured(CFG, control={"controller": controller})
    r = run(cfg, scenario=scenarios.from_path(turn, mission_path(turn)), duration=80.0)
    states = [k.state for k in r.op.ticks]
    return r.result.series, states, r.result.stop_reason


@pytest.mark.parametrize("controller", ["fsmc", "smc", "pid", "fuzzy", "purepursuit", "stanley"])
def test_a_cusp_is_backed_down_in_reverse(controller: str) -> None:
    a, states, _ = drive("cusp", controller)
    assert S.FINISHED in states and S.FAULT not in states
    x, heading, xte = a["e"], a["heading"], a["xte"]
    end = int(np.argmax(x))
    assert x[end] > 9.5 and x[-1] < 0.6  # out to the cusp, back to the start
    back = slice(end + 25, len(x) - 25)
    facing = np.abs(np.angle(np.exp(1j * heading[back])))
    assert facing.max() < 0.2, "backing west, the machine faces east"
    assert np.nanmax(np.abs(xte[back])) < 0.1
    assert a["deck_on"][back].mean() > 0.9  # the reversing leg is a mow segment


def test_a_pivot_turns_on_the_spot_with_the_deck_off() -> None:
    a, states, _ = drive("pivot")
    assert S.FINISHED in states and S.FAULT not in states
    x, y, heading = a["e"], a["n"], a["heading"]
    turning = np.flatnonzero(np.abs(np.angle(np.exp(1j * (heading - math.pi / 2)))) < 0.3)
    assert len(turning)
    assert np.hypot(x[turning] - 10.0, y[turning]).max() < 0.3  # on the spot
    assert not a["deck_on"][turning].any()
    # back along the line, facing west; F-SMC steers the course (the velocity's direction)
    # onto the path, so under the G33 drift the heading keeps the crab angle, largest in the
    # final slow-down (0.16 rad measured)
    assert x[-1] < 0.6 and abs(np.angle(np.exp(1j * (heading[-1] - math.pi)))) < 0.25


def corner_path(reverse: bool = False) -> ReferencePath:
    """A lane east, a pivot by pi/2 at (10, 0) (at 1 rad/s, the demo's), a lane north;
    ``reverse``: the pivot by -pi/2 and the lane north driven in reverse."""
    x = np.concatenate((np.linspace(0.0, 10.0, 51), np.full(50, 10.0)))
    y = np.concatenate((np.zeros(51), np.linspace(0.2, 10.0, 50)))
    heading = np.concatenate((np.zeros(50), np.full(51, np.pi / 2)))
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    segments = (PathSegment("mow", True, "forward", 0.5, 0, 50),
                PathSegment("turn", False, "pivot", 0.0, 50, 50,
                            -np.pi / 2 if reverse else np.pi / 2, 1.0),
                PathSegment("mow", True, "reverse" if reverse else "forward", 0.5, 50, 100))
    kinds = tuple(g.kind for g in segments for _ in range(g.end - g.start))
    return ReferencePath(x, y, heading, np.zeros(101), s, np.full(101, 0.5),
                         (*kinds, kinds[-1]), None, {"name": "coverage"}, "", segments)


# a steady drift of 6 cm/s to the right of the body (a side slope's slide), no random drift
STEADY_DRIFT_RIGHT = dataclasses.replace(PlantParams.g33(), lateral_disturbance_mps=-0.06,
                                         lateral_walk_mps=0.0, yaw_walk_rps=0.0)


@dataclass
class PivotWatch(Operator):
    """Records, every tick, whether the daemon is in a pivot."""

    pivoting: list[bool] = field(default_factory=list)

    def __call__(self, core: GuidanceCore, plant: Plant, now: float) -> None:
        tr = core.tick.tracking
        self.pivoting.append(tr is not None and tr.pivot_rad is not None)
        super().__call__(core, plant, now)


def test_a_pivot_under_a_drift_across_the_body_ends_near_its_point() -> None:
    """A steady drift of 6 cm/s to the right of the body (a side slope's slide; no random
    drift) and the ICR's offset, in a left pivot: turning on the spot alone, the machine
    circles away from the pivot point, behind the next leg's start and beside its line
    (19 cm, and the next leg starts 16 cm beside its line, measured).  The point hold
    (guidance.pivot_speed) drives along the body while the turn still lets it: 14 cm at
    most, and the next leg starts 8 cm beside its line (measured)."""
    op = PivotWatch([])
    r = run(CFG, scenario=scenarios.from_path("corner", corner_path()), duration=50.0,
            plant=STEADY_DRIFT_RIGHT, op=op)
    a = r.result.series
    x, y = a["e"], a["n"]
    pivoting = np.flatnonzero(op.pivoting)
    start, end = int(pivoting[0]), int(pivoting[-1])
    assert len(pivoting) == end - start + 1 and r.result.completed  # one pivot, then on
    off = np.hypot(x[start:end + 1] - 10.0, y[start:end + 1])
    assert off.max() < 0.16, off.max()
    assert off[-1] < 0.11, off[-1]
    leg = (y > 0.0) & (y < 2.0) & (np.arange(len(y)) > end)
    assert leg.any() and np.abs(x[leg] - 10.0).max() < 0.11


@dataclass
class FloatAtPivot(PivotWatch):
    """RTK float from the pivot's first tick on."""

    def __call__(self, core: GuidanceCore, plant: Plant, now: float) -> None:
        tr = core.tick.tracking
        if tr is not None and tr.pivot_rad is not None and not any(self.pivoting):
            plant.set_fault("rtk-float", True)
        super().__call__(core, plant, now)


def test_a_pivot_on_a_float_fix_still_turns_at_a_creep_speed_of_zero() -> None:
    """The float caps the speed at rtk.creep_speed_mps (0 here), and a pivot is a turn
    on the spot: it goes on turning.  The point hold's speed, scaled to the cap together
    with the turn's yaw rate (creep_limit keeps the curvature), stopped the turn (the
    heading did not move, measured); the hold is now kept within the cap by itself."""
    cfg = configured(BASE, vehicle={"reverse_turns": True, "pivot_turns": True},
                     rtk={"policy": "creep", "creep_speed_mps": 0.0})
    op = FloatAtPivot([])
    r = run(cfg, scenario=scenarios.from_path("corner", corner_path()), duration=45.0,
            plant=STEADY_DRIFT_RIGHT, op=op)
    start = int(np.flatnonzero(op.pivoting)[0])
    heading = r.result.series["heading"][start:]
    turned = np.abs(np.angle(np.exp(1j * (heading - math.pi / 2)))) < 0.1
    assert turned.any(), "the pivot stopped turning"
    assert all(k.state is not S.FAULT for k in op.ticks[:start + int(np.argmax(turned))])


def test_a_pivot_before_a_reverse_leg_holds_its_point_too() -> None:
    """The same drift, the pivot turning right so that the lane north is driven in
    reverse: the body ends facing against the travel, and the hold plans in that frame.
    Planned in the travel's frame, the hold drove the drift on: 0.48 m off and OFF_PATH
    (measured); turning on the spot alone 0.105 m, with the hold 0.072 m (measured)."""
    op = PivotWatch([])
    r = run(CFG, scenario=scenarios.from_path("corner", corner_path(reverse=True)),
            duration=60.0, plant=STEADY_DRIFT_RIGHT, op=op)
    a = r.result.series
    pivoting = np.flatnonzero(op.pivoting)
    assert len(pivoting) and r.result.completed, r.result.stop_reason
    start, end = int(pivoting[0]), int(pivoting[-1])
    off = np.hypot(a["e"][start:end + 1] - 10.0, a["n"][start:end + 1])
    assert off.max() < 0.09, off.max()


def test_a_mission_s_turn_runs_with_the_deck_off() -> None:
    a, states, _ = drive("u")
    assert S.FINISHED in states
    turn = (a["e"] > 10.3) & (a["state"] == float(int(S.FOLLOWING)))
    lane = (a["e"] > 2) & (a["e"] < 8) & (a["state"] == float(int(S.FOLLOWING)))
    assert turn.any() and not a["deck_on"][turn].any()
    assert a["deck_on"][lane].mean() > 0.95


def test_a_small_field_s_mission_is_mown_and_measured(tmp_path: Path) -> None:
    """A 16 x 12 m field's coverage mission, planned, written, loaded and driven: the
    driven coverage from truth (the plant's pose and deck) and from the daemon's estimate
    are in the metrics and the report's coverage map."""
    field = tmp_path / "small.geojson"
    dlon, dlat = 16 / 68_600, 12 / 111_200
    ring = [[5.0, 52.0], [5.0 + dlon, 52.0], [5.0 + dlon, 52.0 + dlat], [5.0, 52.0 + dlat],
            [5.0, 52.0]]
    field.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {},
         "geometry": {"type": "Polygon", "coordinates": [ring]}}]}))
    vehicle = CFG.vehicle
    plan = plan_coverage(load_field(field), vehicle, CoverageOptions(width_m=vehicle.deck_width_m))
    r_min = 1 / vehicle.min_turn_radius_m
    path = load_path(dump_mission(plan.mission, r_min), max_curvature=r_min,
                     max_speed=vehicle.max_speed_mps, reverse=True, pivot=True, max_yaw_rate=1.0)
    directions = {g.direction for g in path.segments}
    result = run(CFG, scenario=scenarios.from_path("small", path), duration=1500.0).result
    truth, estimated = result.metrics["coverage"], result.metrics["coverage_estimated"]
    assert result.completed, (result.stop_reason, directions)
    assert truth["coverage_pct"] >= plan.report.coverage_pct - 2.0, (truth, plan.report)
    assert abs(estimated["coverage_pct"] - truth["coverage_pct"]) < 2.0
    assert truth["mowable_m2"] == pytest.approx(plan.report.mowable_m2, abs=0.01)
    files = write_report(result, tmp_path / "report")
    assert files["coverage"].stat().st_size > 10_000
    assert json.loads(files["summary"].read_text())["coverage"] == truth


@dataclass
class PauseMidway(Operator):
    """Pauses once ``midway(core)`` holds, and resumes ``wait_s`` after the machine came to
    rest; ``push_mps`` pushes it sideways meanwhile (a slope, a bump)."""

    midway: Callable[[GuidanceCore], bool] = lambda core: False
    wait_s: float = 2.0
    push_mps: float = 0.0
    paused_at: float | None = None
    resume_at: float | None = None
    resumed_at: float | None = None

    def __call__(self, core: GuidanceCore, plant: Plant, now: float) -> None:
        if self.paused_at is None and core.sm.state is S.FOLLOWING and self.midway(core):
            self.paused_at = now
            self.replies.append((now, "pause", core.request("pause", now, peer="test")))
        v = plant.vehicle
        if self.paused_at is not None and self.resume_at is None and now > self.paused_at \
                and abs(v.vx) < 0.01 and abs(v.omega) < 0.01:
            self.resume_at = now + self.wait_s
            v.push_mps = self.push_mps
        if self.resume_at is not None and self.resumed_at is None and now >= self.resume_at:
            v.push_mps = 0.0
            self.resumed_at = now
            self.replies.append((now, "resume", core.request("resume", now, peer="test")))
        super().__call__(core, plant, now)


def half_turned(core: GuidanceCore) -> bool:
    tr = core.tick.tracking
    return tr is not None and tr.pivot_rad is not None and abs(tr.pivot_rad) < 0.5 * math.pi


def test_a_pivot_paused_halfway_resumes_on_the_spot_from_the_heading_it_has() -> None:
    """Paused with ~90 deg still to turn: the resume is not judged against the next leg's
    heading (it would be 90 deg off), the pivot goes on from where it stopped, on the spot,
    and the machine never drives along the path before it has turned."""
    op = PauseMidway([], midway=half_turned)
    r = run(CFG, scenario=scenarios.from_path("pivot", mission_path("pivot")), duration=90.0,
            op=op)
    a, states = r.result.series, [k.state for k in op.ticks]
    assert op.paused_at is not None and op.resumed_at is not None
    assert r.reply("pause", op.paused_at)["ok"]
    resumed = r.reply("resume", op.resumed_at)
    assert resumed["ok"], resumed
    assert S.FINISHED in states and S.FAULT not in states
    x, y, heading = a["e"], a["n"], a["heading"]
    i = r.index(op.resumed_at)
    at_rest = abs(np.angle(np.exp(1j * (heading[i] - math.pi))))
    assert 0.3 < at_rest < 0.75 * math.pi, "paused in the middle of the pivot"
    # from the resume until it faces west (the next leg), it turns on the spot
    west = i + int(np.argmax(np.abs(np.angle(np.exp(1j * (heading[i:] - math.pi)))) < 0.1))
    assert west > i
    assert np.hypot(x[i:west] - 10.0, y[i:west]).max() < 0.3
    ticks = op.ticks[i:west]
    # (its only speed along the body is the point hold's: guidance.pivot_speed)
    assert all(abs(k.left + k.right) / 2 <= PIVOT_HOLD_MAX_MPS + 1e-6 for k in ticks), \
        "drove along the path mid-pivot"
    assert x[-1] < 0.6  # then back along the line


def test_a_pivot_paused_and_pushed_off_its_point_is_not_resumed() -> None:
    """Pushed 1 m sideways while paused in a pivot: the resume is refused with the distance
    to the pivot point, and the machine stays where it is (paused)."""
    op = PauseMidway([], midway=half_turned, wait_s=4.0, push_mps=0.25)
    r = run(CFG, scenario=scenarios.from_path("pivot", mission_path("pivot")), duration=40.0,
            op=op)
    assert op.resumed_at is not None
    refused = r.reply("resume", op.resumed_at)
    assert not refused["ok"] and refused["state"] == "PAUSED"
    assert re.search(r"\d\.\d\d m from the pivot point at s = 10\.00 m \(limit 0\.5 m; -?\d+ "
                     r"deg still to turn there\)", refused["error"]), refused
    after = [k for k in op.ticks if k.t > op.resumed_at]
    assert all(k.state is S.PAUSED and k.left == k.right == 0.0 for k in after)


def test_a_reversing_leg_paused_resumes_in_reverse() -> None:
    """Paused halfway down the reversing leg of a cusp: resumed, it backs on (facing east,
    moving west) to the end, with no fault."""

    def backing(core: GuidanceCore) -> bool:
        tr = core.tick.tracking
        return tr is not None and tr.reverse and tr.s > 15.0

    op = PauseMidway([], midway=backing)
    r = run(CFG, scenario=scenarios.from_path("cusp", mission_path("cusp")), duration=90.0,
            op=op)
    a, states = r.result.series, [k.state for k in op.ticks]
    assert op.resumed_at is not None and r.reply("resume", op.resumed_at)["ok"]
    assert S.FINISHED in states and S.FAULT not in states
    i = r.index(op.resumed_at)
    x, heading = a["e"], a["heading"]
    assert 2.0 < x[i] < 6.0  # paused halfway back
    after = slice(i, len(x) - 25)
    assert np.abs(np.angle(np.exp(1j * heading[after]))).max() < 0.2, "still facing east"
    assert np.all(np.diff(x[after]) < 0.01), "backed on, never forward"
    assert x[-1] < 0.6
