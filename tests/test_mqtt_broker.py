"""mowerd-mqtt against a real mosquitto (one per module, a free localhost port) and the real
service of service_rig.py (the SIL plant on a python-can virtual bus): the topic contract of
docs/mqtt.md as a subscriber sees it."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from helpers import wait_until
from mqtt_rig import (
    Mosquitto,
    Subscriber,
    bridge_toml,
    broker,
    make_ca,
    make_server_cert,
    needs_mosquitto,
    running_bridge,
)
from service_rig import Rig, ready_to_start, running_rig, upload
from vcan.silproc import straight_path

from daemon.credentials import Credentials
from daemon.mqtt.contract import Topics

pytestmark = needs_mosquitto


@pytest.fixture(scope="module")
def mosquitto(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Mosquitto]:
    with broker(tmp_path_factory.mktemp("broker")) as m:
        yield m


@pytest.fixture(scope="module")
def mower(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    """One SIL machine (service and plant) for the module, IDLE with an RTK fix."""
    with pytest.MonkeyPatch.context() as mp, \
            running_rig(tmp_path_factory.mktemp("mower"), mp) as r:
        ready_to_start(r)
        yield r


@pytest.fixture(scope="module")
def bridge(mosquitto: Mosquitto, mower: Rig) -> Iterator[Any]:
    state = mower.tmp / "state" / "telemetry.sqlite"
    config = bridge_toml(mower.tmp, mosquitto.port, mower.tmp / "control.sock", "alpha",
                         daemon={"run_summaries": True, "telemetry_db": str(state),
                                 "runs_poll_s": 0.5})
    with running_bridge(config) as b:
        wait_until("the bridge connected", lambda: b.events.named("mqtt_connected"))
        yield b


def listen(mosquitto: Mosquitto, *topics: str) -> Subscriber:
    return Subscriber(mosquitto.port, topics)


def command(cmd_id: str | None = None, age_s: float = 0.0) -> dict[str, Any]:
    return {"id": cmd_id or uuid.uuid4().hex[:12], "ts": time.time() - age_s}


ALPHA = Topics.of("mowerd", "alpha")


def test_a_late_subscriber_gets_the_retained_state_status_and_availability(bridge: Any,
                                                                           mosquitto: Mosquitto
                                                                           ) -> None:
    first = listen(mosquitto, ALPHA.status)
    first.wait("the first status", ALPHA.status)
    first.close()
    late = listen(mosquitto, f"{ALPHA.base}/#")
    try:
        state = late.wait("retained state", ALPHA.state, retained=True)
        assert state.json()["state"] == "IDLE" and state.json()["reachable"] is True
        status = late.wait("retained status", ALPHA.status, retained=True)
        assert status.json()["fix"] == "RTK fixed"
        late.wait("the plant's fuel level (FUEL, 1 Hz)", ALPHA.status,
                  lambda d: d["fuel_level_mm"] is not None)
        late.wait("availability", ALPHA.availability, lambda d: d == "online", retained=True)
        pose = late.wait("a pose", ALPHA.pose)
        assert not pose.retain and {"e_m", "n_m", "heading_deg", "lat", "lon"} <= set(pose.json())
        sock = bridge.bridge.client.socket()  # no Nagle: a result is not held ~40 ms
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
    finally:
        late.close()


def test_home_assistant_discovery_configs(bridge: Any, mosquitto: Mosquitto) -> None:
    ha = listen(mosquitto, "homeassistant/#")
    try:
        button = ha.wait("the stop button", "homeassistant/button/mowerd_alpha/stop/config",
                         retained=True)
        config = button.json()
        assert config["command_topic"] == ALPHA.command("stop")
        assert config["availability_topic"] == ALPHA.availability
        for obj in ("state", "fault", "fix", "xte", "fuel_level", "correction_age"):
            doc = ha.wait(obj, f"homeassistant/sensor/mowerd_alpha/{obj}/config").json()
            assert doc["device"]["identifiers"] == ["mowerd_alpha"]
            assert doc["unique_id"] == f"mowerd_alpha_{obj}"
            assert doc["state_topic"] in (ALPHA.state, ALPHA.status)
    finally:
        ha.close()


def test_commands_run_the_machine_and_are_answered_with_results(bridge: Any, mower: Rig,
                                                                mosquitto: Mosquitto) -> None:
    client = listen(mosquitto, ALPHA.result, ALPHA.state, ALPHA.run)
    try:
        refused = command()
        client.publish(ALPHA.command("start"), refused)  # no path yet: mowerd refuses
        result = client.wait("start refused", ALPHA.result, lambda d: d["id"] == refused["id"])
        doc = result.json()
        assert doc["ok"] is False and doc["by"] == "mowerd" and doc["reply"]["ok"] is False
        assert not result.retain and doc["error"]

        pose = mower.ask(cmd="status")["pose"]
        row = straight_path(8.0, start=(pose["e_m"], pose["n_m"]),
                            heading_rad=math.radians(pose["heading_deg"]))
        uploaded = upload(mower, row)
        assert uploaded["ok"], uploaded
        start = command()
        client.publish(ALPHA.command("start"), start)
        doc = client.wait("start ok", ALPHA.result, lambda d: d["id"] == start["id"]).json()
        assert doc["ok"] is True and doc["by"] == "mowerd", doc
        client.wait("state FOLLOWING", ALPHA.state, lambda d: d["state"] == "FOLLOWING")
        stop = command()
        client.publish(ALPHA.command("stop"), stop)
        doc = client.wait("stop ok", ALPHA.result, lambda d: d["id"] == stop["id"]).json()
        assert doc["ok"] is True and doc["late"] is False
        client.wait("state IDLE", ALPHA.state, lambda d: d["state"] == "IDLE")
        run = client.wait("the run's summary", ALPHA.run, lambda d: d["outcome"] is not None)
        assert run.json()["path_id"] == uploaded["path"]["path_id"]
    finally:
        client.close()
    late = listen(mosquitto, ALPHA.run)
    try:
        late.wait("the run, retained", ALPHA.run, retained=True)
    finally:
        late.close()


def test_a_retained_command_is_refused_and_cleared(bridge: Any, mosquitto: Mosquitto) -> None:
    client = listen(mosquitto, ALPHA.result)
    try:
        retained = command()
        client.publish(ALPHA.command("reset"), retained, retain=True)
        doc = client.wait("refused", ALPHA.result, lambda d: d["id"] == retained["id"]).json()
        assert doc["ok"] is False and doc["by"] == "bridge" and "retained" in doc["error"]
    finally:
        client.close()
    later = listen(mosquitto, f"{ALPHA.base}/cmd/#")  # the broker no longer holds it
    try:
        time.sleep(0.5)
        assert not [m for m in later.messages if m.payload], later.messages
    finally:
        later.close()


def test_a_stale_command_is_refused_but_a_late_stop_is_carried_out(bridge: Any,
                                                                   mosquitto: Mosquitto) -> None:
    client = listen(mosquitto, ALPHA.result)
    try:
        stale = command(age_s=60.0)
        client.publish(ALPHA.command("start"), stale)
        doc = client.wait("stale refused", ALPHA.result, lambda d: d["id"] == stale["id"]).json()
        assert doc["ok"] is False and doc["by"] == "bridge" and "stale" in doc["error"]
        late_stop = command(age_s=60.0)
        client.publish(ALPHA.command("stop"), late_stop)
        doc = client.wait("late stop", ALPHA.result, lambda d: d["id"] == late_stop["id"]).json()
        assert doc["by"] == "mowerd" and doc["late"] is True  # mowerd decided (IDLE: refused)
    finally:
        client.close()


def test_broker_restart_reconnects_and_republishes_the_retained_state(bridge: Any,
                                                                      mosquitto: Mosquitto
                                                                      ) -> None:
    connects = bridge.bridge.counters["connects"]
    mosquitto.stop()  # no persistence: every retained message is gone
    wait_until("the bridge noticed", lambda: bridge.events.named("mqtt_disconnected"))
    wait_until("a failed reconnect logged", lambda: bridge.events.named("mqtt_connect_failed"))
    mosquitto.start()
    wait_until("reconnected", lambda: bridge.bridge.counters["connects"] > connects)
    first = listen(mosquitto, ALPHA.state)
    first.wait("the state republished", ALPHA.state)  # live or retained: it is there
    first.close()
    late = listen(mosquitto, ALPHA.state, ALPHA.availability,
                  "homeassistant/button/mowerd_alpha/stop/config")
    try:
        late.wait("state again", ALPHA.state, retained=True)
        late.wait("online again", ALPHA.availability, lambda d: d == "online")
        late.wait("discovery again", "homeassistant/button/mowerd_alpha/stop/config")
    finally:
        late.close()


def test_two_machines_side_by_side_on_one_broker(bridge: Any, mosquitto: Mosquitto,
                                                 tmp_path: Path) -> None:
    beta = Topics.of("mowerd", "beta")
    fleet = listen(mosquitto, "mowerd/v1/+/state", beta.result, ALPHA.result)
    try:
        with pytest.MonkeyPatch.context() as mp, running_rig(tmp_path, mp) as second, \
                running_bridge(bridge_toml(tmp_path, mosquitto.port, tmp_path / "control.sock",
                                           "beta")):
            fleet.wait("beta's state", beta.state, lambda d: d["reachable"])
            fleet.wait("alpha's state", ALPHA.state, lambda d: d["reachable"])
            reset = command()
            fleet.publish(beta.command("reset"), reset)
            fleet.wait("beta answers", beta.result, lambda d: d["id"] == reset["id"])
            assert not [m for m in fleet.on(ALPHA.result) if m.json()["id"] == reset["id"]]
            assert second.ask(cmd="status")["ok"]
    finally:
        fleet.close()


def ask(_path: str, request: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """mowerd's socket, for the tests of the broker side alone."""
    return {"ok": True, "state": "IDLE", "fault": "NONE"}


