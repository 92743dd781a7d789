"""MOWERD_STATUS: the daemon's 10 Hz status broadcast with a 4-bit heartbeat."""

from __future__ import annotations

import math

import can
from cantools.database.can import Database

from dbc import load_database
from drivers.canbus import Frame
from drivers.e2e import E2ECodec, FrameError, signal_range
from drivers.values import FaultCode, MachineState


def _fit(value: float, lo: float, hi: float) -> float:
    """Clamp into the signal range; a non-finite value is reported as 0."""
    return min(max(value, lo), hi) if math.isfinite(value) else 0.0


class StatusBroadcaster:
    """Encodes MOWERD_STATUS.  Cross-track error and progress are saturated to the signal
    range (a status frame must go out even when the machine is far off the path)."""

    def __init__(self, db: Database | None = None):
        self._codec = E2ECodec(db or load_database())
        msg = self._codec.message("MOWERD_STATUS")
        self._frame_id = msg.frame_id
        self._xte_range = signal_range(msg, "CrossTrackError")
        self._heartbeat = 0
        self.encode_errors = 0

    def encode(self, state: MachineState, fault: FaultCode, xte_m: float, progress_pct: float,
               fix_quality: int, telemetry_degraded: bool = False) -> can.Message | None:
        """``telemetry_degraded``: the telemetry store loses records (a state, not a fault)."""
        signals = {
            "State": int(state),
            "Heartbeat": self._heartbeat,
            "FaultCode": int(fault),
            "CrossTrackError": _fit(xte_m, *self._xte_range),
            "Progress": _fit(progress_pct, 0.0, 100.0),
            "FixQuality": min(max(int(fix_quality), 0), 9),
            "TelemetryDegraded": int(bool(telemetry_degraded)),
        }
        try:
            data = self._codec.encode("MOWERD_STATUS", signals)
        except FrameError:
            self.encode_errors += 1
            return None
        self._heartbeat = (self._heartbeat + 1) & 0xF
        return Frame(arbitration_id=self._frame_id, data=data, is_extended_id=False)
