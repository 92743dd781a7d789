"""mowerctl export / report: formats, units in names, NULL and infinity, selection, errors."""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.cli import main
from daemon.cli.export import parse_time
from daemon.config import TelemetryConfig
from daemon.telemetry import TelemetryStore, TrackSample, open_store
from daemon.telemetry.export import TABLES, write_export
from daemon.telemetry.vibration import analyse_window

NOW = 1.8e9


def make_db(path: Path) -> Path:
    import numpy as np

    cfg = replace(TelemetryConfig(), fuel_settle_window_s=2.0)
    with TelemetryStore.open(path, cfg) as store, store.transaction():
        for run_id, wall in ((1, NOW), (2, NOW + 7200)):
            store.insert_run(run_id, f"path,{run_id}", "fsmc", 100.0, wall,
                             ([0.0, 5.0, 5.0], [0.0, 0.0, 5.0]))
            store.insert_samples(
                TrackSample(100.0 + i * 0.1, 0.05 * i, 0.0, 0.0, 0.5, 0.01, -0.02, 0.05 * i,
                            0.5, 0.5, None if i == 3 else 0.49, 0.51, 4 if i < 50 else 5,
                            None if i % 10 == 0 else 1.5).row(run_id) for i in range(100))
            store.insert_events([(run_id, 103.0, "fault", "OFF_PATH", 'xte "0.6" m, left')])
            store.insert_fuel([(run_id, 100.0 + i, 0.3 - 0.001 * i, 1, int(i < 3 or i > 6))
                               for i in range(10)])
            t = np.arange(0, 2.0, 0.01)
            accel = np.column_stack([0 * t, 0 * t, 9.8 + np.sin(2 * np.pi * 20 * t)])
            store.insert_vibration(run_id, analyse_window(100 + t, accel, 100.0, 64))
            store.finish_run(run_id, 110.0, "finished", None, 0)
    return path


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return make_db(tmp_path / "t.sqlite")


