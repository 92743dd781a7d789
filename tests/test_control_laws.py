"""Sign conventions, limits and invariants of every controller, and the skid-steer mixer."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.config import ControlConfig, GuidanceConfig, VehicleConfig
from daemon.core.control import (
    CONTROLLERS,
    ControlOutput,
    FsmcController,
    VehicleState,
    make_controller,
    mix,
    unmix,
)
from daemon.core.control.base import sliding_surface
from daemon.core.control.mamdani import epsilon_table, kappa_table
from daemon.core.guidance import PathTracker, PoseInput, TrackingError
from hil import scenarios

CFG = ControlConfig()
VEHICLE = VehicleConfig()
NAMES = sorted(CONTROLLERS)


def error_at(e: float, n: float, heading: float, speed: float = 0.5,
             scenario: str = "straight") -> TrackingError:
    path = getattr(scenarios, scenario)(0.5).path
    tracker = PathTracker(path, GuidanceConfig(), VEHICLE, 0.5)
    return tracker.update(PoseInput(e, n, heading, speed))


def omega(name: str, err: TrackingError, speed: float = 0.5, yaw_rate: float = 0.0) -> float:
    return make_controller(name, CFG, VEHICLE).step(err, VehicleState(speed, yaw_rate), 0.02).omega


@pytest.mark.parametrize("name", NAMES)
def test_left_of_path_turns_right_and_right_turns_left(name: str) -> None:
    assert omega(name, error_at(5.0, 0.3, 0.0)) < 0.0
    assert omega(name, error_at(5.0, -0.3, 0.0)) > 0.0


@pytest.mark.parametrize("name", NAMES)
def test_heading_left_of_path_turns_right(name: str) -> None:
    assert omega(name, error_at(5.0, 0.0, 0.2)) < 0.0
    assert omega(name, error_at(5.0, 0.0, -0.2)) > 0.0


@pytest.mark.parametrize("name", NAMES)
def test_mirror_symmetry_on_a_straight_path(name: str) -> None:
    for xte, he in ((0.3, 0.1), (-0.2, 0.3), (0.05, -0.4)):
        a = omega(name, error_at(5.0, xte, he))
        b = omega(name, error_at(5.0, -xte, -he))
        assert math.isclose(a, -b, abs_tol=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_on_a_left_curve_turns_left_at_path_curvature(name: str) -> None:
    scenario = scenarios.circle(0.5, radius=5.0)
    err = error_at(0.0, 0.0, 0.0, scenario="circle")
    assert math.isclose(err.curvature, 0.2)
    w = make_controller(name, CFG, VEHICLE).step(err, VehicleState(0.5, 0.1), 0.02)
    assert scenario.start_heading == 0.0
    assert w.omega > 0.0
    assert math.isclose(w.omega / w.v, 0.2, rel_tol=0.1)


@pytest.mark.parametrize("name", NAMES)
def test_speed_follows_target_and_stops_when_finished(name: str) -> None:
    err = error_at(5.0, 0.0, 0.0)
    out = make_controller(name, CFG, VEHICLE).step(err, VehicleState(0.5, 0.0), 0.02)
    assert math.isclose(out.v, err.target_speed)
    done = replace(err, finished=True, target_speed=0.0, remaining_m=0.0)
    out = make_controller(name, CFG, VEHICLE).step(done, VehicleState(0.0, 0.0), 0.02)
    assert out.v == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_yaw_rate_is_limited(name: str) -> None:
    cfg = replace(CFG, max_yaw_rate_rps=0.4)
    err = error_at(5.0, 4.0, 1.5)
    out = make_controller(name, cfg, VEHICLE).step(err, VehicleState(0.5, 0.0), 0.02)
    assert abs(out.omega) <= 0.4 + 1e-12


def test_unknown_controller_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match="fsmc, smc, pid, fuzzy, purepursuit, stanley"):
        make_controller("mpc", CFG, VEHICLE)


def test_pid_reset_clears_the_integrator() -> None:
    pid = make_controller("pid", replace(CFG, pid_kp=0.0, pid_kd=0.0, pid_ki=1.0), VEHICLE)
    err = error_at(5.0, 0.2, 0.0)
    first = pid.step(err, VehicleState(0.0, 0.0), 0.1).omega
    second = pid.step(err, VehicleState(0.0, 0.0), 0.1).omega
    assert second < first < 0.0
    pid.reset()
    assert math.isclose(pid.step(err, VehicleState(0.0, 0.0), 0.1).omega, first)


def test_pure_pursuit_regulates_speed_in_tight_turns_and_near_the_end() -> None:
    pp = make_controller("purepursuit", CFG, VEHICLE)
    base = error_at(5.0, 0.0, 0.0)
    sharp = replace(base, lookahead_forward_m=0.3, lookahead_left_m=0.3)  # radius 0.3 m
    out = pp.step(sharp, VehicleState(0.5, 0.0), 0.02)
    assert out.v < base.target_speed and out.v >= CFG.pp_min_speed_mps - 1e-12
    near = replace(base, remaining_m=0.5 * CFG.pp_approach_dist_m)
    assert math.isclose(pp.step(near, VehicleState(0.5, 0.0), 0.02).v,
                        max(0.5 * base.target_speed, CFG.pp_min_speed_mps))


def test_smc_switching_term_is_a_sign_function() -> None:
    smc = make_controller("smc", replace(CFG, sliding_k=0.0), VEHICLE)
    tiny = error_at(5.0, 1e-6, 0.0)
    assert math.isclose(smc.step(tiny, VehicleState(0.0, 0.0), 0.02).omega, -CFG.smc_eta)


@settings(max_examples=150, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-3.0, 3.0), st.floats(-0.5, 0.5), st.floats(0.0, 1.0))
def test_fsmc_reaching_condition(xte: float, he: float, kappa: float, speed: float) -> None:
    """With omega unsaturated, s' = omega - dphi_d satisfies s*s' <= -k*s^2 (V' <= -k s^2)."""
    cfg = replace(CFG, max_yaw_rate_rps=5.0)
    err = replace(error_at(5.0, 0.0, 0.0), xte=xte, heading_error=he, curvature=kappa)
    s, dphi_d = sliding_surface(err, speed, cfg.sliding_k_y)
    out = FsmcController(cfg).step(err, VehicleState(speed, 0.0), 0.02)
    if abs(out.omega) < cfg.max_yaw_rate_rps:
        assert s * (out.omega - dphi_d) <= -cfg.sliding_k * s * s + 1e-12


@settings(max_examples=100, deadline=None)
@given(st.floats(-10.0, 10.0))
def test_fuzzy_switching_terms_keep_their_signs(sn: float) -> None:
    eps, kap = epsilon_table()(sn), kappa_table()(sn)
    assert eps * sn >= 0.0 and abs(eps) <= 0.75
    assert 0.0 < kap <= 0.75
    assert math.isclose(eps, -epsilon_table()(-sn), abs_tol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-5.0, 5.0), st.floats(0.2, 3.0), st.floats(0.05, 3.0))
def test_mixing_saturation_preserves_curvature(v: float, w: float, gauge: float,
                                               limit: float) -> None:
    out = mix(ControlOutput(v, w), gauge, limit)
    assert max(abs(out.left_mps), abs(out.right_mps)) <= limit * (1 + 1e-12)
    body = unmix(out.left_mps, out.right_mps, gauge)
    assert 0.0 < out.scale <= 1.0
    assert math.isclose(body.v, out.scale * v, abs_tol=1e-9)
    assert math.isclose(body.omega, out.scale * w, abs_tol=1e-9)
    if abs(v) + abs(w) * gauge / 2 <= limit:
        assert out.scale == 1.0


def test_mixing_signs_and_non_finite_command() -> None:
    left_turn = mix(ControlOutput(0.5, 0.5), 0.68, 1.5)
    assert left_turn.right_mps > left_turn.left_mps
    assert math.isclose(left_turn.right_mps, 0.5 + 0.5 * 0.34)
    bad = mix(ControlOutput(math.nan, 0.1), 0.68, 1.5)
    assert (bad.left_mps, bad.right_mps, bad.scale) == (0.0, 0.0, 0.0)
