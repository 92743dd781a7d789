"""Coverage missions: turns, the planner on random fields, the mission document, the CLI."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from daemon.cli import main
from daemon.config import VehicleConfig, load_config
from daemon.paths.codec import load_path
from daemon.planning.coverage import planner as planner_module
from daemon.planning.coverage.lanes import Layouts, cell_lanes, scan
from daemon.planning.coverage.mission import Mission, dump_mission
from daemon.planning.coverage.motion import (
    Motion,
    Pose,
    advance,
    dubins,
    fishtail,
    pivot_link,
    probe,
    sample,
    shapes,
    wrap,
)
from daemon.planning.coverage.order import jumps, snake
from daemon.planning.coverage.planner import (
    CoverageInputError,
    CoverageOptions,
    CoveragePlan,
    InfeasibleError,
    plan_coverage,
)
from daemon.planning.coverage.region import Machine
from daemon.planning.coverage.report import sweeps
from daemon.planning.coverage.route import Loop, Shared, _loop_ends, _loop_runs
from daemon.planning.fields import Field, load_field, parse_field

VEHICLE = VehicleConfig()
SCENES = Path(__file__).resolve().parents[1] / "daemon" / "scenes"
DEMO, BLOCK = SCENES / "demo-orchard.geojson", SCENES / "orchard-block.geojson"
poses = st.builds(Pose, st.floats(-20, 20), st.floats(-20, 20), st.floats(-4, 4))


def end_of(start: Pose, motions: list) -> Pose:
    p = start
    for m in motions:
        p = advance(p, m)
    return p


def close(a: Pose, b: Pose) -> bool:
    return math.hypot(a.x - b.x, a.y - b.y) < 1e-6 and abs(wrap(a.heading - b.heading)) < 1e-6


@settings(max_examples=300, deadline=None)
@given(poses, poses, st.floats(0.5, 5.0))
def test_every_dubins_word_ends_at_the_target(a: Pose, b: Pose, r: float) -> None:
    turns = dubins(a, b, r)
    assert turns, "some Dubins word always exists"
    assert [t.length for t in turns] == sorted(t.length for t in turns)
    for t in turns:
        assert close(end_of(a, t.motions), b), t.word
        for run in sample(a, t.motions):
            assert np.all(np.abs(run.curvature) <= 1.0 / r + 1e-9)
            chords = np.hypot(np.diff(run.x), np.diff(run.y))
            ds = np.diff(run.s)  # the arc: never shorter than its chord, at most 1 % longer
            assert np.all(chords <= ds + 1e-9) and np.all(ds <= 1.01 * chords + 1e-3)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.2, 3.9), st.floats(-3, 3), st.sampled_from([1.0, -1.0]))
def test_fishtail_and_pivot_turns_end_at_the_next_lane(offset: float, along: float,
                                                       side: float) -> None:
    a, b = Pose(0.0, 0.0, 0.0), Pose(along, side * offset, math.pi)
    ft = fishtail(a, b, 2.0)
    assert ft is not None and close(end_of(a, ft.motions), b)
    runs = sample(a, ft.motions)
    assert [r.direction for r in runs] == ["forward", "reverse", "forward"]
    assert close(end_of(a, pivot_link(a, b).motions), b)
    assert fishtail(a, Pose(0.0, 4.5, math.pi), 2.0) is None  # wide enough for a U-turn


@settings(max_examples=200, deadline=None)
@given(poses, poses, st.floats(0.5, 5.0), st.floats(0.0, 0.03))
def test_probe_points_are_samples(a: Pose, b: Pose, r: float, tiny: float) -> None:
    """The fit check's cheap first test looks at points of the samples only (so skipping
    a candidate it rejects never changes which one is used), even where a vanishing motion
    ends a run and the sampling drops the sample before it."""
    candidates = [t.motions for t in dubins(a, b, r)]
    candidates += [[Motion(tiny), Motion(math.pi * r, 1.0 / r), Motion(tiny)],
                   pivot_link(a, b).motions]
    ft = fishtail(a, b, r)
    if ft is not None:
        candidates.append(ft.motions)
    x, y = probe([a] * len(candidates), shapes(candidates))
    for i, motions in enumerate(candidates):
        runs = sample(a, motions)
        xy = np.concatenate([np.column_stack((run.x, run.y)) for run in runs]) if runs \
            else np.zeros((0, 2))
        for p in np.column_stack((x[i], y[i]))[~np.isnan(x[i])]:
            assert np.any(np.all(xy == p, axis=1)), (i, p)


@pytest.mark.parametrize("n", range(1, 30))
@pytest.mark.parametrize("jump", [1, 2, 3, 4])
def test_snake_visits_every_lane_once_skipping_rows(n: int, jump: int) -> None:
    seq = snake(n, jump)
    assert sorted(seq) == list(range(n))
    full = (n // (2 * jump + 1)) * (2 * jump + 1)
    assert all(j >= jump for j in jumps(seq[:full])), "whole blocks only skip"


def test_a_sliver_of_a_cell_gets_no_lane_of_its_own() -> None:
    """The demo orchard's decomposition cut an 8 cm strip off the top of the corridor below
    the tree block and joined it to the 2 m higher blob where the ring bends round the
    block's corner: that cell's lane ran the strip's 27 m, over the ring beside it."""
    cell = shapely.Polygon([(0, 0), (27, 0), (27, 0.08), (4, 0.08), (4, 2), (0, 2)])
    machine = Machine(VEHICLE.deck_width_m, 0.05, VEHICLE.half_width_m,
                      VEHICLE.min_turn_radius_m, 0.3)
    lanes = cell_lanes(cell, 0.0, machine)
    assert lanes and max(ln.length for ln in lanes) < 4.1  # (the opening rounds by 1 cm)


