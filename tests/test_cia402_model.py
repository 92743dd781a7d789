"""The SIL's CiA 402 drive (hil/plant/cia402_drive.py) against canopen's own master side
and its LocalNode with the shipped EDS: SDO reads and writes of every object, the PDO
mapping the EDS declares, the CiA 402 transitions of canopen's State402 table, the
heartbeat consumer.  A profile misread in the model fails here, not only in the SIL."""

from __future__ import annotations

from typing import Any

import canopen
import numpy as np
import pytest
from canopen.objectdictionary import ODVariable
from canopen.profiles.p402 import State402

from dbc import CIA402_EDS_PATH
from drivers.cia402 import decode_statusword
from drivers.values import MotorFaults
from hil.plant.cia402_drive import HEARTBEAT_EVENT, Cia402Drives
from hil.plant.drive_models import Cia402DriveParams
from hil.plant.noise import NormalStream

NODE = 2


class Bridge(canopen.Network):
    """canopen's master network wired straight to a device network: every frame it sends
    reaches the device at once, and what the device answers comes back before canopen's
    blocking SDO client waits (no bus, no thread)."""

    def __init__(self, deliver: Any, take: Any):
        super().__init__(None)
        self._deliver, self._take = deliver, take
        self.t = 0.0
        self.seen: list[tuple[int, bytes]] = []

    def send_message(self, can_id: int, data: Any, remote: bool = False) -> None:
        self._deliver(can_id, bytes(data), self.t)
        self.pump()

    def pump(self) -> None:
        for msg in self._take():
            self.seen.append((msg.arbitration_id, bytes(msg.data)))
            self.notify(msg.arbitration_id, bytearray(msg.data), self.t)


def _model() -> tuple[Cia402Drives, Bridge, canopen.RemoteNode]:
    drives = Cia402Drives(Cia402DriveParams(speed_noise_mps=0.0),
                          NormalStream(np.random.default_rng(0)), 200.0)
    net = Bridge(drives.receive, drives.network.take)
    node = canopen.RemoteNode(NODE, canopen.import_od(str(CIA402_EDS_PATH), NODE))
    net.add_node(node)
    net.pump()
    return drives, net, node


def _reference() -> canopen.RemoteNode:
    """A bare canopen LocalNode with the shipped EDS, behind the same master side."""
    from drivers.canopen_net import PortNetwork
    device = PortNetwork()
    device.add_node(canopen.LocalNode(NODE, canopen.import_od(str(CIA402_EDS_PATH), NODE)))
    net = Bridge(lambda i, d, t: device.notify(i, bytearray(d), t), device.take)
    node = canopen.RemoteNode(NODE, canopen.import_od(str(CIA402_EDS_PATH), NODE))
    net.add_node(node)
    return node


def _entries(od: canopen.ObjectDictionary) -> list[tuple[int, int, ODVariable]]:
    out = []
    for obj in od.values():
        if isinstance(obj, ODVariable):
            out.append((obj.index, 0, obj))
        else:
            out += [(obj.index, sub, var) for sub, var in obj.items()]
    return out


LIVE = {0x6041, 0x606C}  # what the device measures, not what the EDS says


def test_every_object_reads_over_sdo_as_canopens_local_node_with_the_eds() -> None:
    drives, _net, node = _model()
    ref = _reference()
    for index, sub, var in _entries(node.object_dictionary):
        got = node.sdo.upload(index, sub)
        if index in LIVE:
            continue
        assert got == ref.sdo.upload(index, sub), f"0x{index:04X}:{sub} {var.name}"
    assert decode_statusword(node.sdo["Statusword"].raw) is drives.left.state
    assert node.sdo["Device type"].raw & 0xFFFF == 402


