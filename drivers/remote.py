"""REMOTE_CMD (operator remote / supervising ECU) -> RemoteCommand."""

from __future__ import annotations

from drivers.e2e import DecodedFrame
from drivers.values import RemoteCommand


def remote_command(frame: DecodedFrame, t_rx: float) -> RemoteCommand:
    s = frame.signals
    return RemoteCommand(t_rx=t_rx, estop=bool(s["EStop"]), pause=bool(s["Pause"]),
                         resume=bool(s["Resume"]))
