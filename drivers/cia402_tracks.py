"""The CANopen CiA 402 track-drive adapter: one drive (node) per track, profile velocity mode.

Behind the port :class:`drivers.trackport.TrackDrive`.  Per node, from the first period on:

1. **bring-up** over SDO, one expedited transfer at a time: NMT to PRE-OPERATIONAL; read
   0x1000 and check the device profile is 402 (else ``WRONG_PROTOCOL``); write the abort
   connection option 0x6007 = 1 (fault), the heartbeat consumer 0x1016 (mowerd's node id and
   ``consumer_ms``), the producer heartbeat 0x1017, the mode 0x6060 = 3 (profile
   velocity), and RPDO1 / TPDO1 as the EDS/DCF declares them (disabled, mapping, enabled);
   then NMT start.  No answer within ``sdo_timeout_s`` (after ``sdo_retries``):
   TRACK_UNKNOWN_NODE; an answer that is not an SDO response to the request, an abort, a
   device of another profile: TRACK_PROTOCOL.  A drive slower than the timeout answers a
   retried request twice: the second answer, arriving during the next step, is counted
   (``late_sdo``) and dropped.  Each names the node and what to check.
2. **running**: every period RPDO1 (controlword 0x6040, target velocity 0x60FF) and, every
   ``heartbeat_ms``, mowerd's heartbeat (0x700 + ``master_node_id``, OPERATIONAL); the drive's
   TPDO1 (statusword 0x6041, velocity actual 0x606C) is the feedback and its time the
   freshness (``tpdo_timeout_s``); the drive's heartbeat must keep coming too
   (``drive_heartbeat_timeout_s``).  DRIVE walks the CiA 402 state machine to OPERATION
   ENABLED (TRACK_ENABLE_REFUSED when it is not there within ``enable_timeout_s``); EMCY
   codes are the fault flags (``drivers.cia402``; a FAULT no flag explains is STALL, as
   ODrive's other axis errors).  STOP follows the stop ramp in OPERATION ENABLED and, at rest,
   disables the drive (SWITCH ON DISABLED); ESTOP sends a quick stop (QUICK STOP ACTIVE,
   then SWITCH ON DISABLED: option code 2).  A FAULT is reset (bit 7 edge) only while
   mowerd asks for STOP; if its cause persists the drive stays in FAULT.
3. **device-side stop**: the drive's heartbeat consumer sees mowerd's heartbeat stop and
   goes to FAULT (0x6007 = 1), EMCY 0x8130: a dead mowerd stops the tracks.

A drive that restarts (its boot-up message) is brought up again: a power cycle loses what
mowerd wrote over SDO.

SDO is written here over canopen's constants and the object dictionary's codecs, not with
canopen's ``SdoClient``: that client blocks its caller until the answer comes, and the loop
may not block (in SIL the answer only comes after the period).  The PDOs' bytes are packed
with a struct compiled from canopen's PDO map (:class:`PdoCodec`): canopen's per-object
access costs more than the period's budget.  Everything else is canopen: the EDS import,
NMT commands, the PDO maps (layout, COB-IDs, receive), EMCY's layout.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import can
import canopen
from canopen import SdoAbortedError
from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_DOWNLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)

from drivers.canopen_net import PortNetwork
from drivers.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    DEVICE_PROFILE,
    PROFILE_VELOCITY_MODE,
    DriveState,
    controlword_towards,
    decode_emcy,
    decode_statusword,
)
from drivers.freshness import FrameMonitor
from drivers.trackport import LinkedDrive, ProblemLatch, SideScale
from drivers.tracks import TrackLimits, TrackShaper
from drivers.values import DriveMode, FaultCode, MotorFaults, TrackCommand, TrackFeedback

NMT_OPERATIONAL = 0x05  # CiA 301 heartbeat state byte
NMT_START, NMT_PRE_OPERATIONAL = 0x01, 0x80  # NMT command specifiers
PDO_DISABLED = 0x8000_0000  # COB-ID bit 31: PDO not valid
AT_REST_RPM = 1.0
MAX_TRACK_MPS = 3.0  # what the port carries at most (the native DBC's range)


class Problem(Enum):
    """Why a CiA 402 node cannot be driven: the words of the message, and its fault."""

    UNKNOWN_NODE = ("unknown node", FaultCode.TRACK_UNKNOWN_NODE)
    WRONG_PROTOCOL = ("wrong protocol", FaultCode.TRACK_PROTOCOL)
    SDO_ABORT = ("configuration refused", FaultCode.TRACK_PROTOCOL)
    ENABLE_REFUSED = ("refuses OPERATION ENABLED", FaultCode.TRACK_ENABLE_REFUSED)


@dataclass(frozen=True)
class Cia402Settings:
    """``[tracks.cia402]`` as plain values (drivers never see the daemon's config)."""

    eds_path: Path
    left: SideScale  # motor rpm per m/s of track (``[tracks.drivetrain]``), and the sign
    right: SideScale
    left_node_id: int = 2
    right_node_id: int = 3
    master_node_id: int = 1  # mowerd's own id: its heartbeat is 0x700 + this
    heartbeat_ms: int = 50  # mowerd's heartbeat period
    consumer_ms: int = 200  # the drive stops when mowerd's heartbeat is older than this
    drive_heartbeat_ms: int = 100  # the drive's heartbeat period (0x1017)
    drive_heartbeat_timeout_s: float = 0.3  # mowerd stops when the drive's is older
    tpdo_timeout_s: float = 0.1  # ... or its TPDO1
    sdo_timeout_s: float = 0.2
    sdo_retries: int = 2
    enable_timeout_s: float = 0.25


@dataclass(frozen=True, slots=True)
class _Sdo:
    """One expedited transfer: upload when ``value`` is None (then ``check`` the answer)."""

    index: int
    subindex: int
    value: int | None = None
    check: Callable[[int], str | None] | None = None


def _device_type_check(value: int) -> str | None:
    if value & 0xFFFF == DEVICE_PROFILE:
        return None
    return (f"device type 0x{value:08X} is profile {value & 0xFFFF}, not CiA 402: check that "
            "this node id is the track drive and that the drive runs its CiA 402 firmware")


def _pdo_writes(od: ObjectDictionary, comm: int, mapping: int) -> list[_Sdo]:
    """The SDO writes that make one PDO what the object dictionary (EDS/DCF) declares:
    disable, clear the mapping, map, count, transmission parameters, enable."""
    def val(var: ODVariable) -> int:
        return int(var.value if var.value is not None else var.default)  # type: ignore[arg-type]

    com_rec: Any = od[comm]
    map_rec: Any = od[mapping]
    cob = val(com_rec[1])
    count = val(map_rec[0])
    steps = [_Sdo(comm, 1, cob | PDO_DISABLED), _Sdo(mapping, 0, 0)]
    steps += [_Sdo(mapping, i, val(map_rec[i])) for i in range(1, count + 1)]
    steps.append(_Sdo(mapping, 0, count))
    steps += [_Sdo(comm, sub, val(com_rec[sub])) for sub in (2, 5)
              if sub in com_rec and com_rec[sub].writable]
    steps.append(_Sdo(comm, 1, cob & ~PDO_DISABLED))
    return steps


class PdoCodec:
    """One PDO's payload as canopen's map lays it out (read from the EDS/DCF), packed and
    unpacked with one struct compiled here.  canopen's per-object access (``pdo[name].raw``:
    a search of the map by name, a debug log line, a slice and a codec per object) cost more
    than the period's budget (docs/can.md, "CiA 402").  Only whole objects of fixed-size
    types are packed; any other mapping is refused when the adapter is built."""

    def __init__(self, pdo: Any, names: tuple[str, str]) -> None:
        fmt, mapped = "<", []
        for var in pdo.map:
            if not var.length:
                continue  # canopen's filler of a fixed-length map
            code = var.od.STRUCT_TYPES.get(var.od.data_type)
            if not isinstance(code, struct.Struct) or var.length != len(var.od):
                raise ValueError(f"{pdo.name} maps {var.name} as {var.length} bits: the adapter "
                                 "packs whole objects of fixed size only (tracks.cia402.eds)")
            fmt += code.format.lstrip("<")
            mapped.append(var)
        missing = [n for n in names if n not in [v.name for v in mapped]]
        if missing:
            raise ValueError(f"{pdo.name} does not map {' and '.join(missing)} "
                             "(tracks.cia402.eds)")
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        slots = [[v.name for v in mapped].index(n) for n in names]
        self.objects = tuple(mapped[s].od for s in slots)
        self._get = operator.itemgetter(*slots)
        self._slots = slots
        self._values = [0] * len(mapped)  # objects mapped beside the two: sent as zero

    def unpack(self, data: bytes | bytearray) -> tuple[Any, Any]:
        """The two named objects' values (``data`` is :attr:`size` bytes long)."""
        return self._get(self.struct.unpack(data))

    def pack(self, first: int, second: int) -> bytes:
        """The payload with the two named objects set (struct.error when one does not fit)."""
        values = self._values
        values[self._slots[0]], values[self._slots[1]] = first, second
        return self.struct.pack(*values)


class DriveNode:
    """One track's drive: bring-up, the CiA 402 state machine, feedback, faults."""

    def __init__(self, network: PortNetwork, node_id: int, scale: SideScale, side: str,
                 settings: Cia402Settings, problems: ProblemLatch):
        self.s = settings
        self.side, self.scale, self.node_id = side, scale, node_id
        self._problems = problems
        self.tpdo_monitor = FrameMonitor(f"cia402_{node_id}_tpdo1", settings.tpdo_timeout_s)
        self.heartbeat = FrameMonitor(f"cia402_{node_id}_heartbeat",
                                      settings.drive_heartbeat_timeout_s)
        od = canopen.import_od(str(settings.eds_path), node_id)
        self.node = canopen.RemoteNode(node_id, od)
        network.add_node(self.node)
        self.network = network
        # canopen's SDO client and EMCY consumer would block / raise on a short frame and
        # keep an unbounded log: this node answers them itself
        network.unsubscribe(0x580 + node_id, self.node.sdo.on_response)
        network.unsubscribe(0x80 + node_id, self.node.emcy.on_emcy)
        network.subscribe(0x580 + node_id, self._on_sdo)
        network.subscribe(0x80 + node_id, self._on_emcy)
        network.subscribe(0x700 + node_id, self._on_heartbeat)
        self.node.tpdo.read(from_od=True)  # type: ignore[no-untyped-call]
        self.node.rpdo.read(from_od=True)  # type: ignore[no-untyped-call]
        self.tpdo, self.rpdo = self.node.tpdo[1], self.node.rpdo[1]
        self.tpdo_codec = PdoCodec(self.tpdo, ("Statusword", "Velocity actual value"))
        self.rpdo_codec = PdoCodec(self.rpdo, ("Controlword", "Target velocity"))
        self._rpdo_id = self.rpdo.cob_id
        velocity = self.rpdo_codec.objects[1]  # 0x60FF, INTEGER32; the EDS may limit it
        self.max_rpm = min(2 ** 31 - 1 if velocity.max is None else velocity.max,
                           2 ** 31 if velocity.min is None else -velocity.min)
        self.tpdo.add_callback(self._on_tpdo)
        self.steps: list[_Sdo] = [
            _Sdo(0x1000, 0, check=_device_type_check),
            _Sdo(0x6007, 0, 1),
            _Sdo(0x1016, 1, (settings.master_node_id << 16) | settings.consumer_ms),
            _Sdo(0x1017, 0, settings.drive_heartbeat_ms),
            _Sdo(0x6060, 0, PROFILE_VELOCITY_MODE),
            *_pdo_writes(od, 0x1400, 0x1600),
            *_pdo_writes(od, 0x1800, 0x1A00),
        ]
        self.step = 0
        self._sent_t: float | None = None
        self._tries = 0
        self._late: tuple[int, int] | None = None  # a retried step's: its late answers
        self.configured = False
        self.problem: Problem | None = None  # this node's, until an accepted reset
        self.statusword: int | None = None
        self.state: DriveState | None = None
        self.velocity_rpm = 0.0
        self.tpdo_t: float | None = None
        self.emcy_faults = MotorFaults.NONE
        self.last_emcy: str | None = None
        self.controlword = CW_DISABLE_VOLTAGE
        self._enable_since: float | None = None
        self.counters = {"tpdo": 0, "bad_tpdo": 0, "emcy": 0, "bad_emcy": 0, "bad_sdo": 0,
                         "sdo_retries": 0, "late_sdo": 0, "heartbeats": 0, "boot_ups": 0}

    # ------------------------------------------------------------------ received

    def _fail(self, problem: Problem, message: str) -> None:
        if self.problem is None:
            self.problem = problem
            words, code = problem.value
            self._problems.raise_(code, f"{self.side} track drive (node {self.node_id}): "
                                        f"{words}: {message}")

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        fields = SDO_STRUCT.unpack_from(bytes(data)) if len(data) == 8 else None
        if fields is not None and fields[1:] == self._late:  # a retried step's late answer
            self.counters["late_sdo"] += 1  # (also between steps and after the last one)
            return
        if self.configured or self.problem is not None or self._sent_t is None:
            self.counters["bad_sdo"] += 1
            return
        req = self.steps[self.step]
        if fields is None:
            self._fail(Problem.WRONG_PROTOCOL, f"a {len(data)}-byte frame on 0x{can_id:03X} "
                       "is no SDO answer: check that no other device uses this node id")
            return
        command, index, subindex = fields
        if (index, subindex) != (req.index, req.subindex):
            self._fail(Problem.WRONG_PROTOCOL, f"SDO answer for 0x{index:04X}:{subindex} to a "
                       f"request for 0x{req.index:04X}:{req.subindex}: check the node id")
            return
        kind = command & 0xE0
        if kind == RESPONSE_ABORTED:
            code, = struct.unpack_from("<L", data, 4)
            self._fail(Problem.SDO_ABORT, f"0x{index:04X}:{subindex} refused: "
                       f"{SdoAbortedError(code)}: check the drive's EDS/DCF (tracks.cia402.eds)")
            return
        expect = RESPONSE_UPLOAD if req.value is None else RESPONSE_DOWNLOAD
        if kind != expect or (expect == RESPONSE_UPLOAD and not command & EXPEDITED):
            self._fail(Problem.WRONG_PROTOCOL, f"SDO command byte 0x{command:02X} is no "
                       f"answer to this request: check the node id")
            return
        if req.check is not None:
            size = 4 - ((command >> 2) & 3) if command & SIZE_SPECIFIED else 4
            value = int.from_bytes(bytes(data[4:4 + size]), "little")
            message = req.check(value)
            if message is not None:
                self._fail(Problem.WRONG_PROTOCOL, message)
                return
        self.step += 1
        self._late = (req.index, req.subindex) if self._tries > 1 else None
        self._sent_t, self._tries = None, 0
        if self.step == len(self.steps):
            self.configured = True
            self.node.nmt.send_command(NMT_START)

    def _on_tpdo(self, pdo: Any) -> None:
        data = pdo.data
        if len(data) != self.tpdo_codec.size:
            self.counters["bad_tpdo"] += 1
            self._fail(Problem.WRONG_PROTOCOL, f"TPDO1 of {len(data)} bytes, the EDS maps "
                       f"{self.tpdo_codec.size}: check tracks.cia402.eds against the drive's "
                       "mapping")
            return
        word, velocity = self.tpdo_codec.unpack(data)
        self.counters["tpdo"] += 1
        self.statusword = word
        self.state = decode_statusword(word)
        self.velocity_rpm = float(velocity)
        self.tpdo_t = pdo.timestamp
        self.tpdo_monitor.frame_ok(pdo.timestamp)

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        emcy = decode_emcy(bytes(data))
        if emcy is None:
            self.counters["bad_emcy"] += 1
            return
        self.counters["emcy"] += 1
        if emcy.is_reset:
            self.emcy_faults = MotorFaults.NONE
            return
        self.emcy_faults |= emcy.fault
        self.last_emcy = emcy.name

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 1:
            return
        self.counters["heartbeats"] += 1
        self.heartbeat.frame_ok(timestamp)
        if data[0] == 0 and self.configured:  # boot-up: the drive restarted with its defaults
            self.counters["boot_ups"] += 1
            self.configured = False
            self.step, self._sent_t, self._tries, self._late = 0, None, 0, None

    # ------------------------------------------------------------------ each period

    def bring_up(self, t: float) -> None:
        """Send the next SDO request when none is outstanding; time out and retry."""
        if self.configured or self.problem is not None:
            return
        if self._sent_t is not None:
            if t - self._sent_t < self.s.sdo_timeout_s:
                return
            if self._tries > self.s.sdo_retries:
                req = self.steps[self.step]
                self._fail(Problem.UNKNOWN_NODE, f"no SDO answer to 0x{req.index:04X}:"
                           f"{req.subindex} in {self._tries} tries: check tracks.cia402."
                           f"{self.side}_node_id, the bitrate, termination and the drive's "
                           "power")
                return
            self.counters["sdo_retries"] += 1
        if self.step == 0 and self._tries == 0:
            self.node.nmt.send_command(NMT_PRE_OPERATIONAL)
        self._tries += 1
        self._sent_t = t
        req = self.steps[self.step]
        if req.value is None:
            data = SDO_STRUCT.pack(REQUEST_UPLOAD, req.index, req.subindex) + bytes(4)
        else:
            var = self.node.object_dictionary[req.index]
            if not isinstance(var, ODVariable):
                var = var[req.subindex]
            raw = var.encode_raw(req.value)
            cmd = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | ((4 - len(raw)) << 2)
            data = SDO_STRUCT.pack(cmd, req.index, req.subindex) + raw.ljust(4, b"\0")
        self.network.send_message(0x600 + self.node_id, data)

    def drive(self, t: float, mps: float, mode: DriveMode) -> None:
        """This period's RPDO: the controlword towards what ``mode`` needs, the velocity."""
        if not self.configured:
            return
        state = self.state or DriveState.SWITCH_ON_DISABLED
        enable = mode is DriveMode.DRIVE or (
            mode is DriveMode.STOP and state is DriveState.OPERATION_ENABLED and mps != 0.0)
        if mode is DriveMode.ESTOP:
            word = CW_QUICK_STOP
        elif state is DriveState.FAULT:
            # a reset needs a rising edge of bit 7; only while mowerd asks for STOP
            word = CW_DISABLE_VOLTAGE if (self.controlword & CW_FAULT_RESET
                                          or mode is not DriveMode.STOP) else CW_FAULT_RESET
        else:
            word = controlword_towards(state, enable)
        if mode is DriveMode.DRIVE and state is not DriveState.OPERATION_ENABLED:
            self._enable_since = t if self._enable_since is None else self._enable_since
            if t - self._enable_since > self.s.enable_timeout_s:
                sw = "none" if self.statusword is None else f"0x{self.statusword:04X}"
                self._fail(Problem.ENABLE_REFUSED, f"still {state.value} (statusword {sw}) "
                           f"{self.s.enable_timeout_s:g} s after the enable: check the drive's "
                           "enable / STO input, its DC link voltage and its own fault log")
        else:
            self._enable_since = None
        self.controlword = word
        rpm = self.scale.to_device(mps) if enable else 0.0
        self.network.send_message(self._rpdo_id, self.rpdo_codec.pack(word, round(rpm)))

    @property
    def mps(self) -> float:
        return self.scale.to_track(self.velocity_rpm)

    @property
    def faults(self) -> MotorFaults:
        """The active EMCY codes' flags; a FAULT none of them explains is STALL."""
        if self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE) \
                and not self.emcy_faults:
            return MotorFaults.STALL
        return self.emcy_faults

    def acknowledge(self) -> None:
        """An accepted reset: forget the problem; a failed bring-up starts again."""
        self.problem = None
        self._enable_since = None
        if not self.configured:
            self.step, self._sent_t, self._tries, self._late = 0, None, 0, None



