"""The CiA 402 adapter (drivers/cia402_tracks.py) against the SIL drives: bring-up, the way
to OPERATION ENABLED and back, feedback and its freshness, EMCY, and the named faults of a
node that cannot be driven; garbage on the adapter's ids never raises."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import can
import canopen
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import CIA402_EDS_PATH
from drivers.canopen_net import PortNetwork
from drivers.cia402 import DriveState
from drivers.cia402_tracks import Cia402Drive, Cia402Settings, DriveNode
from drivers.freshness import LinkStatus
from drivers.trackport import SideScale
from drivers.tracks import TrackLimits
from drivers.values import DriveMode, FaultCode, MotorFaults
from hil.plant.cia402_drive import Cia402Drives
from hil.plant.drive_models import Cia402DriveParams
from hil.plant.noise import NormalStream

PERIOD = 0.02
SUBSTEPS = 4  # physics steps per period (200 Hz)
LIMITS = TrackLimits(1.5, 0.5, 2.5)
DRIVES = Cia402DriveParams()  # the adapter's scale and signs are the SIL drives'
SCALES = (SideScale(DRIVES.rpm_per_mps, DRIVES.left_sign),
          SideScale(DRIVES.rpm_per_mps, DRIVES.right_sign))


class Rig:
    """The adapter and both SIL drives, frames passed straight across each period; the
    tracks follow the drives' targets at their slew limits."""

    def __init__(self, settings: Cia402Settings | None = None,
                 params: Cia402DriveParams | None = None):
        self.drive = Cia402Drive(LIMITS, settings or Cia402Settings(CIA402_EDS_PATH, *SCALES))
        self.drives = Cia402Drives(params or Cia402DriveParams(),
                                   NormalStream(np.random.default_rng(0)), SUBSTEPS / PERIOD)
        self.belts = [0.0, 0.0]
        self.t = 0.0
        self.k = 0  # physics steps
        self.silent = False  # mowerd sends nothing
        self.deaf = False  # the drives' frames do not reach mowerd

    def run(self, seconds: float, left: float = 0.0, right: float = 0.0,
            mode: DriveMode = DriveMode.STOP) -> None:
        for _ in range(round(seconds / PERIOD)):
            if not self.silent:
                for msg in self.drive.command(left, right, mode, PERIOD) or []:
                    self.drives.receive(msg.arbitration_id, bytes(msg.data), self.t)
            for _ in range(SUBSTEPS):
                *targets, up, down = self.drives.targets(self.k * self.drives.dt)
                for i, goal in enumerate(targets):
                    v = self.belts[i]
                    step = (up if abs(goal) > abs(v) else down) * self.drives.dt
                    self.belts[i] = min(v + step, goal) if goal > v else max(v - step, goal)
                self.k += 1
                for can_id, data in self.drives.emit(self.k, self.belts[0], self.belts[1]):
                    if not self.deaf:
                        self.drive.feed(can.Message(arbitration_id=can_id, data=data,
                                                    is_extended_id=False),
                                        self.k * self.drives.dt)
            self.t += PERIOD

    def feed(self, can_id: int, data: bytes) -> bool:
        return self.drive.feed(can.Message(arbitration_id=can_id, data=data,
                                           is_extended_id=False), self.t)


