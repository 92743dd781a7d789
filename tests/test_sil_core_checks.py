"""In-process SIL of the core's own checks: progress, engagement, e-stop/pause edges and a
refused reset, against the plant on the simulated clock (the harness of sil_rig.py)."""

from __future__ import annotations

import uuid

import can
import numpy as np
from sil_rig import (
    AT_REST,
    BASE,
    PERIOD,
    T_FAULT,
    Action,
    Operator,
    assert_latched_stop,
    configured,
    reset_and_start,
    run,
)

from daemon.core.loop import GuidanceCore
from daemon.paths.model import ReferencePath
from drivers.canbus import CanBus
from drivers.values import DriveMode, FaultCode, MachineState
from hil import scenarios
from hil.plant import PlantParams
from hil.plant.plant import Plant
from hil.sil import SilOptions, run_sil

S = MachineState


def shortened(length_m: float, shift_m: float = 0.0) -> scenarios.Scenario:
    """The straight scenario cut to ``length_m`` (and moved ``shift_m`` east); start at 0, 0."""
    p = scenarios.straight(speed_mps=0.5).path
    k = int(np.searchsorted(p.s, length_m + 1e-9))
    path = ReferencePath(p.x[:k] + shift_m, p.y[:k], p.heading[:k], p.curvature[:k], p.s[:k],
                         p.speed[:k], p.kind[:k], path_id=f"straight-{length_m:g}")
    return scenarios.Scenario(path.path_id, path, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------- progress


def test_frozen_gnss_position_stops_with_no_progress_before_the_path_end() -> None:
    """The observed case: a receiver repeating one position (its clock still running) on a
    10 m path at 0.5 m/s.  Before, the machine drove past the end with progress stuck at
    13 % and no fault; now the tracks' travel without progress latches NO_PROGRESS."""
    freeze = 2.5
    r = run(BASE, faults=(f"gnss-position-frozen@{freeze}",), duration=30.0,
            scenario=shortened(10.0))
    ticks, t, speed = r.op.ticks, r.t, r.speed
    assert ticks[r.index(freeze)].state is S.FOLLOWING and speed[r.index(freeze)] > 0.3
    det = r.first(lambda k: k.state is S.FAULT)
    assert ticks[det].fault is FaultCode.NO_PROGRESS
    assert all(k.state is S.FAULT and k.fault is FaultCode.NO_PROGRESS for k in ticks[det:])
    window = BASE.safety.progress_window_s
    assert freeze < t[det] <= freeze + window + 0.5  # the estimate lags ~0.2 s behind
    rest = det + int(np.argmax(speed[det:] < AT_REST))
    assert t[rest] - t[det] <= BASE.safety.stop_within_s
    assert np.all(speed[rest:] < AT_REST)
    assert all(k.mode is not DriveMode.DRIVE for k in ticks[rest:])
    true_s = r.result.series["s"]
    assert float(np.max(true_s)) < 0.5 * r.result.path.length_m  # nowhere near the end
    assert r.result.final_status["counters"]["estimator"]["jumps_rejected"] == 0


# ---------------------------------------------------------------- engagement


def test_start_is_refused_when_the_path_begins_15_m_ahead() -> None:
    """The observed case: the path starts 15 m ahead on the same line (xte ~0); before, the
    machine engaged and drove the 15 m of unplanned ground."""
    op = Operator([])
    op.actions = [(1.0, op.request("start")), (3.0, op.request("start"))]
    r = run(BASE, op=op, duration=5.0, scenario=shortened(20.0, shift_m=15.0),
            start_delay_s=1e9)
    for at in (1.0, 3.0):
        reply = r.reply("start", at)
        assert reply["ok"] is False and reply["state"] == "IDLE"
        assert reply["error"].startswith("start refused: 15.0"), reply
        assert "m from the path at s = 0.00 m (limit 0.5 m)" in reply["error"]
    assert all(k.state is S.IDLE for k in op.ticks)
    assert float(np.max(r.speed)) < AT_REST


def test_start_on_the_path_is_accepted_with_the_limit_configured() -> None:
    """The same path with a generous engage distance: start is accepted (the limit is used)."""
    op = Operator([])
    op.actions = [(1.0, op.request("start")), (1.5, op.request("stop"))]
    cfg = configured(safety={"engage_max_distance_m": 16.0})
    r = run(cfg, op=op, duration=2.0, scenario=shortened(20.0, shift_m=15.0),
            start_delay_s=1e9)
    assert r.reply("start", 1.0)["ok"]


# ---------------------------------------------------------------- remote edges


def remote_burst(*frames: tuple[bool, bool]) -> Action:
    """Send REMOTE_CMD frames (estop, pause) back to back, between two loop periods, from a
    third node on the daemon's virtual channel (counter and CRC from the plant's remote)."""
    def act(core: GuidanceCore, plant: Plant, now: float) -> None:
        node = can.Bus(interface="virtual", channel=core.bus.channel, ignore_config=True)
        try:
            for k, (estop, pause) in enumerate(frames):
                _t, frame_id, data = plant.remote_frame(estop, pause, False, now)
                node.send(can.Message(timestamp=now + 1e-4 * k, arbitration_id=frame_id,
                                      data=data, is_extended_id=False))
        finally:
            node.shutdown()
    return act


def test_estop_pulses_within_one_period_latch_estop() -> None:
    """The observed case: five valid EStop=1 frames, each followed within 1 ms by EStop=0."""
    op = Operator([])
    pulses = [(True, False), (False, False)] * 5
    op.actions = [(T_FAULT, remote_burst(*pulses)), (7.0, reset_and_start(op))]
    r = run(BASE, op=op)
    det = assert_latched_stop(r, FaultCode.ESTOP, restart_at=7.0, mode=DriveMode.ESTOP,
                              state=S.ESTOP)
    assert r.t[det] - T_FAULT <= PERIOD + 1e-9  # the next period


def test_a_pause_pulse_in_a_flood_of_remote_frames_pauses() -> None:
    op = Operator([])
    op.actions = [(T_FAULT, remote_burst((False, True), *[(False, False)] * 60))]
    r = run(BASE, op=op, duration=6.0)
    i = r.index(T_FAULT) + 1
    assert r.op.ticks[i].state is S.PAUSED
    assert all(k.state is S.PAUSED for k in r.op.ticks[i:])
    assert r.speed[-1] < AT_REST


# ---------------------------------------------------------------- refused reset


def test_a_refused_reset_while_following_keeps_the_bus_fault() -> None:
    """The bus latched a fault after this period's evaluation; a `reset` arrives before the
    next one.  Refused (state FOLLOWING), it must not clear the fault: CAN_BUS latches."""
    op = Operator([])

    def bus_error_then_reset(core: GuidanceCore, _plant: Plant, now: float) -> None:
        core.bus.bus_fault = True  # as CanBus latches a send failure
        op.replies.append((now, "reset", core.request("reset", now, peer="test")))
    op.actions = [(T_FAULT, bus_error_then_reset)]
    r = run(BASE, op=op, duration=7.0)
    assert r.reply("reset", T_FAULT) == {"ok": False, "state": "FOLLOWING",
                                        "error": "reset refused: state FOLLOWING"}
    det = r.first(lambda k: k.state is S.FAULT, after=T_FAULT)
    assert r.op.ticks[det].fault is FaultCode.CAN_BUS
    assert r.t[det] - T_FAULT <= PERIOD + 1e-9
    assert r.speed[-1] < AT_REST


def test_a_reset_refused_in_fault_acknowledges_no_latch() -> None:
    """IMU_TIMEOUT persists, so the reset is refused; the TRACK_FB CRC latch that arrived
    meanwhile must still be there afterwards (before, the refused reset acknowledged it)."""
    op = Operator([])
    seen: list[str] = []

    def bad_fb_crc(_core: GuidanceCore, plant: Plant, _now: float) -> None:
        plant.inject_bad_crc("TRACK_FB")

    def look(core: GuidanceCore, _plant: Plant, now: float) -> None:
        seen.append(core.inputs.track_fb_status(now).value)
    op.actions = [(5.0, bad_fb_crc), (5.5, op.request("reset")), (5.6, look)]
    r = run(BASE, faults=(f"imu-timeout@{T_FAULT}",), op=op, duration=6.0)
    assert r.op.ticks[r.index(5.0)].fault is FaultCode.IMU_TIMEOUT
    assert r.reply("reset", 5.5) == {"ok": False, "state": "FAULT",
                                    "error": "reset refused: IMU_TIMEOUT persists"}
    assert seen == ["crc"]


def test_stop_needs_no_evaluation_to_get_through() -> None:
    """`stop` is decided before anything else: an evaluation that fails cannot hold it up."""
    op = Operator([])

    def broken_links_then_stop(core: GuidanceCore, _plant: Plant, now: float) -> None:
        def boom(_now: float) -> None:
            raise RuntimeError("link status unavailable")
        core.inputs.imu_status = boom  # type: ignore[method-assign]
        op.replies.append((now, "stop", core.request("stop", now, peer="test")))
    op.actions = [(T_FAULT, broken_links_then_stop)]
    r = run(BASE, op=op, duration=6.0)
    assert r.reply("stop", T_FAULT) == {"ok": True, "state": "IDLE", "reason": "operator stop"}
    assert r.speed[-1] < AT_REST


# ---------------------------------------------------------------- the tracks not following


def test_motor_controller_stopped_on_its_own_while_driving_is_no_progress() -> None:
    """The motor controller in a latched STOP of its own (as after a command timeout whose
    flag already cleared) while the core commands DRIVE: the tracks stand still, so the
    travel-based progress check sees nothing; the mode mismatch latches NO_PROGRESS."""
    def stop_on_its_own(_core: GuidanceCore, plant: Plant, _now: float) -> None:
        plant.motor.latched = True
        plant.motor.mode = DriveMode.STOP

    r = run(BASE, actions=[(T_FAULT, stop_on_its_own)], duration=T_FAULT + 3.0)
    ticks, t = r.op.ticks, r.t
    assert ticks[r.index(T_FAULT)].state is S.FOLLOWING
    det = r.first(lambda k: k.state is S.FAULT, after=T_FAULT)
    assert ticks[det].fault is FaultCode.NO_PROGRESS
    feedback_period = 1.0 / Plant(PlantParams.g33()).params.motor.feedback_rate_hz
    assert t[det] - T_FAULT <= BASE.safety.motor_mode_grace_s + feedback_period + 2 * PERIOD
    assert all(k.state is S.FAULT and k.fault is FaultCode.NO_PROGRESS for k in ticks[det:])
    assert ticks[-1].mode is DriveMode.STOP  # the controlled stop ran to its end


def test_a_stalled_loop_is_a_loop_overrun() -> None:
    """One iteration that starts long after the previous one (the process was stopped):
    the core sees the gap itself and names it."""
    bus = CanBus("virtual", f"stall-{uuid.uuid4().hex}")
    assert bus.open(0.0)
    core = GuidanceCore(BASE, bus, _NoGnss())
    try:
        for k in range(3):
            core.step(k * PERIOD)
        assert FaultCode.LOOP_OVERRUN not in core.tick.verdict.active
        core.step(2 * PERIOD + BASE.loop.max_stall_s + 0.05)
        assert FaultCode.LOOP_OVERRUN in core.tick.verdict.active
        assert any("loop stalled" in reason for reason in core.tick.verdict.reasons)
        core.step(3 * PERIOD + BASE.loop.max_stall_s + 0.05)
        assert FaultCode.LOOP_OVERRUN not in core.tick.verdict.active  # IDLE: a warning only
    finally:
        bus.shutdown()


class _NoGnss:
    def poll(self, now: float) -> list:
        return []


# ---------------------------------------------------------------- the command


def test_status_shows_the_command_as_sent_and_names_the_requested_one() -> None:
    """``command`` in the status is what went to the bus after the tracks driver's slew limit
    (``TrackCommander.last``, what the at-rest check reads); what the core asked for is
    ``requested_command``.  While the machine speeds up after engaging they differ."""
    rows: list[tuple[dict, dict, tuple, tuple]] = []

    def record(core: GuidanceCore, _plant: Plant, _now: float) -> None:
        status, sent, asked = core.status(), core.tracks.last, core.tick.command
        rows.append((status["command"], status["requested_command"],
                     (round(sent.left_mps, 3), round(sent.right_mps, 3), sent.mode.name),
                     (round(asked.left_mps, 3), round(asked.right_mps, 3), asked.mode.name)))

    result = run_sil(BASE, scenarios.straight(speed_mps=0.5), PlantParams.g33(),
                     SilOptions(seed=1, max_duration_s=3.0, end_at_rest_s=None), on_tick=record)
    assert result.series["t"].size == len(rows)
    for command, requested, sent, asked in rows:
        assert (command["left_mps"], command["right_mps"], command["mode"]) == sent
        assert (requested["left_mps"], requested["right_mps"], requested["mode"]) == asked
    assert any(sent != asked and sent[2] == "DRIVE" for _, _, sent, asked in rows)
