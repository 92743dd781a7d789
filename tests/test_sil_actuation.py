"""Actuation in the SIL at field speed: stopping while the tracks still ramp up."""

from __future__ import annotations

import numpy as np

from daemon.cli.sim import DEFAULT_CONFIG, scenario_config
from daemon.config import load_config
from drivers.values import MachineState
from hil import scenarios
from hil.plant.vehicle import PlantParams
from hil.sil import SilOptions, parse_faults, run_sil


def test_a_stop_during_the_ramp_from_standstill_never_speeds_up() -> None:
    """TRACK_FB lost 0.4 s into the ramp to 1.5 m/s (the ramp takes 3 s).  The stop ramps
    down from the command that was sent, not from the 1.5 m/s asked for: ramping down
    from that, the tracks kept speeding up to meet it (0.25 -> 0.40 m/s)."""
    cfg = scenario_config(load_config(DEFAULT_CONFIG), "straight", "fsmc", 1.5)
    result = run_sil(cfg, scenarios.straight(1.5), PlantParams.g33(),
                     SilOptions(seed=1, faults=parse_faults(["feedback-loss@1.6"])))
    assert result.stop_reason == "TRACK_FB_TIMEOUT"
    a = result.series
    halted = np.flatnonzero(a["state"] == float(MachineState.FAULT))[0]
    at_fault = a["speed"][halted]
    assert 0.1 < at_fault < 0.5  # still in the ramp
    # the track lag (80 ms at 0.5 m/s^2) may add a few cm/s, never the ramp's worth
    assert a["speed"][halted:].max() < at_fault + 0.05
