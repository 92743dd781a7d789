"""mowerd --check-config, the shipped examples, the generated reference, config fuzzing."""

from __future__ import annotations

import sys
import tempfile
import tomllib
import types
from collections.abc import Callable
from pathlib import Path

import pytest
import structlog
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import daemon.service
from daemon import config_docs
from daemon.config import Config, ConfigError, describe, load_config
from daemon.mqtt.config import MqttConfig, load_mqtt_config
from daemon.ntrip.config import NtripConfig, load_ntrip_config
from daemon.service.main import main

EXAMPLES = sorted(p for p in config_docs.EXAMPLES_DIR.glob("*.toml")  # mowerd's; ntrip.toml
                  if config_docs.EXAMPLES[p.name].config is Config)  # is mowerd-ntrip's
KEYS = [key for key, *_ in describe()]


def _flatten(doc: dict, prefix: str = "") -> set[str]:
    out: set[str] = set()
    for k, v in doc.items():
        out |= _flatten(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}"}
    return out


def _check(tmp_path: Path, text: str, capsys) -> tuple[int, list[str]]:
    path = tmp_path / "mower.toml"
    path.write_text(text)
    rc = main(["--check-config", str(path)])
    return rc, capsys.readouterr().err.splitlines()


def test_two_examples_ship() -> None:
    assert {p.name for p in EXAMPLES} == {"field-g33.toml", "sil.toml"}


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_validates_and_lists_every_key_with_a_comment(path: Path, capsys) -> None:
    assert main(["--check-config", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"{path}: ok"
    text = path.read_text()
    assert _flatten(tomllib.loads(text)) == set(KEYS)
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.startswith("#"):
            assert lines[i - 1].startswith("# "), f"{path.name}:{i + 1} has no comment"


def test_field_example_is_the_paper_machine() -> None:
    cfg = load_config(config_docs.EXAMPLES_DIR / "field-g33.toml")
    v = cfg.vehicle
    assert (v.track_length_m, v.track_gauge_m, v.min_turn_radius_m) == (0.60, 0.75, 2.0)
    assert v.max_track_speed_mps == 1.5 and cfg.control.max_yaw_rate_rps == 0.2
    assert (cfg.can.interface, cfg.can.channel) == ("socketcan", "can0")


def test_sil_example_uses_vcan_and_tmp() -> None:
    cfg = load_config(config_docs.EXAMPLES_DIR / "sil.toml")
    assert (cfg.can.interface, cfg.can.channel) == ("socketcan", "vcan0")
    assert cfg.files.state_dir.startswith("/tmp/") and cfg.gnss.port.startswith("/tmp/")


def test_generated_files_are_up_to_date() -> None:
    assert config_docs.main(["--check"]) == 0, "run: python -m daemon.config_docs"
    doc = config_docs.DOC_PATH.read_text()
    for key in KEYS:
        assert f"| `{key}` |" in doc


@pytest.mark.parametrize(("text", "expected"), [
    ("[vehicle]\ngauge = 1.0\n", "vehicle.gauge: unknown key"),
    ("[vehicles]\n", "vehicles: unknown key"),
    ("[timeouts]\nimu_s = 'fast'\n", "timeouts.imu_s: expected a number"),
    ("[loop]\noverrun_streak_limit = 2.5\n", "loop.overrun_streak_limit: expected an integer"),
    ("[telemetry]\nenabled = 1\n", "telemetry.enabled: expected true or false"),
    ("[vehicle]\nmax_track_speed_mps = 9.0\n",
     "vehicle.max_track_speed_mps: 9.0 is outside the allowed range [0.05, 3.0]"),
    ("[vehicle]\nmax_accel_mps2 = inf\n", "vehicle.max_accel_mps2: must be a finite number"),
    ("[can]\ninterface = 'socketcn'\n", "can.interface: 'socketcn' is not one of 'socketcan'"),
    ("[control]\nspeed_mps = 1.2\n", "control.speed_mps: must not exceed vehicle.max_speed_mps"),
    ("[gnss]\norigin_lat_deg = 52.0\n", "gnss.origin_lat_deg / gnss.origin_lon_deg"),
    ("vehicle = 3\n", "vehicle: expected a table"),
    ("[vehicle\n", "TOML syntax error"),
    ("a = " + "9" * 5000 + "\n", "TOML syntax error"),
    ("[gnss]\nmax_line_bytes = " + "9" * 400 + "\n",  # was an OverflowError (math.isnan)
     "gnss.max_line_bytes: " + "9" * 400 + " is outside the allowed range"),
])
def test_each_kind_of_error_names_the_key(tmp_path: Path, capsys, text: str,
                                          expected: str) -> None:
    rc, err = _check(tmp_path, text, capsys)
    assert rc == 2
    assert any(expected in line for line in err), err
    assert all(line.startswith(str(tmp_path / "mower.toml") + ": ") for line in err)


def test_every_error_is_reported_one_per_line(tmp_path: Path, capsys) -> None:
    text = "[vehicle]\nmax_accel_mps2 = -1\ntrack_width_m = 'wide'\n[loop]\nrate_hz = 1000\n"
    rc, err = _check(tmp_path, text, capsys)
    assert rc == 2 and len(err) == 3
    assert {line.split(": ")[1] for line in err} == {
        "vehicle.max_accel_mps2", "vehicle.track_width_m", "loop.rate_hz"}


def test_syntax_error_names_the_line(tmp_path: Path, capsys) -> None:
    rc, err = _check(tmp_path, "[vehicle]\ntrack_gauge_m 0.75\n", capsys)
    assert rc == 2 and "line 2" in err[0]


def test_missing_and_non_utf8_file(tmp_path: Path, capsys) -> None:
    assert main(["--check-config", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read file" in capsys.readouterr().err
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"[gnss]\nport = '\xe9'\n")
    assert main(["--check-config", str(bad)]) == 2
    assert "not UTF-8" in capsys.readouterr().err


def test_config_runs_the_service_with_the_validated_config(monkeypatch, capsys) -> None:
    seen = []
    service = types.ModuleType("daemon.service.daemon")
    service.run = lambda cfg, **_kw: seen.append(cfg) or 7
    monkeypatch.setitem(sys.modules, "daemon.service.daemon", service)
    monkeypatch.setattr(daemon.service, "daemon", service, raising=False)
    path = config_docs.EXAMPLES_DIR / "sil.toml"
    try:
        assert main(["--config", str(path), "--log-json"]) == 7
    finally:
        structlog.reset_defaults()
    assert len(seen) == 1 and repr(seen[0]) == repr(load_config(path))  # nan != nan


def test_config_error_stops_before_the_service(tmp_path: Path, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[can]\nchannel = ''\n")
    assert main(["--config", str(path)]) == 2
    assert "can.channel: expected a non-empty string" in capsys.readouterr().err


def test_arguments_are_required() -> None:
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == 2


# ----------------------------------------------------------------------------- fuzzing

_VALUES = st.one_of(
    st.integers(-10**30, 10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda f: {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(f), repr(f))),
    st.sampled_from(["true", "false", "''", "'can0'", "\"vcan0\"", "[]", "[1, 2]", "{}",
                     "{a = 1}", "1979-05-27", "0x10", "1e400", "=", "'", "[", "nan",
                     "1" * 400, "-" + "1" * 400, "1" * 5000]),
    st.text(max_size=8).map(repr),
)


def _lines(keys: list[str]) -> st.SearchStrategy[str]:
    """Random TOML lines around a config's ``keys`` (dotted section.name)."""
    sections = [*sorted({k.split(".")[0] for k in keys}), "bogus", "vehicle.sub"]
    names = [*sorted({k.split(".")[1] for k in keys}), "x", "gauge", "1"]
    return st.one_of(
        st.sampled_from(sections).map(lambda s: f"[{s}]"),
        st.sampled_from(sections).map(lambda s: f"[[{s}]]"),
        st.tuples(st.sampled_from(names), _VALUES).map(lambda kv: f"{kv[0]} = {kv[1]}"),
        st.tuples(st.sampled_from(keys), _VALUES).map(lambda kv: f"{kv[0]} = {kv[1]}"),
        st.text(max_size=12),
    )


LOADERS: dict[str, tuple[Callable[[Path], object], list[str]]] = {
    "mowerd": (load_config, KEYS),
    "mowerd-mqtt": (load_mqtt_config, [key for key, *_ in describe(MqttConfig)]),
    "mowerd-ntrip": (load_ntrip_config, [key for key, *_ in describe(NtripConfig)]),
}


@pytest.mark.parametrize("tool", sorted(LOADERS))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_toml_documents_only_ever_raise_config_error(tool: str,
                                                            data: st.DataObject) -> None:
    load, keys = LOADERS[tool]
    lines = data.draw(st.lists(_lines(keys), max_size=12))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text("\n".join(lines), encoding="utf-8", errors="surrogatepass")
        try:
            load(path)
        except ConfigError as exc:
            assert exc.errors and all(isinstance(e, str) and e for e in exc.errors)
