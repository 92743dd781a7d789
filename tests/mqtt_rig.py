"""A real mosquitto on a free localhost port, a subscriber that keeps what it receives, and
mowerd-mqtt's Bridge in a thread: tests/test_mqtt_broker.py and benchmarks/mqtt.py.

mosquitto comes from Debian (hil/vm/install-deps.sh); :data:`needs_mosquitto` skips where
it is missing, except in CI, where it must run.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
import pytest
from helpers import WAIT_S, wait_until
from paho.mqtt.enums import CallbackAPIVersion

from daemon.mqtt.bridge import Bridge, no_delay
from daemon.mqtt.config import load_mqtt_config

MOSQUITTO = shutil.which("mosquitto") or next(
    (p for p in ("/usr/sbin/mosquitto", "/usr/bin/mosquitto") if os.access(p, os.X_OK)), None)
needs_mosquitto = pytest.mark.skipif(
    MOSQUITTO is None and not os.environ.get("CI"),
    reason="mosquitto not installed (Debian package mosquitto; hil/vm/install-deps.sh)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Mosquitto:
    """mosquitto -c <conf> on 127.0.0.1:<port>, no persistence (a restart forgets every
    retained message), TCP_NODELAY as docs/mqtt.md advises; ``extra`` lines go into the
    listener's config."""

    def __init__(self, directory: Path, extra: str = "") -> None:
        assert MOSQUITTO is not None, "mosquitto not installed (hil/vm/install-deps.sh)"
        self.port = free_port()
        self.conf = directory / "mosquitto.conf"
        self.log = directory / "mosquitto.log"
        # as root mosquitto drops to user mosquitto, who may not read pytest's tmp (0700)
        user = "user root\n" if os.geteuid() == 0 else ""
        self.conf.write_text(f"{user}listener {self.port} 127.0.0.1\npersistence false\n"
                             f"allow_anonymous true\nset_tcp_nodelay true\n{extra}")
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen([str(MOSQUITTO), "-c", str(self.conf)],
                                     stdout=self.log.open("ab"), stderr=subprocess.STDOUT)
        wait_until("mosquitto listening", self._listening, 20.0)

    def _listening(self) -> bool:
        assert self.proc is not None
        assert self.proc.poll() is None, self.log.read_text()
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", self.port)) == 0

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(10.0)
            self.proc = None


@contextlib.contextmanager
def broker(directory: Path, extra: str = "") -> Iterator[Mosquitto]:
    m = Mosquitto(directory, extra)
    m.start()
    try:
        yield m
    finally:
        m.stop()


def make_ca(directory: Path, name: str) -> tuple[Path, Path]:
    """A throwaway CA (openssl, EC P-256): (certificate, key)."""
    cert, key = directory / f"{name}.pem", directory / f"{name}.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "2", "-subj", f"/CN={name}"],
                   check=True, capture_output=True)
    return cert, key


def make_server_cert(directory: Path, ca: tuple[Path, Path]) -> tuple[Path, Path]:
    """A certificate for localhost / 127.0.0.1 signed by ``ca``: (certificate, key)."""
    cert, key, csr = (directory / "server.pem", directory / "server.key",
                      directory / "server.csr")
    subprocess.run(["openssl", "req", "-newkey", "ec", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key), "-out",
                    str(csr), "-subj", "/CN=localhost"], check=True, capture_output=True)
    san = directory / "san.ext"
    san.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    subprocess.run(["openssl", "x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey",
                    str(ca[1]), "-CAcreateserial", "-out", str(cert), "-days", "2",
                    "-extfile", str(san)], check=True, capture_output=True)
    return cert, key


@dataclass
class Received:
    topic: str
    payload: bytes
    retain: bool
    t: float  # time.monotonic() at arrival

    def json(self) -> Any:
        return json.loads(self.payload)


@dataclass
class Subscriber:
    """A paho client subscribed to ``topics``; every message lands in ``messages``."""

    port: int
    topics: tuple[str, ...]
    messages: list[Received] = field(default_factory=list)
    client: mqtt.Client = field(init=False)
    _subscribed: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
        self.client.on_socket_open = no_delay
        self.client.on_connect = lambda c, *_: c.subscribe([(t, 1) for t in self.topics])
        self.client.on_subscribe = lambda *_: self._subscribed.set()
        self.client.on_message = lambda _c, _u, m: self.messages.append(
            Received(m.topic, bytes(m.payload), bool(m.retain), time.monotonic()))
        self.client.connect("127.0.0.1", self.port)
        self.client.loop_start()
        assert self._subscribed.wait(WAIT_S), "no SUBACK"

    def on(self, topic: str) -> list[Received]:
        return [m for m in list(self.messages) if m.topic == topic]

    def wait(self, what: str, topic: str, pred: Any = lambda doc: True, *,
             retained: bool = False, timeout_s: float = WAIT_S) -> Received:
        """The first message on ``topic`` (a retained one, with ``retained``) whose decoded
        JSON (or text) satisfies ``pred``."""
        def found() -> Received | None:
            for m in self.on(topic):
                if retained and not m.retain:
                    continue
                try:
                    doc = m.json()
                except ValueError:
                    doc = m.payload.decode(errors="replace")
                if pred(doc):
                    return m
            return None
        return wait_until(what, found, timeout_s)

    def publish(self, topic: str, payload: dict[str, Any] | bytes, *, retain: bool = False
                ) -> None:
        data = json.dumps(payload).encode() if isinstance(payload, dict) else payload
        self.client.publish(topic, data, qos=1, retain=retain).wait_for_publish(WAIT_S)

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


class Events:
    """A stand-in for the structlog logger that keeps (level, event, fields)."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, str, dict[str, Any]]] = []

    def __getattr__(self, level: str) -> Any:
        return lambda event, **fields: self.seen.append((level, event, fields))

    def named(self, event: str) -> list[dict[str, Any]]:
        return [fields for _level, name, fields in list(self.seen) if name == event]


def bridge_toml(tmp: Path, port: int, socket_path: Path, machine: str, **sections: dict[str, Any]
                ) -> Path:
    """A mqtt.toml for ``machine`` against the broker on ``port`` and mowerd's socket."""
    base: dict[str, dict[str, Any]] = {
        "broker": {"host": "127.0.0.1", "port": port, "backoff_s": 0.2, "backoff_max_s": 1.0,
                   "keepalive_s": 10},
        "machine": {"id": machine},
        "daemon": {"control_socket": str(socket_path), "run_summaries": False},
        "publish": {"pose_rate_hz": 10.0, "status_interval_s": 1.0},
        "commands": {"max_age_s": 5.0},
    }
    for section, values in sections.items():
        base.setdefault(section, {}).update(values)
    lines = []
    for section, values in base.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in values.items()]
    path = tmp / f"mqtt-{machine}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@dataclass
class RunningBridge:
    bridge: Bridge
    thread: threading.Thread
    events: Events
    stop: threading.Event


@contextlib.contextmanager
def running_bridge(config: Path, credentials: Any = None, **kwargs: Any
                   ) -> Iterator[RunningBridge]:
    """Bridge(load_mqtt_config(config)).run() in a thread, stopped on exit."""
    events = Events()
    bridge = Bridge(load_mqtt_config(config), credentials, events, **kwargs)
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(stop.is_set,), daemon=True)
    thread.start()
    try:
        yield RunningBridge(bridge, thread, events, stop)
    finally:
        stop.set()
        thread.join(WAIT_S)
