"""mowerd shows mowerd-ntrip's published state: in ``status`` (and ``mowerctl status``), and
each change of it as a telemetry event.  The real service in a thread, its GNSS port a
path that does not exist (nothing else is needed), the state file written as the client
writes it (drivers.gnss.corrections)."""

from __future__ import annotations

import sqlite3
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from helpers import WAIT_S, wait_until
from vcan.silproc import sil_overrides, sil_toml

from daemon.atomicfile import atomic_write
from daemon.cli.ctl import format_status
from daemon.config import load_config
from daemon.service.control_socket import send_request
from daemon.service.daemon import Service, run
from drivers.gnss.corrections import CorrectionState


def _state(state: str, reason: str | None, last_rtcm: float | None) -> CorrectionState:
    now = time.monotonic()
    return CorrectionState(
        state=state, reason=reason, detail=None if reason is None else f"{reason}: check X",
        caster="caster.example:2101/MNT", ntrip_version="2.0", since=now, published=now,
        last_rtcm=last_rtcm, rtcm_frames=12, rtcm_bytes=3400, rtcm_bad_crc=0, connects=1,
        gga_sent=3, gga_source="receiver", receiver_port="/dev/ttyUSB1",
        receiver_connected=True, receiver_write_timeouts=0,
        retry_in_s=None if reason is None else 30.0, pid=4242)


def test_status_and_telemetry_show_the_ntrip_client(tmp_path: Path) -> None:
    state_file = tmp_path / "ntrip-state.json"
    config = tmp_path / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(
        tmp_path, interface="virtual", channel=f"corr-{uuid.uuid4().hex}",
        gnss_port=tmp_path / "no-receiver",
        gnss={"corrections_state_file": str(state_file)})))
    service = Service(load_config(config), config_path=str(config))
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(run(service.cfg, service=service)),
                              daemon=True)
    thread.start()
    sock = tmp_path / "control.sock"

    def corrections() -> dict[str, Any]:
        return dict(send_request(sock, {"cmd": "status"}, timeout_s=10.0)["corrections"])

    try:
        wait_until("the control socket", sock.exists)
        shown = wait_until("absent", lambda: (c := corrections())["state"] == "absent" and c)
        assert shown["file"] == str(state_file)
        assert "is mowerd-ntrip running?" in format_status(
            send_request(sock, {"cmd": "status"}, timeout_s=10.0))

        atomic_write(state_file, _state("streaming", None, time.monotonic() - 0.5).to_json())
        shown = wait_until("streaming", lambda: (c := corrections())["state"] == "streaming" and c)
        assert shown["caster"] == "caster.example:2101/MNT" and shown["rtcm_frames"] == 12
        assert 0.4 <= shown["age_s"] < WAIT_S
        summary = format_status(send_request(sock, {"cmd": "status"}, timeout_s=10.0))
        assert "corrections  streaming caster.example:2101/MNT, last RTCM" in summary

        atomic_write(state_file, _state("waiting", "unauthorized", None).to_json())
        shown = wait_until("unauthorized", lambda: (c := corrections())["reason"] == "unauthorized"
                      and c)
        assert shown["state"] == "waiting" and shown["age_s"] is None
        summary = format_status(send_request(sock, {"cmd": "status"}, timeout_s=10.0))
        assert "waiting caster.example:2101/MNT (unauthorized, retry in" in summary
    finally:
        service.flags.stop = True
        thread.join(WAIT_S)
    assert result == [0]
    assert service.writer is not None
    with sqlite3.connect(service.writer.path) as db:
        rows = db.execute("SELECT code, detail FROM events WHERE kind = 'corrections' "
                          "ORDER BY t").fetchall()
    assert rows == [("streaming", ""), ("waiting", "unauthorized")]
