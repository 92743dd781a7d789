"""Every controller in the in-process SIL against the plant with RTK noise, lag and slip.

Short runs (a 12 m straight on the G33 plant, the paper's U-turn from just before
its turn to just after it on the paper's machine, a 20 m offset start at field speed)
so each test stays within a few seconds of CPU; ``benchmarks/controllers.py`` has the
full comparison.  Bounds are on truth (``hil.sil.tracking_metrics``), from the
benchmark's figures with a margin, and each one fails for a controller that does
nothing useful: stopping, driving off, or crawling.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from daemon.cli.sim import DEFAULT_CONFIG, scenario_config
from daemon.config import Config, load_config
from daemon.core.control import CONTROLLERS
from daemon.paths.model import ReferencePath
from drivers.values import MachineState
from hil import scenarios
from hil.plant.vehicle import PlantParams
from hil.scenarios import Scenario
from hil.sil import SilOptions, parse_faults, run_sil

OPTIONS = SilOptions(seed=3, gnss_sigma_m=0.015, gnss_latency_s=0.05, gnss_rate_hz=10.0)
STEADY_XTE_M = 0.05  # G33 straight at 0.5 m/s, seed 3: 2.4-4.2 cm with the tuned gains (Stanley
# 4.2: benchmarks/tune.py traded straight-line accuracy for recovery; drift, RTK noise)
SPEED_SHARE = 0.9  # of the commanded speed, on the straight's middle (issue 12's target)
FIELD_SPEED_MPS = 1.5  # the paper's field speed (Table 4)


def _section(full: Scenario, s0: float, s1: float) -> Scenario:
    """The part of ``full`` between arc lengths s0 and s1, started where ``full`` starts
    (s0 = 0: its own start pose, offset or not), else on the path at s0."""
    p = full.path
    i0, i1 = int(np.searchsorted(p.s, s0)), int(np.searchsorted(p.s, s1)) + 1
    path = ReferencePath(x=p.x[i0:i1], y=p.y[i0:i1], heading=p.heading[i0:i1],
                         curvature=p.curvature[i0:i1], s=p.s[i0:i1] - p.s[i0],
                         speed=p.speed[i0:i1], kind=p.kind[i0:i1], planner=p.planner)
    turn = None if full.turn_start_s is None else max(full.turn_start_s - p.s[i0], 0.0)
    if i0 == 0:
        return Scenario(full.name, path, full.start_e, full.start_n, full.start_heading,
                        turn_start_s=turn)
    return Scenario(full.name, path, float(p.x[i0]), float(p.y[i0]), float(p.heading[i0]),
                    turn_start_s=turn)


def _config(scenario: str, controller: str, speed: float = 0.5) -> Config:
    return scenario_config(load_config(DEFAULT_CONFIG), scenario, controller, speed)


def short_straight() -> Scenario:
    return _section(scenarios.straight(0.5), 0.0, 12.0)


def turn_section() -> Scenario:
    full = scenarios.uturn(0.5)
    assert full.turn_start_s is not None
    return _section(full, full.turn_start_s - 1.0, full.turn_start_s + 30.0)


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_every_controller_completes_straight_and_turn(controller: str) -> None:
    straight = run_sil(_config("straight", controller), short_straight(), PlantParams.g33(),
                       OPTIONS).summary()
    turn = run_sil(_config("uturn", controller), turn_section(), PlantParams.paper_sim(),
                   OPTIONS)
    for summary in (straight, turn.summary()):
        assert summary["completed"], summary
        assert summary["stop_reason"] == "finished"
    assert straight["steady_xte_rms_m"] < STEADY_XTE_M, straight
    assert straight["xte_max_m"] < 2 * STEADY_XTE_M, straight
    assert turn.metrics["xte_max_m"] < 0.03, turn.metrics  # ideal plant: no drift to fight
    if controller != "smc":  # see test_saturation_is_not_smoothness
        assert straight["steady_speed_mps"] >= SPEED_SHARE * 0.5, straight
    # the turn section really contains the whole turn (Table 3 statistics exist)
    assert turn.metrics["turn_deviation"]["samples"] > 1000


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_every_controller_completes_the_offset_start_at_field_speed(controller: str) -> None:
    """0.3 m left and 10 degrees off at 1.5 m/s.  With each track slew-limited on its own
    both tracks rose together from standstill, the commanded turn never happened and five
    of the six stopped OFF_PATH at 0.5 m (issue 12)."""
    cfg = _config("offset", controller, FIELD_SPEED_MPS)
    scenario = _section(scenarios.offset(FIELD_SPEED_MPS), 0.0, 20.0)
    result = run_sil(cfg, scenario, PlantParams.g33(), OPTIONS)
    s = result.summary()
    assert s["completed"] and s["stop_reason"] == "finished", s
    rec = s["recovery"]
    assert rec["recovered"] and rec["time_s"] < 8.0, rec
    assert rec["peak_m"] < 0.4 and rec["overshoot_m"] < 0.2, rec


def test_saturation_is_not_smoothness() -> None:
    """F-SMC against PID on chattering and the time saturated, and the sign() SMC the
    metrics must catch: its yaw-rate flips are more than the tracks' slew limit can
    follow, so it is saturated most of the time and cannot hold its speed."""
    runs = {c: run_sil(_config("straight", c), short_straight(), PlantParams.g33(),
                       OPTIONS).metrics for c in ("fsmc", "pid", "smc")}
    fsmc, pid, smc = runs["fsmc"], runs["pid"], runs["smc"]
    # issue 12's target, 1.2x (seed 3: 1.00x; 1.25x with the gains before the fuzzy
    # gain was made low on the surface, docs/control.md)
    assert fsmc["chattering"] <= 1.2 * pid["chattering"], runs
    assert smc["chattering"] > 2.0 * fsmc["chattering"], runs
    assert smc["time_saturated_s"] > 10.0 * fsmc["time_saturated_s"], runs
    assert smc["steady_speed_mps"] < SPEED_SHARE * 0.5, runs


def test_estop_stops_within_the_limit() -> None:
    cfg = _config("straight", "fsmc")
    options = dataclasses.replace(OPTIONS, faults=parse_faults(["estop@8"]))
    result = run_sil(cfg, short_straight(), PlantParams.g33(), options)
    assert result.stop_reason == "ESTOP"
    stopped = result.faults[0]["stopped_after_s"]
    assert stopped is not None and 0.0 < stopped <= cfg.safety.stop_within_s, result.faults


def test_same_seed_same_summary() -> None:
    cfg = _config("straight", "fsmc")
    options = dataclasses.replace(OPTIONS, max_duration_s=8.0)
    first = run_sil(cfg, short_straight(), PlantParams.g33(), options).summary()
    again = run_sil(cfg, short_straight(), PlantParams.g33(), options).summary()
    other = run_sil(cfg, short_straight(), PlantParams.g33(),
                    dataclasses.replace(options, seed=4)).summary()
    assert first == again
    assert other != first  # the seed reaches the noise: the comparison above can fail


def test_course_error_is_the_direction_the_machine_moves() -> None:
    """The series' ``course_err`` (Table 3 on the paper's phi, the velocity direction) is
    the direction of the truth positions' motion relative to the path, not the heading:
    on the G33 the drift's crab angle separates the two by degrees."""
    result = run_sil(_config("straight", "fsmc"), short_straight(), PlantParams.g33(), OPTIONS)
    a = result.series
    moving = (a["state"] == float(MachineState.FOLLOWING)) & (a["speed"] > 0.4)
    step = 25  # 0.5 s at 50 Hz: the positions' noise-free chord
    idx = np.flatnonzero(moving)[::step]
    de, dn = np.diff(a["e"][idx]), np.diff(a["n"][idx])
    path_heading = short_straight().path.heading[0]
    chord = np.degrees(np.arctan2(dn, de) - path_heading)
    spans = list(itertools.pairwise(idx))
    course, heading = (np.degrees([np.mean(a[c][i0:i1]) for i0, i1 in spans])
                       for c in ("course_err", "heading_err"))
    crab = float(np.sqrt(np.mean((heading - chord) ** 2)))
    assert crab > 1.0  # the case tells the two apart (seed 3: 2.8 deg RMS)
    assert np.sqrt(np.mean((course - chord) ** 2)) < 0.1 * crab  # seed 3: 0.03 deg
