"""Record an in-process SIL run, replay it: the same decisions at the same ticks, nothing sent."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import can
import pytest
import serial
from helpers import SIL_TOML
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.cli import main
from daemon.config import Config, load_config
from daemon.paths.codec import dump_path
from daemon.recording.replay import DecisionLog, ReplayBus, replay
from dbc import DBC_PATH
from drivers.recording import iter_can
from hil import scenarios
from hil.plant.gnss import GnssParams
from hil.plant.vehicle import PlantParams
from hil.sil import SilOptions, parse_faults, run_sil, sil_config

DROPOUT_T = 12.0
TICK = 0.02


@dataclasses.dataclass
class Recorded:
    directory: Path
    live: DecisionLog
    options: SilOptions
    scenario: scenarios.Scenario


def _record(directory: Path, fmt: str, duration_s: float, faults: list[str]) -> Recorded:
    options = SilOptions(seed=3, faults=parse_faults(faults), max_duration_s=duration_s,
                         record_dir=directory, record_format=fmt)
    live = DecisionLog()
    scenario = scenarios.straight()
    run_sil(load_config(SIL_TOML), scenario, PlantParams.g33(), options, observer=live)
    return Recorded(directory, live, options, scenario)


def replay_config(rec: Recorded) -> Config:
    """The config the SIL ran the core with (its plant's ENU origin, latency, antenna)."""
    o = rec.options
    gnss = dataclasses.replace(GnssParams(), fixed_sigma_m=o.gnss_sigma_m,
                               latency_s=o.gnss_latency_s, rate_hz=o.gnss_rate_hz,
                               hdt=o.dual_antenna)
    return sil_config(load_config(SIL_TOML), "replay", "replay", gnss)


@pytest.fixture(scope="module")
def dropout_blf(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    return _record(tmp_path_factory.mktemp("blf"), "blf", 20.0, [f"gnss-dropout@{DROPOUT_T}"])


@pytest.fixture(scope="module")
def dropout_log(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    return _record(tmp_path_factory.mktemp("log"), "log", 20.0, [f"gnss-dropout@{DROPOUT_T}"])


def _fault_time(transitions: list[dict], code: str) -> float:
    return next(t["t"] for t in transitions if t["fault"] == code)


@pytest.mark.parametrize("which", ["dropout_blf", "dropout_log"])
def test_replay_makes_the_live_decisions_at_the_same_ticks(request: pytest.FixtureRequest,
                                                           which: str) -> None:
    rec: Recorded = request.getfixturevalue(which)
    rep = replay(replay_config(rec), rec.directory, rec.directory, rec.scenario.path)
    live = rec.live.transitions
    assert [(t["from"], t["to"], t["fault"]) for t in rep.state_changes] == \
        [(t["from"], t["to"], t["fault"]) for t in live]
    assert [t["to"] for t in live] == ["ARMED", "FOLLOWING", "FAULT"]
    t_live = _fault_time(live, "GNSS_TIMEOUT")
    assert DROPOUT_T < t_live < DROPOUT_T + 1.0
    assert _fault_time(rep.state_changes, "GNSS_TIMEOUT") == pytest.approx(t_live, abs=TICK)
    assert rep.faults[0]["code"] == "GNSS_TIMEOUT"
    # the start is inferred from the recorded MOWERD_STATUS (10 Hz): at most one status late
    assert rep.operator[0]["cmd"] == "start" and rep.operator[0]["ok"]
    assert 0 <= rep.state_changes[0]["t"] - live[0]["t"] <= 0.1 + TICK
    assert rep.final_state == "FAULT"
    assert rep.xte is not None and rep.xte["samples"] > 400 and rep.xte["max_m"] < 0.2
    assert rep.counts["crc_errors"] == 0 and rep.counts["gnss_bad_checksum"] == 0
    assert rep.counts["gnss_sentences"] > 300 and rep.counts["internal_errors"] == 0


def test_start_at_reproduces_the_recorded_commands(dropout_blf: Recorded) -> None:
    live = dropout_blf.live.transitions
    rep = replay(replay_config(dropout_blf), dropout_blf.directory, dropout_blf.directory,
                 dropout_blf.scenario.path, start_at=[live[0]["t"]])
    assert [t["to"] for t in rep.state_changes] == [t["to"] for t in live]
    assert [t["t"] for t in rep.state_changes] == [t["t"] for t in live]  # to the tick
    track = rep.comparison["track_cmd"]
    assert track["ticks_compared"] == rep.ticks == rep.counts["recorded_tx"]["TRACK_CMD"]
    assert track["drive_mode_mismatches"] == 0
    assert track["left_max_abs_mps"] <= 0.005 and track["right_max_abs_mps"] <= 0.005
    state = rep.comparison["state"]
    assert state["mismatch_frames"] == 0 and state["status_frames_compared"] > 100
    assert [c["state"] for c in rep.recorded_state_changes] == \
        ["IDLE", "ARMED", "FOLLOWING", "FAULT"]


def test_replay_without_path_raises_the_same_condition(dropout_blf: Recorded) -> None:
    rep = replay(replay_config(dropout_blf), dropout_blf.directory, dropout_blf.directory)
    assert rep.path_id is None and rep.xte is None and rep.state_changes == []
    assert rep.operator and not rep.operator[0]["ok"]
    assert "no active path" in rep.operator[0]["error"]
    raised = [c["t"] for c in rep.conditions
              if c["code"] == "GNSS_TIMEOUT" and c["event"] == "raised" and c["t"] > 1.0]
    assert raised[0] == pytest.approx(_fault_time(dropout_blf.live.transitions,
                                                  "GNSS_TIMEOUT"), abs=TICK)
    intervals = rep.comparison["state"]["intervals"]
    assert intervals and intervals[0]["replayed"] == "IDLE"  # the real daemon was following
    assert rep.comparison["state"]["mismatch_frames"] > 100


def test_replay_sends_nothing_and_opens_no_bus(dropout_blf: Recorded,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    def no_wire(*_a: object, **_k: object) -> None:
        raise AssertionError("replay opened a bus or port")

    monkeypatch.setattr(can, "Bus", no_wire)
    monkeypatch.setattr(can.interface, "Bus", no_wire)
    monkeypatch.setattr(serial, "serial_for_url", no_wire)
    sent: list[int] = []
    send = ReplayBus.send
    monkeypatch.setattr(ReplayBus, "send",
                        lambda self, msg, now: sent.append(msg.arbitration_id) or send(self, msg,
                                                                                      now))
    rep = replay(replay_config(dropout_blf), dropout_blf.directory, dropout_blf.directory,
                 dropout_blf.scenario.path)
    would = rep.counts["would_send"]
    assert would["TRACK_CMD"] == rep.ticks  # one per tick, as the live loop
    assert would["MOWERD_STATUS"] == would["IMPLEMENT_CMD"] > 100
    assert len(sent) == sum(would.values())


def _cantools(*args: str, stdin: Path) -> subprocess.CompletedProcess[str]:
    """The venv's cantools, as an operator would run it on a recording."""
    cantools = Path(sys.executable).with_name("cantools")
    cmd = [str(cantools)] if cantools.exists() else [sys.executable, "-m", "cantools"]
    with stdin.open() as src:
        return subprocess.run([*cmd, *args], stdin=src, capture_output=True, text=True,
                              check=True, timeout=120, env={**os.environ, "MPLBACKEND": "Agg"})


def test_recorded_log_decodes_with_cantools(dropout_log: Recorded) -> None:
    log = next(dropout_log.directory.glob("can-*.log"))
    out = _cantools("decode", "--single-line", str(DBC_PATH), stdin=log).stdout
    track = [ln for ln in out.splitlines() if "TRACK_CMD(" in ln]
    n_recorded = sum(1 for m in iter_can(log) if m.arbitration_id == 0x100)
    assert len(track) == n_recorded > 500
    assert any("DriveMode: DRIVE" in ln for ln in track)
    assert any("DriveMode: STOP" in ln for ln in track)
    assert "MOWERD_STATUS(" in out and "TRACK_FB(" in out


def test_recorded_log_plots_with_cantools(dropout_log: Recorded, tmp_path: Path) -> None:
    log = next(dropout_log.directory.glob("can-*.log"))
    png = tmp_path / "speeds.png"
    run = _cantools("plot", str(DBC_PATH), "TRACK_CMD.LeftSpeed", "TRACK_FB.LeftSpeed",
                    "-o", str(png), stdin=log)
    assert "Failed to parse" not in run.stdout + run.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_json_and_text(dropout_log: Recorded, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    cfg = replay_config(dropout_log)
    toml = SIL_TOML.read_text()
    for key in ("origin_lat_deg", "origin_lon_deg", "origin_alt_m"):
        toml = re.sub(rf"^{key} = .*$", f"{key} = {getattr(cfg.gnss, key)!r}", toml, flags=re.M)
    (tmp_path / "c.toml").write_text(toml)
    (tmp_path / "p.json").write_bytes(dump_path(dropout_log.scenario.path))
    can_file = next(dropout_log.directory.glob("can-*.log"))
    gnss_file = next(dropout_log.directory.glob("gnss-*.bin"))
    args = ["replay", "--can", str(can_file), "--nmea", str(gnss_file), "--path",
            str(tmp_path / "p.json"), "--config", str(tmp_path / "c.toml")]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [f["code"] for f in doc["faults"]] == ["GNSS_TIMEOUT"]
    assert doc["faults"][0]["t"] == pytest.approx(
        _fault_time(dropout_log.live.transitions, "GNSS_TIMEOUT"), abs=TICK)
    assert set(doc["xte"]) == {"samples", "rms_m", "max_m", "p95_m"}
    assert doc["counts"]["can_frames"] == sum(1 for _ in iter_can(can_file))
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "FOLLOWING -> FAULT" in text and "xte while following" in text


@pytest.mark.parametrize("bad", ["missing", "nmea-magic", "blf-garbage", "suffix"])
def test_cli_unreadable_file_exits_2_naming_it(dropout_log: Recorded, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               bad: str) -> None:
    can_file = next(dropout_log.directory.glob("can-*.log"))
    gnss_file = next(dropout_log.directory.glob("gnss-*.bin"))
    named = tmp_path / {"missing": "can-none.log", "nmea-magic": "gnss-x-0000.bin",
                        "blf-garbage": "can-x.blf", "suffix": "can-x.txt"}[bad]
    if bad != "missing":
        named.write_bytes(b"\x00garbage\n" * 10)
    args = ["replay", "--can", str(named if bad != "nmea-magic" else can_file),
            "--nmea", str(named if bad == "nmea-magic" else gnss_file)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert str(named) in err and err.startswith("mowerctl replay: ")


def _damaged(src: Path, dst: Path, keep: float, garbles: list[tuple[float, int]],
             limit: int = 60_000) -> None:
    data = bytearray(src.read_bytes()[:limit])
    data = data[:int(len(data) * keep)]
    for where, value in garbles:
        if data:
            data[min(int(where * len(data)), len(data) - 1)] = value
    dst.write_bytes(bytes(data))


@pytest.mark.parametrize("which", ["dropout_blf", "dropout_log"])
def test_damaged_recordings_never_raise(request: pytest.FixtureRequest, which: str) -> None:
    rec: Recorded = request.getfixturevalue(which)
    can_src = next(p for p in rec.directory.iterdir() if p.name.startswith("can-"))
    gnss_src = next(rec.directory.glob("gnss-*.bin"))
    garbles = st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=12)

    @settings(max_examples=12, deadline=None)  # seeded by the profile (tests/conftest.py)
    @given(keep_can=st.floats(0, 1), keep_gnss=st.floats(0, 1), can_garbles=garbles,
           gnss_garbles=garbles)
    def check(keep_can: float, keep_gnss: float, can_garbles: list, gnss_garbles: list) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            can_file, gnss_file = Path(tmp) / can_src.name, Path(tmp) / gnss_src.name
            _damaged(can_src, can_file, keep_can, can_garbles)
            _damaged(gnss_src, gnss_file, keep_gnss, gnss_garbles)
            out = io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
                code = main(["replay", "--can", str(can_file), "--nmea", str(gnss_file),
                             "--json"])
            assert code in (0, 2)
            if code == 0:
                counts = json.loads(out.getvalue())["counts"]
                assert counts["internal_errors"] == 0
                assert counts["can_frames"] >= counts["can_input_frames"]

    check()


def test_loop_overruns_replay_from_the_recorded_tick_spacing(tmp_path: Path) -> None:
    rec = _record(tmp_path, "blf", 10.0, ["loop-overrun@5+2"])
    rep = replay(replay_config(rec), rec.directory, rec.directory, rec.scenario.path)
    live = rec.live.transitions
    assert live[-1]["fault"] == "LOOP_OVERRUN"
    assert [(t["to"], t["fault"]) for t in rep.state_changes] == \
        [(t["to"], t["fault"]) for t in live]
    assert rep.state_changes[-1]["t"] == pytest.approx(live[-1]["t"], abs=1e-3)
    assert rep.comparison["track_cmd"]["ticks_compared"] == rep.ticks
