"""``mowerctl sim``: the JSON summary contract, every fault kind, bad arguments (exit 2)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from daemon.cli import main
from daemon.cli.sim import DEFAULT_CONFIG
from hil.plant.injection import DISTURBANCES
from hil.sil import SIM_FAULTS

SUMMARY_KEYS = {"scenario", "controller", "completed", "stop_reason", "duration_s", "xte_rms_m",
                "xte_max_m", "xte_p95_m", "heading_rms_deg", "steady_xte_rms_m",
                "steady_speed_mps", "mean_speed_mps", "chattering", "time_saturated_s",
                "recovery", "push_recovery", "turn_deviation", "faults"}
METRICS = ("xte_rms_m", "xte_max_m", "xte_p95_m", "heading_rms_deg", "steady_xte_rms_m",
           "steady_speed_mps", "mean_speed_mps", "chattering", "time_saturated_s")
FAULT_KINDS = tuple(k for k in SIM_FAULTS if k not in DISTURBANCES)


def sim_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["sim", "--scenario", "straight", "--json", *args]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out  # one JSON object, nothing else on stdout
    return json.loads(out[0])


def test_json_summary_of_a_completed_run(capsys: pytest.CaptureFixture[str]) -> None:
    s = sim_json(capsys, "--speed", "1.0", "--controller", "stanley")
    assert set(s) >= SUMMARY_KEYS
    assert s["scenario"] == "straight" and s["controller"] == "stanley"
    assert s["completed"] is True and s["stop_reason"] == "finished" and s["faults"] == []
    assert 60.0 <= s["duration_s"] <= 90.0  # 60 m at 1 m/s, plus start, ramps, approach
    for key in METRICS:
        assert isinstance(s[key], float) and s[key] >= 0.0, key
    assert s["xte_max_m"] >= s["xte_p95_m"] and s["xte_max_m"] < 0.5
    assert s["steady_xte_rms_m"] <= s["xte_rms_m"]  # the start is left out
    assert s["steady_speed_mps"] >= 0.9  # of the 1.0 m/s asked
    assert s["recovery"]["recovered"] and s["recovery"]["time_s"] == 0.0  # started on the line
    assert s["push_recovery"] is None


@pytest.mark.parametrize("adapter", ["odrive", "vesc"])
def test_tracks_runs_the_adapter_against_its_device_model(
        adapter: str, capsys: pytest.CaptureFixture[str]) -> None:
    s = sim_json(capsys, "--tracks", adapter, "--speed", "1.0", "--fault", "feedback-loss@8")
    assert s["completed"] is False and s["stop_reason"] != "timeout"
    (fault,) = s["faults"]
    assert fault["kind"] == "feedback-loss" and 0.0 < fault["stopped_after_s"] <= 1.0


def test_tracks_checks_the_adapter_against_the_config(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The field example drives the native controller and sets no drivetrain: --tracks vesc
    on it is refused with the key to set, not a run on a NaN speed scale."""
    field = DEFAULT_CONFIG.with_name("field-g33.toml")
    assert main(["sim", "--scenario", "straight", "--config", str(field), "--tracks",
                 "vesc"]) == 2
    err = capsys.readouterr().err
    assert f"config {field} with --tracks vesc:" in err
    assert "tracks.drivetrain.gear_ratio: required with tracks.adapter = 'vesc'" in err


def test_json_reports_the_recovery_from_a_push(capsys: pytest.CaptureFixture[str]) -> None:
    s = sim_json(capsys, "--speed", "1.0", "--fault", "lateral-push@20+1")
    assert s["completed"] is True and s["faults"][0]["stopped_after_s"] is None
    push = s["push_recovery"]
    assert push["recovered"] and 1.0 < push["time_s"] < 10.0
    assert 0.05 < push["peak_m"] < 0.5 and push["iae_m_s"] > 0.0


