"""The mowerd service (daemon.service.daemon) in a thread, against the in-process plant loop
(the rig of service_rig.py): readiness, watchdog, run, stop, reload, restart, recording."""

from __future__ import annotations

import gc
import re
import uuid
from pathlib import Path

import pytest
from helpers import WAIT_S, wait_until
from service_rig import Rig, ready_to_start, running_rig, upload, wait_fix
from vcan.silproc import sil_overrides, sil_toml, straight_path

from daemon.cli.ctl import format_status
from daemon.config import load_config
from daemon.service import daemon as service_module
from daemon.service.daemon import Service, freeze_heap, run
from daemon.telemetry.store import open_store
from hil.live import serve, start_plant


def test_ready_watchdog_run_and_controlled_stop(rig: Rig) -> None:
    r = rig
    status = ready_to_start(r)
    assert status["ok"] and status["state"] == "IDLE" and status["active_path_id"] is None
    assert status["loop"]["rate_hz"] == pytest.approx(50.0)
    assert status["loop"]["frames"] > 0 and status["telemetry"]["healthy"] is True
    assert status["gnss"]["connected"] is True
    wait_until("WATCHDOG=1", lambda: "WATCHDOG=1" in r.notes)
    assert r.notes.index("READY=1") < r.notes.index("WATCHDOG=1")

    assert r.ask(cmd="start")["ok"] is False  # no path yet
    reply = upload(r, straight_path(30.0))
    assert reply["ok"], reply
    assert r.ask(cmd="status")["active_path_id"] == reply["path"]["path_id"]
    start = r.ask(cmd="start")
    assert start["ok"], start
    wait_until("FOLLOWING", lambda: r.state() == "FOLLOWING")
    wait_until("the machine moving", lambda: (row := r.truth.last) is not None and row["e"] > 0.5)
    path_id = reply["path"]["path_id"]
    summary = format_status(r.ask(cmd="status"))  # mowerctl status, from a real reply
    assert len(summary.splitlines()) <= 10, summary
    for row in (r"state\s+FOLLOWING$", r"fix\s+RTK fixed \(4\)", r"pose\s+e \d",
                rf"path\s+{path_id}, progress \d+\.\d %, cross-track [-+]\d",
                r"speeds\s+\d\.\d\d m/s, tracks commanded L \+\d", r"deck\s+(on|off)$",
                r"loop\s+50 Hz, iteration p99", r"telemetry\s+ok$"):
        assert re.search(row, summary, re.MULTILINE), (row, summary)

    # SIGHUP while FOLLOWING: refused, nothing changes.
    r.service.flags.reload = True
    wait_until("the reload refusal", lambda: r.ask(cmd="status")["service"]["reloads_refused"] == 1)
    status = r.ask(cmd="status")
    assert status["state"] == "FOLLOWING" and status["service"]["reloads"] == 0
    # An upload while FOLLOWING is refused with the reason; the active path stays.
    refused = upload(r, straight_path(12.0, name="other"))
    assert refused["ok"] is False and "FOLLOWING" in refused["error"]
    assert r.ask(cmd="status")["active_path_id"] == reply["path"]["path_id"]

    # SIGTERM: controlled stop, then exit 0 with the tracks commanded to rest.
    r.service.flags.stop = True
    r.thread.join(WAIT_S)
    assert r.result == [0]
    assert "STOPPING=1" in r.notes
    assert r.service.core is not None
    cmd = r.service.core.tracks.last
    assert (cmd.left_mps, cmd.right_mps, cmd.mode.name) == (0.0, 0.0, "STOP")
    assert r.service.core.sm.state.name == "IDLE"
    assert not (r.tmp / "control.sock").exists()
    assert r.service.writer is not None
    with open_store(r.service.writer.path) as store:  # the same id as paths and status
        assert [store.run(i)["path_id"] for i in store.run_ids()] == [reply["path"]["path_id"]]


def test_sigterm_exits_only_once_the_sent_command_is_at_rest(rig: Rig) -> None:
    """The at-rest check reads what went to the bus (after the slew limit), not what the
    core asked for: a slow loop (dt clamped by the commander) lags the ramp, and mowerd
    once exited with its last TRACK_CMD still (STOP, 0, 0.063) (seen in the VM tier)."""
    r = rig
    wait_fix(r)
    assert upload(r, straight_path(30.0))["ok"]
    assert r.ask(cmd="start")["ok"]
    wait_until("the machine moving", lambda: (row := r.truth.last) is not None and row["e"] > 0.5)
    core = r.service.core
    assert core is not None
    core.tracks.commander.max_dt_s = 0.008  # the slew lags the stop ramp: ~25 periods against ~10
    r.service.flags.stop = True
    r.thread.join(WAIT_S)
    assert r.result == [0]
    sent = core.tracks.last
    assert (sent.left_mps, sent.right_mps, sent.mode.name) == (0.0, 0.0, "STOP")


