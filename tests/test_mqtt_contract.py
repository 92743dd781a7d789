"""mowerd-mqtt's pure parts: the command payload parser and gate (hypothesis with garbage),
the topic contract's payloads and discovery, the config checks."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from helpers import unit_keys
from hypothesis import example, given, settings
from hypothesis import strategies as st

from daemon.config import ConfigError
from daemon.mqtt import contract
from daemon.mqtt.commands import (
    MAX_PAYLOAD_BYTES,
    REMEMBERED_IDS,
    CommandGate,
    PayloadError,
    parse_payload,
)
from daemon.mqtt.config import HOSTNAME, MqttConfig, load_mqtt_config, machine_id

NOW = 1_800_000_000.0
MAX_AGE = 10.0

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.integers(-10**400, 10**400)
    | st.floats(allow_nan=False) | st.text(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
    max_leaves=12)
payloads = st.one_of(
    st.binary(max_size=MAX_PAYLOAD_BYTES + 64),
    st.dictionaries(st.sampled_from(["id", "ts", "x"]), json_values, max_size=3)
    .map(lambda d: json.dumps(d).encode()),
    st.builds(lambda i, ts: json.dumps({"id": i, "ts": ts}).encode(),
              st.text(max_size=80), st.floats(NOW - 100, NOW + 100)))
names = st.sampled_from([*contract.COMMANDS, "status", "upload", "", "x" * 100])


@settings(max_examples=400, deadline=None)
@example(b'{"ts": 1' + b"0" * 400 + b"}")  # an integer beyond a float: OverflowError
@given(payloads)
def test_the_parser_takes_garbage_and_returns_a_valid_payload_or_says_why(data: bytes) -> None:
    try:
        parsed = parse_payload(data)
    except PayloadError as exc:
        assert str(exc)
        return
    assert parsed.id is None or (isinstance(parsed.id, str) and 1 <= len(parsed.id) <= 64)
    assert parsed.ts is None or (isinstance(parsed.ts, float) and math.isfinite(parsed.ts))


@settings(max_examples=400, deadline=None)
@given(names, payloads, st.booleans(), st.floats(NOW - 1e6, NOW + 1e6))
def test_the_gate_never_lets_a_retained_stale_or_unknown_command_through(
        name: str, data: bytes, retained: bool, now: float) -> None:
    d = CommandGate(MAX_AGE).decide(name, data, retained, now)
    assert d.execute == (d.error is None)
    if name not in contract.COMMANDS:
        assert not d.execute
        return
    if name == "stop":
        if not retained:
            assert d.execute  # never refused for being late, unreadable or without an id
        return
    if d.execute:
        parsed = parse_payload(data)
        assert not retained and parsed.id is not None and parsed.ts is not None
        assert abs(now - parsed.ts) <= MAX_AGE and 0 <= d.budget_s <= 2 * MAX_AGE
    assert d.clear_retained == retained


def _payload(cmd_id: str | None = "a1", age: float | None = 0.0) -> bytes:
    doc: dict[str, object] = {}
    if cmd_id is not None:
        doc["id"] = cmd_id
    if age is not None:
        doc["ts"] = NOW - age
    return json.dumps(doc).encode()


def test_the_gate_rules() -> None:
    gate = CommandGate(MAX_AGE)
    ok = gate.decide("start", _payload(age=2.0), False, NOW)
    assert ok.execute and ok.budget_s == pytest.approx(8.0)
    assert "duplicate" in gate.decide("start", _payload(age=2.0), False, NOW).error
    assert "stale" in gate.decide("pause", _payload("b", 11.0), False, NOW).error
    assert "future" in gate.decide("pause", _payload("c", -11.0), False, NOW).error
    assert "required" in gate.decide("resume", _payload(None), False, NOW).error
    assert "required" in gate.decide("resume", _payload("d", None), False, NOW).error
    retained = gate.decide("reset", _payload("e"), True, NOW)
    assert not retained.execute and retained.clear_retained and "retained" in retained.error
    late = gate.decide("stop", _payload("f", 3600.0), False, NOW)
    assert late.execute and late.late
    assert gate.decide("stop", b'{"source":"homeassistant"}', False, NOW).execute
    assert gate.decide("stop", b"PRESS", False, NOW).execute
    assert gate.decide("stop", _payload("f", 0.0), False, NOW).execute  # ids: not for stop
    fresh_retained = gate.decide("stop", _payload("g", 1.0), True, NOW)
    assert fresh_retained.execute and fresh_retained.clear_retained
    replay = gate.decide("stop", _payload("h", 600.0), True, NOW)
    assert not replay.execute and replay.clear_retained
    assert "unknown" in gate.decide("status", _payload("i"), False, NOW).error


def test_the_gate_remembers_a_bounded_number_of_ids() -> None:
    gate = CommandGate(MAX_AGE)
    for n in range(REMEMBERED_IDS + 1):
        assert gate.decide("reset", _payload(f"id{n}"), False, NOW).execute
    assert gate.decide("reset", _payload("id0"), False, NOW).execute  # forgotten
    assert not gate.decide("reset", _payload(f"id{REMEMBERED_IDS}"), False, NOW).execute


STATUS = {"ok": True, "state": "FAULT", "fault": "GNSS_TIMEOUT", "reasons": ["no GNSS"],
          "active_conditions": ["GNSS_TIMEOUT"], "fix_quality": 5, "correction_age_s": 1.5,
          "fix_lat_lon": [52.1, 5.2], "pose": {"e_m": 1.0, "n_m": 2.0, "heading_deg": 90.0,
                                               "speed_mps": 0.4, "std_pos_m": 0.02},
          "progress": 0.25, "xte_m": float("nan"), "command": {"left_mps": 0.1,
                                                              "right_mps": 0.2, "mode": "DRIVE"},
          "deck_on": False, "fuel": {"level_mm": 210.5, "engine_running": True},
          "loop": {"rate_hz": 50.0, "iteration_p99_s": 0.001, "overruns": 3},
          "telemetry": {"enabled": True, "healthy": True}, "corrections": {"state": "streaming"},
          "active_path_id": "0123456789abcdef", "status_age_s": 0.01,
          "coverage": {"state": "running", "coverage_pct": 41.5, "mown_m2": 120.0,
                       "overlap_pct": 3.2, "age_s": 0.4}}


def test_payloads_from_a_status_reply() -> None:
    status = contract.status_payload(STATUS, NOW)
    assert status["fix"] == "RTK float" and status["fuel_level_mm"] == 210.5
    assert status["xte_m"] is None  # NaN is not JSON
    assert status["lat"] == 52.1 and status["corrections"] == "streaming"
    assert (status["coverage_pct"], status["mown_m2"], status["coverage_age_s"]) == (41.5, 120.0,
                                                                                   0.4)
    contract.encode(status)  # allow_nan=False: would raise on a NaN
    pose = contract.pose_payload(STATUS, NOW)
    assert pose is not None and pose["heading_deg"] == 90.0 and pose["lon"] == 5.2
    assert contract.pose_payload({**STATUS, "pose": None}, NOW) is None
    state = contract.state_payload(STATUS, None, NOW)
    assert state["state"] == "FAULT" and state["reachable"] and state["reasons"] == ["no GNSS"]
    gone = contract.state_payload(None, "no such socket", NOW)
    assert gone["state"] == contract.UNREACHABLE and gone["error"] == "no such socket"
    assert contract.state_key(state) == contract.state_key({**state, "ts": NOW + 5})


def test_fault_events_on_changes_only() -> None:
    idle = contract.state_payload({**STATUS, "state": "IDLE", "fault": "NONE"}, None, NOW)
    fault = contract.state_payload(STATUS, None, NOW + 1)
    raised = contract.fault_event(idle, fault)
    assert raised is not None and raised["event"] == "raised"
    assert raised["fault"] == "GNSS_TIMEOUT"
    cleared = contract.fault_event(fault, idle)
    assert cleared is not None and cleared["event"] == "cleared"
    assert cleared["fault"] == "GNSS_TIMEOUT"
    assert contract.fault_event(fault, fault) is None
    assert contract.fault_event(None, fault) is None
    assert contract.fault_event(contract.state_payload(None, "x", NOW), fault) is None


def test_topics_and_discovery() -> None:
    topics = contract.Topics.of("farm/mowerd", "g33")
    assert topics.state == "farm/mowerd/v1/g33/state"
    assert topics.command_name("farm/mowerd/v1/g33/cmd/stop") == "stop"
    assert topics.command_name("farm/mowerd/v1/g34/cmd/stop") is None
    assert topics.command_name("farm/mowerd/v1/g33/cmd/stop/x") is None
    configs = dict(contract.discovery_configs(topics, "g33", "Mower g33", "homeassistant",
                                              "0.1.0"))
    button = configs["homeassistant/button/mowerd_g33/stop/config"]
    assert button["command_topic"] == topics.command("stop") and button["retain"] is False
    ids = [c["unique_id"] for c in configs.values()]
    assert len(ids) == len(set(ids))
    assert {c["device"]["identifiers"][0] for c in configs.values()} == {"mowerd_g33"}


def test_config_checks(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[machine]\nid = "a/b"\ntopic_prefix = "x/#"\n'
                   '[broker]\nbackoff_s = 5.0\nbackoff_max_s = 1.0\n')
    with pytest.raises(ConfigError) as err:
        load_mqtt_config(bad)
    assert {e.split(":")[0] for e in err.value.errors} == {
        "broker.backoff_max_s", "machine.id", "machine.topic_prefix"}
    assert machine_id(MqttConfig(), "orchard-7.local") == "orchard-7"
    assert MqttConfig().machine.id == HOSTNAME


def test_the_unit_runs_the_bridge_apart_from_mowerd_with_only_what_it_needs() -> None:
    from daemon.mqtt.main import EXIT_CONFIG

    unit = unit_keys("mowerd-mqtt.service")
    cfg = MqttConfig()
    name, _, source = unit["LoadCredential"][0].partition(":")
    assert name == cfg.broker.credentials_file and source == "/etc/mowerd/mqtt-credentials"
    assert unit["SupplementaryGroups"] == ["mowerd"]  # the control socket's group
    assert unit["RestartPreventExitStatus"] == [str(EXIT_CONFIG)]
    assert unit["RestrictAddressFamilies"][0].split() == ["AF_INET", "AF_INET6", "AF_UNIX"]
    assert unit["SocketBindDeny"] == ["any"] and unit["CapabilityBoundingSet"] == [""]
    assert unit["DynamicUser"] == ["yes"] and unit["ProtectSystem"] == ["strict"]
    assert "ReadWritePaths" not in unit  # the telemetry database is read only
    assert unit["ExecStart"][0].split() == ["/opt/mowerd/bin/mowerd-mqtt", "--config",
                                            "/etc/mowerd/mqtt.toml"]
    mowerd = unit_keys("mowerd.service")  # and mowerd's own unit still has no IP
    assert mowerd["IPAddressDeny"] == ["any"]
    assert "AF_INET" not in mowerd["RestrictAddressFamilies"][0]
    from daemon.config import Config

    assert Path(cfg.daemon.control_socket) == Path(Config().files.control_socket)
    assert Path(cfg.daemon.telemetry_db) == \
        Path(Config().files.state_dir) / Config().telemetry.db


def test_the_shipped_example_config_is_valid(capsys: pytest.CaptureFixture[str]) -> None:
    from daemon.mqtt.main import main

    example = Path(__file__).resolve().parents[1] / "daemon" / "examples" / "mqtt.toml"
    assert main(["--check-config", str(example)]) == 0
    assert main(["--check-config", str(example.with_name("ntrip.toml"))]) == 2
    assert "caster" in capsys.readouterr().err
