"""daemon.core.alignment, pure: when the creep may run, its command, its verdict."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from daemon.config import AlignmentConfig, Config
from daemon.core.alignment import (
    STEER_LIMIT_RAD,
    AlignmentCreep,
    alignment_failure,
    alignment_problems,
    straight_lead_m,
)
from daemon.core.engage import EngagePoint
from daemon.core.estimation import Pose

CFG = Config()


def pose(std_heading_deg: float = math.inf, calibrated: bool = True,
         valid: bool = False) -> Pose:
    return Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02, math.radians(std_heading_deg), valid,
                bias_calibrated=calibrated)


def test_a_machine_fit_to_align_has_no_problem() -> None:
    assert alignment_problems(pose(), 0.1, 10.0, CFG) == ()


def test_each_reason_is_named() -> None:
    problems = alignment_problems(pose(std_heading_deg=1.0, calibrated=False), 0.8, 1.0, CFG)
    assert problems == (
        "the heading is known: use start",
        f"gyro bias not calibrated: stand still {CFG.estimation.bias_calibration_s:g} s first",
        f"0.80 m from the path's start (limit {CFG.safety.engage_max_distance_m:g} m)",
        f"the path's first 1.00 m are straight, the creep needs more than "
        f"{CFG.alignment.distance_m:g} m")
    assert alignment_problems(pose(), math.nan, 10.0, CFG)  # NaN counts as too far


def test_straight_lead_ends_where_the_path_bends() -> None:
    s = np.linspace(0.0, 10.0, 101)
    curvature = np.where(s < 4.0, 0.0, 0.2)
    heading = np.concatenate(([0.0], np.cumsum(curvature[:-1] * np.diff(s))))
    assert math.isclose(straight_lead_m(s, heading, curvature), 4.0)
    assert straight_lead_m(s, np.zeros_like(s), np.zeros_like(s)) == 10.0


def moving(yaw_rate: float = 0.0, **kw: float | bool) -> Pose:
    """The pose of a creeping machine (0.2 m/s), without a heading unless ``valid``."""
    return replace(Pose(0.0, 0.0, 0.0, 0.0, 0.2, yaw_rate, 0.02, math.radians(20.0), False),
                   **kw)


def test_the_creep_holds_its_heading_and_ends_at_its_distance() -> None:
    creep = AlignmentCreep(AlignmentConfig(distance_m=1.0, speed_mps=0.2), 0.0, (0.0, 0.0, 0.0))
    out = creep.command(0.1, moving(0.1))  # turned 0.01 rad left: steer right
    assert out is not None and out[0] == 0.2 and out[1] < 0.0
    for _ in range(60):
        out = creep.command(0.1, moving())
        if out is None:
            break
    assert out is None and creep.covered and 1.0 <= creep.travelled_m < 1.03
    assert not creep.timed_out(10.0) and creep.timed_out(21.0)


def test_with_a_heading_the_creep_steers_its_course_onto_the_line() -> None:
    """Heading along the line but crabbing left (drift): the course points off the line,
    so the creep turns right; on the line, on course, it goes straight; left of the
    line it turns back right."""
    cfg = AlignmentConfig(distance_m=1.0, speed_mps=0.2)
    h0 = 0.3
    start = (1.0, 2.0, h0)
    crabbing = AlignmentCreep(cfg, 0.0, start).command(
        0.02, moving(e=1.0, n=2.0, heading=h0, lateral_velocity=0.02, valid=True))
    assert crabbing is not None and crabbing[1] < -0.15  # 5.7 deg of crab, at HOLD_GAIN 2
    on_course = AlignmentCreep(cfg, 0.0, start).command(
        0.02, moving(e=1.0, n=2.0, heading=h0 - math.atan2(0.02, 0.2), lateral_velocity=0.02,
                     valid=True))
    assert on_course is not None and abs(on_course[1]) < 1e-9
    left = AlignmentCreep(cfg, 0.0, start).command(
        0.02, moving(e=1.0 - 0.1 * math.sin(h0), n=2.0 + 0.1 * math.cos(h0), heading=h0,
                     valid=True))
    assert left is not None and left[1] < -0.1
    # far off the line's heading it turns no further than STEER_LIMIT_RAD from its start
    off = AlignmentCreep(cfg, 0.0, start)
    off.turned_rad = -STEER_LIMIT_RAD
    out = off.command(0.0, moving(e=1.0, n=2.0, heading=h0 + 0.7, valid=True))
    assert out is not None and out[1] == 0.0


def test_under_a_three_sigma_drift_the_creep_still_steers_back_to_the_line() -> None:
    """A 3-sigma drift (0.06 m/s) at the creep's 0.2 m/s is a 17 deg crab, and 10 cm beside
    the line the creep aims 11 deg back at it: turned 20 deg right and still drifting
    away, it must turn on (a 20 deg limit stopped it there: SIL seeds with a 4-5 cm/s
    drift ended the creep 14-16 cm beside the line)."""
    creep = AlignmentCreep(AlignmentConfig(distance_m=1.0, speed_mps=0.2), 0.0, (0.0, 0.0, 0.0))
    creep.turned_rad = -math.radians(20.0)
    out = creep.command(0.0, moving(n=0.1, heading=creep.turned_rad, lateral_velocity=0.06,
                                    valid=True))
    assert out is not None and out[1] < -0.2


def test_the_verdict_on_the_heading_found() -> None:
    safety = CFG.safety
    on = EngagePoint(1.5, 0.05, math.radians(5.0))
    off = EngagePoint(1.5, 0.05, math.radians(safety.engage_max_heading_deg + 1.0))
    assert alignment_failure(pose(valid=False), on, safety) == "no heading found by the creep"
    assert alignment_failure(pose(3.0, valid=True), on, safety) is None
    uncertain = alignment_failure(pose(safety.engage_max_heading_std_deg + 1, valid=True), on,
                                  safety)
    assert uncertain is not None and "too uncertain" in uncertain
    wrong = alignment_failure(pose(3.0, valid=True), off, safety)
    assert wrong is not None and "off the path" in wrong


def test_the_creep_goes_ahead_back_and_ahead_again_without_turning_on_the_spot() -> None:
    """``reverse_m`` ahead, as far back, the rest ahead: the reversal flips the crab angle
    of the drift and not the heading, so one antenna can split them.  At a reversal the
    tracks pass through rest: the yaw rate asked scales with the speed reached, so the
    machine does not pivot where the estimator takes the tracks for standing still."""
    cfg = AlignmentConfig(distance_m=1.9, speed_mps=0.2, reverse_m=0.5)
    creep = AlignmentCreep(cfg, 0.0, (0.0, 0.0, 0.0))
    legs: list[float] = []
    for _ in range(200):
        out = creep.command(0.1, moving())
        if out is None:
            break
        if not legs or math.copysign(1.0, out[0]) != legs[-1]:
            legs.append(math.copysign(1.0, out[0]))
    assert legs == [1.0, -1.0, 1.0] and creep.covered
    turning = AlignmentCreep(cfg, 0.0, (0.0, 0.0, 0.0))
    turning.turned_rad = 0.05
    at_rest = turning.command(0.0, replace(moving(), speed=0.0))
    assert at_rest is not None and at_rest[1] == 0.0
    under_way = turning.command(0.0, moving())
    assert under_way is not None and under_way[1] < 0.0


def test_the_creep_holds_the_crab_of_a_three_sigma_drift_on_each_leg() -> None:
    """3 sigma of the drift (0.06 m/s) crabs 17 deg at 0.2 m/s: on the line and on course,
    the creep holds that heading on the leg ahead and its mirror on the leg back, 34 deg
    apart, instead of turning off the line at its steering limit."""
    crab = math.atan2(3.0 * CFG.estimation.drift_std_mps, 0.2)
    cfg = AlignmentConfig(distance_m=1.9, speed_mps=0.2, reverse_m=0.5)
    for sign in (1.0, -1.0):  # the leg ahead; the leg back (course = heading + pi - crab)
        creep = AlignmentCreep(cfg, 0.0, (0.0, 0.0, 0.0))
        creep.turned_rad = -sign * crab
        if sign < 0.0:
            creep.travelled_m = 0.7
        out = creep.command(0.0, moving(heading=-sign * crab, speed=sign * 0.2,
                                        lateral_velocity=3.0 * CFG.estimation.drift_std_mps,
                                        valid=True))
        assert out is not None and out[0] == sign * 0.2
        assert abs(out[1]) < 1e-9, sign
