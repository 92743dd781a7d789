"""Issue 10 cases 2, 7 and 8 against the real service (the in-process rig of
service_rig.py: ``daemon.service.daemon.run`` and the plant on a ``virtual`` bus).

Assertions are about order and about what was (never) carried out, not about time.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import threading
from pathlib import Path
from typing import Any

from helpers import WAIT_S, connect, wait_until
from service_rig import Rig, ready_to_start, upload
from vcan.silproc import straight_path

from daemon.service.control_socket import encode_reply


def _active_file(r: Rig) -> str:
    return (r.tmp / "state" / "paths" / "active").read_text().strip()


def test_a_start_past_its_deadline_is_never_carried_out(rig: Rig) -> None:
    """Case 2: the client gave up (its deadline passed); the start must not run later."""
    r = rig
    ready_to_start(r)
    assert upload(r, straight_path(20.0))["ok"]
    late = r.ask(cmd="start", timeout_s=0.0)
    assert late["ok"] is False and "deadline passed" in late["error"], late
    status = r.ask(cmd="status")
    assert status["state"] == "IDLE"
    assert status["service"]["requests_expired"] == 1
    stop = r.ask(cmd="stop", timeout_s=0.0)  # stop: always carried out, however late
    assert "deadline" not in stop.get("error", ""), stop


def test_a_pipelining_client_delays_neither_start_nor_stop(rig: Rig) -> None:
    """Case 2: 3000 pipelined status lines from one client; another's start and stop."""
    r = rig
    ready_to_start(r)
    assert upload(r, straight_path(20.0))["ok"]
    flood, reader = connect(r.tmp / "control.sock")
    answered: list[bool] = []

    def read_all() -> None:
        for _ in range(3000):
            line = reader.readline()
            if not line:
                return
            answered.append(json.loads(line)["ok"])

    t = threading.Thread(target=read_all, daemon=True)
    t.start()
    flood.sendall(b'{"cmd":"status"}\n' * 3000)
    wait_until("the flood being answered", lambda: answered)
    started = r.ask(cmd="start")
    assert started["ok"], started
    at_start = len(answered)
    stopped = r.ask(cmd="stop")
    assert stopped["ok"], stopped
    assert at_start < 3000, "the start waited for the whole flood"
    t.join(WAIT_S)
    assert len(answered) == 3000 and all(answered)
    assert r.ask(cmd="status")["control"]["server"]["throttled_rounds"] > 0  # the budget held
    reader.close()
    flood.close()


def test_stop_gets_through_a_table_full_of_dribbling_clients(rig: Rig) -> None:
    """Case 2: eight connections dribbling a byte each hold every slot; a stop still runs."""
    r = rig
    ready_to_start(r)
    assert upload(r, straight_path(30.0))["ok"]
    assert r.ask(cmd="start")["ok"]
    wait_until("FOLLOWING", lambda: r.state() == "FOLLOWING")
    held = [connect(r.tmp / "control.sock") for _ in range(8)]
    for sock, _ in held:
        sock.sendall(b"{")
    refused = r.ask(cmd="status")
    assert refused["ok"] is False and "too many clients" in refused["error"]
    stop = r.ask(cmd="stop")
    assert stop["ok"], stop
    assert stop["state"] != "FOLLOWING"
    for sock, reader in held:
        reader.close()
        sock.close()


def test_a_refused_select_never_changes_the_active_path(rig: Rig) -> None:
    """Case 8: start then select B pipelined: B is refused, A stays active everywhere."""
    r = rig
    ready_to_start(r)
    a = upload(r, straight_path(30.0))["path"]["path_id"]
    b = upload(r, straight_path(12.0, name="other"), select=False)["path"]["path_id"]
    for _ in range(10):  # a race on the old code (40 of 60 tries): every try must hold
        sock, reader = connect(r.tmp / "control.sock")
        sock.sendall(encode_reply({"cmd": "start"})
                     + encode_reply({"cmd": "select", "path_id": b}))
        started, selected = json.loads(reader.readline()), json.loads(reader.readline())
        assert started["ok"], started
        assert selected["ok"] is False and "stored as active" not in selected["error"]
        assert r.ask(cmd="paths")["active"] == a
        assert r.ask(cmd="status")["active_path_id"] == a
        assert _active_file(r) == a
        reader.close()
        sock.close()
        r.ask(cmd="stop")
        wait_until("stopped", lambda: r.state() in ("IDLE", "FINISHED"))
    assert r.ask(cmd="select", path_id=b)["ok"]  # accepted now: and recorded
    assert _active_file(r) == b == r.ask(cmd="paths")["active"]
    assert r.ask(cmd="status")["active_path_id"] == b


