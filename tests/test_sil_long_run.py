"""A 10-minute in-process SIL run (issue 4 item 7): it finishes, and the machine followed.

One run of the ``laps`` scenario (ten laps of the 5 m circle, 314 m at 0.5 m/s:
~11 simulated minutes) with the real daemon loop over python-can ``virtual`` and
NMEA through a pty.  ~15 s of CPU, so the whole module shares that one run.
How fast it runs is benchmarks/sil_speed.py's business, not a test's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from daemon.config import load_config
from hil import scenarios
from hil.plant.vehicle import PlantParams
from hil.sil import SilOptions, SilResult, run_sil

pytestmark = pytest.mark.slow

SIL_TOML = Path(__file__).resolve().parent.parent / "daemon" / "examples" / "sil.toml"
RADIUS_M = 5.0  # the laps scenario's circle, centre (0, 5)


@pytest.fixture(scope="module")
def long_run() -> tuple[SilResult, scenarios.Scenario]:
    cfg = load_config(SIL_TOML)
    scenario = scenarios.laps(speed_mps=cfg.control.speed_mps,
                              lat_accel=cfg.vehicle.max_lateral_accel_mps2)
    return run_sil(cfg, scenario, PlantParams.g33(), SilOptions(seed=3)), scenario


def test_ten_minute_run_finishes_at_the_end_of_the_path(long_run) -> None:
    result, scenario = long_run
    assert result.completed and result.stop_reason == "finished"
    assert result.duration_s >= 600.0
    s = result.series
    assert s["s"][-1] >= scenario.path.length_m - 0.1
    assert s["speed"][-1] < 0.01
    assert result.final_status["state"] == "FINISHED"


def test_the_machine_followed_ten_laps(long_run) -> None:
    result, _ = long_run
    s = result.series
    assert result.metrics["xte_rms_m"] < 0.05
    assert result.metrics["xte_max_m"] < 0.15
    moving = s["t"] > 5.0  # after the start (0.5 s) and the first metre
    radius = np.hypot(s["e"][moving], s["n"][moving] - RADIUS_M)
    assert np.all(np.abs(radius - RADIUS_M) < 0.15)
    turned = np.unwrap(s["heading"])[-1] - s["heading"][0]
    assert abs(turned - 10 * 2 * math.pi) < math.radians(20)


def test_nothing_went_wrong_on_the_way(long_run) -> None:
    result, _ = long_run
    status = result.final_status
    core = status["counters"]["core"]
    assert status["fault"] == "NONE" and result.faults == []
    assert core["internal_errors"] == 0 and core["send_failures"] == 0
    assert core["stops_by_cause"] == {}
    for name, link in status["counters"]["links"].items():
        assert link["crc_errors"] == link["decode_errors"] == link["counter_jumps"] == 0, name
        assert link["stale_events"] == 0, name