# --------------------------------------------------------------------------- random fields


def field_text(exterior: list[tuple[float, float]], keepouts: list[list[tuple[float, float]]]
               ) -> str:
    def poly(c: list[tuple[float, float]]) -> dict:
        ring = [list(p) for p in c]
        return {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}
    feats = [{"type": "Feature", "properties": {"role": "boundary"}, "geometry": poly(exterior)}]
    feats += [{"type": "Feature", "properties": {"role": "keep-out"}, "geometry": poly(k)}
              for k in keepouts]
    return json.dumps({"type": "FeatureCollection", "features": feats,
                       "properties": {"frame": "local",
                                      "origin": {"lat_deg": 52.0, "lon_deg": 5.0}}})


@st.composite
def convex_fields(draw: st.DrawFn) -> str:
    n = draw(st.integers(4, 7))
    w, h = draw(st.floats(35, 70)), draw(st.floats(30, 60))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi), min_size=n, max_size=n,
                                  unique=True)))
    pts = [(w / 2 * math.cos(a), h / 2 * math.sin(a)) for a in angles]
    hull = shapely.convex_hull(shapely.MultiPoint(pts))
    if not isinstance(hull, shapely.Polygon) or hull.area < 900 or \
            min(hull.minimum_rotated_rectangle.exterior.length / 4, 99) < 20:
        hull = shapely.box(-w / 2, -h / 2, w / 2, h / 2)
    return field_text(list(hull.exterior.coords)[:-1], [])


@st.composite
def concave_fields(draw: st.DrawFn) -> str:
    w, h = draw(st.floats(50, 80)), draw(st.floats(45, 70))
    nw, nh = draw(st.floats(0.3, 0.45)) * w, draw(st.floats(0.3, 0.45)) * h  # the notch
    ext = [(0, 0), (w, 0), (w, h - nh), (w - nw, h - nh), (w - nw, h), (0, h)]
    keepouts = []
    if draw(st.booleans()):  # a pond well inside
        cx, cy, r = 0.35 * w, 0.4 * h, draw(st.floats(3, 6))
        keepouts.append([(cx + r * math.cos(t), cy + 0.7 * r * math.sin(t))
                         for t in np.linspace(0, 2 * math.pi, 16, endpoint=False)])
    return field_text(ext, keepouts)


TARGET_PCT = 99.5  # the planned coverage, of the mowable area the machine can reach
CURVATURE_LIMIT = 1.05 / VEHICLE.min_turn_radius_m + 0.001  # as the upload check allows


