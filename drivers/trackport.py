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

import copy
import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import can

from dbc import load_database
from drivers.freshness import FrameMonitor, LinkStatus, worst
from drivers.tracks import TrackShaper
from drivers.values import DriveMode, FaultCode, TrackCommand, TrackFeedback

Problem = tuple[FaultCode, str]  # a named fault and what to check
NATIVE_TRACK_FB_ID = load_database().get_message_by_name("TRACK_FB").frame_id  # standard id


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
        """Clear the latched feedback faults and problem (an accepted reset)."""
        ...

    def problem(self) -> Problem | None:
        """A latched protocol problem (TRACK_PROTOCOL, TRACK_UNKNOWN_NODE) and what to check;
        None: none (the native adapter has none: its CRC and counter cover it)."""
        ...

    def reset(self) -> None:
        """Forget the slew state (the tracks are known to be at rest)."""
        ...

    def counters(self) -> dict[str, Any]:
        """The adapter's counters for the status reply (JSON-ready)."""
        ...


@dataclass(frozen=True, slots=True)
class SideScale:
    """One track's motor: device units (motor rev/s, ERPM, ...) per m/s of track speed, and
    the direction sign (-1: the motor turns backwards when the track goes forward)."""

    units_per_mps: float
    sign: int

    def to_device(self, mps: float) -> float:
        return mps * self.units_per_mps * self.sign

    def to_track(self, units: float) -> float:
        return units / self.units_per_mps * self.sign


def units_per_mps(gear_ratio: float, sprocket_radius_m: float, per_turn: float = 1.0) -> float:
    """Motor units per m/s of track: ``per_turn`` units per motor turn per second (1 for rev/s,
    60 x pole pairs for ERPM), ``gear_ratio`` motor turns per sprocket turn."""
    return per_turn * gear_ratio / (2.0 * math.pi * sprocket_radius_m)


class ProblemLatch:
    """The first protocol problem since the last :meth:`acknowledge` (counted by code)."""

    def __init__(self) -> None:
        self.latched: Problem | None = None
        self.seen: dict[str, int] = {}

    def raise_(self, code: FaultCode, why: str) -> None:
        self.seen[code.name] = self.seen.get(code.name, 0) + 1
        if self.latched is None:
            self.latched = (code, why)

    def acknowledge(self) -> None:
        self.latched = None



class LinkedDrive(ABC):
    """What the adapters without E2E share: the shaper, the feedback monitors, the problem
    latch, the named faults of a foreign device (a native track controller on the bus, an
    unknown node), and the port's ``feed`` and ``command`` around the protocol.  A subclass
    passes its feedback frames' FrameMonitors and implements :meth:`receive` (one standard
    or extended data frame), :meth:`frames` (one shaped command) and ``feedback``; it lists
    the exceptions its encoder raises for a value that does not fit in ``ENCODE_ERRORS``."""

    ENCODE_ERRORS: tuple[type[Exception], ...] = (ValueError, OverflowError)

    def __init__(self, shaper: TrackShaper, monitors: list[FrameMonitor]) -> None:
        self.shaper = shaper
        self.monitors = monitors
        self.problems = ProblemLatch()
        self.encode_errors = 0
        self.unknown_ids: set[int] = set()

    def feed(self, msg: can.Message, now: float) -> bool:
        if msg.is_error_frame or msg.is_remote_frame:
            return False
        if msg.arbitration_id == NATIVE_TRACK_FB_ID and not msg.is_extended_id:
            self.problems.raise_(FaultCode.TRACK_PROTOCOL, (
                "a native TRACK_FB (dbc/mowerd.dbc) is on the bus: the track controller "
                "speaks mowerd's protocol, set tracks.adapter = \"mowerd\""))
            return False
        return self.receive(msg, now)

    @abstractmethod
    def receive(self, msg: can.Message, now: float) -> bool:
        """One data frame that is no native TRACK_FB; True if it belongs to this drive."""

    def unknown_node(self, node: int, why: str) -> None:
        """TRACK_UNKNOWN_NODE: a device of this protocol with an id that is not configured."""
        self.unknown_ids.add(node)
        self.problems.raise_(FaultCode.TRACK_UNKNOWN_NODE, why)

    def command(self, left_mps: float, right_mps: float, mode: DriveMode,
                dt: float) -> list[can.Message] | None:
        cmd = self.shaper.shape(left_mps, right_mps, mode, dt)
        try:
            frames = self.frames(cmd, dt)
        except self.ENCODE_ERRORS:
            self.encode_errors += 1
            return None
        self.shaper.commit(cmd)
        return frames

    @abstractmethod
    def frames(self, cmd: TrackCommand, dt: float) -> list[can.Message]:
        """The frames that carry one shaped command (``dt``: the period it is for)."""

    @property
    def last(self) -> TrackCommand:
        return self.shaper.last

    @property
    def at_rest(self) -> bool:
        return self.shaper.at_rest

    def status(self, now: float) -> LinkStatus:
        return worst(*(m.status(now) for m in self.monitors))

    def status_if_acknowledged(self, now: float) -> LinkStatus:
        copies = [copy.deepcopy(m) for m in self.monitors]
        for m in copies:
            m.acknowledge()
        return worst(*(m.status(now) for m in copies))

    def acknowledge(self) -> None:
        for m in self.monitors:
            m.acknowledge()
        self.problems.acknowledge()

    def problem(self) -> Problem | None:
        return self.problems.latched

    def reset(self) -> None:
        self.shaper.reset()

    def base_counters(self) -> dict[str, Any]:
        sh = self.shaper
        return {"encode_errors": self.encode_errors, "guard_trips": sh.guard_trips,
                "clamps": sh.clamps, "problems": dict(self.problems.seen),
                "unknown_ids": sorted(self.unknown_ids),
                "links": {m.name: asdict(m.counters) for m in self.monitors}}