def test_freeze_heap_takes_what_lives_out_of_the_cyclic_gc() -> None:
    keep = [[i] for i in range(1000)]  # tracked objects alive now
    freeze_heap()
    try:
        walked = {id(o) for o in gc.get_objects()}  # every generation the GC walks
        assert id(keep) not in walked and not any(id(x) in walked for x in keep)
    finally:
        gc.unfreeze()


def test_the_loop_freezes_the_start_up_heap(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    monkeypatch.setattr(service_module, "freeze_heap", lambda: calls.append(1))
    with running_rig(tmp_path, monkeypatch) as r:
        wait_until("READY=1", lambda: "READY=1" in r.notes)
        wait_until("the loop running", lambda: r.ask(cmd="status")["loop"]["frames"] > 0)
    assert calls == [1]  # once, before the first iteration


def test_sighup_reload_when_idle_validates(rig: Rig) -> None:
    r = rig
    wait_until("READY=1", lambda: "READY=1" in r.notes)
    assert upload(r, straight_path(10.0))["ok"]
    good = r.config.read_text()
    # A bad config is refused and the old one stays.
    r.config.write_text(good.replace("rate_hz = 50.0", "rate_hz = 5000.0"))
    r.service.flags.reload = True
    wait_until("the refusal", lambda: r.ask(cmd="status")["service"]["reloads_refused"] == 1)
    assert r.ask(cmd="status")["loop"]["rate_hz"] == pytest.approx(50.0)
    # A valid one is applied; the active path is loaded again, the state is IDLE.
    r.config.write_text(good.replace("rate_hz = 50.0", "rate_hz = 40.0"))
    r.service.flags.reload = True
    # the control process hands the re-validated path over after the reload: wait for it
    status = wait_until("the reload", lambda: (s := r.ask(cmd="status"))["service"]["reloads"] == 1
                        and s["active_path_id"] is not None and s)
    assert status["loop"]["rate_hz"] == pytest.approx(40.0)
    assert status["state"] == "IDLE" and status["active_path_id"] is not None


def test_restarted_service_loads_the_active_path_but_stays_idle(rig: Rig) -> None:
    r = rig
    wait_until("READY=1", lambda: "READY=1" in r.notes)
    path_id = upload(r, straight_path(10.0))["path"]["path_id"]
    r.service.flags.stop = True
    r.thread.join(WAIT_S)
    assert r.result == [0]
    again = Service(load_config(r.config), config_path=str(r.config))
    again.open()
    try:
        assert again.core is not None and again.core.path is not None
        assert again.core_path_id == path_id
        assert again.core.sm.state.name == "IDLE"
    finally:
        again.close()


def test_startup_failure_is_named(tmp_path: Path) -> None:
    config = tmp_path / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(tmp_path, interface="socketcan",
                                             channel="no-such-can9", gnss_port=tmp_path / "x")))
    service = Service(load_config(config))
    assert run(service.cfg, service=service) == 1
    assert service.bus is not None and not service.bus.healthy
    assert not (tmp_path / "control.sock").exists()


def test_recording_enabled_records_can_frames_and_gnss_bytes(tmp_path: Path) -> None:
    """``[recording] enabled``: the service records every frame and the raw GNSS bytes."""
    from drivers.recording import iter_can, iter_gnss_bytes

    channel = f"svc-{uuid.uuid4().hex}"
    pty = tmp_path / "gnss.pty"
    plant, plant_stop = start_plant(channel, pty, "--hdt", "--seed", "4")
    config = tmp_path / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(
        tmp_path, interface="virtual", channel=channel, gnss_port=pty,
        recording={"enabled": True, "format": "log", "directory": "rec"},
        telemetry={"enabled": False})))
    service = Service(load_config(config), config_path=str(config))
    thread, _ = serve(service)
    try:
        wait_until("GNSS bytes read", lambda: service.tap is not None
                   and service.tap.counters.gnss_bytes > 0 and service.tap.counters.can_frames > 50)
    finally:
        service.flags.stop = True
        thread.join(WAIT_S)
        plant_stop.set()
        plant.join(WAIT_S)
    rec = tmp_path / "state" / "rec"
    ids = {m.arbitration_id for m in iter_can(rec)}
    assert {0x100, 0x101, 0x110} <= ids  # TRACK_CMD sent, TRACK_FB and IMU received
    assert b"GGA" in b"".join(data for _t, data in iter_gnss_bytes(rec))
