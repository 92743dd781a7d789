"""The vcan0 rig's mowerd configs load, on the host and at a slow VM's stretched limits,
for the native adapter and each adapter (no vcan0 needed: this runs in ``make test``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_vcan_sil import Sil

from daemon.config import load_config


@pytest.mark.parametrize("slowdown", [1.0, 62.6])  # 62.6: a TCG VM on a loaded host
@pytest.mark.parametrize("tracks", ["mowerd", "odrive", "vesc"])
def test_the_rig_config_loads(tmp_path: Path, slowdown: float, tracks: str) -> None:
    sil = Sil(tmp_path, tmp_path, slowdown, tracks)
    cfg = load_config(sil.config)
    assert cfg.tracks.adapter == tracks
