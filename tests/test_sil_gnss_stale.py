"""In-process SIL: a receiver whose content freezes (issue 10, case 1) ends in GNSS_STALE.

The observed receiver repeated one cached quality-4 GGA line, the same bytes every
epoch: the machine drove past the end of its path with no fault.  Here the plant's
real NMEA stream goes through the daemon's real reader; from ``T_FAULT`` on every read
that holds a GGA is replaced by the last GGA line read before (and reads without one
by nothing), until the receiver recovers at ``T_FAULT + 3``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import pytest
from sil_rig import (
    PERIOD,
    T_FAULT,
    Operator,
    assert_latched_stop,
    configured,
    reset_and_start,
    run,
)

from daemon.core.loop import GuidanceCore
from drivers.values import FaultCode
from hil.plant.plant import Plant

GGA_LINE = re.compile(rb"\$G[A-Z]GGA,[^\r\n]*\r\n")
EPOCH_S = 0.1  # the plant's receiver rate (SilOptions.gnss_rate_hz)


@dataclass
class FrozenReceiver(Operator):
    """The Operator that also freezes the receiver's bytes in [t_freeze, t_thaw)."""

    t_freeze: float = T_FAULT
    t_thaw: float = T_FAULT + 3.0
    now: float = 0.0
    cached: bytes | None = None
    installed: bool = False
    repeats: int = 0

    def __call__(self, core: GuidanceCore, plant: Plant, now: float) -> None:
        self.now = now
        if not self.installed and core.gnss._serial is not None:
            self._install(core.gnss._serial)
        super().__call__(core, plant, now)

    def _install(self, port: Any) -> None:
        self.installed = True
        read = port.read

        def frozen_read(n: int) -> bytes:
            data = read(n)
            if not self.t_freeze <= self.now < self.t_thaw:
                lines = GGA_LINE.findall(data)
                if lines:
                    self.cached = lines[-1]
                return data
            if b"GGA," not in data:
                return b""
            self.repeats += 1
            assert self.cached is not None
            return self.cached
        port.read = frozen_read


@pytest.mark.parametrize("limit", [0.25, 0.5])
def test_receiver_repeating_one_cached_gga_faults_gnss_stale(limit: float) -> None:
    op = FrozenReceiver([])
    op.actions = [(10.0, reset_and_start(op))]
    cfg = configured(timeouts={"gnss_stale_s": limit})
    r = run(cfg, op=op, duration=14.0)
    assert op.repeats >= 25  # ~10 identical GGA per second for 3 s
    det = assert_latched_stop(r, FaultCode.GNSS_STALE, restart_at=10.0)
    # detected within the limit of the last fresh epoch (the first repeat comes within an
    # epoch of the freeze; the read wrapper sees the freeze one period late)
    assert r.t[det] - T_FAULT <= limit + EPOCH_S + 2 * PERIOD + 1e-9
    assert r.t[det] - T_FAULT > limit - EPOCH_S
    # GNSS_TIMEOUT did not fire: the receiver kept talking, position epochs kept coming
    assert r.t[det] - r.op.ticks[det].position_fix_t <= EPOCH_S + PERIOD + 1e-9
    assert r.result.final_status["counters"]["gnss_time"]["repeated"] >= 25