def export(db: Path, *args: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["export", "--db", str(db), *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_track_csv_has_units_and_empty_fields_for_nulls(db: Path, capsys) -> None:
    code, out, _ = export(db, "--run", "1", "--what", "track", capsys=capsys)
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == 100
    assert {"t_s", "e_m", "xte_m", "left_cmd_mps", "corr_age_s"} <= set(rows[0])
    assert rows[0]["t_s"] == "0.000" and float(rows[5]["e_m"]) == pytest.approx(0.25)
    assert rows[3]["left_fb_mps"] == "" and rows[0]["corr_age_s"] == ""
    assert rows[1]["corr_age_s"] == "1.50" and rows[60]["fix_quality"] == "5"


def test_track_json_lines_match_csv(db: Path, capsys) -> None:
    _, out_csv, _ = export(db, "--what", "track", capsys=capsys)
    _, out_json, _ = export(db, "--what", "track", "--format", "json", capsys=capsys)
    rows_csv = list(csv.DictReader(io.StringIO(out_csv)))
    rows_json = [json.loads(line) for line in out_json.splitlines()]
    assert len(rows_json) == len(rows_csv) == 200
    for c, j in zip(rows_csv, rows_json, strict=True):
        for k, v in j.items():
            assert (c[k] == "") if v is None else float(c[k]) == pytest.approx(v)


def test_runs_and_faults_quote_text(db: Path, capsys) -> None:
    _, out, _ = export(db, "--what", "runs", capsys=capsys)
    runs = list(csv.DictReader(io.StringIO(out)))
    assert [r["path_id"] for r in runs] == ["path,1", "path,2"]
    assert runs[0]["duration_s"] == "10.000" and runs[0]["start_utc"].endswith("Z")
    assert float(runs[0]["mean_vibration_hz"]) == pytest.approx(20.0, abs=1.0)
    _, out, _ = export(db, "--what", "faults", "--format", "json", "--run", "2", capsys=capsys)
    (fault,) = [json.loads(line) for line in out.splitlines()]
    assert fault == {"run_id": 2, "t_s": 3.0, "kind": "fault", "code": "OFF_PATH",
                     "detail": 'xte "0.6" m, left'}


def test_since_until_select_runs_by_start_time(db: Path, capsys) -> None:
    _, out, _ = export(db, "--what", "fuel", "--since", "2027-01-15T09:00", capsys=capsys)
    rows = list(csv.DictReader(io.StringIO(out)))
    assert {r["run_id"] for r in rows} == {"2"} and len(rows) == 10
    _, out, _ = export(db, "--what", "vibration", "--until", str(NOW + 1), capsys=capsys)
    assert [r["run_id"] for r in csv.DictReader(io.StringIO(out))] == ["1"]


def test_output_file_is_written_atomically(db: Path, tmp_path: Path, capsys) -> None:
    target = tmp_path / "out.csv"
    target.write_text("old")
    code, out, _ = export(db, "--what", "runs", "-o", str(target), capsys=capsys)
    assert code == 0 and out == ""
    assert target.read_text().startswith("run_id,path_id")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.csv")]


@pytest.mark.parametrize("args, message", [
    (["--run", "99", "--what", "track"], "no run 99"),
    (["--run", "1", "--since", "0", "--what", "track"], "cannot be combined"),
])
def test_bad_selection_exits_2(db: Path, args: list[str], message: str, capsys) -> None:
    code, _, err = export(db, *args, capsys=capsys)
    assert code == 2 and message in err


def test_missing_db_exits_2(tmp_path: Path, capsys) -> None:
    code, _, err = export(tmp_path / "none.sqlite", "--what", "runs", capsys=capsys)
    assert code == 2 and "no such telemetry database" in err
    assert main(["report", "--db", str(tmp_path / "none.sqlite"), "--run", "1", "-o",
                 str(tmp_path / "r")]) == 2


# SQLite renders REALs with 15 significant digits: near DBL_MAX that rounds up to inf
finite_or_not = st.one_of(st.none(), st.floats(min_value=-1e300, max_value=1e300),
                          st.sampled_from([math.inf, -math.inf]))


@settings(max_examples=30, deadline=None)
@given(st.lists(finite_or_not, min_size=11, max_size=11),
       st.one_of(st.none(), st.integers(-(2**40), 2**40)), finite_or_not,
       st.one_of(st.none(), st.integers(0, 1)), st.lists(finite_or_not, min_size=2, max_size=2))
def test_any_values_export_as_parseable_csv_and_json(floats, fix, age, deck, estimator) -> None:
    values = [*floats, fix, age, deck, *estimator]  # ..., deck_on, heading_std, lateral_velocity
    with TelemetryStore.open(":memory:") as store:
        with store.transaction():
            store.insert_run(1, "p", "c", 0.0, NOW, None)
            store.insert_samples([(1, 0.0, *values)])
        columns = TABLES["track"].columns[2:]
        buf = io.StringIO()
        assert write_export(store, "track", "json", buf) == 1
        row_json = json.loads(buf.getvalue())
        buf = io.StringIO()
        assert write_export(store, "track", "csv", buf) == 1
        (row_csv,) = list(csv.DictReader(io.StringIO(buf.getvalue())))
        for col, v in zip(columns, values, strict=True):
            tol = 10.0 ** -col.decimals if col.kind == "real" else 0
            got_json, got_csv = row_json[col.name], row_csv[col.name]
            if v is None:
                assert got_json is None and got_csv == ""
            elif not math.isfinite(v):
                assert got_json is None and float(got_csv) == v
            else:
                assert got_json == pytest.approx(v, rel=1e-12, abs=tol)
                assert float(got_csv) == pytest.approx(v, rel=1e-12, abs=tol)


def test_report_writes_plots_and_summary(db: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    assert main(["report", "--db", str(db), "--run", "1", "-o", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"path.png", "tracking_errors.png", "track_speeds.png", "fix_quality.png",
                     "fuel_level.png", "vibration_spectrum.png", "summary.json"}
    assert all((out / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names - {
        "summary.json"})
    summary = json.loads((out / "summary.json").read_text())
    assert summary["T_s"] == pytest.approx(10.0)
    assert summary["distance_m"] == pytest.approx(4.95)
    # H1 = median(0.300, 0.299, 0.298): first 2 s, stationary; H2 = median(0.293, 0.292, 0.291)
    assert summary["fuel_h1_m"] == pytest.approx(0.299)
    assert summary["fuel_h2_m"] == pytest.approx(0.292)
    assert summary["G_percent"] == pytest.approx(0.007 / 0.32 * 100)
    assert summary["mean_vibration_hz"] == pytest.approx(20.0, abs=1.0)
    with open_store(db) as store:
        assert store.planned_path(1) is not None


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=40))
def test_time_arguments_parse_or_fail_cleanly(text: str) -> None:
    try:
        value = parse_time(text)
    except argparse.ArgumentTypeError as exc:
        assert "epoch seconds or ISO 8601" in str(exc)
    else:
        assert math.isfinite(value)


def test_time_arguments_accept_epoch_and_iso() -> None:
    assert parse_time("1800000000") == 1.8e9
    assert parse_time("2027-01-15T08:00:00Z") == NOW
    assert parse_time("2027-01-15T09:00:00+01:00") == NOW
    assert parse_time("2027-01-15T08:00") == NOW  # UTC when no zone is given
    for bad in ("nan", "inf", "yesterday", "2027-13-01"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_time(bad)
