"""One test per row of the safety table, plus the RTK debounce and state gating."""

from __future__ import annotations

import dataclasses
import math

import pytest

from daemon.config import Config, parse_config
from daemon.core.safety import (
    SafetyAction,
    SafetyInputs,
    SafetySupervisor,
    SafetyVerdict,
    deck_allowed,
)
from drivers.freshness import LinkStatus as L
from drivers.values import FaultCode, MotorFaults
from drivers.values import MachineState as S

NOW = 100.0


def healthy(now: float = NOW, **changes) -> SafetyInputs:
    base = SafetyInputs(
        state=S.FOLLOWING, gnss_t_rx=now - 0.05, fix_quality=4, correction_age_s=1.0,
        imu=L.OK, track_fb=L.OK, remote=L.OK, motor_faults=MotorFaults.NONE,
        remote_estop=False, can_bus_fault=False, estimator_valid=True, gnss_jump_streak=0,
        overrun_streak=0, xte_m=0.05,
    )
    return dataclasses.replace(base, **changes)


def warmed(cfg: Config | None = None) -> SafetySupervisor:
    """A supervisor that has seen RTK fixed for longer than the debounce time."""
    sup = SafetySupervisor(cfg or Config())
    sup.evaluate(healthy(NOW - 5.0), NOW - 5.0)
    return sup


def deck(v: SafetyVerdict, state: S = S.FOLLOWING) -> bool:
    """The deck interlock as the loop applies it to a verdict (``state``: after its transition)."""
    return deck_allowed(state, v.rtk_fix_held, bool(v.active))


def cfg_with(**sections) -> Config:
    return parse_config(sections)


def test_healthy_following_has_full_authority_and_deck():
    v = warmed().evaluate(healthy(), NOW)
    assert v.action is SafetyAction.NONE
    assert v.speed_limit_mps == Config().vehicle.max_speed_mps
    assert v.fault is None and v.active == () and v.reasons == ()
    assert deck(v) and v.ready and v.rtk_fix_held


RULES = [
    ("no_gnss_ever", dict(gnss_t_rx=None), FaultCode.GNSS_TIMEOUT),
    ("gnss_old", dict(gnss_t_rx=NOW - 0.6), FaultCode.GNSS_TIMEOUT),
    ("imu_stale", dict(imu=L.STALE), FaultCode.IMU_TIMEOUT),
    ("imu_never", dict(imu=L.NEVER), FaultCode.IMU_TIMEOUT),
    ("imu_crc", dict(imu=L.CRC), FaultCode.IMU_CRC),
    ("imu_counter", dict(imu=L.COUNTER), FaultCode.IMU_COUNTER),
    ("fb_stale", dict(track_fb=L.STALE), FaultCode.TRACK_FB_TIMEOUT),
    ("fb_crc", dict(track_fb=L.CRC), FaultCode.TRACK_FB_CRC),
    ("fb_counter", dict(track_fb=L.COUNTER), FaultCode.TRACK_FB_COUNTER),
    ("overcurrent", dict(motor_faults=MotorFaults.OVERCURRENT), FaultCode.MOTOR_OVERCURRENT),
    ("stall", dict(motor_faults=MotorFaults.STALL), FaultCode.MOTOR_STALL),
    ("overtemp", dict(motor_faults=MotorFaults.OVERTEMP), FaultCode.MOTOR_OVERTEMP),
    ("cmd_timeout", dict(motor_faults=MotorFaults.CMD_TIMEOUT), FaultCode.MOTOR_CMD_TIMEOUT),
    ("off_path", dict(xte_m=-0.51), FaultCode.OFF_PATH),
    ("off_path_nan", dict(xte_m=math.nan), FaultCode.OFF_PATH),
    ("overrun", dict(overrun_streak=5), FaultCode.LOOP_OVERRUN),
    ("can_bus", dict(can_bus_fault=True), FaultCode.CAN_BUS),
    ("remote_crc", dict(remote=L.CRC), FaultCode.REMOTE_CRC),
    ("remote_counter", dict(remote=L.COUNTER), FaultCode.REMOTE_COUNTER),
    ("gnss_jumps", dict(gnss_jump_streak=3), FaultCode.GNSS_JUMP),
    ("estimator", dict(estimator_valid=False), FaultCode.INTERNAL),
    ("past_end", dict(past_end_m=0.51), FaultCode.PAST_PATH_END),
    ("past_end_nan", dict(past_end_m=math.nan), FaultCode.PAST_PATH_END),
    ("no_progress", dict(no_progress="0.00 m along the path in 2.0 s"), FaultCode.NO_PROGRESS),
    ("loop_stalled", dict(loop_gap_s=0.21), FaultCode.LOOP_OVERRUN),
    ("motor_not_driving", dict(motor_mode_mismatch_s=0.31, motor_mode="STOP"),
     FaultCode.NO_PROGRESS),
]