@pytest.fixture(scope="module")
def stop_policy_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bundled SIL config with rtk.policy = "stop", so a degraded fix ends the run too."""
    text = DEFAULT_CONFIG.read_text()
    assert 'policy = "creep"' in text
    path = tmp_path_factory.mktemp("cfg") / "sil-stop.toml"
    path.write_text(text.replace('policy = "creep"', 'policy = "stop"'))
    return path


EXPECTED_STOP = {
    "gnss-dropout": "GNSS_TIMEOUT",
    "rtk-float": "RTK_LOST",
    "rtk-single": "RTK_LOST",
    "gnss-no-fix": "RTK_LOST",  # quality 0 while the last position is still fresh
    "gnss-position-frozen": "NO_PROGRESS",  # the tracks move, the estimate does not
    "correction-loss": "CORRECTION_AGE",
    "imu-timeout": "IMU_TIMEOUT",
    "imu-frozen": "IMU_COUNTER",  # a repeated counter (a WitMotion sensor: repeated readings)
    "feedback-loss": "TRACK_FB_TIMEOUT",
    "motor-overcurrent": "MOTOR_OVERCURRENT",
    "motor-stall": "MOTOR_STALL",
    "motor-overtemp": "MOTOR_OVERTEMP",
    "can-bus-off": "IMU_TIMEOUT",  # the daemon's inputs go stale; IMU (50 ms) first
    "estop": "ESTOP",
    "loop-overrun": "LOOP_OVERRUN",
    "loop-stall": "MOTOR_CMD_TIMEOUT",  # the motor controller timed out during the stall
}


def test_every_fault_kind_has_an_expectation() -> None:
    assert set(EXPECTED_STOP) == set(FAULT_KINDS)


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_each_fault_kind_is_accepted_and_stops(kind: str, stop_policy_config: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    s = sim_json(capsys, "--config", str(stop_policy_config), "--fault", f"{kind}@3")
    assert s["completed"] is False
    assert s["stop_reason"] == EXPECTED_STOP[kind]
    (fault,) = s["faults"]
    assert set(fault) == {"kind", "t", "injected", "stopped_after_s"}
    assert fault["kind"] == kind and fault["t"] == 3.0 and fault["injected"] is True
    # at rest after the injection: within the row's limit plus the 1 s stop (correction age:
    # the 5 s limit minus the age the corrections had when they stopped)
    limit = 5.0 if kind == "correction-loss" else 1.0
    assert fault["stopped_after_s"] is not None and 0.0 < fault["stopped_after_s"] <= limit + 1.0
    assert s["duration_s"] < 3.0 + limit + 1.0 + 2.5  # the run ends once at rest


def test_fault_kinds_are_listed_in_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--help"])
    assert exc.value.code == 0
    out = "".join(capsys.readouterr().out.split())  # argparse wraps lines at hyphens
    for kind in SIM_FAULTS:
        assert kind in out


@pytest.mark.parametrize(("args", "message"), [
    (["--fault", "volcano@3"], "unknown kind 'volcano'"),
    (["--fault", "imu-timeout"], "expected KIND@T[+DUR]"),
    (["--fault", "imu-timeout@soon"], "T and DUR must be seconds"),
    (["--fault", "imu-timeout@-1"], "need T >= 0 and DUR > 0"),
    (["--fault", "imu-timeout@1+0"], "need T >= 0 and DUR > 0"),
    (["--fault", "imu-timeout@nan"], "need T >= 0 and DUR > 0"),
    (["--speed", "9"], "--speed 9.0: allowed range [0.05, 3.0] m/s"),
    (["--speed", "2.0"], "above the track speed limit 1.5 m/s"),
    (["--path", "/nonexistent/path.json"], "cannot read path file /nonexistent/path.json"),
])
def test_bad_arguments_exit_2_with_a_message(args: list[str], message: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "straight", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("mowerctl sim: ") and message in captured.err


def test_bad_config_exits_2_naming_the_key(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_CONFIG.read_text().replace("rate_hz = 50.0", "rate_hz = 500.0"))
    assert main(["sim", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "rate_hz" in err


@pytest.mark.parametrize("args", [
    ["--scenario", "moon"], ["--controller", "magic"], ["--seed", "abc"], ["--speed", "fast"],
    ["--bogus"], ["--tracks", "canopen-by-mistake"],
])
def test_argparse_errors_exit_2(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sim", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and args[0] in err


def test_a_fault_it_did_not_stop_for_has_no_stop_time(capsys: pytest.CaptureFixture[str]) -> None:
    """rtk.policy "creep": the run finishes; its end is no stop "after" the fault."""
    assert main(["sim", "--scenario", "straight", "--json", "--speed", "1.0", "--fault",
                 "rtk-float@10+5"]) == 0
    out, err = capsys.readouterr()
    s = json.loads(out)
    assert s["completed"] is True and s["stop_reason"] == "finished"
    assert s["faults"] == [{"kind": "rtk-float", "t": 10.0, "injected": True,
                            "stopped_after_s": None}]
    assert err == ""


def test_a_fault_after_the_end_of_the_run_is_a_warning(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    assert main(["sim", "--scenario", "straight", "--json", "--speed", "1.0", "--fault",
                 "imu-timeout@1000"]) == 0
    out, err = capsys.readouterr()
    s = json.loads(out)
    assert s["completed"] is True
    assert s["faults"] == [{"kind": "imu-timeout", "t": 1000.0, "injected": False,
                            "stopped_after_s": None}]
    assert err.startswith("mowerctl sim: warning: --fault imu-timeout@1000 was never injected:"
                          " the run ended at ")
    assert main(["sim", "--scenario", "straight", "--speed", "1.0", "--fault",
                 "imu-timeout@1000"]) == 0
    assert "imu-timeout at 1000 s: never injected" in capsys.readouterr().out


@pytest.fixture
def no_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if the simulation is started: the checks must come before the run."""
    import hil.sil

    def run_sil(*args: object, **kwargs: object) -> None:
        raise AssertionError("the run started")

    monkeypatch.setattr(hil.sil, "run_sil", run_sil)


