"""The track drive the configuration names (``[tracks] adapter``), behind the port
:class:`drivers.trackport.TrackDrive`.  One builder per adapter in :data:`ADAPTERS`;
``daemon.config`` lists the same names as the allowed values of ``tracks.adapter``."""

from __future__ import annotations

from collections.abc import Callable

from daemon.config import Config
from drivers.can_inputs import CanInputs
from drivers.cia402_tracks import Cia402Drive, Cia402Settings
from drivers.native_drive import NativeDrive
from drivers.odrive import ODriveDrive, ODriveParams, load_odrive_database
from drivers.trackport import SideScale, TrackDrive, units_per_mps
from drivers.tracks import TrackLimits
from drivers.vesc import VescDrive, VescParams


def _native(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    return NativeDrive(limits, inputs)


def side_scales(cfg: Config) -> tuple[SideScale, SideScale]:
    """Left and right motor units per m/s of track, from ``[tracks.drivetrain]``, in the
    units of ``tracks.adapter``: motor rev/s (odrive), ERPM (vesc: x 60 x pole pairs), rpm
    (cia402)."""
    tr = cfg.tracks
    per_turn = {"odrive": 1.0, "vesc": 60.0 * tr.vesc.pole_pairs, "cia402": 60.0}[tr.adapter]
    k = units_per_mps(tr.drivetrain.gear_ratio, tr.drivetrain.sprocket_radius_m, per_turn)
    return SideScale(k, tr.drivetrain.left_sign), SideScale(k, tr.drivetrain.right_sign)


def _odrive(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    od = cfg.tracks.odrive
    db = load_odrive_database("" if od.dbc == "shipped" else od.dbc)
    return ODriveDrive(limits, ODriveParams(
        od.left_node_id, od.right_node_id, *side_scales(cfg),
        od.heartbeat_timeout_s, od.encoder_timeout_s), db)


def _vesc(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    vc = cfg.tracks.vesc
    return VescDrive(limits, VescParams(
        vc.left_id, vc.right_id, *side_scales(cfg),
        vc.status_timeout_s, vc.brake_current_a, vc.current_limit_a, vc.fet_temp_limit_c,
        vc.motor_temp_limit_c))


def cia402_settings(cfg: Config) -> Cia402Settings:
    """``[tracks.cia402]`` and the drivetrain as the adapter's plain values."""
    c = cfg.tracks.cia402
    left, right = side_scales(cfg)
    return Cia402Settings(
        eds_path=c.eds_path, left=left, right=right, left_node_id=c.left_node_id,
        right_node_id=c.right_node_id, master_node_id=c.master_node_id,
        heartbeat_ms=c.heartbeat_ms, consumer_ms=c.consumer_ms,
        drive_heartbeat_ms=c.drive_heartbeat_ms,
        drive_heartbeat_timeout_s=c.drive_heartbeat_timeout_s, tpdo_timeout_s=c.tpdo_timeout_s,
        sdo_timeout_s=c.sdo_timeout_s, sdo_retries=c.sdo_retries,
        enable_timeout_s=c.enable_timeout_s)


def _cia402(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    return Cia402Drive(limits, cia402_settings(cfg))


ADAPTERS: dict[str, Callable[[Config, TrackLimits, CanInputs], TrackDrive]] = {
    "mowerd": _native,
    "odrive": _odrive,
    "vesc": _vesc,
    "cia402": _cia402,
}


def make_track_drive(cfg: Config, inputs: CanInputs) -> TrackDrive:
    v = cfg.vehicle
    limits = TrackLimits(v.max_track_speed_mps, v.max_accel_mps2, v.max_decel_mps2)
    return ADAPTERS[cfg.tracks.adapter](cfg, limits, inputs)