@pytest.mark.parametrize(("change", "code"), [r[1:] for r in RULES], ids=[r[0] for r in RULES])
def test_each_rule_stops_with_its_named_fault(change, code):
    v = warmed().evaluate(healthy(**change), NOW)
    assert v.action is SafetyAction.STOP and v.speed_limit_mps == 0.0
    assert v.fault is code and v.active[0] is code
    assert not deck(v) and not v.ready
    assert v.reasons and all(v.reasons)


@pytest.mark.parametrize(("change", "code"), [r[1:] for r in RULES if r[0] not in
                                              ("off_path", "off_path_nan", "estimator",
                                               "past_end", "past_end_nan", "no_progress",
                                               "motor_not_driving")])
def test_conditions_are_warnings_while_idle(change, code):
    for state in (S.IDLE, S.FINISHED):
        v = warmed().evaluate(healthy(state=state, **change), NOW)
        assert v.fault is None and code in v.active
        assert v.action is SafetyAction.STOP and not deck(v, state)


def test_a_gap_or_a_mismatch_within_its_limit_is_fine():
    v = warmed().evaluate(healthy(loop_gap_s=0.2, motor_mode_mismatch_s=0.3), NOW)
    assert v.fault is None and v.action is SafetyAction.NONE


@pytest.mark.parametrize("state", [S.ARMED, S.PAUSED])
def test_conditions_latch_in_every_state_of_a_run(state):
    v = warmed().evaluate(healthy(state=state, imu=L.CRC), NOW)
    assert v.fault is FaultCode.IMU_CRC and v.action is SafetyAction.STOP


def test_limits_are_configurable():
    cfg = cfg_with(timeouts={"gnss_s": 1.0}, safety={"max_xte_m": 1.2, "max_gnss_jumps": 6,
                                                    "stop_within_s": 2.0},
                   loop={"overrun_streak_limit": 10})
    sup = warmed(cfg)
    ok = healthy(gnss_t_rx=NOW - 0.9, xte_m=1.1, gnss_jump_streak=5, overrun_streak=9)
    assert sup.evaluate(ok, NOW).active == ()
    for change, code in [(dict(gnss_t_rx=NOW - 1.01), FaultCode.GNSS_TIMEOUT),
                         (dict(xte_m=1.21), FaultCode.OFF_PATH),
                         (dict(gnss_jump_streak=6), FaultCode.GNSS_JUMP),
                         (dict(overrun_streak=10), FaultCode.LOOP_OVERRUN)]:
        assert sup.evaluate(dataclasses.replace(ok, **change), NOW).fault is code


def test_first_fault_by_priority_and_all_listed():
    v = warmed().evaluate(healthy(imu=L.STALE, motor_faults=MotorFaults.STALL | 4), NOW)
    assert v.fault is FaultCode.MOTOR_STALL
    assert v.active == (FaultCode.MOTOR_STALL, FaultCode.MOTOR_OVERTEMP, FaultCode.IMU_TIMEOUT)


@pytest.mark.parametrize("state", list(S))
def test_remote_estop_is_immediate_in_every_state(state):
    v = warmed().evaluate(healthy(state=state, remote_estop=True, imu=L.CRC), NOW)
    assert v.action is SafetyAction.ESTOP and v.speed_limit_mps == 0.0
    assert v.active[0] is FaultCode.ESTOP and v.fault is None  # latched by StateMachine.estop
    assert not deck(v, state)


def test_estop_state_keeps_estop_mode_after_release():
    v = warmed().evaluate(healthy(state=S.ESTOP), NOW)
    assert v.action is SafetyAction.ESTOP and FaultCode.ESTOP not in v.active


def test_required_remote_link_loss_is_an_estop():
    sup = warmed(cfg_with(timeouts={"remote_s": 0.3}))
    for status in (L.STALE, L.NEVER):
        v = sup.evaluate(healthy(remote=status), NOW)
        assert v.action is SafetyAction.ESTOP and v.active == (FaultCode.ESTOP,)


def test_optional_remote_may_be_absent():
    v = warmed().evaluate(healthy(remote=L.NEVER), NOW)
    assert v.action is SafetyAction.NONE


# ----------------------------------------------------------------------------- RTK


@pytest.mark.parametrize("change", [dict(fix_quality=5), dict(fix_quality=1),
                                    dict(fix_quality=0), dict(correction_age_s=5.5)])
def test_degraded_fix_creeps_under_policy_creep(change):
    v = warmed().evaluate(healthy(**change), NOW)
    assert v.action is SafetyAction.CREEP
    assert v.speed_limit_mps == Config().rtk.creep_speed_mps
    assert v.fault is None and v.active == () and not deck(v) and not v.ready
    assert v.reasons[0].startswith("creep at 0.2 m/s")


@pytest.mark.parametrize(("change", "code"), [(dict(fix_quality=5), FaultCode.RTK_LOST),
                                              (dict(fix_quality=1), FaultCode.RTK_LOST),
                                              (dict(correction_age_s=9.0),
                                               FaultCode.CORRECTION_AGE)])
