"""``[tracks] adapter = "cia402"`` in the in-process SIL: the daemon's real loop and adapter
against the plant's CiA 402 drives.  The native adapter's tracking on the same seed, the
existing fault scenarios, the device-side stop of a dead mowerd, and the rows of the safety
table that stand in for the native E2E checks (docs/safety.md, "CiA 402")."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest
from sil_rig import BASE, T_FAULT, configured

from daemon.config import Config
from daemon.core.loop import GuidanceCore
from drivers.cia402 import DriveState
from drivers.values import FaultCode
from hil import scenarios
from hil.plant.drive_models import drive_model_for
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.sil import SilOptions, SilResult, parse_faults, run_sil

CIA402 = configured(tracks={"adapter": "cia402"})
SPEED = BASE.control.speed_mps


def _straight(cfg: Config = CIA402, **options: Any) -> SilResult:
    scenario = scenarios.straight(speed_mps=SPEED, lat_accel=cfg.vehicle.max_lateral_accel_mps2)
    return run_sil(cfg, scenario, PlantParams.g33(), SilOptions(seed=3, **options))


@pytest.mark.slow
def test_cia402_tracks_the_straight_as_the_native_adapter_does() -> None:
    native, cia = _straight(BASE), _straight(CIA402)
    assert native.completed and cia.completed
    ref = native.metrics["steady_xte_rms_m"]
    assert abs(cia.metrics["steady_xte_rms_m"] - ref) <= 0.1 * ref
    status = cia.final_status["counters"]["tracks"]
    assert status["left"]["configured"] and status["right"]["configured"]


@pytest.mark.parametrize(("fault", "stop"), [
    ("feedback-loss", "TRACK_FB_TIMEOUT"),  # TPDO1 stops: freshness from its event timer
    ("motor-overcurrent", "MOTOR_OVERCURRENT"),  # EMCY 0x2310
    ("motor-stall", "MOTOR_STALL"),  # EMCY 0x7121
    ("estop", "ESTOP"),
    ("can-bus-off", None),  # command and feedback loss at once
])
def test_the_fault_scenarios_stop_within_the_budget(fault: str, stop: str | None) -> None:
    result = _straight(faults=parse_faults([f"{fault}@{T_FAULT}"]), max_duration_s=12.0)
    assert not result.completed
    if stop is not None:
        assert result.stop_reason == stop
    [f] = result.faults
    assert f["stopped_after_s"] is not None
    assert f["stopped_after_s"] <= BASE.safety.stop_within_s


def test_the_drives_stop_the_tracks_when_mowerd_dies() -> None:
    """mowerd's loop stops (kill -9): no RPDO, no heartbeat.  The drives' heartbeat consumer
    (200 ms) faults them and they brake to rest on their own."""
    seen: dict[str, float] = {}

    def on_tick(core: GuidanceCore, plant: Plant, now: float) -> None:
        if now >= T_FAULT and "dead" not in seen:
            seen["dead"] = now
            seen["speed"] = math.hypot(plant.truth.vx, plant.truth.vy)
            core.step = lambda now: None  # type: ignore[method-assign]
        if "dead" in seen and "rest" not in seen and math.hypot(plant.truth.vx,
                                                                plant.truth.vy) < 0.01:
            seen["rest"] = now
        seen["events"] = sum(n.heartbeat_events for n in plant.drive_model.nodes)
        seen["states"] = plant.drive_model.states

    scenario = scenarios.straight(speed_mps=SPEED, lat_accel=BASE.vehicle.max_lateral_accel_mps2)
    run_sil(CIA402, scenario, PlantParams.g33(),
            SilOptions(seed=3, max_duration_s=T_FAULT + 2.0, end_at_rest_s=None),
            on_tick=on_tick)
    assert seen["speed"] > 0.4  # it was following at speed
    assert seen["rest"] - seen["dead"] <= CIA402.tracks.cia402.consumer_ms / 1000 + 0.3
    assert seen["events"] == 2 and seen["states"] == (DriveState.FAULT,) * 2


def test_a_drive_that_refuses_to_enable_stops_the_run_with_what_to_check() -> None:
    def sto_open(core: GuidanceCore, plant: Plant, now: float) -> None:
        plant.drive_model.right.sto_open = True

    scenario = scenarios.straight(speed_mps=SPEED, lat_accel=BASE.vehicle.max_lateral_accel_mps2)
    result = run_sil(CIA402, scenario, PlantParams.g33(), SilOptions(seed=3, max_duration_s=8.0),
                     on_tick=sto_open)
    assert result.stop_reason == FaultCode.TRACK_ENABLE_REFUSED.name
    assert any("refuses OPERATION ENABLED" in r and "STO input" in r
               for r in result.final_status["reasons"])


@pytest.mark.parametrize("gear", [10.0, 15.0, 30.0])
def test_a_wrong_gear_ratio_disagrees_with_gnss_and_stops(gear: float) -> None:
    """The speed scale is the adapter's: the drives have gear 20, the config says otherwise.
    The measured track speeds disagree with the GNSS ground speed, and the run stops.  At
    gear 10 the tracks report twice the ground speed: that is also NO_PROGRESS's limit
    (`safety.progress_min_ratio` 0.5, over a shorter window), and either named stop is right."""
    cfg = configured(CIA402, tracks={"drivetrain": dataclasses.replace(
        CIA402.tracks.drivetrain, gear_ratio=gear)})
    scenario = scenarios.straight(speed_mps=SPEED, lat_accel=BASE.vehicle.max_lateral_accel_mps2)
    plant = dataclasses.replace(PlantParams.g33(), drive_model=drive_model_for(CIA402))
    result = run_sil(cfg, scenario, plant, SilOptions(seed=3, max_duration_s=30.0))
    assert not result.completed
    named = {FaultCode.TRACK_SCALE.name} | ({FaultCode.NO_PROGRESS.name} if gear == 10.0
                                             else set())
    assert result.stop_reason in named
