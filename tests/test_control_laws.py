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
    limit_lateral_accel,
    make_controller,
    mix,
    unmix,
)
from daemon.core.control.base import speed_ratio
from daemon.core.control.mamdani import epsilon_table, kappa_table
from daemon.core.guidance import PathTracker, PoseInput, TrackingError, wrap_angle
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
    return make_controller(name, CFG).step(err, VehicleState(speed, yaw_rate), 0.02).omega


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
    w = make_controller(name, CFG).step(err, VehicleState(0.5, 0.1), 0.02)
    assert scenario.start_heading == 0.0
    assert w.omega > 0.0
    assert math.isclose(w.omega / w.v, 0.2, rel_tol=0.1)


@pytest.mark.parametrize("name", NAMES)
def test_speed_follows_target_and_stops_when_finished(name: str) -> None:
    err = error_at(5.0, 0.0, 0.0)
    out = make_controller(name, CFG).step(err, VehicleState(0.5, 0.0), 0.02)
    assert math.isclose(out.v, err.target_speed)
    done = replace(err, finished=True, target_speed=0.0, remaining_m=0.0)
    out = make_controller(name, CFG).step(done, VehicleState(0.0, 0.0), 0.02)
    assert out.v == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_yaw_rate_is_limited(name: str) -> None:
    cfg = replace(CFG, max_yaw_rate_rps=0.4)
    err = error_at(5.0, 4.0, 1.5)
    out = make_controller(name, cfg).step(err, VehicleState(0.5, 0.0), 0.02)
    assert abs(out.omega) <= 0.4 + 1e-12


def test_unknown_controller_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match="fsmc, smc, pid, fuzzy, purepursuit, stanley"):
        make_controller("mpc", CFG)


def test_pid_reset_clears_the_integrator() -> None:
    pid = make_controller("pid", replace(CFG, pid_kp=0.0, pid_kd=0.0, pid_ki=1.0))
    err = error_at(5.0, 0.2, 0.0)
    first = pid.step(err, VehicleState(0.0, 0.0), 0.1).omega
    second = pid.step(err, VehicleState(0.0, 0.0), 0.1).omega
    assert second < first < 0.0
    pid.reset()
    assert math.isclose(pid.step(err, VehicleState(0.0, 0.0), 0.1).omega, first)


def test_pure_pursuit_regulates_speed_in_tight_turns_and_near_the_end() -> None:
    pp = make_controller("purepursuit", CFG)
    base = error_at(5.0, 0.0, 0.0)
    sharp = replace(base, lookahead_forward_m=0.3, lookahead_left_m=0.3)  # radius 0.3 m
    out = pp.step(sharp, VehicleState(0.5, 0.0), 0.02)
    assert out.v < base.target_speed and out.v >= CFG.pp_min_speed_mps - 1e-12
    near = replace(base, remaining_m=0.5 * CFG.pp_approach_dist_m)
    assert math.isclose(pp.step(near, VehicleState(0.5, 0.0), 0.02).v,
                        max(0.5 * base.target_speed, CFG.pp_min_speed_mps))


def test_smc_switching_term_is_a_sign_function() -> None:
    smc = make_controller("smc", replace(CFG, sliding_k=0.0))
    tiny = error_at(5.0, 1e-6, 0.0)
    assert math.isclose(smc.step(tiny, VehicleState(0.0, 0.0), 0.02).omega, -CFG.smc_eta)


CIRCLE = scenarios.circle(0.5, radius=5.0, step=0.01).path  # centre (0, 5), anticlockwise
WIDE = GuidanceConfig(acquire_window_m=50.0)


def pose_on_circle(theta: float, xte: float, he: float, speed: float) -> PoseInput:
    """The pose ``xte`` left of the circle at polar angle ``theta``, ``he`` off its heading."""
    r = 5.0 - xte  # left of an anticlockwise circle is inside
    return PoseInput(r * math.sin(theta), 5.0 - r * math.cos(theta), theta + he, speed)


def sliding_variable(pose: PoseInput, k_y: float) -> float:
    """The paper's surface s = heading error + atan(k_y * xte) of ``pose`` against the
    exact circle (closed form, not the tracker's polyline)."""
    dx, dy = pose.e, pose.n - 5.0
    theta = math.atan2(dx, -dy)  # polar angle, as in pose_on_circle; the path heading
    xte = 5.0 - math.hypot(dx, dy)
    return wrap_angle(wrap_angle(pose.heading - theta) + math.atan(k_y * xte))


