"""The bridge: mowerd's control socket on one side, an MQTT broker (paho-mqtt) on the other.

Threads, none of which mowerd waits for:

* the **poller** (the caller of :meth:`Bridge.run`): one ``status`` request per
  ``1 / publish.pose_rate_hz`` over the control socket (answered by mowerd's control
  process from the loop's last published status: the loop does no work for it), then the
  ``state`` / ``status`` / ``pose`` / ``fault`` / ``run`` messages that status calls for;
* the **network** thread: connects (TLS, login, last will), runs paho's loop until the
  connection ends, waits a doubling back-off and connects again; every failure is one log
  event with its reason, never an exception out of the thread;
* two **command** threads: one only for ``stop`` (nothing queues in front of it), one for
  the others (a bounded queue: a flood is refused, not buffered).  paho's callbacks only
  decide (:class:`~daemon.mqtt.commands.CommandGate`) and hand over.
"""

from __future__ import annotations

import contextlib
import queue
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.properties import Properties
from paho.mqtt.reasoncodes import ReasonCode
from paho.mqtt.subscribeoptions import SubscribeOptions

from daemon import __version__
from daemon.credentials import Credentials
from daemon.mqtt import contract
from daemon.mqtt.commands import STOP, CommandGate, Decision
from daemon.mqtt.config import MqttConfig, machine_id
from daemon.mqtt.runs import RunSummaries
from daemon.ntrip.client import Backoff
from daemon.service.control_socket import ControlClientError, send_request

Ask = Callable[..., dict[str, Any]]  # send_request's signature
COMMAND_QUEUE = 8  # commands other than stop waiting for mowerd at most
AUTH_REFUSED = {"Bad user name or password", "Not authorized"}


