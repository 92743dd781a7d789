"""Single antenna in the SIL: the gyro calibrated at standstill, the alignment creep, and
when it is refused or ends in the ALIGNMENT fault.

The plant's receiver sends no HDT (``SilOptions(dual_antenna=False)``); at standstill
the daemon has a position but no heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import pytest
from sil_rig import BASE, configured

from daemon.commands import OperatorCommand
from daemon.core.alignment import STEER_LIMIT_RAD, straight_lead_m
from daemon.core.guidance import wrap_angle
from daemon.core.loop import GuidanceCore
from drivers.values import FaultCode, MachineState
from hil import scenarios
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.scenarios import Scenario
from hil.sil import SilOptions, SilResult, run_sil

S = MachineState
CAL_S = BASE.estimation.bias_calibration_s


@dataclass
class Requests:
    """Sends ``align`` at the given times and keeps the replies and every state seen."""

    at: list[float]
    replies: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    states: list[tuple[float, MachineState]] = field(default_factory=list)
    creep_m: float = 0.0
    armed_heading_error: float | None = None  # rad, estimate - truth, when first ARMED

    def __call__(self, core: GuidanceCore, plant: Plant, now: float) -> None:
        if self.at and now >= self.at[0]:
            self.at.pop(0)
            self.replies.append((now, core.request(OperatorCommand.ALIGN, now, peer="test")))
        self.states.append((now, core.sm.state))
        if core.creep is not None:
            self.creep_m = core.creep.travelled_m
        if core.sm.state is S.ARMED and self.armed_heading_error is None:
            self.armed_heading_error = wrap_angle(core.estimator.pose.heading
                                                  - plant.truth.heading)


def run(scenario: Scenario, at: list[float], duration: float, **cfg: dict[str, Any]
        ) -> tuple[SilResult, Requests]:
    ops = Requests(at)
    # start_delay_s beyond the run: only this test's requests start anything
    result = run_sil(configured(**cfg), scenario, PlantParams.g33(),
                     SilOptions(seed=3, dual_antenna=False, start_delay_s=1e6,
                                max_duration_s=duration, end_at_rest_s=None), on_tick=ops)
    return result, ops


def straight_at(e: float = 0.0, n: float = 0.0, heading_deg: float = 0.0) -> Scenario:
    return replace(scenarios.straight(), start_e=e, start_n=n,
                   start_heading=math.radians(heading_deg))


def test_refused_until_the_gyro_is_calibrated_then_aligns_and_follows() -> None:
    result, ops = run(straight_at(), [1.0, CAL_S + 0.5], 30.0)
    (_, early), (_, later) = ops.replies
    assert not early["ok"] and "gyro bias not calibrated" in early["error"], early
    assert later["ok"] and later["state"] == "ALIGNING", later
    seen = [s for _, s in ops.states]
    first = {s: seen.index(s) for s in (S.ALIGNING, S.ARMED, S.FOLLOWING)}
    assert first[S.ALIGNING] < first[S.ARMED] < first[S.FOLLOWING]
    assert BASE.alignment.distance_m <= ops.creep_m <= 2.0
    status = result.final_status
    assert status["heading"]["std_deg"] < BASE.safety.engage_max_heading_std_deg
    assert status["heading"]["gyro_bias_calibrated"]
    following = result.series["state"] == float(S.FOLLOWING)
    assert following.sum() > 10 * BASE.loop.rate_hz  # it follows the line after the creep
    # engaged within the engage distance (the creep crabs: slow, the drift is large beside
    # the speed), then back on the line
    xte = abs(result.series["xte"][following])
    assert xte[0] <= BASE.safety.engage_max_distance_m
    assert xte[-2 * int(BASE.loop.rate_hz):].max() < 0.05


@pytest.mark.parametrize("adapter", ["odrive", "vesc", "cia402"])
def test_every_track_adapter_ends_the_creep_and_follows(adapter: str) -> None:
    """The creep's end waits for the tracks at rest in the adapter's feedback.  It read the
    native TRACK_FB only, which the other adapters never fill: they stayed in ALIGNING."""
    _, ops = run(straight_at(), [CAL_S + 0.5], 20.0, tracks={"adapter": adapter})
    seen = [s for _, s in ops.states]
    assert S.FOLLOWING in seen and S.FAULT not in seen
    assert seen.index(S.ALIGNING) < seen.index(S.ARMED) < seen.index(S.FOLLOWING)


def test_the_creep_with_a_reversal_splits_the_heading_from_the_crab() -> None:
    """The default creep, 0.5 m ahead, 0.5 m back, 0.95 m ahead: the reversal flips the
    drift's crab angle and not the heading, so the heading it engages with is the true one
    within 2 deg; the straight creep at one speed, on the same seed, leaves it off by the
    crab angle."""
    _, ops = run(straight_at(), [CAL_S + 0.5], 20.0)
    seen = {s for _, s in ops.states}
    assert {S.ALIGNING, S.ARMED} <= seen and S.FAULT not in seen
    assert BASE.alignment.distance_m <= ops.creep_m <= 2.0
    assert ops.armed_heading_error is not None
    assert abs(math.degrees(ops.armed_heading_error)) < 2.0
    _, straight = run(straight_at(), [CAL_S + 0.5], 20.0,
                      alignment={"reverse_m": 0.0, "distance_m": 1.5})
    assert straight.armed_heading_error is not None
    assert abs(math.degrees(straight.armed_heading_error)) > 5.0


def test_refused_far_from_the_path_start() -> None:
    _, ops = run(straight_at(e=-1.0), [CAL_S + 0.5], CAL_S + 1.0)
    ((_, reply),) = ops.replies
    assert not reply["ok"] and "m from the path's start" in reply["error"], reply
    assert all(s is S.IDLE for _, s in ops.states)


def test_refused_when_the_first_segment_is_curved() -> None:
    circle = scenarios.circle()
    assert straight_lead_m(circle.path.s, circle.path.heading, circle.path.curvature) < 0.1
    _, ops = run(circle, [CAL_S + 0.5], CAL_S + 1.0)
    ((_, reply),) = ops.replies
    assert not reply["ok"] and "straight, the creep needs more than" in reply["error"], reply


def test_a_heading_off_the_path_ends_in_the_alignment_fault_at_rest() -> None:
    # 63 deg off a straight line, on its start: the creep turns at most 30 deg of it
    # (STEER_LIMIT_RAD) and finds it, the limit is 30 deg
    off = BASE.safety.engage_max_heading_deg + math.degrees(STEER_LIMIT_RAD) + 3.0
    result, ops = run(straight_at(heading_deg=off), [CAL_S + 0.5], 20.0)
    assert ops.replies[0][1]["ok"]
    status = result.final_status
    assert status["state"] == "FAULT" and status["fault"] == FaultCode.ALIGNMENT.name
    assert result.series["speed"][-1] < 0.01  # stopped
    assert ops.creep_m <= 2.0
    assert S.FOLLOWING not in {s for _, s in ops.states}