def chord_curvature(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The curvature the upload check recomputes: the turn between chords over their mean
    length."""
    d = np.diff(np.column_stack((x, y)), axis=0)
    length = np.hypot(d[:, 0], d[:, 1])
    turn = np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(d[:, 1], d[:, 0])))))
    return turn / (0.5 * (length[:-1] + length[1:]))


def check_plan(text: str, vehicle: VehicleConfig = VEHICLE) -> None:
    """A field of the generated families is feasible by construction (wide enough for the
    turns everywhere): it must plan, cover the target of what the machine can reach (the
    mowable area without what it did not mow of the boundary's corners a forward-only
    machine cannot reach: daemon.core.metrics.unreachable_corners), and every segment must
    be one the machine can drive where it is (pivots: on the spot, the deck off)."""
    f = parse_field(text, "random.geojson")
    plan = plan_coverage(f, vehicle, CoverageOptions(width_m=VEHICLE.deck_width_m))
    r = plan.report
    assert r.turns_outside == 0, "every turn stays in the field and out of keep-out buffers"
    assert r.transits_through_obstacles == 0
    assert r.coverage_reachable_pct >= TARGET_PCT, (r, plan.warnings)
    reach = plan.model.machine.reach_m
    segments = plan.mission.segments
    for seg in segments:  # the whole mission, not only the turns
        assert plan.model.all_inside(seg.run.x, seg.run.y)
        assert seg.deck == (seg.kind in ("mow", "headland") and seg.direction != "pivot")
        if seg.direction != "pivot":
            assert np.all(np.diff(seg.run.s) > 0)
            if len(seg.run.x) > 2:
                k = chord_curvature(seg.run.x, seg.run.y).max()
                assert k <= CURVATURE_LIMIT, (seg.kind, seg.shape, k)
    for a, b in itertools.pairwise(segments):  # one path: each segment starts where the last ends
        assert math.hypot(a.run.x[-1] - b.run.x[0], a.run.y[-1] - b.run.y[0]) < 1e-6
    assert reach >= VEHICLE.half_width_m


ACUTE_TIP = field_text([(-24.816102213206104, -10.348105216843786),
                        (14.318011105505704, 24.823394051832945), (26.5, 0.0),
                        (25.4445125962347, -8.242757196868313)], [])


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(convex_fields())
@example(ACUTE_TIP)  # a 40-degree tip: the crescents between its rings were left unmown
def test_random_convex_fields(text: str) -> None:
    check_plan(text)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(concave_fields())
def test_random_concave_fields(text: str) -> None:
    check_plan(text)


PIVOTING = dataclasses.replace(VEHICLE, pivot_turns=True)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(convex_fields())
@example(ACUTE_TIP)
def test_random_convex_fields_with_corner_reaches(text: str) -> None:
    """With pivots the rings go into their corners: the same checks (the corners count
    as reachable then), every pivot inside the field."""
    check_plan(text, PIVOTING)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(concave_fields())
@example(field_text([(0, 0), (60, 0), (60, 35), (36, 35), (36, 50), (0, 50)],
                    [[(14, 14), (26, 14), (26, 24), (14, 24)]]))  # a keep-out's corners
def test_random_concave_fields_with_corner_reaches(text: str) -> None:
    check_plan(text, PIVOTING)


def test_rings_reach_into_corners_when_the_vehicle_may_pivot() -> None:
    """A rectangle with a rectangular keep-out: with pivots the rings drive into the
    boundary's corners and round the keep-out's by its mitre, turning on the spot there
    with the deck off; the keep-out's corners are reached (the pass goes on beyond the
    corner and comes back diagonally onto the next edge).  Round corners (the default
    without pivots, or --corners round) miss the ground there."""
    f = parse_field(field_text([(0, 0), (50, 0), (50, 40), (0, 40)],
                               [[(18, 14), (32, 14), (32, 26), (18, 26)]]), "k.geojson")
    opt = CoverageOptions(width_m=VEHICLE.deck_width_m, angle="deg", angle_deg=0.0)
    plans = {c: plan_coverage(f, PIVOTING, dataclasses.replace(opt, corners=c))
             for c in ("auto", "round")}
    sharp, rounded = plans["auto"], plans["round"]
    pivots = [s for s in sharp.mission.segments if s.kind == "headland"
              and s.direction == "pivot"]
    assert len(pivots) >= 4 + 4 * 3  # the boundary's corners, the keep-out's reached
    assert not [s for s in rounded.mission.segments if s.kind == "headland"
                and s.direction == "pivot"]
    for s in pivots:
        assert not s.deck and s.run.turned > 0
        assert sharp.model.all_inside(s.run.x, s.run.y)
    # every corner of the field within 1 m of its vertex is mown (the deck's reach)
    corner = shapely.box(49.0, 39.0, 50.0, 40.0)

    def mown(plan: CoveragePlan) -> float:
        return float(shapely.union_all(sweeps(plan.mission, 1.2)).intersection(corner).area)
    assert mown(sharp) > mown(rounded) + 0.3
    assert sharp.report.missed_m2 < rounded.report.missed_m2 - 4.0
    assert sharp.report.turns_outside == 0 and sharp.report.transits_through_obstacles == 0
    with pytest.raises(CoverageInputError, match=r"vehicle\.pivot_turns"):
        plan_coverage(f, VEHICLE, dataclasses.replace(opt, corners="pivot"))
    with pytest.raises(CoverageInputError, match="corners 'x'"):
        plan_coverage(f, PIVOTING, dataclasses.replace(opt, corners="x"))


def test_the_demo_orchard_plans_its_target_with_corner_reaches() -> None:
    """The issue's 99.5 % of the mowable area on the demo orchard, planned for a vehicle
    that may turn on the spot (98.8 % before the rings went into their corners)."""
    plan = plan_coverage(load_field(DEMO), PIVOTING,
                         CoverageOptions(width_m=VEHICLE.deck_width_m))
    assert plan.report.coverage_pct >= TARGET_PCT
    assert plan.report.turns_outside == 0 and plan.report.transits_through_obstacles == 0


def test_the_shed_is_ringed_between_it_and_the_boundary() -> None:
    """The demo orchard's shed is 2 m from the boundary: its headland loop does not fit
    whole (it was left out); it is driven in the passes that fit, one of them along the
    shed's east side between the shed and the boundary's ring."""
    field = load_field(DEMO)
    plan = plan_coverage(field, VEHICLE, CoverageOptions(width_m=VEHICLE.deck_width_m))
    east = [s for s in plan.mission.of_kind("headland")
            if np.any((s.run.x > 38.8) & (s.run.x < 39.1) & (s.run.y > 33) & (s.run.y < 37))]
    assert east


def test_lanes_at_a_fixed_angle_never_trap_the_machine() -> None:
    """Lanes at 0 degrees on the orchard block end against the block's rows: a cell that
    ended there left every later unit unreachable (1 % coverage).  No unit may end where the
    machine cannot get on to the next."""
    field = load_field(BLOCK)
    plan = plan_coverage(field, VEHICLE, CoverageOptions(width_m=VEHICLE.deck_width_m,
                                                         angle="deg", angle_deg=0.0))
    assert plan.report.coverage_pct >= 99.0 and not any("reachable" in w
                                                        for w in plan.warnings)


def test_lanes_run_along_a_rectangle_s_long_edges() -> None:
    """The angle objective counts the lanes as laid (a lane slanting along a headland's
    straight mows a wedge, the rest twice): a rectangle's lanes run along its edges."""
    plan = plan_coverage(parse_field(RECT, "r.geojson"), VEHICLE,
                         CoverageOptions(width_m=VEHICLE.deck_width_m))
    assert plan.mission.planner["angle_deg"] in (0.0, 180.0)


