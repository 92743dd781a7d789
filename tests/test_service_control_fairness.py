"""daemon.service.control_socket serving rules: fairness, one request in flight, deadlines, client
gone, idle limits from the last complete line, and a stop through a full client table.

The server's clock is injected: idle and probation limits are driven by the test, never by
waiting.  Each assertion is about order or about what was (not) carried out.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from typing import Any

import pytest
from helpers import connect, wait_until

from daemon.service.control_socket import (
    DEFAULT_DEADLINE_S,
    ControlServer,
    Pending,
    client_deadline,
    request_deadline,
    send_request,
)

LIMIT = 4096
CLIENT_TIMEOUT_S = 10.0


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Loop:
    """A handler that defers motion commands (like the control process) and answers later."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.deferred: list[tuple[dict[str, Any], Any, Pending]] = []
        self.lock = threading.Lock()

    def __call__(self, request: dict[str, Any], ctx: Any) -> Any:
        with self.lock:
            self.calls.append((request["cmd"], request.get("who")))
        if request["cmd"] in ("start", "stop"):
            pending = Pending()
            with self.lock:
                self.deferred.append((request, ctx, pending))
            return pending
        return {"ok": True, "cmd": request["cmd"], "who": request.get("who")}

    def answer_all(self) -> None:
        with self.lock:
            todo, self.deferred = self.deferred, []
        for request, _ctx, pending in todo:
            pending.respond({"ok": True, "cmd": request["cmd"]})


def _close(sock: socket.socket, reader: Any) -> None:
    """Really close: a makefile() reader keeps the descriptor open otherwise."""
    if reader is not None:
        reader.close()
    sock.close()


def _line(**request: Any) -> bytes:
    return json.dumps(request).encode() + b"\n"


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def loop() -> Loop:
    return Loop()


@pytest.fixture
def server(tmp_path, clock, loop):
    srv = ControlServer(tmp_path / "c.sock", loop, max_request_bytes=LIMIT, max_clients=3,
                        idle_timeout_s=60.0, evict_idle_s=5.0, probation_s=0.5, clock=clock)
    srv.start()
    yield srv
    srv.close()


def test_a_pipelining_client_does_not_delay_another(tmp_path):
    """Issue 10 case 2: 3000 pipelined status lines; another client's start is served first."""
    seen: list[str] = []

    def handler(request, _ctx):
        seen.append(request.get("who", "?"))
        if request.get("who") == "flood":
            time.sleep(0.0005)  # each line costs something, as a real status does
        return {"ok": True}

    with ControlServer(tmp_path / "c.sock", handler, max_request_bytes=LIMIT,
                       request_rate=1e9, request_burst=10**9) as srv:  # fairness alone
        flood, flood_reader = connect(srv.path, CLIENT_TIMEOUT_S)
        flood.sendall(_line(cmd="status", who="flood") * 3000)
        wait_until("the flood being served", lambda: len(seen) > 10)
        assert send_request(srv.path, {"cmd": "start", "who": "other"}, timeout_s=10.0)["ok"]
        assert seen.count("flood") < 3000, "the other client waited for the whole flood"
        for _ in range(3000):
            assert json.loads(flood_reader.readline())["ok"]
        flood.close()


def test_the_request_budget_holds_a_flood_but_never_a_stop(tmp_path, loop, clock):
    """A client pipelining requests gets ``request_burst`` of them at once and then
    ``request_rate`` a second, whoever else is asking; a stop from another client is served
    at once, and a line that merely mentions "stop" is no stop."""
    with ControlServer(tmp_path / "c.sock", loop, max_request_bytes=LIMIT,
                       request_rate=10.0, request_burst=5, clock=clock) as srv:
        flood, flood_reader = connect(srv.path, CLIENT_TIMEOUT_S)
        flood.sendall(_line(cmd="status", who="stop") * 40)
        wait_until("the burst", lambda: len(loop.calls) == 5)
        time.sleep(0.1)  # the server had time for more: the budget is spent, the clock frozen
        assert len(loop.calls) == 5
        sock, reader = connect(srv.path, CLIENT_TIMEOUT_S)
        sock.sendall(_line(cmd="stop", who="operator"))
        wait_until("the stop", lambda: ("stop", "operator") in loop.calls)
        loop.answer_all()
        assert json.loads(reader.readline())["ok"]
        clock.t += 1.0  # ten lines' worth, of which the burst holds five
        wait_until("the refill", lambda: len(loop.calls) == 11)
        time.sleep(0.1)
        assert len(loop.calls) == 11
        assert srv.counters["throttled_rounds"] > 0
        _close(sock, reader)
        _close(flood, flood_reader)


