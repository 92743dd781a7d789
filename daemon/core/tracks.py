"""The track drive the configuration names (``[tracks] adapter``), behind the port
:class:`drivers.trackport.TrackDrive`.  One builder per adapter in :data:`ADAPTERS`;
``daemon.config`` lists the same names as the allowed values of ``tracks.adapter``."""

from __future__ import annotations

from collections.abc import Callable

from daemon.config import Config
from drivers.can_inputs import CanInputs
from drivers.cia402_tracks import Cia402Drive, Cia402Settings
from drivers.native_drive import NativeDrive
from drivers.trackport import TrackDrive
from drivers.tracks import TrackLimits


def _native(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    return NativeDrive(limits, inputs)


def cia402_settings(cfg: Config) -> Cia402Settings:
    """``[cia402]`` as the adapter's plain values."""
    c = cfg.cia402
    return Cia402Settings(
        eds_path=c.eds_path, left_node_id=c.left_node_id,
        right_node_id=c.right_node_id, master_node_id=c.master_node_id,
        gear_ratio=c.gear_ratio, sprocket_radius_m=c.sprocket_radius_m, left_sign=c.left_sign,
        right_sign=c.right_sign, heartbeat_ms=c.heartbeat_ms, consumer_ms=c.consumer_ms,
        drive_heartbeat_ms=c.drive_heartbeat_ms,
        drive_heartbeat_timeout_s=c.drive_heartbeat_timeout_s,
        feedback_timeout_s=cfg.timeouts.track_fb_s, sdo_timeout_s=c.sdo_timeout_s,
        sdo_retries=c.sdo_retries, enable_timeout_s=c.enable_timeout_s)


def _cia402(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    return Cia402Drive(limits, cia402_settings(cfg))


ADAPTERS: dict[str, Callable[[Config, TrackLimits, CanInputs], TrackDrive]] = {
    "mowerd": _native,
    "cia402": _cia402,
}


def make_track_drive(cfg: Config, inputs: CanInputs) -> TrackDrive:
    v = cfg.vehicle
    limits = TrackLimits(v.max_track_speed_mps, v.max_accel_mps2, v.max_decel_mps2)
    return ADAPTERS[cfg.tracks.adapter](cfg, limits, inputs)
