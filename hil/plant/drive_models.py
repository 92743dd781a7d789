"""What the adapter device models share: their parameters and the plant's view of them.

A device model is the motor-controller front end of the same plant (``hil/plant/plant.py``):
the native one (``motor_controller.MotorController``, dbc/mowerd.dbc) or one that obeys
another protocol (``odrive_model``, ``vesc_model``), including its own command timeout
and fault behaviour.  A model receives the frames addressed to it, gives the drives'
targets each physics step and emits its status frames at its own rates.

Frame ids of extended (29-bit) frames carry ``CAN_EFF_FLAG`` (bit 31, as a SocketCAN
``can_id``): the plant's frames are ``(t, id, data)`` tuples.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from daemon.config import Config
from daemon.core.tracks import side_scales
from dbc import CIA402_EDS_PATH
from drivers.values import DriveMode, MotorFaults

CAN_EFF_FLAG = 0x80000000
CAN_EFF_MASK = 0x1FFFFFFF


def plant_id(arbitration_id: int, extended: bool) -> int:
    """A bus frame's id as the plant's frame tuples carry it."""
    return arbitration_id | CAN_EFF_FLAG if extended else arbitration_id


def bus_id(frame_id: int) -> tuple[int, bool]:
    """(arbitration id, extended) of a plant frame id."""
    return frame_id & CAN_EFF_MASK, bool(frame_id & CAN_EFF_FLAG)


@dataclass(frozen=True)
class ODriveModelParams:
    left_node: int = 0
    right_node: int = 1
    left_sign: int = 1
    right_sign: int = -1
    turns_per_m: float = 39.79  # motor rev/s per m/s of track (gear ratio / 2 pi r)
    watchdog_timeout_s: float = 0.2  # axis.config.watchdog_timeout (enable_watchdog = True)
    heartbeat_rate_hz: float = 10.0  # axis.config.can.heartbeat_rate_ms = 100
    encoder_rate_hz: float = 50.0  # axis.config.can.encoder_rate_ms = 20


@dataclass(frozen=True)
class VescModelParams:
    left_id: int = 1
    right_id: int = 2
    left_sign: int = 1
    right_sign: int = -1
    erpm_per_mps: float = 16711.0  # 60 x pole pairs x gear ratio / (2 pi r)
    app_timeout_s: float = 0.2  # App Settings timeout_msec
    status_rate_hz: float = 50.0  # send_can_status_rate_hz, STATUS
    status4_rate_hz: float = 10.0  # STATUS_4 and STATUS_5
    current_per_mps2_a: float = 8.0  # total current per m/s^2 of track acceleration (model)
    rolling_current_a: float = 4.0  # ... and while rolling
    fault_current_a: float = 90.0  # what an injected overcurrent / stall shows
    fet_temp_c: float = 45.0
    motor_temp_c: float = 55.0
    overtemp_c: float = 110.0  # both temperatures while an over-temperature is injected
    v_in: float = 48.0


@dataclass(frozen=True)
class Cia402DriveParams:
    """The two CiA 402 drives (``cia402_drive``): node ids, motor rpm per track m/s, signs."""

    left_node_id: int = 2
    right_node_id: int = 3
    left_sign: int = 1
    right_sign: int = -1
    rpm_per_mps: float = 1909.86  # 60 x gear ratio / (2 pi r): gear 20, r 0.1 m
    eds_path: Path = CIA402_EDS_PATH
    speed_noise_mps: float = 0.005  # 1-sigma noise of the velocity actual value


DriveModelParams = ODriveModelParams | VescModelParams | Cia402DriveParams


class DriveModel(Protocol):
    """An adapter's device model, as the plant drives it."""

    cmd_left: float  # the track speeds the device is commanded to (truth)
    cmd_right: float
    injected: MotorFaults  # plant fault injection (motor-overcurrent, -stall, -overtemp)

    @property
    def mode(self) -> DriveMode: ...  # the device's state as the truth log shows it

    def accepts(self, frame_id: int) -> bool: ...

    def receive(self, frame_id: int, data: bytes, t: float) -> None: ...

    def targets(self, t: float) -> tuple[float, float, float, float]: ...

    def emit(self, k: int, v_left: float, v_right: float) -> list[tuple[int, bytes]]: ...


def drive_model_for(cfg: Config) -> DriveModelParams | None:
    """The SIL device model of ``tracks.adapter``, configured as the daemon expects it (its
    ids, scale, signs and device-side timeout); None: the native controller."""
    tr = cfg.tracks
    if tr.adapter == "mowerd":
        return None
    left, right = side_scales(cfg)
    if tr.adapter == "odrive":
        od = tr.odrive
        return ODriveModelParams(od.left_node_id, od.right_node_id, left.sign, right.sign,
                                 left.units_per_mps, od.watchdog_timeout_s)
    if tr.adapter == "vesc":
        vc = tr.vesc
        return VescModelParams(vc.left_id, vc.right_id, left.sign, right.sign,
                               left.units_per_mps, vc.app_timeout_s)
    c = tr.cia402
    return Cia402DriveParams(c.left_node_id, c.right_node_id, left.sign, right.sign,
                             left.units_per_mps, c.eds_path)