def test_bring_up_then_drive_forward_with_the_right_motor_mirrored() -> None:
    rig = Rig()
    rig.run(1.0)
    assert rig.drive.left.configured and rig.drive.right.configured
    assert rig.drive.problem() is None
    assert all(n.local.nmt.state == "OPERATIONAL" for n in rig.drives.nodes)
    assert rig.drives.left._raw(0x1016, 1) == (1 << 16) | 200  # consumes mowerd's heartbeat
    assert rig.drives.left._raw(0x6060) == 3
    assert rig.drive.status(rig.t) is LinkStatus.OK
    fb = rig.drive.feedback
    assert fb is not None and fb.mode is DriveMode.STOP
    rig.run(3.0, 0.5, 0.4, DriveMode.DRIVE)
    assert rig.drives.states == (DriveState.OPERATION_ENABLED,) * 2
    fb = rig.drive.feedback
    assert fb is not None and fb.mode is DriveMode.DRIVE
    assert fb.left_mps == pytest.approx(0.5, abs=0.02)
    assert fb.right_mps == pytest.approx(0.4, abs=0.02)
    assert rig.belts == [pytest.approx(0.5, abs=1e-3), pytest.approx(0.4, abs=1e-3)]
    assert rig.drives.right.target_rpm < 0 < rig.drives.left.target_rpm


def test_stop_ramps_then_disables_and_estop_quick_stops() -> None:
    rig = Rig()
    rig.run(1.0)
    rig.run(3.0, 0.5, 0.5, DriveMode.DRIVE)
    rig.run(0.1, 0.4, 0.4, DriveMode.STOP)
    assert rig.drives.states == (DriveState.OPERATION_ENABLED,) * 2  # following the ramp
    rig.run(0.5, 0.0, 0.0, DriveMode.STOP)
    assert rig.drives.states == (DriveState.SWITCH_ON_DISABLED,) * 2
    rig.run(3.0, 0.5, 0.5, DriveMode.DRIVE)
    rig.run(0.04, 0.0, 0.0, DriveMode.ESTOP)
    assert DriveState.QUICK_STOP_ACTIVE in rig.drives.states
    assert rig.drive.feedback is not None and rig.drive.feedback.mode is DriveMode.ESTOP
    rig.run(0.5, 0.0, 0.0, DriveMode.ESTOP)
    assert rig.drives.states == (DriveState.SWITCH_ON_DISABLED,) * 2
    assert rig.belts == [0.0, 0.0]


def test_an_emcy_is_the_fault_flag_until_the_drive_resets_it_on_stop() -> None:
    rig = Rig()
    rig.run(1.0)
    rig.run(2.0, 0.5, 0.5, DriveMode.DRIVE)
    rig.drives.injected = MotorFaults.OVERTEMP
    rig.run(0.5, 0.5, 0.5, DriveMode.DRIVE)
    fb = rig.drive.feedback
    assert fb is not None and fb.faults == MotorFaults.OVERTEMP and fb.mode is DriveMode.STOP
    assert rig.drive.left.last_emcy == "0x4310 excess temperature drive"
    rig.run(0.5)  # STOP: the adapter tries a fault reset; the cause persists
    assert rig.drives.states == (DriveState.FAULT,) * 2
    rig.drives.injected = MotorFaults.NONE
    rig.run(0.5)
    assert rig.drives.states == (DriveState.SWITCH_ON_DISABLED,) * 2
    assert rig.drive.feedback is not None and rig.drive.feedback.faults == MotorFaults.NONE


def test_silent_drives_make_the_feedback_stale() -> None:
    rig = Rig()
    rig.run(1.0)
    assert rig.drive.status(rig.t) is LinkStatus.OK
    rig.deaf = True
    rig.run(0.2)
    assert rig.drive.status(rig.t) is LinkStatus.STALE
    rig.deaf = False
    rig.run(0.2)
    assert rig.drive.status(rig.t) is LinkStatus.OK
    for node in rig.drives.nodes:  # TPDOs on, heartbeats gone: stale all the same
        node.local.nmt.stop_heartbeat()
    rig.run(0.5)
    assert rig.drive.status(rig.t) is LinkStatus.STALE