def test_the_request_budget_is_shared_round_robin(tmp_path, loop, clock):
    """With the budget spent, the next line goes to the client the budget made wait first,
    not always to the client that happens to come first in the table."""
    with ControlServer(tmp_path / "c.sock", loop, max_request_bytes=LIMIT,
                       request_rate=10.0, request_burst=1, clock=clock) as srv:
        flood, flood_reader = connect(srv.path, CLIENT_TIMEOUT_S)
        flood.sendall(_line(cmd="status", who="flood") * 20)
        wait_until("the burst", lambda: len(loop.calls) == 1)
        other, other_reader = connect(srv.path, CLIENT_TIMEOUT_S)
        other.sendall(_line(cmd="status", who="other"))
        time.sleep(0.1)  # both wait for the budget now
        for n in (2, 3):
            clock.t += 0.1  # one line's worth
            wait_until(f"line {n}", lambda n=n: len(loop.calls) == n)
        assert ("status", "other") in loop.calls, loop.calls
        assert json.loads(other_reader.readline())["who"] == "other"
        _close(other, other_reader)
        _close(flood, flood_reader)


def test_one_request_in_flight_per_client_and_replies_in_order(server, loop):
    sock, reader = connect(server.path, CLIENT_TIMEOUT_S)
    sock.sendall(_line(cmd="start") + _line(cmd="status", who="a") + _line(cmd="status"))
    wait_until("the start in flight", lambda: loop.deferred)
    time.sleep(0.05)  # the server had time to take more lines: it must not have
    assert [c for c, _ in loop.calls] == ["start"]
    loop.answer_all()
    assert [json.loads(reader.readline())["cmd"] for _ in range(3)] == ["start", "status",
                                                                          "status"]
    assert [c for c, _ in loop.calls] == ["start", "status", "status"]
    sock.close()


def test_a_client_that_went_away_has_its_request_cancelled_but_never_a_stop(server, loop):
    cancelled: list[str] = []
    for cmd in ("start", "stop"):
        sock, reader = connect(server.path, CLIENT_TIMEOUT_S)
        sock.sendall(_line(cmd=cmd))
        wait_until(f"the {cmd} in flight", lambda: len(loop.deferred) == 1)
        loop.deferred[0][2].on_cancel = lambda cmd=cmd: cancelled.append(cmd)
        _close(sock, reader)
        wait_until("the close being seen",
                   lambda cmd=cmd: server.counters["cancelled"] or cmd == "stop")
        time.sleep(0.05)
        loop.deferred.clear()
    assert cancelled == ["start"]


def test_stops_queued_behind_a_request_are_served_after_the_client_left(server, loop):
    sock, reader = connect(server.path, CLIENT_TIMEOUT_S)
    sock.sendall(_line(cmd="start") + _line(cmd="status") + _line(cmd="stop"))
    wait_until("the start in flight", lambda: loop.deferred)
    _close(sock, reader)
    time.sleep(0.05)
    loop.answer_all()
    wait_until("the stop", lambda: ("stop", None) in loop.calls)
    assert [c for c, _ in loop.calls] == ["start", "stop"]  # the status was dropped


def test_deadline_from_the_request_or_the_default():
    assert request_deadline({"timeout_s": 3}, 100.0) == 103.0
    assert request_deadline({}, 100.0) == 100.0 + DEFAULT_DEADLINE_S
    for junk in ("3", None, True, float("nan"), -1.0, [1]):
        assert request_deadline({"timeout_s": junk}, 100.0) == 100.0 + DEFAULT_DEADLINE_S
    assert request_deadline({"timeout_s": 1e9}, 0.0) == 300.0
    assert client_deadline(3.0) == pytest.approx(2.7)
    assert client_deadline(30.0) == pytest.approx(29.5)


def test_the_handler_gets_the_deadline_of_the_line(server, loop, clock):
    sock, _ = connect(server.path, CLIENT_TIMEOUT_S)
    clock.t = 2000.0
    sock.sendall(_line(cmd="start", timeout_s=2.5))
    wait_until("the start", lambda: loop.deferred)
    ctx = loop.deferred[0][1]
    assert ctx.arrival == 2000.0 and ctx.deadline == 2002.5
    assert not ctx.expired(2002.5) and ctx.expired(2002.6)
    sock.close()


def test_idle_counts_from_the_last_complete_line_not_from_any_byte(server, clock):
    """Issue 10 case 2: a client dribbling one byte at a time is idle, and is dropped."""
    sock, reader = connect(server.path, CLIENT_TIMEOUT_S)
    start = clock.t
    with pytest.raises((BrokenPipeError, ConnectionResetError)):
        for _ in range(200):
            sock.sendall(b" ")
            time.sleep(0.01)
            clock.t += 1.0
    assert clock.t - start > 60.0  # not dropped before the idle limit ...
    assert reader.readline() == b""  # ... but dropped, although bytes kept coming
    _close(sock, reader)
    busy, busy_reader = connect(server.path, CLIENT_TIMEOUT_S)
    for _ in range(70):
        busy.sendall(_line(cmd="status"))
        assert json.loads(busy_reader.readline())["ok"]
        clock.t += 1.0
    _close(busy, busy_reader)


