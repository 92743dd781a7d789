"""The standalone plant process loop, in-process on a python-can virtual bus (short real time)."""

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid

import can
import pymap3d
import pynmea2
import pytest
from helpers import CODEC, can_frame

from hil.plant import GnssParams
from hil.plant.__main__ import build_parser, run


def _daemon_side(channel: str, stop: threading.Event, received: list) -> None:
    """Plays mowerd: STOP then DRIVE TRACK_CMD at 50 Hz, collecting what the plant sends."""
    with can.Bus(interface="virtual", channel=channel) as bus:
        k = 0
        next_send = time.monotonic()
        while not stop.is_set():
            if time.monotonic() >= next_send:
                bus.send(can_frame("TRACK_CMD", {"DriveMode": 0 if k < 5 else 1,
                                                 "LeftSpeed": 0.5, "RightSpeed": 0.5}, k & 0xF))
                k += 1
                next_send += 0.02
            msg = bus.recv(timeout=0.005)
            if msg is not None:
                received.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))


def _read_pty(path, stop: threading.Event, chunks: list) -> None:
    while not os.path.exists(path) and not stop.is_set():
        time.sleep(0.01)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        while not stop.is_set():
            try:
                chunks.append(os.read(fd, 4096))
            except BlockingIOError:
                time.sleep(0.01)
    finally:
        os.close(fd)


def test_plant_process_loop_on_virtual_bus(tmp_path):
    channel = f"plant-{uuid.uuid4().hex}"
    link, truth_path = tmp_path / "sil" / "gnss.pty", tmp_path / "truth.jsonl"
    args = build_parser().parse_args([
        "--can-interface", "virtual", "--can-channel", channel, "--nmea-pty", str(link),
        "--truth-log", str(truth_path), "--antenna", "0.3,0", "--duration", "2.0", "--seed", "3",
        "--start", "10,20,90", "--fault", "feedback-loss@1.2"])
    stop, done = threading.Event(), threading.Event()
    received, chunks = [], []
    helpers = [threading.Thread(target=_daemon_side, args=(channel, done, received)),
               threading.Thread(target=_read_pty, args=(str(link), done, chunks))]
    for th in helpers:
        th.start()
    commands: queue.Queue[str] = queue.Queue()
    commands.put("badcrc IMU_ACCEL 3\n")
    try:
        assert run(args, commands, stop) == 0
    finally:
        done.set()
        for th in helpers:
            th.join(5)
    assert not link.exists()  # the symlink is removed on exit

    names = {}
    bad_crc = 0
    for _, fid, data in received:
        try:
            names.setdefault(CODEC.decode(fid, data).name, []).append(data)
        except Exception:
            bad_crc += 1
    assert bad_crc == 3
    assert {"TRACK_FB", "IMU_ACCEL", "IMU_GYRO", "FUEL", "REMOTE_CMD"} <= set(names)
    assert 120 <= len(names["IMU_GYRO"]) <= 210  # ~100 Hz over ~2 s of real time
    assert len(names["TRACK_FB"]) <= 65  # 50 Hz, silenced after 1.2 s

    lines = b"".join(chunks).split(b"\r\n")
    ggas = [pynmea2.parse(line.decode()) for line in lines if line.startswith(b"$GNGGA")]
    assert len(ggas) >= 12 and all(g.gps_qual == 4 for g in ggas)
    origin = GnssParams()
    e, n, _ = pymap3d.geodetic2enu(ggas[0].latitude, ggas[0].longitude,
                                   float(ggas[0].altitude) + float(ggas[0].geo_sep),
                                   origin.origin_lat_deg, origin.origin_lon_deg,
                                   origin.origin_alt_m)
    assert (e, n) == pytest.approx((10.0, 20.3), abs=0.06)  # antenna 0.3 m ahead, facing north

    rows = [json.loads(line) for line in truth_path.read_text().splitlines()]
    assert len(rows) >= 80 and rows[0]["e"] == pytest.approx(10.0, abs=0.01)
    assert rows[-1]["n"] - rows[0]["n"] > 0.2  # driving north at 0.5 m/s after arming


@pytest.mark.timeout(30)
def test_plant_process_exits_cleanly_on_sigterm(tmp_path):
    link = tmp_path / "gnss"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.plant", "--can-interface", "virtual", "--can-channel",
         f"plant-{uuid.uuid4().hex}", "--nmea-pty", str(link)],
        stdin=subprocess.PIPE, stderr=subprocess.PIPE, cwd=os.path.dirname(os.path.dirname(
            os.path.abspath(__file__))))
    deadline = time.monotonic() + 20
    while not link.is_symlink() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert link.is_symlink()
    proc.stdin.write(b"fault rtk-float 5\nnonsense\n")
    proc.stdin.flush()
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert b"ok fault rtk-float 5" in err and b"error: cannot understand" in err
    assert b"plant: stopped" in err and not link.exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["--start", "1,2"], "--start: expected 3"),
    (["--fault", "meteor@3"], "unknown kind 'meteor'"),
    (["--fault", "estop@-1"], "need T >= 0"),
    (["--rate", "fast"], "--rate: 'realtime' or a speed factor"),
])
def test_bad_arguments_are_named(argv, message, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--nmea-pty", "x", *argv])
    assert message in capsys.readouterr().err
