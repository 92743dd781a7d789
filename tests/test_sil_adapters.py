"""In-process SIL with the adapters' device models: what replaces the native E2E counter
and CRC in the safety table for each adapter, row by row, and the named faults of bad
input (an unknown node, a speed scale that disagrees with GNSS).

Each run is the daemon's real loop with ``tracks.adapter`` odrive or vesc against the same
plant with that adapter's device model (``hil/plant/odrive_model.py``,
``hil/plant/vesc_model.py``), on the rig of ``test_sil_safety.py``.
"""

from __future__ import annotations

import dataclasses

import pytest
from sil_rig import (
    BASE,
    PERIOD,
    T_FAULT,
    Operator,
    S,
    assert_latched_stop,
    configured,
    plant_fault,
    reset_and_start,
    run,
)

from daemon.core.loop import GuidanceCore
from drivers.values import DriveMode, FaultCode
from hil.plant.drive_models import ODriveModelParams, VescModelParams, drive_model_for
from hil.plant.vehicle import PlantParams

ADAPTERS = ("odrive", "vesc")


def adapted(adapter: str) -> object:
    return configured(tracks={"adapter": adapter})


@pytest.mark.parametrize("adapter", ADAPTERS)
def test_feedback_silence_is_the_freshness_row(adapter: str) -> None:
    """Heartbeat / encoder estimates (ODrive) or STATUS (VESC) older than their limit."""
    cfg = adapted(adapter)
    op = Operator([])
    op.actions = [(8.0, reset_and_start(op))]
    r = run(cfg, faults=(f"feedback-loss@{T_FAULT}+1",), op=op)
    det = assert_latched_stop(r, FaultCode.TRACK_FB_TIMEOUT, restart_at=8.0)
    limit = (cfg.tracks.odrive.encoder_timeout_s if adapter == "odrive"
             else cfg.tracks.vesc.status_timeout_s)
    assert limit - 0.02 - PERIOD <= r.t[det] - T_FAULT <= limit + 2 * PERIOD


@pytest.mark.parametrize("adapter", ADAPTERS)
@pytest.mark.parametrize(("kind", "code"), [("motor-overcurrent", FaultCode.MOTOR_OVERCURRENT),
                                            ("motor-overtemp", FaultCode.MOTOR_OVERTEMP)])
def test_device_faults_stop(adapter: str, kind: str, code: FaultCode) -> None:
    """ODrive: axis errors in the heartbeat; VESC: current in STATUS, temperatures in STATUS_4."""
    op = Operator([])
    op.actions = [(T_FAULT, plant_fault(kind, True)), (6.0, plant_fault(kind, False)),
                  (8.0, reset_and_start(op))]
    r = run(adapted(adapter), op=op)
    det = assert_latched_stop(r, code, restart_at=8.0)
    assert r.t[det] - T_FAULT <= 0.1 + 2 * PERIOD  # the next heartbeat / STATUS_4


@pytest.mark.parametrize("adapter", ADAPTERS)
def test_estop_with_each_adapter(adapter: str) -> None:
    op = Operator([])
    op.actions = [(7.0, op.request("reset", "start"))]
    r = run(adapted(adapter), faults=(f"estop@{T_FAULT}+2",), op=op)
    assert_latched_stop(r, FaultCode.ESTOP, restart_at=7.0, mode=DriveMode.ESTOP, state=S.ESTOP)


@pytest.mark.parametrize("adapter", ADAPTERS)
def test_a_speed_scale_that_disagrees_with_gnss_is_track_scale(adapter: str) -> None:
    """The device's real gear ratio is 1.4x the configured one: the tracks report 1.4x the
    ground speed -> TRACK_SCALE, a stop, and a reason that says what to check."""
    cfg = adapted(adapter)
    model = drive_model_for(cfg)
    if isinstance(model, ODriveModelParams):
        wrong = dataclasses.replace(model, turns_per_m=model.turns_per_m * 1.4)
    else:
        assert isinstance(model, VescModelParams)
        wrong = dataclasses.replace(model, erpm_per_mps=model.erpm_per_mps * 1.4)
    reasons: list[str] = []

    def seen(core: GuidanceCore, _plant: object, _now: float) -> None:
        reasons.extend(core.tick.verdict.reasons if core.tick.verdict else ())

    op = Operator([(3.0 + i * PERIOD, seen) for i in range(round(6.0 / PERIOD))])
    r = run(cfg, op=op, duration=10.0, plant=dataclasses.replace(PlantParams.g33(),
                                                                 drive_model=wrong))
    faults = {k.fault for k in r.op.ticks}
    assert FaultCode.TRACK_SCALE in faults and r.op.ticks[-1].state is S.FAULT
    assert r.speed[-1] < 0.01
    det = r.first(lambda k: k.fault is FaultCode.TRACK_SCALE)
    assert r.t[det] <= 1.5 + cfg.tracks.scale_window_s + 2.0  # engaged ~1.5 s, one window
    assert r.op.ticks[det - 1].state is S.FOLLOWING
    assert any("x the GNSS ground speed" in why and "check the gear ratio" in why
               for why in reasons)


def test_the_native_adapter_passes_the_scale_check_on_the_same_plant() -> None:
    r = run(BASE, duration=10.0)
    assert all(k.fault is None for k in r.op.ticks) and r.op.ticks[-1].state is S.FOLLOWING


@pytest.mark.parametrize("adapter", ADAPTERS)
def test_an_unknown_node_is_named_and_the_machine_never_moves(adapter: str) -> None:
    cfg = adapted(adapter)
    model = drive_model_for(cfg)
    if isinstance(model, ODriveModelParams):
        moved = dataclasses.replace(model, left_node=5, right_node=6)
        key = "check axis.config.can.node_id"
    else:
        assert isinstance(model, VescModelParams)
        moved = dataclasses.replace(model, left_id=7, right_id=8)
        key = "check App Settings > General > Controller ID"
    seen: list[dict] = []
    op = Operator([(2.0, lambda core, _p, _n: seen.append(core.status()))])
    r = run(cfg, op=op, duration=3.0, plant=dataclasses.replace(PlantParams.g33(),
                                                                drive_model=moved))
    assert "TRACK_UNKNOWN_NODE" in seen[0]["active_conditions"]
    assert any(key in why for why in seen[0]["reasons"])
    assert all(k.state is not S.FOLLOWING for k in r.op.ticks) and max(r.speed) < 0.01