def test_broker_down_and_a_refused_login_are_log_events_not_crashes(tmp_path: Path) -> None:
    nobody = bridge_toml(tmp_path, 1, tmp_path / "none.sock", "gamma")  # port 1: refused
    with running_bridge(nobody, ask=ask) as b:
        failed = wait_until("connect failed", lambda: b.events.named("mqtt_connect_failed"))
        assert "refused" in failed[0]["error"].lower() and failed[0]["retry_in_s"] > 0
        assert b.thread.is_alive()
    passwords = tmp_path / "passwords"
    subprocess.run(["mosquitto_passwd", "-b", "-c", str(passwords), "mower", "right"],
                   check=True, capture_output=True)
    with broker(tmp_path, f"allow_anonymous false\npassword_file {passwords}\n") as locked:
        wrong = Credentials("mower", "wrong", "test")
        with running_bridge(bridge_toml(tmp_path, locked.port, tmp_path / "none.sock", "gamma"),
                            wrong, ask=ask) as b:
            refused = wait_until("login refused", lambda: b.events.named("mqtt_refused"))
            assert refused[0]["credentials"], refused
            assert b.thread.is_alive() and not b.events.named("mqtt_connected")
        with running_bridge(bridge_toml(tmp_path, locked.port, tmp_path / "none.sock", "gamma"),
                            Credentials("mower", "right", "test"), ask=ask) as b:
            wait_until("logged in", lambda: b.events.named("mqtt_connected"))


