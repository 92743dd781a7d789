"""The vcan0 rig's mowerd configs load, on the host and at a slow VM's stretched limits,
for the native adapter and each adapter (no vcan0 needed: this runs in ``make test``)."""

from __future__ import annotations

from pathlib import Path

import canopen
import pytest
from test_vcan_sil import Sil, config_max

from daemon.config import Cia402Config, SafetyConfig, load_config


def _stretched(key: str, slowdown: float) -> float:
    """A cia402 default stretched by the slowdown, as far as its config range allows."""
    return min(getattr(Cia402Config, key) * slowdown, config_max(Cia402Config, key))


@pytest.mark.parametrize("slowdown", [1.0, 62.6])  # 62.6: a TCG VM on a loaded host
@pytest.mark.parametrize("tracks", ["mowerd", "odrive", "vesc", "cia402"])
def test_the_rig_config_loads(tmp_path: Path, slowdown: float, tracks: str) -> None:
    sil = Sil(tmp_path, tmp_path, slowdown, tracks)
    cfg = load_config(sil.config)
    assert cfg.tracks.adapter == tracks


@pytest.mark.parametrize("slowdown", [1.0, 62.6])
def test_the_rig_stretches_what_mowerd_writes_to_the_cia402_drives(
        tmp_path: Path, slowdown: float) -> None:
    """mowerd configures the drives' device-side stop (the heartbeat consumer 0x1016) and
    waits for their SDO answers: in a slow VM both follow the slowdown like the native motor
    controller's command timeout, within the ranges a real machine is held to."""
    sil = Sil(tmp_path, tmp_path, slowdown, "cia402")
    cfg = load_config(sil.config)
    c = cfg.tracks.cia402
    assert c.consumer_ms == round(_stretched("consumer_ms", slowdown))
    assert sil.device_stop_s == c.consumer_ms / 1000
    assert c.sdo_timeout_s == pytest.approx(_stretched("sdo_timeout_s", slowdown))
    # stretched like the grace it must stay below (a refused enable is named, not NO_PROGRESS)
    grace = cfg.safety.motor_mode_grace_s
    assert c.enable_timeout_s == pytest.approx(grace * Cia402Config.enable_timeout_s
                                               / SafetyConfig.motor_mode_grace_s)


def test_in_the_vm_the_cia402_drives_send_feedback_at_the_vm_s_feedback_rate(
        tmp_path: Path) -> None:
    sil = Sil(tmp_path, tmp_path, 62.6, "cia402")
    eds = load_config(sil.config).tracks.cia402.eds_path
    od = canopen.import_od(str(eds), 2)
    assert od[0x1800][5].default == 1000 / sil.sensor_rates["--feedback-rate"]