def test_a_stop_gets_through_a_full_client_table(server, loop):
    """Issue 10 case 2: every slot held by dribbling clients; a new connection's stop runs."""
    held = [connect(server.path, CLIENT_TIMEOUT_S) for _ in range(3)]
    for sock, _ in held:
        sock.sendall(b"{")
    time.sleep(0.05)
    stop, stop_reader = connect(server.path, CLIENT_TIMEOUT_S)
    stop.sendall(_line(cmd="stop"))
    wait_until("the stop", lambda: loop.deferred)
    assert loop.deferred[0][0]["cmd"] == "stop"
    loop.answer_all()
    assert json.loads(stop_reader.readline()) == {"ok": True, "cmd": "stop"}
    assert stop_reader.readline() == b""  # served on probation, then closed
    assert server.counters["probation_stops"] == 1
    for sock, reader in [*held, (stop, stop_reader)]:
        _close(sock, reader)


def test_full_table_evicts_a_long_idle_client_else_refuses(server, clock):
    held = [connect(server.path, CLIENT_TIMEOUT_S) for _ in range(3)]
    time.sleep(0.05)
    extra, extra_reader = connect(server.path, CLIENT_TIMEOUT_S)
    extra.sendall(_line(cmd="status"))
    reply = json.loads(extra_reader.readline())
    assert reply["ok"] is False and "too many clients" in reply["error"]
    extra.close()
    clock.t += 6.0  # the held ones have sent nothing for longer than evict_idle_s
    held[1][0].sendall(_line(cmd="status"))  # ... except this one
    assert json.loads(held[1][1].readline())["ok"]
    newcomer, newcomer_reader = connect(server.path, CLIENT_TIMEOUT_S)
    newcomer.sendall(_line(cmd="status", who="new"))
    assert json.loads(newcomer_reader.readline())["who"] == "new"
    closed = []
    for sock, reader in (held[0], held[2]):
        sock.settimeout(0.5)  # the one still connected says nothing
        with contextlib.suppress(TimeoutError):
            closed.append(json.loads(reader.readline())["error"])
    assert len(closed) == 1 and "closed: no request for 6 s" in closed[0]
    assert server.counters["evicted"] == 1
    for sock, reader in [*held, (newcomer, newcomer_reader)]:
        _close(sock, reader)


def test_a_client_just_answered_after_a_long_request_is_not_idle(server, loop, clock):
    """Idle limits count from our last reply too: a client whose start took longer than
    ``evict_idle_s`` is neither evicted nor sent a second line for its one request."""
    waiting, waiting_reader = connect(server.path, CLIENT_TIMEOUT_S)
    waiting.sendall(_line(cmd="start"))
    wait_until("the start in flight", lambda: loop.deferred)
    held = [connect(server.path, CLIENT_TIMEOUT_S) for _ in range(2)]
    clock.t += 6.0  # the start took longer than evict_idle_s
    for sock, reader in held:  # the other two are active
        sock.sendall(_line(cmd="status"))
        assert json.loads(reader.readline())["ok"]
    loop.answer_all()
    assert json.loads(waiting_reader.readline())["cmd"] == "start"
    newcomer, newcomer_reader = connect(server.path, CLIENT_TIMEOUT_S)
    newcomer.sendall(_line(cmd="status", who="new"))
    reply = json.loads(newcomer_reader.readline())
    assert reply["ok"] is False and "too many clients" in reply["error"]
    waiting.settimeout(0.3)
    with pytest.raises(TimeoutError):  # nothing more for the client that was answered
        waiting_reader.readline()
    assert server.counters["evicted"] == 0
    for sock, reader in [*held, (waiting, waiting_reader), (newcomer, newcomer_reader)]:
        _close(sock, reader)


def test_a_client_takes_the_first_reply_line_as_its_reply(tmp_path):
    """One request, one reply: a line after it (an eviction notice) is not part of it."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(tmp_path / "c.sock"))
    listener.listen(1)

    def serve() -> None:
        conn, _ = listener.accept()
        with conn:
            conn.recv(4096)
            conn.sendall(b'{"ok": true, "n": 1}\n{"ok": false, "error": "closed"}\n')

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    assert send_request(tmp_path / "c.sock", {"cmd": "status"}, timeout_s=5.0) == {
        "ok": True, "n": 1}
    t.join(5.0)
    listener.close()


def test_probation_expires_with_too_many_clients(server, clock):
    held = [connect(server.path, CLIENT_TIMEOUT_S) for _ in range(3)]
    time.sleep(0.05)
    quiet, quiet_reader = connect(server.path, CLIENT_TIMEOUT_S)
    time.sleep(0.05)
    clock.t += 1.0
    reply = json.loads(quiet_reader.readline())
    assert reply["ok"] is False and "too many clients (limit 3)" in reply["error"]
    for sock, reader in [*held, (quiet, quiet_reader)]:
        _close(sock, reader)