def test_a_killed_bridge_shows_offline_through_its_last_will(mosquitto: Mosquitto,
                                                             tmp_path: Path) -> None:
    config = bridge_toml(tmp_path, mosquitto.port, tmp_path / "none.sock", "delta")
    proc = subprocess.Popen([sys.executable, "-m", "daemon.mqtt.main", "--config", str(config)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    delta = Topics.of("mowerd", "delta")
    watcher = listen(mosquitto, delta.availability, delta.state)
    try:
        watcher.wait("online", delta.availability, lambda d: d == "online")
        watcher.wait("unreachable mowerd", delta.state, lambda d: d["state"] == "UNREACHABLE")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        watcher.wait("the last will", delta.availability, lambda d: d == "offline")
    finally:
        watcher.close()
        if proc.poll() is None:
            proc.kill()


def test_tls_with_the_brokers_ca_and_a_clear_refusal_with_another(tmp_path: Path) -> None:
    ca = make_ca(tmp_path, "test-ca")
    server = make_server_cert(tmp_path, ca)
    other_ca, _ = make_ca(tmp_path, "other-ca")
    with broker(tmp_path, f"certfile {server[0]}\nkeyfile {server[1]}\n") as tls:
        good = bridge_toml(tmp_path, tls.port, tmp_path / "none.sock", "tls",
                           tls={"enabled": True, "ca_file": str(ca[0])})
        with running_bridge(good, ask=ask) as b:
            connected = wait_until("TLS connected", lambda: b.events.named("mqtt_connected"))
            assert connected[0]["tls"] is True
        wrong = bridge_toml(tmp_path, tls.port, tmp_path / "none.sock", "tls",
                            tls={"enabled": True, "ca_file": str(other_ca)})
        with running_bridge(wrong, ask=ask) as b:
            failed = wait_until("refused", lambda: b.events.named("mqtt_connect_failed"))
            assert "certificate verify failed" in failed[0]["error"], failed
            assert b.thread.is_alive() and not b.events.named("mqtt_connected")


def test_faults_are_events_and_the_state_follows(mosquitto: Mosquitto, tmp_path: Path) -> None:
    script = [("IDLE", "NONE"), ("FAULT", "GNSS_TIMEOUT"), ("FAULT", "OFF_PATH"), ("IDLE", "NONE")]
    step = [0]

    def scripted(_path: str, request: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        state, fault = script[min(step[0], len(script) - 1)]
        return {"ok": True, "state": state, "fault": fault, "reasons": [f"{fault} reason"]}

    epsilon = Topics.of("mowerd", "epsilon")
    watcher = listen(mosquitto, epsilon.fault, epsilon.state)
    try:
        with running_bridge(bridge_toml(tmp_path, mosquitto.port, tmp_path / "none.sock",
                                        "epsilon"), ask=scripted):
            for n, (state, fault) in enumerate(script):  # one state message per step
                step[0] = n
                wait_until(f"{state} {fault}", lambda n=n: len(states := [
                    m.json() for m in watcher.on(epsilon.state)]) > n
                    and states[n]["fault"] == script[n][1])
            wait_until("the last event", lambda: len(watcher.on(epsilon.fault)) >= 3)
        events = [m.json() for m in watcher.on(epsilon.fault)]
        assert [(e["event"], e["fault"]) for e in events] == [
            ("raised", "GNSS_TIMEOUT"), ("raised", "OFF_PATH"), ("cleared", "OFF_PATH")]
        assert events[1]["previous"] == "GNSS_TIMEOUT"
        assert events[0]["reasons"] == ["GNSS_TIMEOUT reason"]
        assert not any(m.retain for m in watcher.on(epsilon.fault))
    finally:
        watcher.close()


def test_a_retained_stop_is_not_replayed_on_connect_but_a_fresh_one_is_carried_out(
        mosquitto: Mosquitto, tmp_path: Path) -> None:
    asked: list[str] = []

    def recording(_path: str, request: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        asked.append(request["cmd"])
        return {"ok": True, "state": "IDLE", "fault": "NONE"}

    zeta = Topics.of("mowerd", "zeta")
    client = listen(mosquitto, zeta.result)
    try:
        client.publish(zeta.command("stop"), command(), retain=True)  # stored, nobody listens
        with running_bridge(bridge_toml(tmp_path, mosquitto.port, tmp_path / "none.sock",
                                        "zeta"), ask=recording) as b:
            wait_until("connected", lambda: b.events.named("mqtt_connected"))
            wait_until("polls after the subscription", lambda: asked.count("status") > 10)
            assert "stop" not in asked and not client.on(zeta.result)  # not delivered at all
            pressed = command()
            client.publish(zeta.command("stop"), pressed, retain=True)  # live, wrong flag
            doc = client.wait("carried out", zeta.result, lambda d: d["id"] == pressed["id"])
            assert doc.json()["by"] == "mowerd" and asked.count("stop") == 1
    finally:
        client.close()
    later = listen(mosquitto, zeta.command("stop"))  # and cleared from the broker
    try:
        time.sleep(0.5)
        assert not [m for m in later.messages if m.payload]
    finally:
        later.close()
