"""The ODrive CANSimple track drive: one ODrive axis per track.

Every frame is encoded and decoded by cantools from the published CANSimple DBC,
``dbc/odrive-cansimple.dbc`` (ODrive firmware v0.5.6, MIT licence, shipped unchanged
with its notice in ``dbc/odrive-cansimple.LICENSE``): 11-bit ids ``node_id << 5 | cmd``,
axes 0..7.

Out, every period and for each axis: ``Set_Input_Vel`` (motor rev/s, the axis in velocity
control); ``Set_Axis_State`` CLOSED_LOOP_CONTROL while the axis reports another state and
no error (the drive arms and holds zero); ``Clear_Errors`` while the axis reports an error
and mowerd commands STOP (the re-arm after a reset, as the native controller's latch
clears on STOP).  An ESTOP is a zero velocity at once.

In: ``Heartbeat`` (axis error, axis state, the motor / encoder / controller error flags;
``axis.config.can.heartbeat_rate_ms``, 100 ms by default) and ``Get_Encoder_Estimates``
(``Vel_Estimate``; ``encoder_rate_ms``, 10 ms by default).  Freshness: each of the four
(two axes x heartbeat, encoder estimates) has its own age limit; the feedback is STALE
when any of them is.

The device-side stop is the ODrive's watchdog (``axis.config.enable_watchdog = True``,
``axis.config.watchdog_timeout``): every frame addressed to the axis feeds it; when it
expires the axis sets ``WATCHDOG_TIMER_EXPIRED`` and goes IDLE.  mowerd does not write the
ODrive's configuration: docs/bench.md says how to set it and how to test it.

Axis errors map to the ``MotorFaults`` bits: WATCHDOG_TIMER_EXPIRED -> CMD_TIMEOUT,
OVER_TEMP -> OVERTEMP, MOTOR_FAILED -> OVERCURRENT (a motor error: read
``Get_Motor_Error``), any other error -> STALL (the drive stopped itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

from drivers.freshness import FrameMonitor
from drivers.trackport import LinkedDrive, SideScale
from drivers.tracks import TrackLimits, TrackShaper
from drivers.values import DriveMode, FaultCode, MotorFaults, TrackCommand, TrackFeedback

ODRIVE_DBC_PATH = Path(str(resources.files("dbc").joinpath("odrive-cansimple.dbc")))
NODE_IDS = range(8)  # the DBC describes axes 0..7
CMD_BITS = 5
HEARTBEAT, SET_AXIS_STATE, ENCODER_ESTIMATES, SET_INPUT_VEL, CLEAR_ERRORS = 0x01, 0x07, 0x09, \
    0x0D, 0x18
IDLE, CLOSED_LOOP_CONTROL = 1, 8
# Axis_Error bits (the DBC's value table) -> MotorFaults; other bits -> STALL
WATCHDOG_TIMER_EXPIRED, MOTOR_FAILED, OVER_TEMP = 0x800, 0x40, 0x40000


@cache
def load_odrive_database(path: str = "") -> Database:
    """The CANSimple DBC at ``path`` (empty: the shipped one), strictly loaded."""
    db = cantools.database.load_file(path or str(ODRIVE_DBC_PATH), strict=True)
    assert isinstance(db, Database)
    return db


def frame_id(node: int, cmd: int) -> int:
    return node << CMD_BITS | cmd


def axis_message(db: Database, node: int, cmd: int) -> Message:
    """The DBC message of ``cmd`` for axis ``node``."""
    return db.get_message_by_frame_id(frame_id(node, cmd))


def axis_faults(axis_error: int) -> MotorFaults:
    faults = MotorFaults.NONE
    if axis_error & WATCHDOG_TIMER_EXPIRED:
        faults |= MotorFaults.CMD_TIMEOUT
    if axis_error & OVER_TEMP:
        faults |= MotorFaults.OVERTEMP
    if axis_error & MOTOR_FAILED:
        faults |= MotorFaults.OVERCURRENT
    if axis_error & ~(WATCHDOG_TIMER_EXPIRED | OVER_TEMP | MOTOR_FAILED):
        faults |= MotorFaults.STALL
    return faults


@dataclass(frozen=True, slots=True)
class ODriveParams:
    left_node: int
    right_node: int
    left: SideScale  # motor rev/s per m/s of track
    right: SideScale
    heartbeat_timeout_s: float
    encoder_timeout_s: float


class _Axis:
    def __init__(self, db: Database, node: int, scale: SideScale, p: ODriveParams) -> None:
        self.node, self.scale = node, scale
        self.heartbeat = FrameMonitor(f"odrive{node}_heartbeat", p.heartbeat_timeout_s)
        self.encoder = FrameMonitor(f"odrive{node}_encoder", p.encoder_timeout_s)
        self.msg_heartbeat = axis_message(db, node, HEARTBEAT)
        self.msg_encoder = axis_message(db, node, ENCODER_ESTIMATES)
        self.msg_vel = axis_message(db, node, SET_INPUT_VEL)
        self.msg_state = axis_message(db, node, SET_AXIS_STATE)
        self.msg_clear = axis_message(db, node, CLEAR_ERRORS)
        self.states = frozenset(int(v) for v in self.msg_heartbeat.get_signal_by_name(
            "Axis_State").choices or {})
        self.state = 0  # UNDEFINED until the first heartbeat
        self.error = 0
        self.speed_mps = 0.0

    def frame(self, msg: Message, signals: dict[str, float]) -> can.Message:
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False,
                           data=msg.encode(signals, strict=True))


class ODriveDrive(LinkedDrive):
    """Two ODrive axes behind the track-drive port (:class:`drivers.trackport.TrackDrive`)."""

    name = "odrive"

    def __init__(self, limits: TrackLimits, params: ODriveParams,
                 db: Database | None = None) -> None:
        db = db or load_odrive_database()
        self.left = _Axis(db, params.left_node, params.left, params)
        self.right = _Axis(db, params.right_node, params.right, params)
        super().__init__(TrackShaper(limits), [self.left.heartbeat, self.left.encoder,
                                               self.right.heartbeat, self.right.encoder])
        self._axes = {params.left_node: self.left, params.right_node: self.right}
        self._t_rx: float | None = None

    # ------------------------------------------------------------------ port: in

    def receive(self, msg: can.Message, now: float) -> bool:
        if msg.is_extended_id:
            return False
        node, cmd = msg.arbitration_id >> CMD_BITS, msg.arbitration_id & ((1 << CMD_BITS) - 1)
        axis = self._axes.get(node)
        if axis is None:
            if cmd == HEARTBEAT:  # node 8's heartbeat id is the native TRACK_FB's: not here
                self.unknown_node(node, (
                    f"ODrive node {node} sends heartbeats, configured are "
                    f"tracks.odrive.left_node_id = {self.left.node} and right_node_id = "
                    f"{self.right.node}: check axis.config.can.node_id"))
                return True
            return False
        if cmd == HEARTBEAT:
            self._heartbeat(axis, bytes(msg.data), now)
        elif cmd == ENCODER_ESTIMATES:
            self._encoder(axis, bytes(msg.data), now)
        else:
            return False  # a command to the axis (another master) or a native frame
        return True

    def _decode(self, axis: _Axis, message: Message, data: bytes) -> dict[str, Any] | None:
        """The frame's signals, or None (TRACK_PROTOCOL raised: the named fault, not a CRC
        fault, since CANSimple has no CRC)."""
        try:
            signals = message.decode_simple(data, decode_choices=False, scaling=True)
        except Exception:  # cantools raises several types for a bad frame
            signals = None
        if signals is None or len(data) != message.length:
            self.problems.raise_(FaultCode.TRACK_PROTOCOL, (
                f"ODrive node {axis.node}: {message.name} of {len(data)} bytes does not decode "
                "as CANSimple v0.5.6: check the firmware version and that nothing else uses "
                "this node id"))
            return None
        return dict(signals)

    def _heartbeat(self, axis: _Axis, data: bytes, now: float) -> None:
        s = self._decode(axis, axis.msg_heartbeat, data)
        if s is None:
            return
        state = int(s["Axis_State"])
        if state not in axis.states:
            self.problems.raise_(FaultCode.TRACK_PROTOCOL, (
                f"ODrive node {axis.node}: heartbeat with axis state {state}, not a CANSimple "
                "state: is this node an ODrive (v0.5.x)?"))
            return
        axis.state, axis.error = state, int(s["Axis_Error"])
        axis.heartbeat.frame_ok(now)
        self._t_rx = now

    def _encoder(self, axis: _Axis, data: bytes, now: float) -> None:
        s = self._decode(axis, axis.msg_encoder, data)
        if s is None:
            return
        vel = float(s["Vel_Estimate"])
        if not math.isfinite(vel):
            self.problems.raise_(FaultCode.TRACK_PROTOCOL, (
                f"ODrive node {axis.node}: Vel_Estimate {vel}: check the encoder"))
            return
        axis.speed_mps = axis.scale.to_track(vel)
        axis.encoder.frame_ok(now)
        self._t_rx = now

    @property
    def feedback(self) -> TrackFeedback | None:
        if self._t_rx is None:
            return None
        faults = axis_faults(self.left.error) | axis_faults(self.right.error)
        armed = self.left.state == CLOSED_LOOP_CONTROL and self.right.state == CLOSED_LOOP_CONTROL
        mode = DriveMode.DRIVE if armed and not faults else DriveMode.STOP
        return TrackFeedback(self._t_rx, self.left.speed_mps, self.right.speed_mps, faults, mode)

    # ------------------------------------------------------------------ port: out

    ENCODE_ERRORS = (cantools.database.EncodeError, ValueError, OverflowError)

    def frames(self, cmd: TrackCommand, dt: float) -> list[can.Message]:
        frames: list[can.Message] = []
        for axis, speed in ((self.left, cmd.left_mps), (self.right, cmd.right_mps)):
            if axis.error and cmd.mode is DriveMode.STOP:
                frames.append(axis.frame(axis.msg_clear, {}))
            elif not axis.error and axis.state not in (0, CLOSED_LOOP_CONTROL) and (
                    cmd.mode is DriveMode.DRIVE or (cmd.mode is DriveMode.STOP and speed == 0.0)):
                # a STOP arms an idle axis only to hold it at rest, never onto a ramp's speed
                frames.append(axis.frame(axis.msg_state,
                                         {"Axis_Requested_State": CLOSED_LOOP_CONTROL}))
            frames.append(axis.frame(axis.msg_vel, {"Input_Vel": axis.scale.to_device(speed),
                                                    "Input_Torque_FF": 0.0}))
        return frames

    def counters(self) -> dict[str, Any]:
        return {**self.base_counters(),
                "axes": {str(a.node): {"state": a.state, "error": a.error}
                         for a in (self.left, self.right)}}



