"""``mowerctl sil-live``: the real service against the plant, live, driven through its socket."""

from __future__ import annotations

from pathlib import Path

from helpers import wait_until
from live_sil import LiveSil


def test_sil_live_waits_for_start_follows_stops_and_ends_on_sigterm(tmp_path: Path) -> None:
    sil = LiveSil(tmp_path / "live", "--scenario", "straight")
    try:
        out = sil.output()
        assert f"control socket: {sil.socket}" in out
        status = sil.wait_ready()
        assert status["state"] == "IDLE" and status["active_path_id"]
        rows = sil.truth.update()
        assert rows and all(r["v_left"] == 0.0 and r["v_right"] == 0.0 for r in rows)

        assert sil.ask(cmd="start")["ok"]
        wait_until("the machine moving along the row", lambda: sil.status()["state"] ==
                   "FOLLOWING" and (sil.truth.last or {}).get("e", 0.0) > 0.5)
        assert sil.ask(cmd="stop")["ok"]
        wait_until("the machine at rest", lambda: sil.status()["state"] == "IDLE"
                   and abs((sil.truth.last or {}).get("vx", 1.0)) < 0.01)
    finally:
        code = sil.close()
    assert code == 0, sil.output()
    assert sil.db.is_file()  # the run went into telemetry