def test_degraded_fix_latches_under_policy_stop(change, code):
    sup = warmed(cfg_with(rtk={"policy": "stop"}))
    v = sup.evaluate(healthy(**change), NOW)
    assert v.action is SafetyAction.STOP and v.fault is code


def test_policy_stop_does_not_latch_while_armed_or_paused():
    sup = warmed(cfg_with(rtk={"policy": "stop"}))
    for state in (S.ARMED, S.PAUSED):
        v = sup.evaluate(healthy(state=state, fix_quality=5), NOW)
        assert v.fault is None and not v.ready


def _run(sup: SafetySupervisor, t0: float, t1: float, quality_at) -> list:
    out, t = [], t0
    while t < t1:
        out.append(sup.evaluate(healthy(t, fix_quality=quality_at(t)), t))
        t = round(t + 0.02, 9)
    return out



def test_flapping_fix_never_returns_to_full_speed():
    sup = warmed()
    flap = _run(sup, NOW, NOW + 20.0, lambda t: 4 if int((t - NOW) / 0.5) % 2 else 5)
    assert {v.action for v in flap} == {SafetyAction.CREEP}
    assert not any(deck(v) for v in flap)


def test_fix_held_for_the_debounce_returns_to_full_speed():
    sup = warmed()
    sup.evaluate(healthy(NOW, fix_quality=5), NOW)
    back = _run(sup, NOW + 0.02, NOW + 2.0, lambda t: 4)
    first_full = next(i for i, v in enumerate(back) if v.action is SafetyAction.NONE)
    assert 0.98 <= first_full * 0.02 <= 1.02
    assert all(v.action is SafetyAction.NONE for v in back[first_full:])


def test_debounce_is_configurable():
    sup = warmed(cfg_with(rtk={"debounce_s": 3.0}))
    sup.evaluate(healthy(NOW, fix_quality=5), NOW)
    sup.evaluate(healthy(NOW + 0.1), NOW + 0.1)
    assert sup.evaluate(healthy(NOW + 2.5), NOW + 2.5).action is SafetyAction.CREEP
    assert sup.evaluate(healthy(NOW + 3.2), NOW + 3.2).action is SafetyAction.NONE


def test_armed_waits_for_the_debounce_and_the_estimator():
    sup = SafetySupervisor(Config())
    v = sup.evaluate(healthy(state=S.ARMED), NOW)
    assert not v.ready and v.fault is None and v.reasons == ("waiting: RTK fix not yet held 1 s",)
    v = sup.evaluate(healthy(NOW + 1.0, state=S.ARMED, estimator_valid=False), NOW + 1.0)
    assert not v.ready and v.fault is None and v.reasons == ("waiting: estimator invalid",)
    assert sup.evaluate(healthy(NOW + 1.1, state=S.ARMED), NOW + 1.1).ready
    v = sup.evaluate(healthy(NOW + 1.2, state=S.PAUSED, fix_quality=5), NOW + 1.2)
    assert not v.ready and v.reasons == ("waiting: RTK fix not yet held 1 s",)


def test_timed_out_gnss_breaks_the_debounce():
    sup = warmed()
    sup.evaluate(healthy(NOW, gnss_t_rx=NOW - 2.0), NOW)
    assert not sup.evaluate(healthy(NOW + 0.5), NOW + 0.5).rtk_fix_held


def test_within_the_past_end_margin_or_before_the_end_is_fine():
    for beyond in (-30.0, 0.0, 0.5):
        v = warmed().evaluate(healthy(past_end_m=beyond), NOW)
        assert v.action is SafetyAction.NONE and v.active == ()


@pytest.mark.parametrize("state", [S.ARMED, S.PAUSED, S.IDLE])
def test_path_findings_count_only_while_following(state):
    v = warmed().evaluate(healthy(state=state, past_end_m=3.0, no_progress="stuck"), NOW)
    assert FaultCode.PAST_PATH_END not in v.active and FaultCode.NO_PROGRESS not in v.active


@pytest.mark.parametrize("state", [S.ARMED, S.PAUSED])
def test_engage_problems_keep_engage_and_resume_waiting_with_the_reason(state):
    why = "15.00 m from the path at s = 0.00 m (limit 0.5 m)"
    v = warmed().evaluate(healthy(state=state, xte_m=None, engage_problems=(why,)), NOW)
    assert not v.ready and v.fault is None and v.active == ()
    assert v.reasons == (f"waiting: {why}",)
    assert warmed().evaluate(healthy(state=state, xte_m=None), NOW).ready


def test_check_reads_the_debounce_but_never_changes_it():
    """An operator request evaluates too; it must not restart the RTK debounce."""
    sup = warmed()
    late = sup.check(healthy(gnss_t_rx=NOW - 1.0, fix_quality=5), NOW)
    assert not late.rtk_fix_held
    assert sup.evaluate(healthy(), NOW + 0.02).rtk_fix_held
