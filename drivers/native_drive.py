"""The native track drive: TRACK_CMD out, TRACK_FB in (dbc/mowerd.dbc, AUTOSAR E2E).

The reference adapter of the track-drive port (:mod:`drivers.trackport`).  TRACK_FB is
one of the DBC frames :class:`~drivers.can_inputs.CanInputs` routes and monitors (CRC,
counter, age), so this adapter reads its feedback and freshness from there and claims
no frame itself; its command side is :class:`~drivers.tracks.TrackCommander`.
"""

from __future__ import annotations

from typing import Any

import can

from drivers.can_inputs import CanInputs
from drivers.freshness import LinkStatus
from drivers.trackport import Problem
from drivers.tracks import TrackCommander, TrackLimits
from drivers.values import DriveMode, TrackCommand, TrackFeedback


class NativeDrive:
    name = "mowerd"

    def __init__(self, limits: TrackLimits, inputs: CanInputs) -> None:
        self.commander = TrackCommander(limits)
        self._inputs = inputs

    @property
    def last(self) -> TrackCommand:
        return self.commander.last

    @property
    def at_rest(self) -> bool:
        return self.commander.at_rest

    @property
    def feedback(self) -> TrackFeedback | None:
        return self._inputs.feedback

    def feed(self, msg: can.Message, now: float) -> bool:
        return False  # TRACK_FB is a CanInputs frame

    def command(self, left_mps: float, right_mps: float, mode: DriveMode,
                dt: float) -> list[can.Message] | None:
        msg = self.commander.command(left_mps, right_mps, mode, dt)
        return None if msg is None else [msg]

    def status(self, now: float) -> LinkStatus:
        return self._inputs.track_fb_status(now)

    def status_if_acknowledged(self, now: float) -> LinkStatus:
        return self._inputs.statuses_if_acknowledged(now)[1]

    def acknowledge(self) -> None:
        self._inputs.acknowledge("TRACK_FB")

    def problem(self) -> Problem | None:
        return None  # TRACK_FB's CRC, counter and range checks report through status()

    def reset(self) -> None:
        self.commander.reset()

    def counters(self) -> dict[str, Any]:
        c = self.commander
        return {"encode_errors": c.encode_errors, "guard_trips": c.guard_trips,
                "clamps": c.clamps}