def test_the_auto_angle_is_never_slower_than_the_fixed_angles() -> None:
    """``--angle auto`` minimises the mission's time (the report's ``time_s``, what the
    benchmark compares): it plans the fixed alternatives too, so it is never slower than
    lanes at 0 degrees, along the longest edge or along the tree rows (the demo orchard's
    auto mission was 4.8 % slower than at 0 degrees: the search's estimate does not see the
    routing)."""
    field = load_field(DEMO)
    auto = CoverageOptions(width_m=VEHICLE.deck_width_m)

    def time_s(opt: CoverageOptions) -> float:
        return plan_coverage(field, VEHICLE, opt).report.time_s

    best = time_s(auto)
    assert best <= time_s(dataclasses.replace(auto, angle="deg", angle_deg=0.0)) + 1e-6
    assert best <= time_s(dataclasses.replace(auto, angle="edge")) + 1e-6
    assert best <= time_s(dataclasses.replace(auto, angle="rows")) + 1e-6


class _Forgetful(dict):
    """A cache that never finds what it was given: every candidate angle planned alone."""

    def __contains__(self, key: object) -> bool:
        return False


def plan_alone(field: Field, opt: CoverageOptions) -> CoveragePlan:
    """The plan with nothing shared between the candidate angles (the routes' Shared, the
    cells' and lanes' Layouts; the linker's transits and escapes, remembered before any
    of those were shared, stay)."""
    def shared() -> Shared:
        return Shared(entries=_Forgetful(), pieces=_Forgetful(), patches=_Forgetful(),
                      cells=_Forgetful())

    def layouts(self: Layouts, machine: Machine) -> None:
        self.machine, self._cells, self._lanes = machine, _Forgetful(), _Forgetful()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(planner_module, "Shared", shared)
        mp.setattr(Layouts, "__init__", layouts)
        return plan_coverage(field, VEHICLE, opt)


