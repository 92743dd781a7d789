"""A mission driven in the SIL, segment by segment: the deck only on mowing segments, a
reversing leg backed down facing the way the machine came, a pivot turned on the spot with
heading progress (no NO_PROGRESS while the machine stands and turns)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import mission_path
from sil_rig import BASE, S, configured, run

from daemon.paths.codec import load_path
from daemon.planning.coverage.mission import dump_mission
from daemon.planning.coverage.planner import CoverageOptions, plan_coverage
from daemon.planning.fields import load_field
from hil import scenarios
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
