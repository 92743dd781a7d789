"""The real service with ``[imu] source = "witmotion"``: it opens the sensor's port (a pty
here), its packets reach the IMU monitors, and ``status`` shows the port and its counters."""

from __future__ import annotations

import os
import tty
import uuid
from pathlib import Path
from typing import Any

from helpers import wait_until
from service_rig import service_thread
from vcan.silproc import sil_overrides, sil_toml

from daemon.service.control_socket import send_request
from drivers.witmotion import ACCEL, ANGLE, GYRO, encode


def test_the_service_reads_a_witmotion_imu(tmp_path: Path) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    port = os.ttyname(slave)
    config = tmp_path / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(
        tmp_path, interface="virtual", channel=f"imu-{uuid.uuid4().hex}",
        gnss_port=tmp_path / "no-receiver", imu={"source": "witmotion", "port": port})))
    sock = tmp_path / "control.sock"
    sent = [0]

    def imu() -> dict[str, Any]:
        return dict(send_request(sock, {"cmd": "status"}, timeout_s=10.0)["imu_serial"])

    def feed() -> bool:
        """One output cycle more; enough samples arrived?"""
        k = sent[0] = sent[0] + 1
        os.write(master, encode(ACCEL, (k % 9, 1, 2048, 2500)) + encode(GYRO, (0, 1, k, 330))
                 + encode(ANGLE, (0, 0, 100, 0)))
        return imu()["samples"] >= 5

    try:
        with service_thread(config):
            wait_until("the control socket", sock.exists)
            shown = wait_until("the port open", lambda: (c := imu())["connected"] and c)
            assert shown["port"] == port and shown["last_error"] is None
            wait_until("samples", feed)
            assert imu()["bad_sum"] == 0
    finally:
        os.close(master)
        os.close(slave)