@settings(max_examples=150, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.2, 1.2), st.floats(0.1, 1.5))
def test_fsmc_reaching_condition_along_the_motion(xte: float, he: float, speed: float) -> None:
    """Off a curved path, F-SMC's yaw rate makes the sliding variable of the *actual*
    motion fall at least at the rate k: s*ds/dt <= -k*s^2 (V' <= -k s^2), with ds/dt
    measured by moving the vehicle a short step along the ideal kinematics, against the
    exact circle (not from the law's own formula for dphi_d/dt)."""
    cfg = replace(CFG, max_yaw_rate_rps=5.0)
    pose = pose_on_circle(1.0, xte, he, speed)
    err = PathTracker(CIRCLE, WIDE, VEHICLE, 0.5).update(pose)
    out = FsmcController(cfg).step(err, VehicleState(speed, 0.0), 0.02)
    if abs(out.omega) >= cfg.max_yaw_rate_rps:
        return
    k_y = cfg.sliding_k_y * speed_ratio(speed, cfg.schedule_speed_mps)
    dt = 1e-4
    h_mid = pose.heading + 0.5 * out.omega * dt
    moved = PoseInput(pose.e + speed * dt * math.cos(h_mid),
                      pose.n + speed * dt * math.sin(h_mid), pose.heading + out.omega * dt,
                      speed)
    s0 = sliding_variable(pose, k_y)
    ds = (sliding_variable(moved, k_y) - s0) / dt
    # 1e-3 rad/s: the tracker's polyline (1 cm) and the finite difference
    assert s0 * ds <= -cfg.sliding_k * s0 * s0 + 1e-3 * abs(s0)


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


@settings(max_examples=200, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(0.05, 2.0))
def test_lateral_acceleration_limit_keeps_the_curvature(v: float, w: float,
                                                        a_max: float) -> None:
    out = limit_lateral_accel(ControlOutput(v, w), a_max)
    assert abs(out.v * out.omega) <= a_max * (1 + 1e-9)
    if abs(v * w) <= a_max:
        assert out == ControlOutput(v, w)
    else:
        assert math.isclose(out.omega * v, w * out.v, rel_tol=1e-9, abs_tol=1e-12)
        assert abs(out.v) < abs(v) and out.v * v > 0.0


def test_lateral_acceleration_limit_leaves_a_pivot_alone() -> None:
    assert limit_lateral_accel(ControlOutput(0.0, 1.0), 0.3) == ControlOutput(0.0, 1.0)


@pytest.mark.parametrize("speed", [0.5, 1.0, 1.5])
def test_fsmc_keeps_its_yaw_rate_within_the_lateral_acceleration_limit(speed: float) -> None:
    """Given the vehicle, F-SMC at its target speed asks for no more yaw rate than the
    machine turns at without the lateral-acceleration limit slowing it (a_lat / v), and
    more below it (a_lat v_target / v^2, the ramp limits the turn there); on a curve driven
    at that limit, outside it, it goes beyond (the feed-forward plus
    fsmc_min_authority_rps); without the vehicle, or at standstill, the yaw-rate limit."""
    far = error_at(5.0, 0.3, 0.0, speed)  # asks for the full yaw-rate limit unclamped
    free = make_controller("fsmc", CFG).step(far, VehicleState(speed, 0.0), 0.02)
    assert abs(free.omega) == CFG.max_yaw_rate_rps
    law = make_controller("fsmc", CFG, VEHICLE)
    out = law.step(far, VehicleState(speed, 0.0), 0.02)
    envelope = VEHICLE.max_lateral_accel_mps2 / speed
    assert out.omega == pytest.approx(-min(envelope, CFG.max_yaw_rate_rps))
    assert limit_lateral_accel(out, VEHICLE.max_lateral_accel_mps2) == out
    curve = replace(error_at(0.0, 0.0, 0.0, speed, scenario="circle"), xte=-0.05,
                    curvature=VEHICLE.max_lateral_accel_mps2 / speed ** 2)
    turn = make_controller("fsmc", CFG, VEHICLE).step(curve, VehicleState(speed, 0.0), 0.02)
    ff = curve.curvature * speed
    assert envelope < turn.omega <= ff + CFG.fsmc_min_authority_rps
    ramping = replace(far, target_speed=2.0 * speed)  # half way up the ramp: the ramp limits
    out = make_controller("fsmc", CFG, VEHICLE).step(ramping, VehicleState(speed, 0.0), 0.02)
    assert out.omega == pytest.approx(-min(2.0 * envelope, CFG.max_yaw_rate_rps))
    standstill = make_controller("fsmc", CFG, VEHICLE).step(far, VehicleState(0.0, 0.0), 0.02)
    assert abs(standstill.omega) == CFG.max_yaw_rate_rps