def assert_same_missions(a: Mission, b: Mission) -> None:
    """Segment by segment, point by point to the bit; links may be numbered otherwise (ids
    come from one counter for all candidates) but must group the same segments."""
    assert len(a.segments) == len(b.segments) and a.planner == b.planner
    ids: tuple[dict[int, int], dict[int, int]] = ({}, {})
    for i, (s, t) in enumerate(zip(a.segments, b.segments, strict=True)):
        assert (s.kind, s.deck, s.direction, s.speed_mps, s.shape, s.yaw_rate_rps) == \
            (t.kind, t.deck, t.direction, t.speed_mps, t.shape, t.yaw_rate_rps), i
        if s.kind in ("turn", "transit") or s.shape == "bump":
            assert ids[0].setdefault(s.unit, len(ids[0])) == \
                ids[1].setdefault(t.unit, len(ids[1])), i
        else:
            assert s.unit == t.unit, i
        for name in ("x", "y", "heading", "curvature", "s"):
            assert np.array_equal(getattr(s.run, name), getattr(t.run, name)), (i, name)


@pytest.mark.parametrize("scene", ["demo-orchard", "concave-pond", "orchard-block"])
def test_what_the_candidate_angles_share_does_not_change_the_mission(scene: str) -> None:
    """``auto`` plans several whole missions; what they share (loop entries, a cell's
    variants and turns, the passes over an unmown patch, cells and lanes, drawn once for
    all: planning time) gives the mission each would give planned alone."""
    field = load_field(SCENES / f"{scene}.geojson")
    opt = CoverageOptions(width_m=VEHICLE.deck_width_m)
    assert_same_missions(plan_coverage(field, VEHICLE, opt).mission,
                         plan_alone(field, opt).mission)


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(convex_fields(), concave_fields()))
def test_what_the_candidate_angles_share_does_not_change_random_missions(text: str) -> None:
    field = parse_field(text, "random.geojson")
    opt = CoverageOptions(width_m=VEHICLE.deck_width_m)
    assert_same_missions(plan_coverage(field, VEHICLE, opt).mission,
                         plan_alone(field, opt).mission)


# --------------------------------------------------------------------------- mission + CLI

RECT = field_text([(0, 0), (40, 0), (40, 30), (0, 30)], [])


@pytest.mark.parametrize(("scene", "turns"), [
    ("demo-orchard", False), ("concave-pond", False), ("orchard-block", False),
    ("demo-orchard", True)])
def test_shipped_missions_pass_the_upload_check(scene: str, turns: bool) -> None:
    """The mission file of every shipped field is one the daemon accepts: the upload check
    recomputes headings and curvature per segment from the points (a clipped pass over a
    crescent once turned at 1.6x the vehicle's limit at its cut end), and with pivots and
    reversing allowed checks every cusp and pivot where segments join (a shared point once
    carried the incoming heading)."""
    vehicle = dataclasses.replace(VEHICLE, pivot_turns=turns, reverse_turns=turns)
    plan = plan_coverage(load_field(SCENES / f"{scene}.geojson"), vehicle,
                         CoverageOptions(width_m=VEHICLE.deck_width_m))
    path = load_path(dump_mission(plan.mission, 1 / VEHICLE.min_turn_radius_m),
                     max_curvature=1 / VEHICLE.min_turn_radius_m,
                     max_speed=VEHICLE.max_speed_mps, reverse=turns, pivot=turns,
                     max_yaw_rate=1.0)
    kinds = {g.kind for g in path.segments}
    assert {"mow", "headland", "turn"} <= kinds
    assert all(g.deck == (g.kind in ("mow", "headland") and g.direction != "pivot")
               for g in path.segments)
    driven = [s for s in plan.mission.segments if s.direction != "pivot" and s.length > 0]
    assert math.isclose(path.length_m, sum(s.length for s in driven), rel_tol=1e-3)
    assert path.segments[-1].end == len(path) - 1


