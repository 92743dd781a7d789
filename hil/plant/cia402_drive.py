"""The track drives as CANopen CiA 402 devices: the plant's motor-controller front end for
``[tracks] adapter = "cia402"``.

Each track is one node built on canopen's :class:`~canopen.LocalNode` with the shipped
EDS (``dbc/cia402_drive.eds``): its SDO server, NMT slave (boot-up, heartbeat producer
0x1017), PDO maps and EMCY producer are canopen's.  This module adds what the library
leaves to the device, as CiA 402-2 and CiA 301 say:

- the **state machine** on the controlword (transitions 2-12, 15, 16; a fault reset is a
  rising edge of bit 7 and works only once the cause is gone), the statusword it shows;
- **profile velocity** (0x6060 = 3): in OPERATION ENABLED the track follows target velocity
  0x60FF at profile acceleration / deceleration 0x6083 / 0x6084; a quick stop or a fault
  reaction brakes at 0x6085, then QUICK STOP ACTIVE ends in SWITCH ON DISABLED (quick stop
  option code 2) and FAULT REACTION ACTIVE in FAULT, once the drive's own ramp output is
  at zero; any other state brakes at 0x6084.
  A drive in another mode, or with its STO input open (:attr:`Cia402Node.sto_open`),
  refuses OPERATION ENABLED and stays SWITCHED ON;
- the **heartbeat consumer** 0x1016: once the first heartbeat of the consumed node came,
  a gap longer than its time is a heartbeat event: EMCY 0x8130 and the abort connection
  option 0x6007 (1 fault, 2 disable voltage, 3 quick stop);
- PDOs only in NMT OPERATIONAL, mapped as the master wrote them over SDO (read at the NMT
  start); TPDO1 on its event timer (0x1800:5);
- injected motor faults as EMCY (0x2310 over-current, 0x7121 motor blocked, 0x4310 drive
  over-temperature) and FAULT.

Velocities are motor rpm: track m/s x ``rpm_per_mps`` x the side's sign.  Time is the
plant's: :class:`Cia402Drives` is the plant's ``DriveModel`` (``hil/plant/drive_models.py``).
"""

from __future__ import annotations

from typing import Any

import canopen

from drivers.canopen_net import PortNetwork
from drivers.cia402 import (
    CW_FAULT_RESET,
    PROFILE_VELOCITY_MODE,
    STATUSWORD_CODING,
    SW_REMOTE,
    SW_TARGET_REACHED,
    DriveState,
)
from drivers.values import DriveMode, MotorFaults
from hil.plant.drive_models import Cia402DriveParams
from hil.plant.noise import NormalStream

D = DriveState
HEARTBEAT_EVENT = 0x8130
FAULT_EMCY = {MotorFaults.OVERCURRENT: 0x2310, MotorFaults.STALL: 0x7121,
              MotorFaults.OVERTEMP: 0x4310}
SW_VOLTAGE_ENABLED = 1 << 4
_POWERED = (D.READY_TO_SWITCH_ON, D.SWITCHED_ON, D.OPERATION_ENABLED, D.QUICK_STOP_ACTIVE,
            D.FAULT_REACTION_ACTIVE)