def test_sdo_writes_read_back_and_read_only_objects_refuse_as_canopen_does() -> None:
    _drives, _net, node = _model()
    ref = _reference()
    for target in (node, ref):
        target.sdo["Producer heartbeat time"].raw = 100
        target.sdo[0x1016][1].raw = (1 << 16) | 200
        target.sdo["Modes of operation"].raw = 3
    assert node.sdo["Producer heartbeat time"].raw == 100
    assert node.sdo[0x1016][1].raw == (1 << 16) | 200
    assert node.sdo["Modes of operation display"].raw == 3
    aborts = []
    for target in (node, ref):
        with pytest.raises(canopen.SdoAbortedError) as err:
            target.sdo.download(0x1000, 0, b"\x01\x00\x00\x00")
        aborts.append(err.value.code)
        with pytest.raises(canopen.SdoAbortedError) as err:
            target.sdo.upload(0x2000, 0)
        aborts.append(err.value.code)
    assert aborts[:2] == aborts[2:]


def test_the_pdo_mapping_read_over_sdo_is_what_the_eds_declares() -> None:
    _drives, _net, node = _model()
    node.tpdo.read()
    node.rpdo.read()
    over_sdo = [(m.cob_id, [(v.index, v.subindex, v.length) for v in m.map])
                for m in (node.tpdo[1], node.rpdo[1])]
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    declared = [(m.cob_id, [(v.index, v.subindex, v.length) for v in m.map])
                for m in (node.tpdo[1], node.rpdo[1])]
    assert over_sdo == declared == [(0x182, [(0x6041, 0, 16), (0x606C, 0, 32)]),
                                    (0x202, [(0x6040, 0, 16), (0x60FF, 0, 32)])]
    assert node.tpdo[1].event_timer == 20


def _start(drives: Cia402Drives, net: Bridge, node: canopen.RemoteNode) -> None:
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    node.sdo["Modes of operation"].raw = 3
    node.nmt.send_command(0x01)
    assert drives.left.local.nmt.state == "OPERATIONAL"


def _command(net: Bridge, node: canopen.RemoteNode, cw: int, rpm: int = 0) -> None:
    node.rpdo[1]["Controlword"].raw = cw
    node.rpdo[1]["Target velocity"].raw = rpm
    node.rpdo[1].transmit()


def _tpdo_state(drives: Cia402Drives, net: Bridge, node: canopen.RemoteNode) -> str:
    """The state the model's TPDO1 says, decoded with canopen's map and State402 masks."""
    net.t += 0.02
    for can_id, data in drives.emit(round(net.t / drives.dt), 0.0, 0.0):
        net.seen.append((can_id, data))
        net.notify(can_id, bytearray(data), net.t)
    word = node.tpdo[1]["Statusword"].raw
    return next(name for name, (mask, value) in State402.SW_MASK.items()
                if word & mask == value)


def _up(drives: Cia402Drives, net: Bridge, node: canopen.RemoteNode) -> None:
    """canopen BaseNode402's way to OPERATION ENABLED, one transition at a time, each
    checked against the state it should reach."""
    state = _tpdo_state(drives, net, node)
    while state != "OPERATION ENABLED":
        nxt = State402.next_state_indirect(state)
        _command(net, node, State402.TRANSITIONTABLE[(state, nxt)])
        state = _tpdo_state(drives, net, node)
        assert state == nxt


def test_the_state_machine_follows_canopens_transition_table() -> None:
    drives, net, node = _model()
    _start(drives, net, node)
    assert _tpdo_state(drives, net, node) == "SWITCH ON DISABLED"
    for target in ("QUICK STOP ACTIVE", "SWITCHED ON", "READY TO SWITCH ON",
                   "SWITCH ON DISABLED"):
        _up(drives, net, node)
        _command(net, node, State402.TRANSITIONTABLE[("OPERATION ENABLED", target)])
        assert _tpdo_state(drives, net, node) == target