def _unusable_outputs(tmp_path: Path) -> list[tuple[list[str], str]]:
    a_file = tmp_path / "exists.txt"
    a_file.write_text("not a directory\n")
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not an SQLite database" * 100)
    return [
        (["--db", str(tmp_path / "missing" / "dir" / "t.sqlite")], "--db "),
        (["--db", str(junk)], "not a database"),
        (["--db", str(tmp_path)], "--db "),  # a directory
        (["--record", str(a_file)], f"--record {a_file}: exists and is not a directory"),
        (["--report", str(a_file)], f"--report {a_file}: exists and is not a directory"),
        (["--report", str(a_file / "sub")], f"--report {a_file / 'sub'}: cannot write there"),
    ]


def test_unusable_outputs_exit_2_before_the_run(tmp_path: Path, no_run: None,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    for args, message in _unusable_outputs(tmp_path):
        assert main(["sim", "--scenario", "straight", *args]) == 2, args
        out, err = capsys.readouterr()
        assert out == "" and err.startswith("mowerctl sim: ") and message in err, (args, err)
        assert len(err.splitlines()) == 1, err


def test_outputs_are_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The checks leave good outputs alone: db, recording and report of a short run."""
    db, record, report = tmp_path / "t.sqlite", tmp_path / "rec", tmp_path / "a" / "report"
    assert main(["sim", "--scenario", "straight", "--json", "--speed", "1.0", "--fault",
                 "estop@3", "--db", str(db), "--record", str(record), "--report",
                 str(report)]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["stop_reason"] == "ESTOP" and err == ""
    assert {p.suffix for p in record.iterdir()} == {".bin", ".log"}
    assert (report / "summary.json").exists() and (report / "path.png").exists()
    rows = (report / "truth.csv").read_text().splitlines()
    assert rows[0] == "t,e,n,heading,speed,xte,heading_err,est_e,est_n"
    last = [float(x) for x in rows[-1].split(",")]  # the estimate exists by the end
    assert math.hypot(last[1] - last[7], last[2] - last[8]) < 0.1  # truth vs estimate
    assert len(rows) > 100
    from daemon.telemetry.store import open_store
    with open_store(db) as store:
        run = store.run(1)
    assert run is not None and run["path_id"] == "scenario-straight"
