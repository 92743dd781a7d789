"""The control worker process (daemon.service.control_worker) behind a ControlServer.

The worker runs ``control_worker_hooks.gated``: a request with ``"gate": true`` blocks the
worker, holding its GIL, until the test opens the gate -- the worker is provably busy
(not merely slow) while the test checks what the server does meanwhile.  Assertions are
about order and about what was (never) carried out; waits are bounded conditions.
"""

from __future__ import annotations

import base64
import dataclasses
import errno
import json
import os
import select
import signal
import threading
from pathlib import Path
from typing import Any

import pytest
from helpers import AT_ORIGIN, connect, path_bytes, wait_until

from daemon.config import Config
from daemon.service.control_socket import ControlServer, PeerCred, Pending
from daemon.service.control_worker import Forward, WorkerContext, WorkerLink, path_handler

TESTS = Path(__file__).resolve().parent
HEAVY = frozenset({"paths", "upload", "select"})


class Gate:
    """The hook's log (who the worker started) and its release FIFO."""

    def __init__(self, tmp: Path):
        self.log = tmp / "worker.log"
        self.log.touch()
        self.release = tmp / "release"
        os.mkfifo(self.release)

    def seen(self) -> list[Any]:
        return [json.loads(line) for line in self.log.read_text().splitlines()]

    def open(self) -> None:
        """One byte to the blocked worker (waiting until it has the FIFO open)."""

        def writer() -> int | None:
            try:
                return os.open(self.release, os.O_WRONLY | os.O_NONBLOCK)
            except OSError as exc:
                if exc.errno != errno.ENXIO:  # ENXIO: no reader yet
                    raise
                return None

        fd = wait_until("the worker at the gate", writer)
        os.write(fd, b"x")
        os.close(fd)


class Loop:
    """The control process's handler, as far as these tests need it: a stop is deferred
    (as it waits for the loop), everything else answered at once; calls recorded."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any, str]] = []
        self.stops: list[Pending] = []

    def __call__(self, request: dict[str, Any], ctx: Any) -> Any:
        self.calls.append((request["cmd"], request.get("who"), threading.current_thread().name))
        if request["cmd"] == "stop":
            pending = Pending()
            self.stops.append(pending)
            return pending
        return {"ok": True, "cmd": request["cmd"], "who": request.get("who")}


class Events:
    """A structlog stand-in for the link's log."""

    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def error(self, event: str, **kw: Any) -> None:
        self.events.append((event, kw))

    info = error


@pytest.fixture
def gate(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Gate:
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p))  # for the worker
    return Gate(tmp_path)


def _server(tmp_path: Path, gate: Gate, loop: Loop, *, max_queued: int = 32,
            discarded: list[dict[str, Any]] | None = None,
            log: Events | None = None) -> ControlServer:
    worker = WorkerLink("control_worker_hooks:gated",
                        {"log": str(gate.log), "release": str(gate.release)},
                        commands=HEAVY, log=log or Events(), max_queued=max_queued)
    return ControlServer(tmp_path / "c.sock", loop, max_request_bytes=1 << 20,
                         inline_bytes=1000, worker=worker,
                         discard=(discarded if discarded is not None else []).append)


class Client:
    def __init__(self, path: Path):
        self.sock, self.reader = connect(path)

    def send(self, **request: Any) -> None:
        self.sock.sendall(json.dumps(request).encode() + b"\n")

    def reply(self) -> dict[str, Any]:
        line = self.reader.readline()
        assert line, "the server closed the connection without a reply"
        return json.loads(line)

    def nothing_yet(self) -> bool:
        return not select.select([self.sock], [], [], 0)[0]

    def close(self) -> None:
        self.reader.close()
        self.sock.close()


