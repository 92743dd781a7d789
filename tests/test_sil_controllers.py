"""Every controller in the in-process SIL against the plant with RTK noise, lag and slip.

Short runs (a 12 m straight on the G33 plant, the paper's U-turn from just before
its turn to just after it on the paper's machine) so each test stays within a few
seconds of CPU; ``benchmarks/controllers.py`` has the full comparison.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from daemon.cli.sim import DEFAULT_CONFIG, scenario_config
from daemon.config import Config, load_config
from daemon.core.control import CONTROLLERS
from daemon.paths.model import ReferencePath
from hil import scenarios
from hil.plant.vehicle import PlantParams
from hil.scenarios import Scenario
from hil.sil import SilOptions, parse_faults, run_sil

XTE_BOUND_M = 0.15  # a sane bound: 3x the worst seen in the benchmark on these paths
OPTIONS = SilOptions(seed=3, gnss_sigma_m=0.015, gnss_latency_s=0.05, gnss_rate_hz=10.0)


def _section(full: Scenario, s0: float, s1: float) -> Scenario:
    """The part of ``full`` between arc lengths s0 and s1, started on the path at s0."""
    p = full.path
    i0, i1 = int(np.searchsorted(p.s, s0)), int(np.searchsorted(p.s, s1)) + 1
    path = ReferencePath(x=p.x[i0:i1], y=p.y[i0:i1], heading=p.heading[i0:i1],
                         curvature=p.curvature[i0:i1], s=p.s[i0:i1] - p.s[i0],
                         speed=p.speed[i0:i1], kind=p.kind[i0:i1], planner=p.planner)
    turn = None if full.turn_start_s is None else max(full.turn_start_s - p.s[i0], 0.0)
    return Scenario(full.name, path, float(p.x[i0]), float(p.y[i0]), float(p.heading[i0]),
                    turn_start_s=turn)


def _config(scenario: str, controller: str) -> Config:
    return scenario_config(load_config(DEFAULT_CONFIG), scenario, controller, 0.5)


def short_straight() -> Scenario:
    return _section(scenarios.straight(0.5), 0.0, 12.0)


def turn_section() -> Scenario:
    full = scenarios.uturn(0.5)
    assert full.turn_start_s is not None
    return _section(full, full.turn_start_s - 1.0, full.turn_start_s + 30.0)


@pytest.mark.parametrize("controller", sorted(CONTROLLERS))
def test_every_controller_completes_straight_and_turn(controller: str) -> None:
    straight = run_sil(_config("straight", controller), short_straight(), PlantParams.g33(),
                       OPTIONS)
    turn = run_sil(_config("uturn", controller), turn_section(), PlantParams.paper_sim(),
                   OPTIONS)
    for result in (straight, turn):
        summary = result.summary()
        assert summary["completed"], summary
        assert summary["stop_reason"] == "finished"
        assert summary["xte_max_m"] < XTE_BOUND_M, summary
    # the turn section really contains the whole turn (Table 3 statistics exist)
    assert turn.metrics["turn_deviation"]["samples"] > 1000


def test_fsmc_chatters_less_than_smc_with_sign() -> None:
    chatter = {c: run_sil(_config("straight", c), short_straight(), PlantParams.g33(),
                          OPTIONS).metrics["chattering"] for c in ("fsmc", "smc")}
    assert chatter["fsmc"] < 0.8 * chatter["smc"], chatter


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
