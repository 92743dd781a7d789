"""The track-drive port: what every motor-controller adapter gives the guidance core.

Out: left/right track speed commands (m/s, positive forward) with a drive mode; the
adapter turns them into its protocol's frames.  In: the measured track speeds, the fault
flags and the drive mode as one :class:`~drivers.values.TrackFeedback`, and the
freshness of that feedback as a :class:`~drivers.freshness.LinkStatus` (``STALE`` /
``NEVER`` -> TRACK_FB_TIMEOUT, ``CRC`` -> TRACK_FB_CRC, ``COUNTER`` -> TRACK_FB_COUNTER
in the safety table).  The core never sees a protocol: it calls :meth:`TrackDrive.feed`
with every received frame, :meth:`TrackDrive.command` once a period and sends what it
returns.

Every adapter shapes its command with :class:`drivers.tracks.TrackShaper` (NaN guard,
clamp, ramp, STOP cap), so what the tracks are asked for does not depend on the protocol.
The native adapter (``drivers.tracks.NativeDrive``, dbc/mowerd.dbc) is the reference.
"""

from __future__ import annotations

from typing import Any, Protocol

import can

from drivers.freshness import LinkStatus
from drivers.values import DriveMode, TrackCommand, TrackFeedback


class TrackDrive(Protocol):
    """One track-drive adapter (mypy checks each implementation against this)."""

    name: str  # the ``tracks.adapter`` value

    @property
    def last(self) -> TrackCommand:
        """The last command sent (after clamp and ramp)."""
        ...

    @property
    def at_rest(self) -> bool:
        """The last command sent is zero with mode STOP or ESTOP."""
        ...

    @property
    def problem(self) -> str | None:
        """Why the adapter cannot drive its device (unknown node, wrong protocol, ...), with
        what to check: the TRACK_DRIVE fault; None: nothing.  An accepted reset
        (:meth:`acknowledge`) lets the adapter try again."""
        ...

    @property
    def feedback(self) -> TrackFeedback | None:
        """The latest measured track speeds, faults and mode (None: none yet)."""
        ...

    def feed(self, msg: can.Message, now: float) -> bool:
        """One received frame; True if it belonged to this drive (never raises)."""
        ...

    def command(self, left_mps: float, right_mps: float, mode: DriveMode,
                dt: float) -> list[can.Message] | None:
        """The frames that carry this period's command; None on an encode error (counted;
        the device's own command timeout then stops the tracks)."""
        ...

    def status(self, now: float) -> LinkStatus:
        """Freshness and integrity of the feedback (latched faults until acknowledged)."""
        ...

    def status_if_acknowledged(self, now: float) -> LinkStatus:
        """:meth:`status` as :meth:`acknowledge` would leave it (nothing is acknowledged)."""
        ...

    def acknowledge(self) -> None:
        """Clear the latched feedback faults (an accepted reset)."""
        ...

    def reset(self) -> None:
        """Forget the slew state (the tracks are known to be at rest)."""
        ...

    def counters(self) -> dict[str, Any]:
        """The adapter's counters for the status reply (JSON-ready)."""
        ...
