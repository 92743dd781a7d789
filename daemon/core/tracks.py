"""The track drive the configuration names (``[tracks] adapter``), behind the port
:class:`drivers.trackport.TrackDrive`.  One builder per adapter in :data:`ADAPTERS`;
``daemon.config`` lists the same names as the allowed values of ``tracks.adapter``."""

from __future__ import annotations

from collections.abc import Callable

from daemon.config import Config
from drivers.can_inputs import CanInputs
from drivers.native_drive import NativeDrive
from drivers.odrive import ODriveDrive, ODriveParams, load_odrive_database
from drivers.trackport import SideScale, TrackDrive, units_per_mps
from drivers.tracks import TrackLimits
from drivers.vesc import VescDrive, VescParams


def _native(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    return NativeDrive(limits, inputs)


def _odrive(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    od = cfg.tracks.odrive
    k = units_per_mps(od.gear_ratio, od.sprocket_radius_m)  # motor rev/s per m/s
    db = load_odrive_database("" if od.dbc == "shipped" else od.dbc)
    return ODriveDrive(limits, ODriveParams(
        od.left_node_id, od.right_node_id, SideScale(k, od.left_sign), SideScale(k, od.right_sign),
        od.heartbeat_timeout_s, od.encoder_timeout_s), db)


def _vesc(cfg: Config, limits: TrackLimits, inputs: CanInputs) -> TrackDrive:
    vc = cfg.tracks.vesc
    k = units_per_mps(vc.gear_ratio, vc.sprocket_radius_m, 60.0 * vc.pole_pairs)  # ERPM per m/s
    return VescDrive(limits, VescParams(
        vc.left_id, vc.right_id, SideScale(k, vc.left_sign), SideScale(k, vc.right_sign),
        vc.status_timeout_s, vc.brake_current_a, vc.current_limit_a, vc.fet_temp_limit_c,
        vc.motor_temp_limit_c))


ADAPTERS: dict[str, Callable[[Config, TrackLimits, CanInputs], TrackDrive]] = {
    "mowerd": _native,
    "odrive": _odrive,
    "vesc": _vesc,
}


def make_track_drive(cfg: Config, inputs: CanInputs) -> TrackDrive:
    v = cfg.vehicle
    limits = TrackLimits(v.max_track_speed_mps, v.max_accel_mps2, v.max_decel_mps2)
    return ADAPTERS[cfg.tracks.adapter](cfg, limits, inputs)