def test_bad_options_and_infeasible_fields() -> None:
    f = parse_field(RECT, "r.geojson")
    for kw, needle in (({"width_m": 0.0}, "must be > 0"), ({"width_m": 50.0}, "larger than"),
                       ({"width_m": 1.2, "overlap_m": 1.2}, "overlap"),
                       ({"width_m": 1.2, "turn": "pivot"}, "vehicle.pivot_turns")):
        with pytest.raises(CoverageInputError, match=needle):
            plan_coverage(f, VEHICLE, CoverageOptions(**kw))  # type: ignore[arg-type]
    strip = parse_field(field_text([(0, 0), (60, 0), (60, 5), (0, 5)], []), "s.geojson")
    with pytest.raises(InfeasibleError, match=r"vehicle\.min_turn_radius_m"):
        plan_coverage(strip, VEHICLE, CoverageOptions(width_m=1.2))


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    field = tmp_path / "f.geojson"
    field.write_text(RECT)
    out = tmp_path / "m.json"
    assert main(["plan", "--coverage", "--map", str(field), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["turns_outside"] == 0 and summary["coverage_pct"] > 98
    doc = json.loads(out.read_text())
    assert doc["format"] == "mowerd-path" and doc["version"] == 2 and doc["segments"]
    bad = tmp_path / "bad.geojson"
    bad.write_text(field_text([(0, 0), (10, 10), (10, 0), (0, 10)], []))
    outside = tmp_path / "outside.geojson"
    outside.write_text(field_text([(0, 0), (40, 0), (40, 30), (0, 30)],
                                  [[(50, 50), (55, 50), (55, 55)]]))
    strip = tmp_path / "strip.geojson"
    strip.write_text(field_text([(0, 0), (60, 0), (60, 5), (0, 5)], []))
    for args, code, needle in (
            ([str(bad)], 2, "feature 0: invalid geometry: Self-intersection"),
            ([str(outside)], 2, "feature 1 (keep-out Polygon): lies outside"),
            ([str(field), "--width", "0"], 2, "the deck width must be > 0"),
            ([str(field), "--width", "-1"], 2, "the deck width must be > 0"),
            ([str(field), "--width", "90"], 2, "larger than the field"),
            ([str(field), "--turn", "fishtail"], 2, "vehicle.reverse_turns"),
            ([str(field), "--corners", "pivot"], 2, "vehicle.pivot_turns"),
            ([str(field), "--angle", "rows"], 2, "no tree rows"),
            ([str(strip)], 3, "no feasible mission")):
        assert main(["plan", "--coverage", "--map", *args]) == code, args
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err, err


def test_the_cli_pivots_at_the_configured_yaw_rate_limit(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    """A mission's pivots turn at the config's control.max_yaw_rate_rps: the most the upload
    check accepts (the Table 4 machine's 0.2 rad/s refused the planner's fixed 0.5)."""
    field = tmp_path / "f.geojson"
    field.write_text(RECT)
    for rate in (0.2, 1.0):
        config = tmp_path / f"pivots-{rate}.toml"
        config.write_text(f"[vehicle]\npivot_turns = true\n[control]\nmax_yaw_rate_rps = {rate}\n")
        out = tmp_path / f"m-{rate}.json"
        assert main(["plan", "--coverage", "--map", str(field), "--config", str(config),
                     "-o", str(out)]) == 0, capsys.readouterr().err
        cfg = load_config(config)
        path = load_path(out.read_bytes(), max_curvature=1.0 / cfg.vehicle.min_turn_radius_m,
                         max_speed=cfg.vehicle.max_speed_mps, pivot=True, max_yaw_rate=rate)
        rates = {g.yaw_rate_rps for g in path.segments if g.direction == "pivot"}
        assert rates == {rate}, rates


def test_a_transit_between_close_poses_pivots_where_the_vehicle_may() -> None:
    """Between two poses 1.2 m apart facing the same way the only Dubins link is a loop of
    about 2 pi R, over the ground just driven (the demo's SIL run stopped where the tracker
    matched the wrong pass of it); a vehicle that may pivot turns on the spot instead."""
    from daemon.planning.coverage.planner import _Planner

    f = parse_field(RECT, "r.geojson")
    a, b = Pose(20.0, 15.0, -math.pi / 2 - 0.3), Pose(18.8, 15.0, -math.pi / 2)
    links = {v.pivot_turns: _Planner(f, v, CoverageOptions(width_m=1.2)).linker.transit(a, b)
             for v in (VEHICLE, PIVOTING)}
    assert links[False] is not None and links[False].shape == "dubins"
    assert links[False].length > 4 * VEHICLE.min_turn_radius_m
    assert links[True] is not None and links[True].shape == "pivot"
    assert links[True].time_s < links[False].time_s and links[True].length < 1.3


@settings(max_examples=40, deadline=None)
@given(st.integers(8, 400), st.floats(0.05, 0.45), st.floats(0.0, 1.0), st.floats(0.2, 3.0))
def test_a_loop_entry_s_poses_are_its_run_s(n: int, step: float, where: float,
                                             wobble: float) -> None:
    """A headland loop's entry is checked without sampling its run (planning time): the
    poses it starts and ends in are the run's, to the bit (the headings unwrapped round the
    loop), and the run's where the chords are too long or short for the shortcut."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    radius = n * step / (2 * np.pi)
    r = radius * (1.0 + 0.2 * np.sin(wobble * 3 * t))
    x, y = np.append(r * np.cos(t), r[0]), np.append(r * np.sin(t), 0.0)
    lp = Loop(0, 0, x, y)
    entry = min(int(where * (n - 1)), n - 1)
    runs = _loop_runs(lp, entry)
    assert len(runs) == 1 and _loop_ends(lp, entry) == (runs[0].start, runs[0].end)
    cornered = Loop(0, 0, x, y, pivots=(0, n // 2))  # with pivots: the runs' own ends
    runs = _loop_runs(cornered, entry)
    assert _loop_ends(cornered, entry) == (runs[0].start, runs[-1].end)


def scan_by_line(region: shapely.Geometry, ys: np.ndarray, half: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`scan` one line at a time with shapely: each stretch of the line in the region
    widened to the strip-edge stretches that overlap it, then (where there are any) merged."""
    minx, _, maxx, _ = region.bounds

    def stretches(y: float) -> list[tuple[float, float]]:
        cut = region.intersection(shapely.LineString([(minx - 1, y), (maxx + 1, y)]))
        return sorted((p.bounds[0], p.bounds[2]) for p in getattr(cut, "geoms", [cut])
                      if p.geom_type == "LineString" and p.length > 0)
    out = []
    for y in ys:
        strips = stretches(y - half) + stretches(y + half)
        lanes = []
        for a, b in stretches(y):
            over = [(sa, sb) for sa, sb in strips if sa < b and sb > a]
            lanes.append((min([a] + [sa for sa, _ in over]), max([b] + [sb for _, sb in over])))
        if strips:
            merged: list[tuple[float, float]] = []
            for a, b in sorted(lanes):
                if merged and a <= merged[-1][1]:
                    merged[-1] = (merged[-1][0], max(merged[-1][1], b))
                else:
                    merged.append((a, b))
            lanes = merged
        out += [(y, a, b) for a, b in lanes]
    return tuple(np.array([r[i] for r in out]) for i in range(3))  # type: ignore[return-value]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 30), st.floats(0, 20)), min_size=3, max_size=9),
       st.floats(0.1, 1.0))
def test_the_angle_search_scan_is_the_lanes_line_by_line(pts: list[tuple[float, float]],
                                                          half: float) -> None:
    """The scan (all lines at once, numpy: the angle search's cost) gives the stretches a
    line-by-line clipping gives, to a micrometre (the crossings by another formula)."""
    region = shapely.convex_hull(shapely.MultiPoint(pts)).buffer(2.0).difference(
        shapely.Point(pts[0]).buffer(1.5))
    ys = np.arange(region.bounds[1] + 0.13, region.bounds[3], 0.7)
    got, want = scan(region, ys, half), scan_by_line(region, ys, half)
    assert all(len(g) == len(w) and np.allclose(g, w, atol=1e-6)
               for g, w in zip(got, want, strict=True))
