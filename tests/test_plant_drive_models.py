"""The adapters' SIL device models against the published protocols, and their device-side
stop: mowerd goes silent (killed) while the tracks run, and the device stops them.

The ODrive model is checked with frames encoded / decoded by cantools straight from the
published CANSimple DBC; the VESC model with bytes written out by hand from the VESC
firmware source's layout (comm_can.c: big-endian, ``packet << 8 | id``, the scales)."""

from __future__ import annotations

import can
import cantools
import numpy as np
import pytest
from sil_rig import configured

from daemon.core.tracks import make_track_drive
from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.odrive import ODRIVE_DBC_PATH
from drivers.values import DriveMode, MotorFaults
from hil.plant.drive_models import CAN_EFF_FLAG, bus_id, plant_id
from hil.plant.odrive_model import ODriveModel
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.plant.vesc_model import VescModel
from hil.sil import plant_params_for

PUBLISHED = cantools.database.load_file(str(ODRIVE_DBC_PATH))
DT = 0.02


def plant_for(adapter: str) -> tuple[Plant, object]:
    cfg = configured(tracks={"adapter": adapter})
    plant = Plant(plant_params_for(cfg, PlantParams.g33()), seed=1, keep_truth=False)
    drive = make_track_drive(cfg, CanInputs(InputTimeouts(0.05, 0.1, 0.0)))
    return plant, drive


def test_the_odrive_model_speaks_the_published_dbc() -> None:
    plant, _ = plant_for("odrive")
    model = plant.drive_model
    assert isinstance(model, ODriveModel)
    for name, sig in (("Axis0_Set_Axis_State", {"Axis_Requested_State": 8}),
                      ("Axis1_Set_Axis_State", {"Axis_Requested_State": 8}),
                      ("Axis0_Set_Input_Vel", {"Input_Vel": 10.0, "Input_Torque_FF": 0.0}),
                      ("Axis1_Set_Input_Vel", {"Input_Vel": -10.0, "Input_Torque_FF": 0.0})):
        m = PUBLISHED.get_message_by_name(name)
        plant.receive(m.frame_id, m.encode(sig), 0.0)
    out = plant.advance(0.15)
    beat = PUBLISHED.decode_message(0x001, next(d for _, f, d in out.can_frames if f == 0x001))
    assert str(beat["Axis_State"]) == "CLOSED_LOOP_CONTROL" and str(beat["Axis_Error"]) == "NONE"
    left = PUBLISHED.decode_message(0x009, [d for _, f, d in out.can_frames if f == 0x009][-1])
    right = PUBLISHED.decode_message(0x029, [d for _, f, d in out.can_frames if f == 0x029][-1])
    assert left["Vel_Estimate"] > 1.0 and right["Vel_Estimate"] < -1.0  # right_sign -1
    assert plant.vehicle.v_left == pytest.approx(plant.vehicle.v_right, abs=0.02)
    out = plant.advance(1.15)
    hb = [(fid, d) for _, fid, d in out.can_frames if fid == 0x001]
    enc = [(fid, d) for _, fid, d in out.can_frames if fid == 0x009]
    assert len(hb) == 10 and len(enc) == 50  # 10 Hz heartbeat, 50 Hz encoder estimates
    beat = PUBLISHED.decode_message(*hb[-1], decode_choices=True)
    assert str(beat["Axis_State"]) == "IDLE"  # nothing fed the watchdog since t = 0
    assert str(beat["Axis_Error"]) == "WATCHDOG_TIMER_EXPIRED"
    assert plant.vehicle.v_left == pytest.approx(0.0, abs=0.01)


def test_the_vesc_model_speaks_the_published_layout() -> None:
    plant, _ = plant_for("vesc")
    model = plant.drive_model
    assert isinstance(model, VescModel)
    erpm = 5000
    for cid, e in ((1, erpm), (2, -erpm)):  # SET_RPM (3): int32 ERPM, big-endian
        plant.receive(3 << 8 | cid | CAN_EFF_FLAG, e.to_bytes(4, "big", signed=True), 0.0)
    out = plant.advance(0.15)
    status = [d for _, fid, d in out.can_frames if fid == (9 << 8 | 1 | CAN_EFF_FLAG)]
    assert len(status) == 7 and all(len(d) == 8 for d in status)  # 50 Hz
    last = status[-1]
    got = int.from_bytes(last[0:4], "big", signed=True)  # comm_can_send_status1
    assert 0 < got <= erpm and abs(int.from_bytes(last[6:8], "big", signed=True)) <= 1000
    s4 = [d for _, fid, d in out.can_frames if fid == (16 << 8 | 2 | CAN_EFF_FLAG)]
    assert s4 and int.from_bytes(s4[-1][0:2], "big", signed=True) == 450  # 45.0 C x 10
    assert model.cmd_left == pytest.approx(erpm / model.p.erpm_per_mps)
    assert model.cmd_right == pytest.approx(erpm / model.p.erpm_per_mps)  # right_sign -1


@pytest.mark.parametrize("adapter", ["mowerd", "odrive", "vesc"])
def test_the_device_stops_the_tracks_when_mowerd_goes_silent(adapter: str) -> None:
    """mowerd's adapter drives the model at 0.5 m/s for 4 s, then sends nothing (killed):
    the device's own timeout (native 200 ms, ODrive watchdog, VESC app timeout) brings the
    tracks to rest."""
    plant, drive = plant_for(adapter)
    inputs = CanInputs(InputTimeouts(0.05, 0.1, 0.0))
    t = 0.0
    while t < 4.0:
        for _, fid, data in plant.advance(t).can_frames:
            arb, ext = bus_id(fid)
            msg = can.Message(arbitration_id=arb, is_extended_id=ext, data=data)
            if not drive.feed(msg, t):
                inputs.feed(msg, t)
        mode = DriveMode.STOP if t < 0.3 else DriveMode.DRIVE  # arm, then drive
        for f in drive.command(0.5, 0.5, mode, DT) or []:
            plant.receive(plant_id(f.arbitration_id, f.is_extended_id), bytes(f.data), t)
        t += DT
    assert plant.vehicle.v_left == pytest.approx(0.5, abs=0.03)
    killed = t
    speeds = []
    while t < killed + 2.0:
        plant.advance(t)
        speeds.append((t - killed, plant.vehicle.v_left, plant.vehicle.v_right))
        t += DT
    a = np.array(speeds)
    rest = a[np.argmax(np.maximum(abs(a[:, 1]), abs(a[:, 2])) < 0.01), 0]
    timeout = 0.2  # native cmd_timeout_s, tracks.odrive.watchdog_timeout_s, vesc.app_timeout_s
    stop = 0.5 / plant.params.motor.stop_decel_mps2
    lag = 3 * plant.params.track_tau_s  # the belts follow the drive with a first-order lag
    assert timeout < rest <= timeout + stop + lag + 0.05, rest
    if adapter == "odrive":
        assert drive.feedback is not None
        for _, fid, data in plant.advance(t + 0.2).can_frames:
            drive.feed(can.Message(arbitration_id=fid, data=data, is_extended_id=False), t)
        assert drive.feedback.faults & MotorFaults.CMD_TIMEOUT  # WATCHDOG_TIMER_EXPIRED
