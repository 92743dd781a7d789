"""Closed-loop sanity of every controller on an ideal differential-drive model.

The plant here is the ideal kinematic integrator (tracks do exactly what they are
told, no slip, no lag): the real tracked-vehicle plant lives in ``hil/``.  The
U-turn is the paper's Table 2 scenario: 0.5 m/s, track length 1.04 m, gauge
0.68 m, (1, -10) east to (25, -10), a turn through (32, 0), back west to (1, 10).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pytest

from daemon.config import ControlConfig, GuidanceConfig, VehicleConfig
from daemon.core.control import CONTROLLERS, VehicleState, make_controller, mix
from daemon.core.guidance import PathTracker, PoseInput
from daemon.core.metrics import Recovery, recovery
from daemon.paths.model import ReferencePath
from hil import scenarios

DT = 0.02
VEHICLE = VehicleConfig(track_gauge_m=0.68, track_length_m=1.04, max_speed_mps=1.0,
                        max_track_speed_mps=1.5)
CONTROL = ControlConfig(speed_mps=0.5)
GUIDANCE = GuidanceConfig()


def uturn_path() -> tuple[ReferencePath, float]:
    """The paper U-turn and the arc length where its turn starts."""
    scenario = scenarios.uturn(CONTROL.speed_mps, VEHICLE.max_lateral_accel_mps2)
    assert scenario.turn_start_s is not None
    return scenario.path, scenario.turn_start_s


def straight_path() -> ReferencePath:
    return scenarios.straight(CONTROL.speed_mps).path


@dataclass
class Run:
    t: np.ndarray
    xte: np.ndarray
    heading_error: np.ndarray
    s: np.ndarray
    omega: np.ndarray
    finished: bool


def simulate(name: str, path: ReferencePath, e0: float, n0: float, h0: float,
             t_max: float, cfg: ControlConfig = CONTROL, *, v0: float = 0.0,
             push: tuple[float, float] | None = None, drift_mps: float = 0.0,
             drift_known: bool = False,
             drift_estimate: Callable[[float], float] | None = None,
             position_noise_m: float = 0.0) -> Run:
    """Closed loop from (e0, n0, h0) at speed v0; ``push`` = (t, metres): at t the vehicle
    is moved that far to its left at once (a lateral push, ideal model); ``drift_mps``: a
    constant sideways velocity (body y, left), given to the law as
    ``VehicleState.lateral_velocity`` when ``drift_known``; ``drift_estimate(t)``, if
    given, is what the law gets instead (an estimate that is wrong); ``position_noise_m``:
    white noise on the position the tracker sees, drawn at 10 Hz (an RTK fix) and held."""
    vehicle = replace(VEHICLE, max_speed_mps=max(VEHICLE.max_speed_mps, cfg.speed_mps))
    controller = make_controller(name, cfg)
    tracker = PathTracker(path, GUIDANCE, vehicle, cfg.speed_mps)
    e, n, h, v, w = e0, n0, h0, v0, 0.0
    rows = []
    finished = False
    rng = np.random.default_rng(12)
    noise = (0.0, 0.0)
    for k in range(int(t_max / DT)):
        if push is not None and k == round(push[0] / DT):
            e, n = e - push[1] * math.sin(h), n + push[1] * math.cos(h)
        if position_noise_m and k % 5 == 0:
            noise = tuple(rng.normal(0.0, position_noise_m, 2))
        err = tracker.update(PoseInput(e + noise[0], n + noise[1], h, v))
        if err.finished:
            finished = True
            break
        told = (drift_estimate(k * DT) if drift_estimate is not None
                else drift_mps if drift_known else 0.0)
        out = controller.step(err, VehicleState(v, w, told), DT)
        tracks = mix(out, vehicle.track_gauge_m, vehicle.max_track_speed_mps)
        v = 0.5 * (tracks.left_mps + tracks.right_mps)
        w = (tracks.right_mps - tracks.left_mps) / vehicle.track_gauge_m
        h += w * DT
        e += v * DT * math.cos(h - 0.5 * w * DT) - drift_mps * DT * math.sin(h - 0.5 * w * DT)
        n += v * DT * math.sin(h - 0.5 * w * DT) + drift_mps * DT * math.cos(h - 0.5 * w * DT)
        rows.append((k * DT, err.xte, err.heading_error, err.s, out.omega))
    a = np.array(rows)
    return Run(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], finished)


def recovered(run: Run, t0: float) -> Recovery:
    """:func:`~daemon.core.metrics.recovery` from ``t0`` (5 cm band, 1 s dwell)."""
    return recovery(run.t, run.xte, t0)


def chatter(run: Run, t0: float, t1: float) -> float:
    """Total variation of omega per second over [t0, t1)."""
    sel = (run.t >= t0) & (run.t < t1)
    return float(np.abs(np.diff(run.omega[sel])).sum() / (t1 - t0))


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_converges_on_straight_line_from_offset(name: str) -> None:
    run = simulate(name, straight_path(), 2.0, 0.3, math.radians(10.0), t_max=30.0)
    r = recovered(run, 0.0)
    assert r.recovered and r.time_s is not None and r.time_s < 8.0, f"{name}: {r}"
    assert r.overshoot_m < 0.05, f"{name}: {r}"
    tail = run.t > run.t[-1] - 3.0
    assert np.abs(run.xte[tail]).max() < 0.05


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_follows_the_paper_uturn(name: str) -> None:
    path, _ = uturn_path()
    run = simulate(name, path, 1.0, -10.0, 0.0, t_max=200.0)
    assert run.s[-1] > path.length_m - 1.0  # got to the end, never jumped to the other leg
    assert np.all(np.diff(run.s) >= 0.0)
    assert np.abs(run.xte).max() < 0.3, f"{name}: max |xte| {np.abs(run.xte).max():.3f} m"


def turn_entry_runs() -> dict[str, tuple[Run, float]]:
    """Enter the paper U-turn 0.3 m left of it, heading 10 degrees further left."""
    path, s_turn = uturn_path()
    runs = {}
    for name in ("fsmc", "smc"):
        run = simulate(name, path, 25.0, -9.7, math.radians(10.0), t_max=30.0)
        runs[name] = (run, float(run.t[np.argmax(run.s >= s_turn)]))
    return runs


def test_fsmc_recovers_fast_and_chatters_less_than_smc() -> None:
    runs = turn_entry_runs()
    fsmc, t0 = runs["fsmc"]
    smc, _ = runs["smc"]
    f, s = recovered(fsmc, t0), recovered(smc, t0)
    assert f.time_s is not None and s.time_s is not None
    assert f.time_s < 4.0 and f.time_s <= s.time_s + 0.1
    assert chatter(fsmc, t0, fsmc.t[-1]) < 0.1 * chatter(smc, t0, smc.t[-1])


@pytest.mark.parametrize("speed", [0.5, 1.5])
def test_fsmc_drift_term_removes_the_offset_a_sideways_drift_leaves(speed: float) -> None:
    """A constant 2 cm/s sideways drift (a side slope) on the ideal model.

    Without the model term the machine settles where its heading cancels the drift, at
    least ``v_y / (v * k_y)`` off (k_y scheduled; more, since ``phi_d'`` computed without
    the drift is not zero there and the law holds ``s = phi_d'/k_eff``); given the drift
    (``VehicleState.lateral_velocity``), F-SMC steers the course instead of the heading and
    the offset goes.  A sign error in the term doubles the offset; leaving it out keeps it.
    """
    cfg = replace(CONTROL, speed_mps=speed)
    drift = 0.02
    k_y = cfg.sliding_k_y * min(1.0, cfg.schedule_speed_mps / speed)
    runs = {known: simulate("fsmc", straight_path(), 2.0, 0.0, 0.0, t_max=40.0, cfg=cfg,
                            drift_mps=drift, drift_known=known) for known in (False, True)}
    tails = {known: float(np.mean(r.xte[r.t > 25.0])) for known, r in runs.items()}
    assert tails[False] > 0.9 * drift / (speed * k_y)
    assert abs(tails[True]) < 0.1 * abs(tails[False])


@pytest.mark.parametrize("speed", [0.5, 1.5])
def test_fsmc_does_not_feed_forward_a_drift_estimate_taken_off_the_line(speed: float) -> None:
    """A 0.22 m push mid-line, no drift, and a drift estimate that lags the push: 0.15 m/s
    from the push for 0.5 s, then decaying with 1 s (the EKF's drift state after the SIL's
    push peaks at 0.14-0.16 m/s and is still 0.05 m/s 1 s after it).

    Fed forward, the stale estimate keeps the machine crabbing towards the path after the
    push has gone, and it overshoots the line (5.0 cm here, 1.6 cm gated; the SIL's push:
    6.2-9.0 cm before the gate);
    weighted by the membership of |xte| in 'on the line' (``fsmc_drift_gate_m``) it is not
    fed while the machine is off the line and has decayed by the time it is back.
    """
    t_push = 10.0

    def stale(t: float) -> float:
        if t < t_push:
            return 0.0
        return 0.15 if t < t_push + 0.5 else 0.15 * math.exp(-(t - t_push - 0.5))

    cfg = replace(CONTROL, speed_mps=speed)
    gates = (CONTROL.fsmc_drift_gate_m, 100.0)  # 100 m: the estimate always fed
    gated, ungated = (
        recovered(simulate("fsmc", straight_path(), 2.0, 0.0, 0.0, t_max=t_push + 12.0,
                           cfg=replace(cfg, fsmc_drift_gate_m=g), v0=speed,
                           push=(t_push, 0.22), drift_estimate=stale), t_push)
        for g in gates)
    assert ungated.overshoot_m > 0.04, ungated  # a case a stale estimate spoils
    assert gated.overshoot_m < 0.4 * ungated.overshoot_m, (gated, ungated)
    assert gated.time_s is not None and gated.time_s < 2.0, gated


def test_fsmc_fuzzy_gain_is_low_on_the_surface_and_high_off_it() -> None:
    """What the fuzzy adaptation buys: against the linear law with F-SMC's gain far from
    the surface (``k`` = that gain, ``eta2`` = 0), the fuzzy law passes less of the RTK
    noise (1.5 cm at 10 Hz) into omega on the line, where its gain is lower, and recovers
    from the offset start as fast, since off the surface the gains are the same."""
    far = CONTROL.sliding_k + CONTROL.fsmc_eta2 * 0.625  # kappa's C3 set: |s_n| >= 2
    linear = replace(CONTROL, sliding_k=far, fsmc_eta2=0.0)
    laws = {"fuzzy": CONTROL, "linear": linear}
    noisy = {name: simulate("fsmc", straight_path(), 2.0, 0.0, 0.0, t_max=30.0, cfg=cfg,
                            v0=0.5, position_noise_m=0.015) for name, cfg in laws.items()}
    tv = {name: chatter(run, 5.0, 30.0) for name, run in noisy.items()}
    assert tv["fuzzy"] < 0.8 * tv["linear"], tv
    offset = {name: recovered(simulate("fsmc", straight_path(), 2.0, 0.3, math.radians(10.0),
                                       t_max=20.0, cfg=cfg), 0.0)
              for name, cfg in laws.items()}
    t_fuzzy, t_linear = offset["fuzzy"].time_s, offset["linear"].time_s
    assert t_fuzzy is not None and t_linear is not None
    assert t_fuzzy <= t_linear + 0.1, offset
    assert offset["fuzzy"].overshoot_m < 0.02, offset


SCHEDULED = ("fsmc", "fuzzy", "pid", "smc")  # control.schedule_speed_mps applies to these


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_recovers_from_a_push_at_the_same_pace_at_any_speed(name: str) -> None:
    """A 0.2 m lateral push mid-line, on the ideal model at 0.5, 1.0 and 1.5 m/s.

    Every law recovers with little overshoot.  The laws whose cross-track gains are
    scheduled with speed (``control.schedule_speed_mps``, 0.5 m/s) take about as long at
    1.5 m/s as at 0.5 m/s: their lateral dynamics do not change with speed.  Unscheduled
    they recover in 0.57-0.65 of the time at 1.5 m/s, their lateral loop three times
    stiffer, at the heading loop's pace.  Stanley (k/(k_soft + v)) and pure pursuit
    (lookahead time) carry their own dependence on speed.
    """
    times = {}
    for speed in (0.5, 1.0, 1.5):
        cfg = replace(CONTROL, speed_mps=speed)
        t_push = 10.0 / speed  # 10 m down the line
        run = simulate(name, scenarios.straight(speed).path, 0.0, 0.0, 0.0,
                       t_max=t_push + 15.0, cfg=cfg, v0=speed, push=(t_push, 0.2))
        r = recovered(run, t_push)
        assert r.recovered and r.time_s is not None, f"{name} at {speed} m/s: {r}"
        assert r.time_s < 2.5 and r.overshoot_m < 0.05, f"{name} at {speed} m/s: {r}"
        times[speed] = r.time_s
    if name in SCHEDULED:
        assert 0.8 < times[1.5] / times[0.5] < 1.25, f"{name}: {times}"


def test_pid_integrator_is_bounded_by_anti_windup() -> None:
    cfg = replace(CONTROL, pid_ki=5.0, pid_integral_limit=0.2, max_yaw_rate_rps=0.3)
    run = simulate("pid", straight_path(), 2.0, 2.0, 0.0, t_max=40.0, cfg=cfg)
    assert np.abs(run.omega).max() <= 0.3 + 1e-12
    tail = run.t > run.t[-1] - 3.0
    assert np.abs(run.xte[tail]).max() < 0.05  # no windup overshoot left over