class Cia402Node:
    """One CiA 402 drive: a canopen LocalNode plus the device behaviour above."""

    def __init__(self, network: PortNetwork, node_id: int, sign: int,
                 params: Cia402DriveParams, normal: NormalStream):
        self.p, self.sign, self._normal = params, sign, normal
        self.k = params.rpm_per_mps
        self.local = canopen.LocalNode(node_id, canopen.import_od(str(params.eds_path), node_id))
        network.add_node(self.local)
        self.local.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        self.local.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self.state = D.SWITCH_ON_DISABLED  # NOT READY TO SWITCH ON ends at power-up
        self._cw = 0
        self._cache: dict[tuple[int, int], Any] = {}
        self.target_rpm = 0
        self.velocity_rpm = 0  # the last velocity actual value measured
        self.injected = MotorFaults.NONE
        self.sto_open = False  # the safe torque off input: no OPERATION ENABLED
        self._consumed: tuple[int, float] | None = None  # (node id, timeout s) of 0x1016:1
        self._last_hb: float | None = None
        self._next_tpdo: float | None = None
        self._ramp = (0.0, 0.0)  # (time, track m/s) of the drive's own ramp output
        self.heartbeat_events = 0
        self.local.nmt.send_command(0)  # boot-up message, PRE-OPERATIONAL, heartbeat 0x1017

    # ------------------------------------------------------------------ objects

    def _raw(self, index: int, subindex: int = 0) -> Any:
        """An object's value (cached: the parameters are read every physics step)."""
        key = (index, subindex)
        if key not in self._cache:
            obj: Any = self.local.sdo[index]
            self._cache[key] = (obj[subindex] if subindex else obj).raw
        return self._cache[key]

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        """The live objects an SDO read gets: statusword, velocity actual, the mode shown."""
        if index == 0x6041:
            return self.statusword()
        if index == 0x606C:
            return self.velocity_rpm
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        self._cache.clear()
        if index == 0x1016 and subindex == 1:
            value = int.from_bytes(data, "little")
            node, ms = (value >> 16) & 0x7F, value & 0xFFFF
            self._consumed = (node, ms / 1000.0) if node and ms else None
            self._last_hb = None
            if self._consumed is not None:
                self.local.network.subscribe(0x700 + node, self._on_heartbeat)
        elif index == 0x6060:
            self.local.data_store.setdefault(0x6061, {})[0] = bytes(data)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._consumed is not None and can_id == 0x700 + self._consumed[0]:
            self._last_hb = timestamp

    def _on_nmt_start(self) -> None:
        """PDOs as the master mapped them, from this node's own object dictionary."""
        self.local.rpdo.read()  # type: ignore[no-untyped-call]
        self.local.tpdo.read()  # type: ignore[no-untyped-call]
        self.local.rpdo[1].add_callback(self._on_rpdo)
        self._next_tpdo = None

    def _on_rpdo(self, pdo: Any) -> None:
        if self.local.nmt.state != "OPERATIONAL":
            return
        self.target_rpm = int(pdo["Target velocity"].raw)
        self.controlword(int(pdo["Controlword"].raw))

    # ------------------------------------------------------------------ CiA 402

    def controlword(self, cw: int) -> None:
        """The state machine's reaction to a controlword (CiA 402-2, transitions)."""
        edge = cw & CW_FAULT_RESET and not self._cw & CW_FAULT_RESET
        self._cw = cw
        s = self.state
        if s is D.FAULT:
            if edge and not self.injected:
                self.state = D.SWITCH_ON_DISABLED
                self.local.emcy.reset()
            return
        if s in (D.FAULT_REACTION_ACTIVE, D.NOT_READY_TO_SWITCH_ON):
            return
        if not cw & 0x02:  # disable voltage: 7, 9, 10, 12
            self.state = D.SWITCH_ON_DISABLED
        elif not cw & 0x04:  # quick stop: 11 from OE, else 7 / 10 to SOD
            self.state = D.QUICK_STOP_ACTIVE if s is D.OPERATION_ENABLED else (
                s if s is D.QUICK_STOP_ACTIVE else D.SWITCH_ON_DISABLED)
        elif not cw & 0x01:  # shutdown: 2, 6, 8
            if s in (D.SWITCH_ON_DISABLED, D.SWITCHED_ON, D.OPERATION_ENABLED):
                self.state = D.READY_TO_SWITCH_ON
        elif not cw & 0x08:  # switch on (3) / disable operation (5)
            if s in (D.READY_TO_SWITCH_ON, D.OPERATION_ENABLED):
                self.state = D.SWITCHED_ON
        elif ((s is D.SWITCHED_ON and self._may_enable())  # 4
              or (s is D.QUICK_STOP_ACTIVE and int(self._raw(0x605A)) in (5, 6, 7, 8))):  # 16
            self.state = D.OPERATION_ENABLED
        elif s is D.READY_TO_SWITCH_ON:  # enable without switch on: 3 first
            self.state = D.SWITCHED_ON

    def _may_enable(self) -> bool:
        return not self.sto_open and int(self._raw(0x6060)) == PROFILE_VELOCITY_MODE

    def fault(self, code: int) -> None:
        """A device fault: EMCY ``code``, FAULT REACTION ACTIVE (brakes, then FAULT)."""
        if self.state not in (D.FAULT, D.FAULT_REACTION_ACTIVE):
            self.state = D.FAULT_REACTION_ACTIVE
        self.local.emcy.send(code, 0x01)

    def statusword(self) -> int:
        word = STATUSWORD_CODING[self.state][1] | SW_REMOTE
        if self.state in _POWERED:
            word |= SW_VOLTAGE_ENABLED
        if self.state is D.OPERATION_ENABLED and self.target_rpm == 0:
            word |= SW_TARGET_REACHED
        return word

    # ------------------------------------------------------------------ each physics step

    def step(self, t: float) -> tuple[float, float, float]:
        """(target track m/s, speed-up slew, slow-down slew) at ``t``; runs the heartbeat
        consumer and the automatic transitions (at rest: the drive's ramp output is 0)."""
        self._consumer(t)
        for flag, code in FAULT_EMCY.items():
            if self.injected & flag and self.state not in (D.FAULT, D.FAULT_REACTION_ACTIVE):
                self.fault(code)
        at_rest = abs(self._ramp[1]) < 1e-6
        if self.state is D.FAULT_REACTION_ACTIVE and at_rest:
            self.state = D.FAULT
        elif self.state is D.QUICK_STOP_ACTIVE and at_rest \
                and int(self._raw(0x605A)) in (1, 2):
            self.state = D.SWITCH_ON_DISABLED
        up, down = self._raw(0x6083) / self.k, self._raw(0x6084) / self.k
        target = 0.0
        if self.state is D.OPERATION_ENABLED:
            target = self.target_rpm * self.sign / self.k
        elif self.state in (D.QUICK_STOP_ACTIVE, D.FAULT_REACTION_ACTIVE):
            up = down = self._raw(0x6085) / self.k
        self._ramp = (t, _slew(self._ramp[1], target, up, down, t - self._ramp[0]))
        return target, up, down

    def _consumer(self, t: float) -> None:
        if self._consumed is None or self._last_hb is None:
            return  # monitoring starts with the first heartbeat
        if t - self._last_hb <= self._consumed[1]:
            return
        self._last_hb = None  # one event per loss; the next heartbeat re-arms it
        self.heartbeat_events += 1
        option = int(self._raw(0x6007))
        self.local.emcy.send(HEARTBEAT_EVENT, 0x11)
        if option == 1:
            self.fault(HEARTBEAT_EVENT)
        elif option == 2:
            self.state = D.SWITCH_ON_DISABLED
        elif option == 3 and self.state is D.OPERATION_ENABLED:
            self.state = D.QUICK_STOP_ACTIVE

    def tpdo(self, t: float, belt_mps: float) -> None:
        """TPDO1 when its event timer is due (NMT OPERATIONAL only)."""
        if self.local.nmt.state != "OPERATIONAL":
            return
        period = self._raw(0x1800, 5) / 1000.0
        if self._next_tpdo is not None and t < self._next_tpdo - 1e-9:
            return
        self._next_tpdo = t + period
        noisy = belt_mps + self.p.speed_noise_mps * self._normal()
        pdo = self.local.tpdo[1]
        pdo["Statusword"].raw = self.statusword()
        self.velocity_rpm = round(noisy * self.k * self.sign)
        pdo["Velocity actual value"].raw = self.velocity_rpm
        pdo.transmit()


