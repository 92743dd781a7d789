"""Process-level SIL on vcan0 with each track-drive adapter: one scenario each.

``mowerd`` with ``tracks.adapter`` odrive / vesc / cia402 and the plant process with the
matching device model (``python -m hil.plant --tracks ...``): the machine drives a row over
the adapter's protocol, mowerd is killed (SIGKILL) while driving, and the device's own stop
(the ODrive watchdog, the VESC app timeout, the CiA 402 drives' heartbeat consumer that
mowerd configured over SDO, 0x1016) brings the tracks to rest.  The rig is
test_vcan_sil.py's (``Sil.device_stop_s``: each device's timeout).  A restart after the
kill is left out here: a mowerd start-up takes about a minute in a loaded TCG VM, and three more
would not fit the tier in CI's limit; test_vcan_sil.py restarts the native one, and the
in-process tier brings rebooted CiA 402 drives up again (tests/test_cia402_adapter.py).
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator

import pytest
from test_vcan_sil import AT_REST_MPS, DRIVE, SPEED, STOP_DECEL_MPS2, Sil, _speed, running_sil

pytestmark = pytest.mark.vcan


@pytest.fixture(scope="module", params=["odrive", "vesc", "cia402"])
def adapter_sil(request: pytest.FixtureRequest, slowdown: float,
                tmp_path_factory: pytest.TempPathFactory) -> Iterator[Sil]:
    yield from running_sil(slowdown, tmp_path_factory.mktemp(f"sil-logs-{request.param}"),
                           request.param)


def test_kill_9_the_device_stops_the_tracks(adapter_sil: Sil) -> None:
    sil = adapter_sil
    sil.drive(10.0, f"kill-9-{sil.tracks}")
    time.sleep(2.0)
    assert sil.status()["counters"]["tracks"]["adapter"] == sil.tracks
    before = sil.truth.last
    assert before is not None
    assert sil.mowerd is not None
    sil.mowerd.send_signal(signal.SIGKILL)
    sil.mowerd.wait()
    sil.wait_rest()
    time.sleep(0.5)
    rows = [r for r in sil.truth.update() if r["t"] >= before["t"]]
    # the device left DRIVE on its own timeout (ODrive: watchdog -> IDLE; VESC: app timeout;
    # CiA 402: heartbeat consumer -> FAULT), and the tracks were braked to rest right after
    flip = next((i for i in range(1, len(rows)) if rows[i]["mode"] != DRIVE
                 and rows[i - 1]["mode"] == DRIVE), None)
    modes = sorted({r["mode"] for r in rows})
    assert flip is not None, (f"the {sil.tracks} device never went from DRIVE to another mode "
                              f"after the kill (modes from the last row before it on: {modes})")
    rest = next((r for r in rows[flip:] if _speed(r) < AT_REST_MPS), None)
    assert rest is not None, f"the tracks were not at rest after the {sil.tracks} device's stop"
    assert rest["t"] - rows[flip]["t"] <= SPEED / STOP_DECEL_MPS2 + 0.3  # + track lag
    assert rows[flip]["t"] - before["t"] <= sil.scaled(2.0) + sil.device_stop_s

