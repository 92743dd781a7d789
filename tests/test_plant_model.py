"""Vehicle model: ICR kinematics, track lag / slew / saturation, slip, disturbances."""

import dataclasses
import math

import numpy as np
import pytest

from hil.plant.noise import NormalStream
from hil.plant.vehicle import PlantParams, TrackedVehicle, body_velocity


def _vehicle(params: PlantParams, vl: float = 0.0, vr: float = 0.0) -> TrackedVehicle:
    veh = TrackedVehicle(params, NormalStream(np.random.default_rng(0)))
    veh.v_left, veh.v_right = vl, vr
    return veh


def _run(veh: TrackedVehicle, vl: float, vr: float, seconds: float, rate: float = 100.0) -> None:
    for _ in range(round(seconds / veh.dt)):
        veh.step(vl, vr, rate)


def test_presets_carry_the_paper_dimensions():
    sim, g33 = PlantParams.paper_sim(), PlantParams.g33()
    assert (sim.track_length_m, sim.track_gauge_m) == (1.04, 0.68)
    assert (g33.track_length_m, g33.track_gauge_m) == (0.60, 0.75)
    assert sim.y_icr_left_m == -sim.y_icr_right_m == sim.track_gauge_m / 2 and sim.x_icr_m == 0
    with pytest.raises(ValueError):
        PlantParams(y_icr_left_m=-0.3, y_icr_right_m=0.3)


def test_ideal_differential_drive_special_case():
    b = 0.68
    vx, vy, omega = body_velocity(0.4, 0.6, b / 2, -b / 2, 0.0)
    assert vx == pytest.approx(0.5) and vy == 0.0 and omega == pytest.approx(0.2 / b)
    # right track faster -> counter-clockwise (left) turn
    assert body_velocity(0.0, 1.0, b / 2, -b / 2, 0.0)[2] > 0.0


def test_ideal_drive_follows_the_analytic_circle():
    params = PlantParams.paper_sim()
    veh = _vehicle(params, 0.4, 0.6)
    b = params.track_gauge_m
    radius, omega = b / 2 * (0.6 + 0.4) / (0.6 - 0.4), 0.2 / b
    for k in range(1, 2001):
        veh.step(0.4, 0.6, 1.0)
        if k % 200 == 0:
            t = k * veh.dt
            assert veh.e == pytest.approx(radius * math.sin(omega * t), abs=1e-6)
            assert veh.n == pytest.approx(radius * (1 - math.cos(omega * t)), abs=1e-6)
            assert math.cos(veh.heading - omega * t) == pytest.approx(1.0, abs=1e-9)


def test_icr_outside_the_tracks_widens_the_turn_and_x_offset_slides():
    ideal = PlantParams(track_gauge_m=0.75, y_icr_left_m=0.375, y_icr_right_m=-0.375)
    skid = dataclasses.replace(ideal, y_icr_left_m=0.45, y_icr_right_m=-0.45, x_icr_m=0.05)
    radii = []
    for params in (ideal, skid):
        veh = _vehicle(params, 0.5, 0.8)
        _run(veh, 0.5, 0.8, 1.0)
        radii.append(veh.vx / veh.omega)
    assert radii[1] == pytest.approx(radii[0] * 0.45 / 0.375, rel=1e-6)
    _, vy, omega = body_velocity(0.5, 0.8, 0.45, -0.45, 0.05)
    assert vy == pytest.approx(-omega * 0.05)


def test_track_lag_slew_limit_and_saturation():
    params = PlantParams(track_tau_s=0.1, max_track_accel_mps2=50.0, max_track_speed_mps=1.6)
    veh = _vehicle(params)
    _run(veh, 1.0, 1.0, 0.1)  # one time constant, slew not limiting
    assert veh.v_left == pytest.approx(1.0 - math.exp(-1.0), rel=1e-3)
    veh = _vehicle(params)
    _run(veh, 1.0, 1.0, 0.5, rate=0.8)  # slew-limited ramp
    assert veh.v_left == pytest.approx(0.4, abs=1e-9)
    veh = _vehicle(params)
    _run(veh, 3.0, -3.0, 3.0)
    assert (veh.v_left, veh.v_right) == (1.6, -1.6)


def test_longitudinal_slip_shortens_travel_and_grows_in_turns():
    base = PlantParams.paper_sim()
    slip = dataclasses.replace(base, slip_left=0.1, slip_right=0.1)
    for params, expected in ((base, 5.0), (slip, 4.5)):
        veh = _vehicle(params, 0.5, 0.5)
        _run(veh, 0.5, 0.5, 10.0)
        assert veh.e == pytest.approx(expected, rel=1e-6)
    turn_slip = dataclasses.replace(base, slip_turn_gain=0.2)
    yaw = []
    for params in (base, turn_slip):
        veh = _vehicle(params, -0.3, 0.3)
        _run(veh, -0.3, 0.3, 1.0)
        yaw.append(veh.omega)
    assert yaw[1] == pytest.approx(0.8 * yaw[0])


def test_disturbances_drift_the_moving_machine_only():
    params = dataclasses.replace(PlantParams.paper_sim(), lateral_disturbance_mps=0.05,
                                 yaw_walk_rps=0.02, lateral_walk_mps=0.02)
    parked = _vehicle(params)
    _run(parked, 0.0, 0.0, 5.0)
    assert (parked.e, parked.n, parked.heading) == (0.0, 0.0, 0.0)
    moving = _vehicle(params, 0.5, 0.5)
    _run(moving, 0.5, 0.5, 10.0)
    assert abs(moving.n) > 0.1  # pushed sideways and turned off the straight line
    again = _vehicle(params, 0.5, 0.5)
    _run(again, 0.5, 0.5, 10.0)
    assert (again.e, again.n) == (moving.e, moving.n)  # seeded


def test_the_random_drift_is_a_function_of_time_alone():
    """Parked or driving, the drift process draws the same numbers: two runs of one seed
    meet the same drift at the same time, whatever they did before (what
    benchmarks/estimator.py's paired dual-antenna run relies on)."""
    params = PlantParams.g33()
    parked, moving = _vehicle(params), _vehicle(params, 0.5, 0.3)
    drifts = []
    for veh, (vl, vr) in ((parked, (0.0, 0.0)), (moving, (0.5, 0.3))):
        _run(veh, vl, vr, 12.0)
        drifts.append((veh.drift_lat, veh.drift_yaw))
    assert drifts[0] == drifts[1] and drifts[0] != (0.0, 0.0)


def test_traction_power_grows_with_speed_and_turning():
    params = PlantParams.g33()
    powers = []
    for vl, vr in ((0.3, 0.3), (1.0, 1.0), (-0.5, 0.5)):
        veh = _vehicle(params, vl, vr)
        veh.step(vl, vr, 1.0)
        powers.append(veh.traction_power_w(0.0, 0.0))
    assert 0.0 < powers[0] < powers[1] and powers[2] > powers[0]