def _slew(v: float, target: float, up: float, down: float, dt: float) -> float:
    """``v`` one step of ``dt`` towards ``target`` (``up`` while its size grows)."""
    rate = up if abs(target) > abs(v) and target * v >= 0.0 else down
    step = rate * max(dt, 0.0)
    return min(v + step, target) if target > v else max(v - step, target)


class Cia402Drives:
    """Both tracks' drives on one canopen network: the plant's ``DriveModel``."""

    def __init__(self, params: Cia402DriveParams, normal: NormalStream, physics_hz: float):
        self.p = params
        self.dt = 1.0 / physics_hz
        self.cmd_left = self.cmd_right = 0.0
        self.network = PortNetwork()
        self.left = Cia402Node(self.network, params.left_node_id, params.left_sign, params,
                               normal)
        self.right = Cia402Node(self.network, params.right_node_id, params.right_sign, params,
                                normal)
        self.nodes = (self.left, self.right)
        self._operational = [False, False]

    def accepts(self, frame_id: int) -> bool:
        return frame_id in self.network.subscribers

    def receive(self, can_id: int, data: bytes, t: float) -> None:
        self.network.notify(can_id, bytearray(data), t)
        for i, node in enumerate(self.nodes):
            now_op = node.local.nmt.state == "OPERATIONAL"
            if now_op and not self._operational[i]:
                node._on_nmt_start()
            self._operational[i] = now_op

    def targets(self, t: float) -> tuple[float, float, float, float]:
        """(left, right, speed-up slew, slow-down slew): one slew pair for both tracks, the
        gentler speed-up and the harder braking of the two drives."""
        (tl, ul, dl), (tr, ur, dr) = (n.step(t) for n in self.nodes)
        self.cmd_left, self.cmd_right = tl, tr
        return tl, tr, min(ul, ur), max(dl, dr)

    def emit(self, k: int, v_left: float, v_right: float) -> list[tuple[int, bytes]]:
        """Every frame the drives send at physics step ``k`` (TPDOs, heartbeats, SDO
        answers, EMCY), measured at the belt speeds."""
        t = k * self.dt
        for node, belt in zip(self.nodes, (v_left, v_right), strict=True):
            node.tpdo(t, belt)
        self.network.tick(t)
        return [(m.arbitration_id, bytes(m.data)) for m in self.network.take()]

    @property
    def injected(self) -> MotorFaults:
        return self.left.injected | self.right.injected

    @injected.setter
    def injected(self, flags: MotorFaults) -> None:
        for node in self.nodes:
            node.injected = flags

    @property
    def mode(self) -> DriveMode:
        """The drives' state as the native drive mode (truth: DRIVE when both are enabled)."""
        if all(s is D.OPERATION_ENABLED for s in self.states):
            return DriveMode.DRIVE
        return DriveMode.ESTOP if D.QUICK_STOP_ACTIVE in self.states else DriveMode.STOP

    @property
    def states(self) -> tuple[DriveState, DriveState]:
        return self.left.state, self.right.state
