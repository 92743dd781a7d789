"""The VESC track drive: one VESC motor controller per track, on its CAN protocol.

The packet layout is taken from the VESC firmware's published source (vedderb/bldc,
``datatypes.h``: ``CAN_PACKET_ID``; ``comm/comm_can.c``: ``comm_can_send_status1/4/5``
and the ``CAN_PACKET_SET_*`` handlers; ``buffer.c``: big-endian integers, a float sent
as an integer times a scale).  That source is GPL-3.0: only the layout is used here, no
code; docs/can.md says so.  No published DBC or well-kept Python stack for VESC CAN
exists, so the three packets below are packed with :mod:`struct` from the table
:data:`PACKETS` (the one copy of the layout; tests check it against the source's
byte order and scales).

Extended 29-bit ids: ``packet id << 8 | controller id``.

Out, every period: ``SET_RPM`` (electrical RPM: motor RPM x pole pairs) to each
controller; an ESTOP is ``SET_CURRENT_BRAKE`` with ``tracks.vesc.brake_current_a``.

In: ``STATUS`` (ERPM, total current, duty; ``send_can_status`` with STATUS_1 at the
configured rate) is the feedback and its freshness; ``STATUS_4`` (FET and motor
temperature, input current) when the VESC sends it: temperatures above the configured
limits report OVERTEMP; a total current above ``tracks.vesc.current_limit_a`` OVERCURRENT.
``STATUS_5`` (tachometer, input voltage) is kept for the status reply.

The device-side stop is the VESC's app timeout (App Settings > General >
``timeout_msec``, ``timeout_brake_current``): every ``SET_*`` packet resets it; when it
expires the VESC brakes with the timeout brake current.  The VESC reports neither a
fault code nor a mode in its status packets: the feedback's mode is the mode commanded,
and a VESC that stopped on its own shows as speed without progress (NO_PROGRESS) and as
measured speed against GNSS ground speed (TRACK_SCALE).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import can

from drivers.freshness import FrameMonitor
from drivers.trackport import LinkedDrive, SideScale
from drivers.tracks import TrackLimits, TrackShaper
from drivers.values import DriveMode, FaultCode, MotorFaults, TrackCommand, TrackFeedback

# CAN_PACKET_ID (datatypes.h)
SET_CURRENT_BRAKE, SET_RPM, STATUS, STATUS_4, STATUS_5 = 2, 3, 9, 16, 27


@dataclass(frozen=True, slots=True)
class Packet:
    """One packet's payload: struct format (big-endian) and the scale of each field
    (value on the wire = quantity x scale, as ``buffer_append_*`` / ``buffer_get_float*``)."""

    fields: tuple[str, ...]
    fmt: str
    scales: tuple[float, ...]

    def pack(self, **values: float) -> bytes:
        return struct.pack(self.fmt, *(round(values[f] * k)
                                       for f, k in zip(self.fields, self.scales, strict=True)))

    def unpack(self, data: bytes) -> dict[str, float]:
        raw = struct.unpack(self.fmt, data)
        return {f: v / k for f, v, k in zip(self.fields, raw, self.scales, strict=True)}


PACKETS: dict[int, Packet] = {
    SET_RPM: Packet(("erpm",), ">i", (1.0,)),
    SET_CURRENT_BRAKE: Packet(("current_a",), ">i", (1e3,)),
    STATUS: Packet(("erpm", "current_a", "duty"), ">ihh", (1.0, 1e1, 1e3)),
    STATUS_4: Packet(("temp_fet_c", "temp_motor_c", "current_in_a", "pid_pos_deg"), ">hhhh",
                     (1e1, 1e1, 1e1, 50.0)),
    STATUS_5: Packet(("tacho", "v_in", "reserved"), ">ihh", (1.0, 1e1, 1.0)),
}


def vesc_id(packet: int, controller: int) -> int:
    return packet << 8 | controller


def vesc_frame(packet: int, controller: int, **values: float) -> can.Message:
    return can.Message(arbitration_id=vesc_id(packet, controller), is_extended_id=True,
                       data=PACKETS[packet].pack(**values))


@dataclass(frozen=True, slots=True)
class VescParams:
    left_id: int
    right_id: int
    left: SideScale  # ERPM per m/s of track
    right: SideScale
    status_timeout_s: float
    brake_current_a: float
    current_limit_a: float
    fet_temp_limit_c: float
    motor_temp_limit_c: float


class _Controller:
    def __init__(self, cid: int, scale: SideScale, timeout_s: float) -> None:
        self.cid, self.scale = cid, scale
        self.status = FrameMonitor(f"vesc{cid}_status", timeout_s)
        self.speed_mps = 0.0
        self.current_a = 0.0
        self.duty = 0.0
        self.temps: tuple[float, float] | None = None  # FET, motor (STATUS_4)
        self.v_in: float | None = None  # STATUS_5


class VescDrive(LinkedDrive):
    """Two VESCs behind the track-drive port (:class:`drivers.trackport.TrackDrive`)."""

    name = "vesc"

    def __init__(self, limits: TrackLimits, params: VescParams) -> None:
        self.p = params
        max_erpm = 2**31 - 1
        self.left = _Controller(params.left_id, params.left, params.status_timeout_s)
        self.right = _Controller(params.right_id, params.right, params.status_timeout_s)
        super().__init__(TrackShaper(limits, max_erpm / max(params.left.units_per_mps,
                                                            params.right.units_per_mps)),
                         [self.left.status, self.right.status])
        self._by_id = {params.left_id: self.left, params.right_id: self.right}
        self._t_rx: float | None = None

    # ------------------------------------------------------------------ port: in

    def receive(self, msg: can.Message, now: float) -> bool:
        if not msg.is_extended_id:
            return False
        packet, cid = msg.arbitration_id >> 8, msg.arbitration_id & 0xFF
        if packet not in (STATUS, STATUS_4, STATUS_5):
            return False
        ctrl = self._by_id.get(cid)
        if ctrl is None:
            if packet == STATUS:
                self.unknown_node(cid, (
                    f"VESC controller id {cid} sends STATUS, configured are "
                    f"tracks.vesc.left_id = {self.left.cid} and right_id = {self.right.cid}: "
                    "check App Settings > General > Controller ID"))
            return True
        data = bytes(msg.data)
        layout = PACKETS[packet]
        if len(data) != struct.calcsize(layout.fmt):
            self.problems.raise_(FaultCode.TRACK_PROTOCOL, (
                f"VESC {cid}: packet {packet} of {len(data)} bytes, the VESC firmware sends "
                f"{struct.calcsize(layout.fmt)}: check the firmware and that nothing else "
                "uses this controller id"))
            return True
        values = layout.unpack(data)
        if packet == STATUS:
            ctrl.speed_mps = ctrl.scale.to_track(values["erpm"])
            ctrl.current_a, ctrl.duty = values["current_a"], values["duty"]
            ctrl.status.frame_ok(now)
            self._t_rx = now
        elif packet == STATUS_4:
            ctrl.temps = (values["temp_fet_c"], values["temp_motor_c"])
        else:
            ctrl.v_in = values["v_in"]
        return True

    def _faults(self, ctrl: _Controller) -> MotorFaults:
        p, faults = self.p, MotorFaults.NONE
        if abs(ctrl.current_a) > p.current_limit_a:
            faults |= MotorFaults.OVERCURRENT
        if ctrl.temps is not None and (ctrl.temps[0] > p.fet_temp_limit_c
                                       or ctrl.temps[1] > p.motor_temp_limit_c):
            faults |= MotorFaults.OVERTEMP
        return faults

    @property
    def feedback(self) -> TrackFeedback | None:
        if self._t_rx is None:
            return None
        return TrackFeedback(self._t_rx, self.left.speed_mps, self.right.speed_mps,
                             self._faults(self.left) | self._faults(self.right),
                             self.shaper.last.mode)

    # ------------------------------------------------------------------ port: out

    ENCODE_ERRORS = (struct.error, ValueError, OverflowError)

    def frames(self, cmd: TrackCommand, dt: float) -> list[can.Message]:
        if cmd.mode is DriveMode.ESTOP:
            return [vesc_frame(SET_CURRENT_BRAKE, c.cid, current_a=self.p.brake_current_a)
                    for c in (self.left, self.right)]
        return [vesc_frame(SET_RPM, c.cid, erpm=c.scale.to_device(v))
                for c, v in ((self.left, cmd.left_mps), (self.right, cmd.right_mps))]

    def counters(self) -> dict[str, Any]:
        return {**self.base_counters(),
                "controllers": {str(c.cid): {"current_a": c.current_a, "duty": c.duty,
                                             "temps_c": c.temps, "v_in": c.v_in}
                                for c in (self.left, self.right)}}

