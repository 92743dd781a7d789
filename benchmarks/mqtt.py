"""mowerd-mqtt: pose publish rate (achieved vs configured) and command round trip.

One run: the real service with the SIL plant (tests/service_rig.py, python-can virtual bus),
a real mosquitto on a free localhost port (tests/mqtt_rig.py), the bridge in this process.

* **pose rate**: per configured ``publish.pose_rate_hz``, a fresh bridge publishes for
  ``--seconds``; a subscriber counts the pose messages and times them on arrival.
* **command round trip**: a client publishes ``cmd/<name>`` (a fresh id and ts) and waits
  for the ``result`` with that id: client -> broker -> bridge -> control socket -> mowerd's
  loop -> back.  The **reference**, interleaved with it in the same run: the same command
  straight over the control socket (``send_request``, what mowerctl does).

``python benchmarks/mqtt.py [--rates 2,5,10] [--seconds 6] [--commands 200]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import paho.mqtt.client as mqtt  # noqa: E402
import pytest  # noqa: E402
from mqtt_rig import Subscriber, bridge_toml, broker, running_bridge  # noqa: E402
from service_rig import ready_to_start, running_rig  # noqa: E402

from daemon.mqtt.contract import Topics  # noqa: E402
from daemon.service.control_socket import send_request  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def pose_rate(port: int, tmp: Path, socket_path: Path, rate: float, seconds: float
              ) -> tuple[int, float]:
    machine = f"rate{int(rate * 10)}"
    topics = Topics.of("mowerd", machine)
    listener = Subscriber(port, (topics.pose,))
    config = bridge_toml(tmp, port, socket_path, machine,
                         publish={"pose_rate_hz": rate, "status_interval_s": 5.0},
                         discovery={"enabled": False})
    with running_bridge(config):
        time.sleep(seconds + 1.0)
    listener.close()
    poses = listener.on(topics.pose)[1:]  # the first may come while the bridge connects
    if len(poses) < 2:
        return len(poses), 0.0
    return len(poses), (len(poses) - 1) / (poses[-1].t - poses[0].t)


def round_trips(port: int, tmp: Path, socket_path: Path, commands: list[str], n: int
                ) -> dict[str, tuple[list[float], list[float]]]:
    topics = Topics.of("mowerd", "bench")
    client = Subscriber(port, (topics.result,))
    arrived = threading.Condition()
    answered: dict[str, float] = {}  # id -> perf_counter() at the result's arrival

    def on_message(_c: object, _u: object, msg: mqtt.MQTTMessage) -> None:
        t = time.perf_counter()
        with arrived:
            answered[json.loads(msg.payload)["id"]] = t
            arrived.notify_all()

    client.client.on_message = on_message
    out: dict[str, tuple[list[float], list[float]]] = {c: ([], []) for c in commands}
    config = bridge_toml(tmp, port, socket_path, "bench", discovery={"enabled": False},
                         publish={"pose_rate_hz": 2.0})
    with running_bridge(config) as b:
        while not b.events.named("mqtt_connected"):
            time.sleep(0.05)
        time.sleep(0.5)  # its subscription settles
        for _ in range(n):
            for cmd in commands:
                cmd_id = uuid.uuid4().hex[:16]
                t0 = time.perf_counter()
                client.client.publish(topics.command(cmd),
                                      json.dumps({"id": cmd_id, "ts": time.time()}), qos=1)
                def done(cid: str = cmd_id) -> bool:
                    return cid in answered

                with arrived:
                    if not arrived.wait_for(done, timeout=10.0):
                        raise SystemExit(f"no result for {cmd} {cmd_id}")
                    out[cmd][0].append(answered.pop(cmd_id) - t0)
                t0 = time.perf_counter()
                send_request(socket_path, {"cmd": cmd}, timeout_s=10.0)
                out[cmd][1].append(time.perf_counter() - t0)
    client.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="2,5,10", help="pose rates to try, Hz (max 10)")
    ap.add_argument("--seconds", type=float, default=6.0, help="seconds per rate")
    ap.add_argument("--commands", type=int, default=200, help="round trips per command")
    args = ap.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    with tempfile.TemporaryDirectory() as d, pytest.MonkeyPatch.context() as mp:
        tmp = Path(d)
        (tmp / "rig").mkdir()
        (tmp / "broker").mkdir()
        with running_rig(tmp / "rig", mp) as rig, broker(tmp / "broker") as m:
            ready_to_start(rig)
            socket_path = rig.tmp / "control.sock"
            status = [send_request(socket_path, {"cmd": "status"}) for _ in range(3)]
            assert status[-1]["ok"]
            rate_rows = [(r, *pose_rate(m.port, tmp, socket_path, r, args.seconds))
                         for r in rates]
            trips = round_trips(m.port, tmp, socket_path, ["reset", "stop"], args.commands)
            polls = []
            for _ in range(args.commands):
                t0 = time.perf_counter()
                send_request(socket_path, {"cmd": "status"})
                polls.append(time.perf_counter() - t0)
    load = os.getloadavg()[0]
    print("mowerd-mqtt against the service rig (SIL plant, python-can virtual bus) and mosquitto "
          f"on localhost; this 2-core machine, load average {load:.1f}")
    print()
    print("| pose rate configured Hz | achieved Hz | achieved / configured | messages |")
    print("|---:|---:|---:|---:|")
    for rate, count, achieved in rate_rows:
        print(f"| {rate:g} | {achieved:.2f} | {achieved / rate:.3f} | {count} |")
    print()
    print("| command | n | MQTT round trip p50 ms | p99 ms | control socket p50 ms | p99 ms "
          "| p50 MQTT / socket |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for cmd, (via_mqtt, direct) in trips.items():
        p50, ref = statistics.median(via_mqtt), statistics.median(direct)
        print(f"| {cmd} | {len(via_mqtt)} | {1e3 * p50:.2f} | "
              f"{1e3 * percentile(via_mqtt, 0.99):.2f} | {1e3 * ref:.2f} | "
              f"{1e3 * percentile(direct, 0.99):.2f} | {p50 / ref:.1f} |")
    print()
    print(f"the bridge's status poll over the control socket (n={len(polls)}): p50 "
          f"{1e3 * statistics.median(polls):.2f} ms, p99 {1e3 * percentile(polls, 0.99):.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