def test_a_stop_is_served_while_the_worker_is_stuck_in_a_heavy_request(tmp_path, gate):
    """Issue 10 items 2 and 7: the heavy request holds the worker (and its GIL); a stop from
    another client is answered and handed on meanwhile, and the heavy one completes after."""
    loop = Loop()
    with _server(tmp_path, gate, loop) as srv:
        heavy = Client(srv.path)
        heavy.send(cmd="paths", who="heavy", gate=True)
        heavy.send(cmd="status", who="after")  # pipelined: waits for the paths reply
        wait_until("the worker inside the heavy request", lambda: gate.seen() == ["heavy"])
        stop = Client(srv.path)
        stop.send(cmd="stop", who="stop")
        wait_until("the stop handed on", lambda: loop.stops)
        loop.stops[0].respond({"ok": True, "cmd": "stop"})
        assert stop.reply() == {"ok": True, "cmd": "stop"}
        assert heavy.nothing_yet() and gate.seen() == ["heavy"]  # still in the worker
        assert [c[:2] for c in loop.calls] == [("stop", "stop")]
        gate.open()
        done = heavy.reply()
        assert done["who"] == "heavy" and done["pid"] != os.getpid()  # served by the worker
        assert heavy.reply()["who"] == "after"  # replies in order, one request in flight
        assert [c[:2] for c in loop.calls] == [("stop", "stop"), ("status", "after")]
        heavy.close()
        stop.close()


def test_a_long_line_is_parsed_by_the_worker_and_comes_back_for_the_handler(tmp_path, gate):
    loop = Loop()
    with _server(tmp_path, gate, loop) as srv:
        busy = Client(srv.path)
        busy.send(cmd="paths", who="busy", gate=True)
        wait_until("the worker busy", lambda: gate.seen() == ["busy"])
        long = Client(srv.path)
        long.send(cmd="status", who="long", pad="x" * 5000)  # > inline_bytes
        short = Client(srv.path)
        short.send(cmd="status", who="short")
        assert short.reply()["who"] == "short"  # parsed and answered on the server thread
        assert long.nothing_yet()  # queued behind the busy worker: it parses long lines
        gate.open()
        assert busy.reply()["who"] == "busy"
        assert long.reply() == {"ok": True, "cmd": "status", "who": None}  # only its cmd
        assert {c[2] for c in loop.calls} == {"control-socket"}
        for client in (busy, long, short):
            client.close()


def test_a_killed_worker_is_restarted_and_its_request_gets_an_error_reply(tmp_path, gate):
    log = Events()
    with _server(tmp_path, gate, Loop(), log=log) as srv:
        worker = srv._worker
        assert worker is not None
        client = Client(srv.path)
        client.send(cmd="paths", who="victim", gate=True)
        wait_until("the worker busy", lambda: gate.seen() == ["victim"])
        pid = worker.status()["pid"]
        os.kill(pid, signal.SIGKILL)
        reply = client.reply()
        assert reply["ok"] is False and "control worker exited while serving 'paths'" in (
            reply["error"])
        wait_until("a new worker", lambda: worker.status()["pid"] not in (None, pid))
        client.send(cmd="paths", who="later")
        later = client.reply()
        assert later["ok"] and later["pid"] == worker.status()["pid"] != pid
        status = worker.status()
        assert (status["starts"], status["exits"], status["failed"]) == (2, 1, 1)
        exited = [kw for event, kw in log.events if event == "control_worker_exited"]
        assert exited == [{"pid": pid, "code": -signal.SIGKILL, "restart_in_s": 0.5}]
        client.close()


def test_deadlines_hold_through_the_worker(tmp_path, gate):
    with _server(tmp_path, gate, Loop()) as srv:
        busy = Client(srv.path)
        busy.send(cmd="paths", who="busy", gate=True)
        wait_until("the worker busy", lambda: gate.seen() == ["busy"])
        late, fine = Client(srv.path), Client(srv.path)
        late.send(cmd="paths", who="late", timeout_s=0.0)
        fine.send(cmd="paths", who="fine", timeout_s=300.0)
        wait_until("both with the worker", lambda: srv._worker.status()["in_flight"] == 3)
        gate.open()
        assert busy.reply()["ok"]
        refused = late.reply()
        assert refused == {"ok": False, "error": "deadline passed before the control worker"
                           " took 'paths'; nothing was done"}
        assert fine.reply()["who"] == "fine"
        assert gate.seen() == ["busy", "fine"]  # the late one never ran
        for client in (busy, late, fine):
            client.close()


