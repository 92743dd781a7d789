"""SocketCAN on a real kernel vcan0: DBC frames round-trip, kernel filters, ptys."""

from __future__ import annotations

import os

import can
import pytest
import serial
from cantools.autosar import check_profile2_crc, compute_profile2_crc

from dbc import load_database

pytestmark = pytest.mark.vcan


def _track_cmd(counter: int, left: float, right: float) -> can.Message:
    msg = load_database().get_message_by_name("TRACK_CMD")
    data_id = msg.dbc.attributes["E2EDataID"].value
    payload = bytearray(msg.encode({"CRC": 0, "Counter": counter, "DriveMode": 1,
                                    "LeftSpeed": left, "RightSpeed": right}))
    payload[0] = compute_profile2_crc(bytes(payload), data_id)
    return can.Message(arbitration_id=msg.frame_id, data=payload, is_extended_id=False)


def test_track_cmd_round_trips_on_vcan0(vcan_bus_pair, scaled):
    tx, rx = vcan_bus_pair
    msg = load_database().get_message_by_name("TRACK_CMD")
    data_id = msg.dbc.attributes["E2EDataID"].value
    for i in range(200):
        left, right = round(-1.5 + i * 0.013, 3), round(1.2 - i * 0.007, 3)
        tx.send(_track_cmd(i % 16, left, right))
        frame = rx.recv(timeout=scaled(1.0))
        assert frame is not None, f"frame {i} not received"
        assert frame.arbitration_id == msg.frame_id and frame.dlc == 8
        assert check_profile2_crc(bytes(frame.data), data_id)
        fields = msg.decode(bytes(frame.data))
        assert fields["Counter"] == i % 16
        assert fields["LeftSpeed"] == pytest.approx(left, abs=1e-9)
        assert fields["RightSpeed"] == pytest.approx(right, abs=1e-9)


def test_corrupted_frame_fails_the_crc_check(vcan_bus_pair, scaled):
    tx, rx = vcan_bus_pair
    msg = load_database().get_message_by_name("TRACK_CMD")
    frame = _track_cmd(3, 0.5, 0.5)
    frame.data[4] ^= 0x01
    tx.send(frame)
    got = rx.recv(timeout=scaled(1.0))
    assert got is not None
    assert not check_profile2_crc(bytes(got.data), msg.dbc.attributes["E2EDataID"].value)


def test_kernel_filter_passes_only_the_subscribed_id(vcan_bus_pair, scaled):
    tx, rx = vcan_bus_pair
    db = load_database()
    fb_id = db.get_message_by_name("TRACK_FB").frame_id
    rx.set_filters([{"can_id": fb_id, "can_mask": 0x7FF, "extended": False}])
    tx.send(_track_cmd(0, 0.0, 0.0))  # 0x100: filtered out by the kernel
    tx.send(can.Message(arbitration_id=fb_id, data=bytes(8), is_extended_id=False))
    got = rx.recv(timeout=scaled(1.0))
    assert got is not None and got.arbitration_id == fb_id
    assert rx.recv(timeout=scaled(0.05)) is None


def test_pty_carries_nmea_bytes_to_pyserial(scaled):
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=115200, timeout=scaled(1.0))
    try:
        sentence = (b"$GPGGA,120000.00,5200.0000000,N,00500.0000000,E,4,12,0.7,10.0,M,"
                    b"47.0,M,1.0,0000*4A\r\n")
        os.write(master, sentence)
        assert port.read_until(b"\n") == sentence
        port.write(b"ping\r\n")
        assert os.read(master, 64) == b"ping\r\n"
    finally:
        port.close()
        os.close(master)
        os.close(slave)
