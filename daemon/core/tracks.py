"""The track drive the configuration names (``[tracks] adapter``), behind the port
:class:`drivers.trackport.TrackDrive`.  One builder per adapter in :data:`ADAPTERS`;
``daemon.config`` lists the same names as the allowed values of ``tracks.adapter``."""

from __future__ import annotations

from collections.abc import Callable

from daemon.config import Config
from drivers.can_inputs import CanInputs
from drivers.native_drive import NativeDrive
from drivers.trackport import TrackDrive
from drivers.tracks import TrackLimits


def _native(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    return NativeDrive(limits, inputs)


ADAPTERS: dict[str, Callable[[Config, TrackLimits, CanInputs], TrackDrive]] = {
    "mowerd": _native,
}


def make_track_drive(cfg: Config, inputs: CanInputs) -> TrackDrive:
    v = cfg.vehicle
    limits = TrackLimits(v.max_track_speed_mps, v.max_accel_mps2, v.max_decel_mps2)
    return ADAPTERS[cfg.tracks.adapter](cfg, limits, inputs)