def test_a_client_that_went_away_is_cancelled_through_the_worker(tmp_path, gate):
    """Queued in the worker: never run.  Already run, its forward to the loop: discarded."""
    loop, discarded = Loop(), []
    with _server(tmp_path, gate, loop, discarded=discarded) as srv:
        worker = srv._worker
        assert worker is not None
        selecting = Client(srv.path)
        selecting.send(cmd="select", who="sel", gate=True)
        wait_until("the worker busy", lambda: gate.seen() == ["sel"])
        queued = Client(srv.path)
        queued.send(cmd="paths", who="gone")
        wait_until("queued with the worker", lambda: worker.status()["in_flight"] == 2)
        queued.close()
        selecting.close()
        wait_until("both cancelled", lambda: worker.status()["cancelled"] == 2)
        assert srv.counters["cancelled"] == 2
        gate.open()
        wait_until("the forward discarded", lambda: discarded)
        assert discarded == [{"cmd": "set_path", "who": "sel"}]
        after = Client(srv.path)
        after.send(cmd="select", who="after")
        assert after.reply() == {"ok": True, "cmd": "set_path", "who": "after"}
        assert gate.seen() == ["sel", "after"]  # "gone" never ran
        assert [c[:2] for c in loop.calls] == [("set_path", "after")]
        after.close()


def test_the_queue_to_the_worker_is_bounded_and_counts_its_drops(tmp_path, gate):
    with _server(tmp_path, gate, Loop(), max_queued=1) as srv:
        busy = Client(srv.path)
        busy.send(cmd="paths", who="busy", gate=True)
        wait_until("the worker busy", lambda: gate.seen() == ["busy"])
        other = Client(srv.path)
        other.send(cmd="upload", who="other")
        refused = other.reply()
        assert refused["ok"] is False and "daemon busy: 1 requests wait" in refused["error"]
        assert srv._worker.status()["dropped"] == 1
        gate.open()
        assert busy.reply()["ok"]
        busy.close()
        other.close()


def test_the_path_handler_records_active_only_on_the_loops_yes(tmp_path):
    """mowerd's worker handler: select -> a set_path forward; settle records or discards."""
    files = dataclasses.replace(Config().files, state_dir=str(tmp_path))
    handle = path_handler(Config(files=files))
    ctx = WorkerContext(PeerCred(1, 2, 3), 0.0, float("inf"),
                        {"state": "IDLE", "fix_lat_lon": list(AT_ORIGIN), "active_path_id": None})
    store = tmp_path / "paths"
    forwards = []
    for length in (20.0, 30.0):
        upload = {"cmd": "upload", "data_b64": base64.b64encode(path_bytes(length)).decode(),
                  "select": True}
        forward = handle(upload, ctx)
        assert isinstance(forward, Forward) and forward.request["cmd"] == "set_path"
        forwards.append(forward.request)
    (file_a, id_a), (file_b, id_b) = (f["prepared"] for f in forwards)
    assert os.path.exists(file_a) and not (store / "active").exists()  # nothing recorded yet
    yes = handle({"cmd": "settle", "activation": forwards[0], "loop": {"ok": True}}, ctx)
    assert yes["ok"] and yes["path"]["path_id"] == id_a and yes["path"]["active"]
    assert (store / "active").read_text().strip() == id_a
    no = handle({"cmd": "settle", "activation": forwards[1],
                 "loop": {"ok": False, "error": "path change refused: state FOLLOWING"}}, ctx)
    assert no == {"ok": False, "evicted": [], "error": f"path stored as {id_b} but not made"
                  " active: path change refused: state FOLLOWING"}
    assert (store / "active").read_text().strip() == id_a  # unchanged by the refusal
    assert not os.path.exists(file_b)  # the refused path's hand-over file is gone