def test_the_drives_stop_by_themselves_when_mowerd_goes_silent() -> None:
    rig = Rig()
    rig.run(1.0)
    rig.run(4.0, 0.8, 0.8, DriveMode.DRIVE)
    assert rig.belts[0] == pytest.approx(0.8, abs=1e-3)
    rig.silent = True
    rig.run(0.2)  # the consumer time, 200 ms
    rig.run(0.3)  # a quick stop from 0.8 m/s at 6 m/s^2 takes 0.13 s
    assert rig.belts == [0.0, 0.0]
    assert rig.drives.states == (DriveState.FAULT,) * 2
    assert all(n.heartbeat_events == 1 for n in rig.drives.nodes)
    fb = rig.drive.feedback
    assert fb is not None and fb.faults & MotorFaults.CMD_TIMEOUT  # EMCY 0x8130
    rig.silent = False  # a restarted mowerd: STOP resets the fault, DRIVE enables again
    rig.drive.acknowledge()
    rig.run(0.5)
    assert rig.drives.states == (DriveState.SWITCH_ON_DISABLED,) * 2
    rig.run(1.0, 0.3, 0.3, DriveMode.DRIVE)
    assert rig.drives.states == (DriveState.OPERATION_ENABLED,) * 2


def _problem(rig: Rig) -> tuple[FaultCode, str]:
    problem = rig.drive.problem()
    assert problem is not None
    return problem


def test_a_drive_that_restarts_is_brought_up_again() -> None:
    rig = Rig()
    rig.run(1.0)
    rig.run(1.0, 0.3, 0.3, DriveMode.DRIVE)
    node = rig.drives.right
    node.local.data_store.clear()  # a power cycle: the drive's own defaults again
    node.state = DriveState.SWITCH_ON_DISABLED
    node.local.nmt.send_command(0x81)  # reset node: boot-up message, PRE-OPERATIONAL
    rig.run(1.0)  # STOP meanwhile: TPDOs stop until NMT START
    assert rig.drive.right.counters["boot_ups"] == 1 and rig.drive.right.configured
    assert node._raw(0x1016, 1) == (1 << 16) | 200 and node.local.nmt.state == "OPERATIONAL"
    rig.run(1.0, 0.3, 0.3, DriveMode.DRIVE)
    assert rig.drives.states == (DriveState.OPERATION_ENABLED,) * 2
    assert rig.drive.problem() is None


def test_an_unknown_node_is_named_with_the_key_to_check() -> None:
    rig = Rig(Cia402Settings(CIA402_EDS_PATH, *SCALES, left_node_id=5))
    rig.run(2.0)
    code, why = _problem(rig)
    assert code is FaultCode.TRACK_UNKNOWN_NODE
    assert why.startswith("left track drive (node 5): unknown node: no SDO answer")
    assert "tracks.cia402.left_node_id" in why
    assert rig.drive.right.configured


def test_a_drive_of_another_profile_is_a_wrong_protocol() -> None:
    rig = Rig()
    rig.drives.right.local.data_store[0x1000] = {0: (0x00020191).to_bytes(4, "little")}
    rig.run(1.0)
    assert _problem(rig) == (FaultCode.TRACK_PROTOCOL, (
        "right track drive (node 3): wrong protocol: device type 0x00020191 is profile 401, "
        "not CiA 402: check that this node id is the track drive and that the drive runs its "
        "CiA 402 firmware"))


def test_an_answer_that_is_no_sdo_response_is_a_wrong_protocol() -> None:
    rig = Rig()
    rig.drive.command(0.0, 0.0, DriveMode.STOP, PERIOD)  # the first request, unanswered
    rig.feed(0x582, b"\x01\x02\x03")
    code, why = _problem(rig)
    assert code is FaultCode.TRACK_PROTOCOL and "wrong protocol: a 3-byte frame on 0x582" in why


def test_an_object_the_drive_lacks_is_a_refused_configuration() -> None:
    rig = Rig()
    del rig.drives.left.local.object_dictionary[0x6007]
    rig.run(1.0)
    code, why = _problem(rig)
    assert code is FaultCode.TRACK_PROTOCOL
    assert why.startswith(
        "left track drive (node 2): configuration refused: 0x6007:0 refused: Code 0x06020000")
    assert "check the drive's EDS/DCF (tracks.cia402.eds)" in why


