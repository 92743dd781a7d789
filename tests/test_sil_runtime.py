"""In-process SIL of the runtime loop itself: start-up, restart after a fault, internal
errors, and a 10-minute run (its CPU time is printed, never asserted)."""

from __future__ import annotations

import numpy as np
import pytest
from sil_rig import AT_REST, BASE, PERIOD, LongRun, Operator, reset_and_start, run

from daemon.core.loop import GuidanceCore
from drivers.values import DriveMode, FaultCode, MachineState
from hil.plant.plant import Plant

S = MachineState


def test_nothing_moves_without_an_operator_start() -> None:
    plants: list[Plant] = []

    def keep(_core: GuidanceCore, plant: Plant, _now: float) -> None:
        if not plants:
            plants.append(plant)
    op = Operator([(0.0, keep)])
    r = run(BASE, op=op, duration=10.0, start_delay_s=1e9)
    assert r.t[-1] >= 10.0 - PERIOD
    assert all(k.state is S.IDLE and k.fault is None for k in op.ticks)
    assert all(k.mode is DriveMode.STOP and k.left == 0.0 and k.right == 0.0 for k in op.ticks)
    assert float(np.max(r.speed)) == 0.0
    assert not np.any(r.result.series["deck_on"]) and not any(k.plant_deck_on for k in op.ticks)
    motor = plants[0].motor
    # the STOP frames did arrive (no command timeout, nothing rejected)
    assert motor.stats.valid >= 0.9 * len(op.ticks) and motor.stats.timeouts == 0
    assert motor.stats.bad_crc == motor.stats.bad_counter == 0
    assert r.result.final_status["state"] == "IDLE"


def test_after_a_fault_reset_and_start_resume() -> None:
    """While the cause persists, reset and start are refused; once it is gone they work."""
    op = Operator([])
    op.actions = [(5.0, op.request("reset", "start")), (8.0, reset_and_start(op))]
    r = run(BASE, faults=("imu-timeout@4+3",), op=op, duration=14.0)
    assert r.reply("reset", 5.0) == {"ok": False, "state": "FAULT",
                                    "error": "reset refused: IMU_TIMEOUT persists"}
    assert r.reply("start", 5.0) == {"ok": False, "state": "FAULT",
                                    "error": "start refused: state FAULT"}
    assert r.reply("reset", 8.0)["ok"] and r.reply("start", 8.0)["ok"]
    i = r.index(8.0)
    assert all(k.state is S.FAULT for k in op.ticks[r.index(4.2):i])
    assert np.all(r.speed[r.index(5.0):i] < AT_REST)
    s = r.result.series["s"]
    assert s[-1] > s[i] + 1.5 and r.speed[-1] > 0.4  # following the path again
    assert abs(r.result.series["xte"][-1]) < 0.1


def _raise_once(core: GuidanceCore, _plant: Plant, _now: float) -> None:
    step = core.controller.step

    def boom(*args: object, **kwargs: object) -> object:
        core.controller.step = step  # type: ignore[method-assign]
        raise ZeroDivisionError("injected")
    core.controller.step = boom  # type: ignore[method-assign]


def test_exception_in_the_loop_latches_internal_and_estops() -> None:
    op = Operator([])
    op.actions = [(4.0, _raise_once), (7.0, reset_and_start(op))]
    r = run(BASE, op=op, duration=11.0)
    det = r.first(lambda k: k.state is S.FAULT, after=4.0)
    k = op.ticks[det]
    assert r.t[det] <= 4.0 + PERIOD + 1e-9  # the first step after the injection
    assert k.fault is FaultCode.INTERNAL
    assert (k.mode, k.left, k.right) == (DriveMode.ESTOP, 0.0, 0.0)
    held = op.ticks[det:r.index(7.0)]
    assert all(h.state is S.FAULT and h.mode is DriveMode.ESTOP for h in held)
    assert not any(h.plant_deck_on for h in op.ticks[det + 1:r.index(7.0)])
    rest = det + int(np.argmax(r.speed[det:] < AT_REST))
    assert r.t[rest] - r.t[det] <= BASE.safety.stop_within_s
    # the loop kept running: every period has its row, and reset + start drives again
    assert len(op.ticks) == len(r.t) and r.t[-1] >= 11.0 - PERIOD
    assert np.allclose(np.diff(r.t), PERIOD)
    counters = r.result.final_status["counters"]["core"]
    assert counters["internal_errors"] == 1
    assert r.reply("reset", 7.0)["ok"] and r.reply("start", 7.0)["ok"]
    assert op.ticks[-1].state is S.FOLLOWING and r.speed[-1] > 0.3


def test_exception_every_period_never_moves_and_loop_survives() -> None:
    """A GNSS source that raises on every poll: e-stop each period, the loop goes on."""
    def broken(core: GuidanceCore, _plant: Plant, _now: float) -> None:
        def poll(now: float) -> list:
            raise OSError("port gone mad")
        core.gnss.poll = poll  # type: ignore[method-assign]
    op = Operator([])
    op.actions = [(4.0, broken), (6.0, reset_and_start(op))]
    r = run(BASE, op=op, duration=8.0)
    det = r.first(lambda k: k.state is S.FAULT, after=4.0)
    assert op.ticks[det].fault is FaultCode.INTERNAL
    assert all(k.mode is DriveMode.ESTOP for k in op.ticks[det:])
    assert r.reply("reset", 6.0)["ok"] and not r.reply("start", 6.0)["ok"]  # GNSS_TIMEOUT
    rest = det + int(np.argmax(r.speed[det:] < AT_REST))
    assert np.all(r.speed[rest:] < AT_REST)
    assert r.t[-1] >= 8.0 - PERIOD
    errors = r.result.final_status["counters"]["core"]["internal_errors"]
    assert errors >= len(op.ticks) - det - 1


@pytest.mark.slow
def test_ten_minute_run_completes(ten_minute_run: LongRun) -> None:
    """Ten laps of the 5 m circle at 0.5 m/s (conftest.py's ``ten_minute_run``, shared with
    test_sil_long_run.py): just over ten simulated minutes, finished at the end."""
    result, cpu = ten_minute_run.result, ten_minute_run.cpu_s
    print(f"\n10-minute SIL run: {result.duration_s:.1f} simulated s in {cpu:.1f} s CPU "
          f"({1000 * cpu / result.duration_s:.1f} ms CPU per simulated s)")
    assert result.completed and result.stop_reason == "finished"
    assert result.duration_s >= 600.0
    assert result.metrics["xte_max_m"] < ten_minute_run.cfg.safety.max_xte_m