def test_the_loop_process_never_parses_an_upload(rig: Rig, monkeypatch) -> None:
    """Case 7: parsing and validation happen in the control process, not the loop's."""
    r = rig
    ready_to_start(r)

    def forbidden(*_args: Any, **_kw: Any) -> Any:
        raise AssertionError("a path was parsed in the loop's process")

    import daemon.paths.codec
    import daemon.paths.store

    monkeypatch.setattr(daemon.paths.codec, "load_path", forbidden)
    monkeypatch.setattr(daemon.paths.store, "load_path", forbidden)
    reply = upload(r, straight_path(20.0))
    assert reply["ok"], reply
    assert r.ask(cmd="status")["active_path_id"] == reply["path"]["path_id"]
    assert r.ask(cmd="paths")["paths"][0]["points"] > 0


def test_a_dead_control_process_is_restarted_and_the_loop_runs_on(rig: Rig) -> None:
    r = rig
    first = ready_to_start(r)
    pid = first["control"]["pid"]
    frames = first["loop"]["frames"]
    os.kill(pid, signal.SIGKILL)
    status = wait_until("the restarted control process",
                        lambda: _try_status(r.tmp / "control.sock", pid))
    assert status["control"]["starts"] == 2 and status["control"]["exits"] == 1
    assert status["loop"]["frames"] > frames and status["state"] == "IDLE"
    assert status["fault"] == "NONE"


def _try_status(sock_path: Path, old_pid: int) -> dict[str, Any] | None:
    from daemon.service.control_socket import ControlClientError, send_request

    try:
        status = send_request(sock_path, {"cmd": "status"}, timeout_s=2.0)
    except ControlClientError:
        return None
    control = status.get("control") or {}
    return status if status.get("ok") and control.get("pid") not in (None, old_pid) else None


def _stuck_worker(r: Rig) -> tuple[int, socket.socket, Any]:
    """The control worker stopped (SIGSTOP) with a ``paths`` request in it, unanswered."""
    pid = r.ask(cmd="status")["control"]["worker"]["pid"]
    os.kill(pid, signal.SIGSTOP)
    sock, reader = connect(r.tmp / "control.sock")
    sock.sendall(encode_reply({"cmd": "paths"}))
    wait_until("the paths request with the worker",
               lambda: r.ask(cmd="status")["control"]["worker"]["in_flight"] == 1)
    return pid, sock, reader


def test_a_stop_gets_through_while_the_control_worker_is_stuck(rig: Rig) -> None:
    """Items 2 and 7: heavy work cannot hold a stop -- not even when it never ends."""
    r = rig
    ready_to_start(r)
    assert upload(r, straight_path(30.0))["ok"]
    assert r.ask(cmd="start")["ok"]
    wait_until("FOLLOWING", lambda: r.state() == "FOLLOWING")
    pid, sock, reader = _stuck_worker(r)
    try:
        stop = r.ask(cmd="stop")
        assert stop["ok"], stop
        assert stop["state"] != "FOLLOWING"
        assert not select.select([sock], [], [], 0)[0], "paths answered by a stopped worker"
    finally:
        os.kill(pid, signal.SIGCONT)
    assert json.loads(reader.readline())["ok"]  # and the heavy request completes after
    reader.close()
    sock.close()


def test_a_killed_control_worker_is_restarted_and_its_request_answered(rig: Rig) -> None:
    r = rig
    ready_to_start(r)
    pid, sock, reader = _stuck_worker(r)
    os.kill(pid, signal.SIGKILL)
    reply = json.loads(reader.readline())
    assert reply["ok"] is False and "control worker exited" in reply["error"], reply
    worker = wait_until("the restarted worker",
                        lambda: (w := r.ask(cmd="status")["control"]["worker"])["pid"]
                        not in (None, pid) and w)
    assert (worker["starts"], worker["exits"], worker["failed"]) == (2, 1, 1)
    assert r.ask(cmd="paths")["ok"]
    reader.close()
    sock.close()