def test_a_drive_that_refuses_operation_enabled_is_named_and_a_reset_tries_again() -> None:
    rig = Rig()
    rig.drives.left.sto_open = True
    rig.run(1.0)
    rig.run(1.0, 0.3, 0.3, DriveMode.DRIVE)
    assert _problem(rig) == (FaultCode.TRACK_ENABLE_REFUSED, (
        "left track drive (node 2): refuses OPERATION ENABLED: still SWITCHED ON (statusword "
        "0x0233) 0.25 s after the enable: check the drive's enable / STO input, its DC link "
        "voltage and its own fault log"))
    rig.drives.left.sto_open = False
    rig.drive.acknowledge()
    assert rig.drive.problem() is None
    rig.run(0.5, 0.3, 0.3, DriveMode.DRIVE)
    assert rig.drives.states == (DriveState.OPERATION_ENABLED,) * 2
    assert rig.drive.problem() is None


def test_a_failed_bring_up_starts_again_after_a_reset() -> None:
    rig = Rig(Cia402Settings(CIA402_EDS_PATH, *SCALES, left_node_id=5))
    rig.run(2.0)
    _problem(rig)
    rig.drive.acknowledge()
    assert rig.drive.problem() is None
    rig.run(2.0)
    assert _problem(rig)[0] is FaultCode.TRACK_UNKNOWN_NODE
    assert rig.drive.problems.seen == {"TRACK_UNKNOWN_NODE": 2}


IDS = st.sampled_from([0x82, 0x83, 0x182, 0x183, 0x582, 0x583, 0x702, 0x703])


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(IDS, st.binary(max_size=8)), max_size=30))
def test_garbage_on_the_adapters_ids_never_raises(frames: list[tuple[int, bytes]]) -> None:
    rig = Rig()
    rig.run(1.0)
    for can_id, data in frames:
        assert rig.feed(can_id, data)
    rig.drive.command(0.2, 0.2, DriveMode.DRIVE, PERIOD)
    rig.drive.status(rig.t)
    fb = rig.drive.feedback
    assert fb is None or (np.isfinite(fb.left_mps) and np.isfinite(fb.right_mps))


def test_frames_of_other_nodes_are_not_the_adapters() -> None:
    rig = Rig()
    assert not rig.feed(0x184, bytes(6)) and not rig.feed(0x100, bytes(8))
    assert not rig.drive.feed(can.Message(arbitration_id=0x182, data=bytes(6),
                                          is_extended_id=True), 0.0)


@functools.cache
def _canopen_maps() -> tuple[Any, Any]:
    """TPDO1 and RPDO1 of a node as canopen itself maps and encodes them (from the EDS)."""
    node = canopen.RemoteNode(2, canopen.import_od(str(CIA402_EDS_PATH), 2))
    PortNetwork().add_node(node)
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    return node.tpdo[1], node.rpdo[1]


@functools.cache
def _adapter_node() -> DriveNode:
    return Cia402Drive(LIMITS, Cia402Settings(CIA402_EDS_PATH, *SCALES)).left


@settings(max_examples=200, deadline=None)
@given(word=st.integers(0, 0xFFFF), rpm=st.integers(-2**31, 2**31 - 1))
def test_the_precompiled_pdos_are_canopens_layout(word: int, rpm: int) -> None:
    """The adapter packs RPDO1 and unpacks TPDO1 with its own struct; the bytes and values are
    the ones canopen's map gives for the same objects (the EDS's mapping)."""
    tpdo, rpdo = _canopen_maps()
    d = _adapter_node()
    rpdo["Controlword"].raw = word
    rpdo["Target velocity"].raw = rpm
    assert d.rpdo_codec.pack(word, rpm) == bytes(rpdo.data)
    tpdo.data = bytearray(d.tpdo_codec.size)
    tpdo["Statusword"].raw = word
    tpdo["Velocity actual value"].raw = rpm
    assert d.tpdo_codec.unpack(bytes(tpdo.data)) == (word, rpm)