def no_delay(_client: mqtt.Client, _userdata: Any, sock: Any) -> None:
    """TCP_NODELAY (paho leaves Nagle on): else a result waits for the broker's delayed ACK
    of the previous packet, ~40 ms on Linux, on each leg of a command (benchmarks/mqtt.py)."""
    with contextlib.suppress(OSError, AttributeError):  # a Unix or websocket transport
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class Bridge:
    def __init__(self, cfg: MqttConfig, credentials: Credentials | None, log: Any, *,
                 ask: Ask = send_request, wall: Callable[[], float] = time.time,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.log = log
        self.ask = ask
        self.wall = wall
        self.monotonic = monotonic
        self.machine_id = machine_id(cfg)
        self.topics = contract.Topics.of(cfg.machine.topic_prefix, self.machine_id)
        self.broker = f"{cfg.broker.host}:{cfg.broker.port}"
        self.gate = CommandGate(cfg.commands.max_age_s)
        self.runs = RunSummaries(cfg.daemon.telemetry_db, log) if cfg.daemon.run_summaries \
            else None
        self.counters = {"polls": 0, "poll_failures": 0, "published": 0, "dropped": 0,
                         "connects": 0, "commands": 0, "refused": 0}
        self._stopping = threading.Event()
        self._connected = threading.Event()
        self._republish = threading.Event()  # set on every (re)connect: retained topics again
        self._stop_queue: queue.Queue[Decision] = queue.Queue()
        self._queue: queue.Queue[Decision] = queue.Queue(COMMAND_QUEUE)
        self._state: dict[str, Any] | None = None
        self._poll_error: str | None = None
        self._last_run_id: Any = None
        self._status_at = 0.0  # monotonic: the next periodic status
        self._runs_at = 0.0  # monotonic: the next look into the telemetry database
        self._auth_refused = False
        self.client = self._client(credentials)

    # ------------------------------------------------------------------ the MQTT client

    def _client(self, credentials: Credentials | None) -> mqtt.Client:
        b = self.cfg.broker
        client = mqtt.Client(CallbackAPIVersion.VERSION2,
                             client_id=f"mowerd-mqtt-{self.machine_id}",
                             protocol=mqtt.MQTTv5, reconnect_on_failure=False)
        client.will_set(self.topics.availability, contract.OFFLINE, qos=1, retain=True)
        if credentials is not None:
            client.username_pw_set(credentials.user, credentials.password)
        tls = self.cfg.tls
        if tls.enabled:
            client.tls_set(ca_certs=tls.ca_file)
        client.max_queued_messages_set(b.max_queued)
        client.on_socket_open = no_delay
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_message = self._on_message
        return client

    def _network(self) -> None:
        b = self.cfg.broker
        backoff = Backoff(b.backoff_s, b.backoff_max_s)
        while not self._stopping.is_set():
            self._auth_refused = False
            try:
                self.client.connect(b.host, b.port, keepalive=b.keepalive_s)
            except (OSError, ValueError) as exc:  # refused, unreachable, DNS, TLS
                wait = backoff.failed()
                self.log.error("mqtt_connect_failed", broker=self.broker,
                               error=str(exc) or type(exc).__name__, retry_in_s=wait)
                self._stopping.wait(wait)
                continue
            self.client.loop_forever()  # until the connection ends (or close() disconnects)
            if self.counters["connects"] and not self._auth_refused:
                backoff.reset()
            wait = b.backoff_max_s if self._auth_refused else backoff.failed()
            if not self._stopping.is_set():
                self.log.info("mqtt_reconnecting", broker=self.broker, retry_in_s=wait)
                self._stopping.wait(wait)

    def _on_connect(self, client: mqtt.Client, _userdata: Any, _flags: Any,
                    reason: ReasonCode, _properties: Properties | None) -> None:
        if reason.is_failure:
            self._auth_refused = str(reason) in AUTH_REFUSED
            self.log.error("mqtt_refused", broker=self.broker, reason=str(reason),
                           credentials="refused: check broker.credentials_file"
                           if self._auth_refused else None)
            return
        self.counters["connects"] += 1
        options = SubscribeOptions(qos=1, noLocal=True, retainAsPublished=True,
                                   retainHandling=SubscribeOptions.RETAIN_DO_NOT_SEND)
        subscriptions = []
        if self.cfg.commands.enabled:
            subscriptions.append((self.topics.commands, options))
        if self.cfg.discovery.enabled:  # Home Assistant's birth message: discovery again
            subscriptions.append((f"{self.cfg.discovery.prefix}/status", options))
        if subscriptions:
            client.subscribe(subscriptions)
        self._connected.set()
        self._republish.set()
        self.log.info("mqtt_connected", broker=self.broker, base=self.topics.base,
                      tls=self.cfg.tls.enabled)

    def _on_disconnect(self, _client: mqtt.Client, _userdata: Any, _flags: Any,
                       reason: ReasonCode, _properties: Properties | None) -> None:
        was = self._connected.is_set()
        self._connected.clear()
        if was and not self._stopping.is_set():
            self.log.warning("mqtt_disconnected", broker=self.broker, reason=str(reason))

    def _publish(self, topic: str, payload: dict[str, Any] | str | bytes, *, qos: int = 0,
                 retain: bool = False) -> None:
        data = contract.encode(payload) if isinstance(payload, dict) else payload
        info = self.client.publish(topic, data, qos=qos, retain=retain)
        key = "published" if info.rc == mqtt.MQTT_ERR_SUCCESS else "dropped"
        self.counters[key] += 1

    # ------------------------------------------------------------------ commands

    def _on_message(self, _client: mqtt.Client, _userdata: Any, msg: mqtt.MQTTMessage) -> None:
        name = self.topics.command_name(msg.topic)
        if name is None:
            if msg.payload == b"online":  # Home Assistant (re)started
                self._republish.set()
            return
        if not msg.payload:  # a retained message being deleted (ours, or someone's)
            return
        decision = self.gate.decide(name, bytes(msg.payload), bool(msg.retain), self.wall())
        if decision.clear_retained:
            self._publish(msg.topic, b"", qos=1, retain=True)
        if not decision.execute:
            self._refuse(decision, "bridge")
            return
        if decision.cmd == STOP:
            self._stop_queue.put(decision)
            return
        try:
            self._queue.put_nowait(decision)
        except queue.Full:
            self._refuse(Decision(decision.cmd, decision.id, False,
                                  f"busy: {COMMAND_QUEUE} commands already wait for mowerd"),
                         "bridge")

    def _refuse(self, decision: Decision, by: str) -> None:
        self.counters["refused"] += 1
        self.log.warning("mqtt_command_refused", cmd=decision.cmd, id=decision.id,
                         error=decision.error)
        self._publish(self.topics.result, contract.result_payload(
            decision.cmd, decision.id, ok=False, error=decision.error, by=by, late=False,
            reply=None, now_wall=self.wall()), qos=1)

    def _commands(self, source: queue.Queue[Decision]) -> None:
        while not self._stopping.is_set():
            try:
                decision = source.get(timeout=0.2)
            except queue.Empty:
                continue
            self._execute(decision)

    def _execute(self, decision: Decision) -> None:
        timeout = min(self.cfg.daemon.request_timeout_s, decision.budget_s)
        reply: dict[str, Any] | None = None
        try:
            reply = self.ask(self.cfg.daemon.control_socket, {"cmd": decision.cmd},
                             timeout_s=timeout)
            ok, error = bool(reply["ok"]), reply.get("error")
        except ControlClientError as exc:
            ok, error = False, f"mowerd unreachable: {exc}"
        self.counters["commands"] += 1
        self.log.info("mqtt_command", cmd=decision.cmd, id=decision.id, ok=ok, error=error,
                      late=decision.late)
        self._publish(self.topics.result, contract.result_payload(
            decision.cmd, decision.id, ok=ok, error=error, by="mowerd", late=decision.late,
            reply=reply, now_wall=self.wall()), qos=1)

    # ------------------------------------------------------------------ the poller

    def poll(self) -> None:
        """One status request and what it calls for (the poller's period)."""
        now = self.wall()
        status: dict[str, Any] | None = None
        error = None
        try:
            status = self.ask(self.cfg.daemon.control_socket, {"cmd": "status"},
                              timeout_s=self.cfg.daemon.request_timeout_s)
        except ControlClientError as exc:
            error = str(exc)
        self.counters["polls"] += 1
        if error != self._poll_error:
            if error is None:
                self.log.info("mqtt_daemon_reachable", socket=self.cfg.daemon.control_socket)
            else:
                self.counters["poll_failures"] += 1
                self.log.warning("mqtt_daemon_unreachable", error=error)
            self._poll_error = error
        state = contract.state_payload(status, error, now)
        event = contract.fault_event(self._state, state)
        if event is not None:  # QoS 1: paho keeps it (bounded) while the broker is away
            self._publish(self.topics.fault, event, qos=1)
        changed = self._state is None or \
            contract.state_key(state) != contract.state_key(self._state)
        self._state = state
        if not self._connected.is_set():
            return
        again = self._republish.is_set()
        if again:
            self._republish.clear()
            self._publish(self.topics.availability, contract.ONLINE, qos=1, retain=True)
            if self.cfg.discovery.enabled:
                for topic, config in contract.discovery_configs(
                        self.topics, self.machine_id,
                        f"{self.cfg.machine.name} {self.machine_id}",
                        self.cfg.discovery.prefix, __version__):
                    self._publish(topic, config, qos=1, retain=True)
        if again or changed:
            self._publish(self.topics.state, state, qos=1, retain=True)
        if status is not None:
            if again or changed or self._status_due():
                self._publish(self.topics.status, contract.status_payload(status, now),
                              retain=True)
            pose = contract.pose_payload(status, now)
            if pose is not None:
                self._publish(self.topics.pose, pose)
        self._publish_run(again)

    def _status_due(self) -> bool:
        now = self.monotonic()
        if now >= self._status_at:
            self._status_at = now + self.cfg.publish.status_interval_s
            return True
        return False

    def _publish_run(self, again: bool) -> None:
        now = self.monotonic()
        if self.runs is None or (now < self._runs_at and not again):
            return
        self._runs_at = now + self.cfg.daemon.runs_poll_s
        run = self.runs.latest()
        if run is not None and (again or run.get("id") != self._last_run_id):
            self._last_run_id = run.get("id")
            self._publish(self.topics.run, run, qos=1, retain=True)

    # ------------------------------------------------------------------ running

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Poll and publish until ``should_stop()``; then availability offline, disconnect."""
        threads = [threading.Thread(target=self._network, name="mqtt-network", daemon=True),
                   threading.Thread(target=self._commands, args=(self._stop_queue,),
                                    name="mqtt-stop", daemon=True),
                   threading.Thread(target=self._commands, args=(self._queue,),
                                    name="mqtt-commands", daemon=True)]
        for thread in threads:
            thread.start()
        period = 1.0 / self.cfg.publish.pose_rate_hz
        due = self.monotonic()
        try:
            while not should_stop():
                self.poll()
                due = max(due + period, self.monotonic())  # late: skip, never catch up
                while not should_stop() and self.monotonic() < due:
                    time.sleep(min(0.05, max(0.0, due - self.monotonic())))
        finally:
            self.close(threads)

    def close(self, threads: list[threading.Thread]) -> None:
        if self._connected.is_set():
            info = self.client.publish(self.topics.availability, contract.OFFLINE, qos=1,
                                       retain=True)
            with contextlib.suppress(RuntimeError):  # gone meanwhile: the last will says it
                info.wait_for_publish(timeout=2.0)
        self._stopping.set()
        self.client.disconnect()
        for thread in threads:
            thread.join(5.0)
        if self.runs is not None:
            self.runs.close()