class Cia402Drive(LinkedDrive):
    """The two track drives behind the port (``[tracks] adapter = "cia402"``)."""

    name = "cia402"

    def __init__(self, limits: TrackLimits, settings: Cia402Settings):
        self.settings = settings
        self.network = PortNetwork()
        problems = ProblemLatch()
        self.left = DriveNode(self.network, settings.left_node_id, settings.left, "left",
                              settings, problems)
        self.right = DriveNode(self.network, settings.right_node_id, settings.right,
                               "right", settings, problems)
        self.nodes = (self.left, self.right)
        top = min(n.max_rpm / n.scale.units_per_mps for n in self.nodes)
        super().__init__(TrackShaper(limits, min(MAX_TRACK_MPS, top)),
                         [m for n in self.nodes for m in (n.tpdo_monitor, n.heartbeat)])
        self.problems = problems
        self._ids = frozenset(base + n.node_id for n in self.nodes
                              for base in (0x80, 0x180, 0x580, 0x700))
        self._t = 0.0  # time of the commands: the sum of their dt
        self._next_heartbeat = 0.0
        self.bad_frames = 0

    @property
    def feedback(self) -> TrackFeedback | None:
        left, right = self.left, self.right
        if left.tpdo_t is None or right.tpdo_t is None:
            return None
        states = (left.state, right.state)
        if all(s is DriveState.OPERATION_ENABLED for s in states):
            mode = DriveMode.DRIVE
        elif DriveState.QUICK_STOP_ACTIVE in states:
            mode = DriveMode.ESTOP
        else:
            mode = DriveMode.STOP
        return TrackFeedback(min(left.tpdo_t, right.tpdo_t), left.mps, right.mps,
                             left.faults | right.faults, mode)

    def receive(self, msg: can.Message, now: float) -> bool:
        if msg.is_extended_id or msg.arbitration_id not in self._ids:
            return False
        try:
            self.network.notify(msg.arbitration_id, bytearray(msg.data), now)
        except Exception:  # a frame canopen cannot take is counted, never raised
            self.bad_frames += 1
        return True

    ENCODE_ERRORS = ()  # 0x60FF fits by the shaper's cap (max_rpm); nothing else varies

    def frames(self, cmd: TrackCommand, dt: float) -> list[can.Message]:
        self._t += dt if math.isfinite(dt) and dt > 0.0 else 0.0
        t = self._t
        for node, mps in zip(self.nodes, (cmd.left_mps, cmd.right_mps), strict=True):
            node.bring_up(t)
            node.drive(t, mps, cmd.mode)
        if t >= self._next_heartbeat:
            self._next_heartbeat = t + self.settings.heartbeat_ms / 1000.0
            self.network.send_message(0x700 + self.settings.master_node_id,
                                      bytes([NMT_OPERATIONAL]))
        return self.network.take()

    def acknowledge(self) -> None:
        """An accepted reset: the latches clear, a node that failed tries again."""
        super().acknowledge()
        for node in self.nodes:
            node.acknowledge()

    def counters(self) -> dict[str, Any]:
        return {**self.base_counters(), "bad_frames": self.bad_frames,
                **{n.side: {**n.counters, "state": n.state.value if n.state else None,
                            "configured": n.configured, "last_emcy": n.last_emcy}
                   for n in self.nodes}}