def _eds_with(tmp_path: Path, old: str, new: str) -> Path:
    text = CIA402_EDS_PATH.read_text()
    assert old in text
    path = tmp_path / "drive.eds"
    path.write_text(text.replace(old, new, 1))
    return path


def test_an_eds_limit_on_the_target_velocity_caps_the_track_speed(tmp_path: Path) -> None:
    eds = _eds_with(tmp_path, "ParameterName=Target velocity\nObjectType=0x7\nDataType=0x0004\n",
                    "ParameterName=Target velocity\nObjectType=0x7\nDataType=0x0004\n"
                    "LowLimit=-1500\nHighLimit=2000\n")
    drive = Cia402Drive(LIMITS, Cia402Settings(eds, *SCALES))
    assert drive.shaper.limit_mps == pytest.approx(1500 / DRIVES.rpm_per_mps)
    assert Cia402Drive(LIMITS, Cia402Settings(CIA402_EDS_PATH, *SCALES)).shaper.limit_mps \
        == LIMITS.max_speed_mps


def test_a_pdo_mapping_the_adapter_cannot_pack_is_refused_when_it_is_built(
        tmp_path: Path) -> None:
    """TPDO1 mapping the statusword as 8 bits (0x60410008) or not at all: named at once, not
    a wrong value each period."""
    eds = _eds_with(tmp_path, "DefaultValue=0x60410010", "DefaultValue=0x60410008")
    with pytest.raises(ValueError, match="maps Statusword as 8 bits"):
        Cia402Drive(LIMITS, Cia402Settings(eds, *SCALES))
    eds = _eds_with(tmp_path, "DefaultValue=0x60410010", "DefaultValue=0x60610008")
    with pytest.raises(ValueError, match="does not map Statusword"):
        Cia402Drive(LIMITS, Cia402Settings(eds, *SCALES))


class SlowSdoRig(Rig):
    """The drives answer SDO ``delay_s`` late: later than the adapter's timeout, so each
    request is retried and answered twice."""

    def __init__(self, delay_s: float) -> None:
        super().__init__()
        self.delay_s = delay_s
        self.held: list[tuple[float, int, bytes]] = []
        emit = self.drives.emit

        def slow_emit(k: int, v_left: float, v_right: float) -> list[tuple[int, bytes]]:
            now = k * self.drives.dt
            out = []
            for can_id, data in emit(k, v_left, v_right):
                if 0x581 <= can_id <= 0x5FF:
                    self.held.append((now + self.delay_s, can_id, data))
                else:
                    out.append((can_id, data))
            due = [h for h in self.held if h[0] <= now]
            self.held = [h for h in self.held if h[0] > now]
            return out + [(can_id, data) for _, can_id, data in due]

        self.drives.emit = slow_emit  # type: ignore[method-assign]


def test_a_drive_slower_than_the_sdo_timeout_is_brought_up_all_the_same() -> None:
    """Measured in the vcan0 VM at a slowdown of 24: the second answer to a retried 0x1016:1
    came during the 0x1017:0 request and was taken for another node's ("wrong protocol:
    SDO answer for 0x1016:1 to a request for 0x1017:0: check the node id")."""
    timeout = Cia402Settings(CIA402_EDS_PATH, *SCALES).sdo_timeout_s
    rig = SlowSdoRig(1.5 * timeout)
    rig.run(12.0)
    assert rig.drive.problem() is None
    for node in (rig.drive.left, rig.drive.right):
        assert node.problem is None and node.configured
        assert node.counters["late_sdo"] > 0 and node.counters["sdo_retries"] > 0
    rig.run(3.0, 0.5, 0.5, DriveMode.DRIVE)
    assert rig.drive.left.state is DriveState.OPERATION_ENABLED