def test_profile_velocity_moves_only_when_enabled_and_a_quick_stop_ends_disabled() -> None:
    drives, net, node = _model()
    _start(drives, net, node)
    _command(net, node, State402.CW_SHUTDOWN, 1000)
    assert drives.left.step(0.0)[0] == 0.0
    for cw in (State402.CW_SWITCH_ON, State402.CW_OPERATION_ENABLED):
        _command(net, node, cw, 1000)
    target, up, down = drives.left.step(0.0)
    k = Cia402DriveParams().rpm_per_mps
    assert target == pytest.approx(1000 / k) and up == pytest.approx(1528 / k)
    assert down == pytest.approx(5730 / k)
    drives.left.step(1.0)  # the drive's ramp output: 0.8 m/s^2 for 1 s, capped at the target
    _command(net, node, State402.CW_QUICK_STOP, 1000)
    assert drives.left.step(1.0) == (0.0, pytest.approx(11459 / k), pytest.approx(11459 / k))
    assert _tpdo_state(drives, net, node) == "QUICK STOP ACTIVE"  # still braking
    drives.left.step(1.2)  # 0.52 m/s at 6 m/s^2: at rest
    drives.left.step(1.21)  # quick stop option code 2 -> SWITCH ON DISABLED
    assert _tpdo_state(drives, net, node) == "SWITCH ON DISABLED"


def test_without_profile_velocity_mode_or_with_sto_open_it_refuses_to_enable() -> None:
    for refuse in ("mode", "sto"):
        drives, net, node = _model()
        _start(drives, net, node)
        if refuse == "mode":
            node.sdo["Modes of operation"].raw = 1
        else:
            drives.left.sto_open = True
        for cw in (State402.CW_SHUTDOWN, State402.CW_SWITCH_ON, State402.CW_OPERATION_ENABLED):
            _command(net, node, cw)
        assert _tpdo_state(drives, net, node) == "SWITCHED ON", refuse


def test_the_heartbeat_consumer_faults_the_drive_when_the_master_goes_silent() -> None:
    drives, net, node = _model()
    _start(drives, net, node)
    node.sdo[0x1016][1].raw = (1 << 16) | 200  # consume node 1's heartbeat, 200 ms
    for cw in (State402.CW_SHUTDOWN, State402.CW_SWITCH_ON, State402.CW_OPERATION_ENABLED):
        _command(net, node, cw, 1500)
    drives.receive(0x701, bytes([5]), 0.0)  # monitoring starts with the first heartbeat
    drives.receive(0x701, bytes([5]), 0.15)
    assert drives.left.step(0.3)[0] > 0.0  # 0.15 s since the last one: fine
    target, _up, down = drives.left.step(0.36)  # 0.21 s: heartbeat event
    assert target == 0.0 and down == pytest.approx(11459 / Cia402DriveParams().rpm_per_mps)
    net.pump()
    emcy = [data for cid, data in net.seen if cid == 0x80 + NODE]
    assert emcy and int.from_bytes(emcy[-1][:2], "little") == HEARTBEAT_EVENT
    assert _tpdo_state(drives, net, node) == "FAULT REACTION ACTIVE"  # braking
    drives.left.step(0.5)
    drives.left.step(0.51)
    assert _tpdo_state(drives, net, node) == "FAULT"
    _command(net, node, State402.CW_SWITCH_ON_DISABLED)  # fault reset: the cause is gone
    assert _tpdo_state(drives, net, node) == "SWITCH ON DISABLED"


def test_an_injected_motor_fault_is_an_emcy_and_a_fault_that_outlasts_a_reset() -> None:
    drives, net, node = _model()
    _start(drives, net, node)
    drives.injected = MotorFaults.OVERCURRENT
    drives.left.step(0.0)
    drives.left.step(0.0)
    net.pump()
    emcy = [data for cid, data in net.seen if cid == 0x80 + NODE]
    assert int.from_bytes(emcy[-1][:2], "little") == 0x2310
    assert _tpdo_state(drives, net, node) == "FAULT"
    _command(net, node, State402.CW_SWITCH_ON_DISABLED)
    assert _tpdo_state(drives, net, node) == "FAULT"  # the cause persists
    drives.injected = MotorFaults.NONE
    _command(net, node, State402.CW_DISABLE_VOLTAGE)
    _command(net, node, State402.CW_SWITCH_ON_DISABLED)
    assert _tpdo_state(drives, net, node) == "SWITCH ON DISABLED"
    net.pump()
    assert [data for cid, data in net.seen if cid == 0x80 + NODE][-1][:2] == b"\0\0"
