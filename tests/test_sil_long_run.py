"""A 10-minute in-process SIL run (issue 4 item 7): it finishes, and the machine followed.

The run is conftest.py's ``ten_minute_run`` (sil_rig.long_run: the ``laps`` scenario, ten
laps of the 5 m circle), shared with tests/test_sil_runtime.py.  How fast it runs is
benchmarks/sil_speed.py's business, not a test's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from sil_rig import LongRun

pytestmark = pytest.mark.slow

RADIUS_M = 5.0  # the laps scenario's circle, centre (0, 5)


def test_ten_minute_run_finishes_at_the_end_of_the_path(ten_minute_run: LongRun) -> None:
    result, scenario = ten_minute_run.result, ten_minute_run.scenario
    assert result.completed and result.stop_reason == "finished"
    assert result.duration_s >= 600.0
    s = result.series
    assert s["s"][-1] >= scenario.path.length_m - 0.1
    assert s["speed"][-1] < 0.01
    assert result.final_status["state"] == "FINISHED"


def test_the_machine_followed_ten_laps(ten_minute_run: LongRun) -> None:
    result = ten_minute_run.result
    s = result.series
    assert result.metrics["xte_rms_m"] < 0.05
    assert result.metrics["xte_max_m"] < 0.15
    moving = s["t"] > 5.0  # after the start (0.5 s) and the first metre
    radius = np.hypot(s["e"][moving], s["n"][moving] - RADIUS_M)
    assert np.all(np.abs(radius - RADIUS_M) < 0.15)
    turned = np.unwrap(s["heading"])[-1] - s["heading"][0]
    assert abs(turned - 10 * 2 * math.pi) < math.radians(20)


def test_nothing_went_wrong_on_the_way(ten_minute_run: LongRun) -> None:
    result = ten_minute_run.result
    status = result.final_status
    core = status["counters"]["core"]
    assert status["fault"] == "NONE" and result.faults == []
    assert core["internal_errors"] == 0 and core["send_failures"] == 0
    assert core["stops_by_cause"] == {}
    for name, link in status["counters"]["links"].items():
        assert link["crc_errors"] == link["decode_errors"] == link["counter_jumps"] == 0, name
        assert link["stale_events"] == 0, name
