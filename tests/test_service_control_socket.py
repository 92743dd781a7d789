"""daemon.service.control_socket: a real Unix socket server in its thread, garbage included."""

from __future__ import annotations

import base64
import json
import os
import socket
import stat
import time

import pytest
from helpers import connect
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from daemon.commands import OperatorCommand
from daemon.paths.codec import upload_bytes
from daemon.service.control_socket import (
    MAX_DEADLINE_S,
    ControlClientError,
    ControlServer,
    PeerCred,
    parse_request,
    request_deadline,
    request_limit,
    send_request,
)

LIMIT = 4096


class Recorder:
    def __init__(self):
        self.calls: list[tuple[dict, PeerCred]] = []

    def __call__(self, request, ctx):
        self.calls.append((request, ctx.peer))
        if request["cmd"] == "upload":
            return {"ok": True, "size": len(upload_bytes(request))}
        if request["cmd"] == "stop" and request.get("explode"):
            raise RuntimeError("handler bug")
        return {"ok": True, "cmd": request["cmd"]}


@pytest.fixture
def server(tmp_path):
    recorder = Recorder()
    srv = ControlServer(tmp_path / "control.sock", recorder, max_request_bytes=LIMIT,
                        max_clients=3, idle_timeout_s=30.0)
    srv.start()
    srv.recorder = recorder
    yield srv
    srv.close()


class Conn:
    def __init__(self, path):
        self.sock, self.reader = connect(path, 5.0)

    def ask(self, raw: bytes) -> dict:
        self.sock.sendall(raw)
        return self.read()

    def read(self) -> dict:
        line = self.reader.readline()
        assert line.endswith(b"\n"), f"no reply line: {line!r}"
        return json.loads(line)

    def close(self):
        self.reader.close()
        self.sock.close()


def test_status_round_trip_carries_peer_credentials(server):
    assert send_request(server.path, {"cmd": "status"}) == {"ok": True, "cmd": "status"}
    request, peer = server.recorder.calls[-1]
    assert request == {"cmd": "status", "timeout_s": 29.5}
    assert peer == PeerCred(pid=os.getpid(), uid=os.getuid(), gid=os.getgid())


def test_socket_mode_is_0660(server):
    assert stat.S_IMODE(server.path.stat().st_mode) == 0o660


def test_several_requests_on_one_connection_answered_in_order(server):
    conn = Conn(server.path)
    conn.sock.sendall(b'{"cmd":"start"}\n\n{"cmd":"pause"}\n{"cmd":"resume"}\n')
    assert [conn.read()["cmd"] for _ in range(3)] == ["start", "pause", "resume"]
    conn.close()


@pytest.mark.parametrize(
    ("raw", "error"),
    [
        (b"{nope\n", "malformed JSON"),
        (b"[1, 2]\n", "must be a JSON object"),
        (b'{"cmd": "launch"}\n', "unknown command 'launch'"),
        (b'{"verb": "status"}\n', "request has no 'cmd'"),
        (b'{"cmd": ["status"]}\n', "unknown command \"['status']\""),
        (b"\xff\xfe\n", "malformed JSON"),
        (b"[" * 100_000 + b"\n", "larger than"),
        (b'{"cmd": "stop", "explode": true}\n', "internal error in stop: RuntimeError"),
        (b'{"cmd": "upload", "data_b64": "***"}\n', "not valid base64"),
    ],
)
def test_bad_requests_get_an_error_and_the_connection_survives(server, raw, error):
    conn = Conn(server.path)
    reply = conn.ask(raw)
    assert reply["ok"] is False and error in reply["error"]
    if b"larger" not in raw and len(raw) < LIMIT:
        assert conn.ask(b'{"cmd":"status"}\n')["ok"] is True
    conn.close()
    assert send_request(server.path, {"cmd": "status"})["ok"] is True


def test_oversized_request_is_refused_and_closed_without_a_newline(server):
    conn = Conn(server.path)
    conn.sock.sendall(b'{"cmd": "upload", "data_b64": "' + b"A" * (2 * LIMIT))
    reply = conn.read()
    assert reply["ok"] is False and f"larger than {LIMIT} bytes" in reply["error"]
    assert conn.reader.readline() == b""  # closed by the server
    conn.close()


def test_upload_carries_exact_bytes(server):
    data = bytes(range(256)) * 4
    reply = send_request(server.path, {"cmd": "upload", "data_b64": base64.b64encode(data)
                                       .decode()})
    assert reply == {"ok": True, "size": len(data)}
    assert request_limit(3000) == 4000 + 4096


def test_too_many_clients_get_an_error_others_keep_working(server):
    held = [Conn(server.path) for _ in range(3)]
    for c in held:
        assert c.ask(b'{"cmd":"status"}\n')["ok"]
    extra = Conn(server.path)
    reply = extra.read()
    assert reply["ok"] is False and "too many clients" in reply["error"]
    assert extra.reader.readline() == b""
    extra.close()
    assert held[0].ask(b'{"cmd":"paths"}\n')["cmd"] == "paths"
    for c in held:
        c.close()


def test_a_stuck_client_does_not_block_others(server):
    stuck = Conn(server.path)
    stuck.sock.sendall(b'{"cmd": "sta')  # never finishes its line
    assert send_request(server.path, {"cmd": "status"}, timeout_s=2.0)["ok"]
    stuck.close()


def test_idle_clients_are_dropped(tmp_path):
    srv = ControlServer(tmp_path / "c.sock", Recorder(), max_request_bytes=LIMIT,
                        idle_timeout_s=0.2)
    with srv:
        conn = Conn(srv.path)
        assert conn.reader.readline() == b""  # the server hung up on the silent client
        conn.close()


def test_stale_socket_is_replaced_live_one_refused(tmp_path):
    path = tmp_path / "c.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()  # the file remains, nobody listens: a crashed daemon's leftover
    with ControlServer(path, Recorder(), max_request_bytes=LIMIT) as srv:
        assert send_request(srv.path, {"cmd": "status"})["ok"]
        with pytest.raises(FileExistsError, match="another daemon"):
            ControlServer(path, Recorder(), max_request_bytes=LIMIT).start()
    assert not path.exists()


def test_client_errors_are_operator_readable(tmp_path):
    with pytest.raises(ControlClientError, match="no such socket"):
        send_request(tmp_path / "missing.sock", {"cmd": "status"})
    path = tmp_path / "dead.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()
    with pytest.raises(ControlClientError, match="connection refused"):
        send_request(path, {"cmd": "status"})


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                 max_size=3),
    max_leaves=8,
)


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(garbage=[b'{"cmd":"status","timeout_s":1' + b"0" * 400 + b"}"])  # was no reply
@given(garbage=st.lists(st.binary(max_size=300) | json_values.map(
    lambda v: json.dumps({"cmd": v}).encode()), min_size=1, max_size=4))
def test_garbage_lines_each_get_one_reply_and_never_break_the_server(server, garbage):
    lines = [g.replace(b"\n", b" ") for g in garbage]
    conn = Conn(server.path)
    conn.sock.sendall(b"".join(line + b"\n" for line in lines))
    for line in lines:
        if not line.strip():
            continue
        reply = conn.read()
        assert isinstance(reply["ok"], bool)
        if reply["ok"]:
            assert json.loads(line)["cmd"] in tuple(OperatorCommand)
        else:
            assert reply["error"]
    assert conn.ask(b'{"cmd":"status"}\n') == {"ok": True, "cmd": "status"}
    conn.close()


def test_a_client_that_never_reads_its_replies_is_dropped(tmp_path):
    def big(request, ctx):
        return {"ok": True, "blob": "x" * 200_000}

    with ControlServer(tmp_path / "c.sock", big, max_request_bytes=LIMIT,
                       max_reply_backlog_bytes=500_000) as srv:
        hog = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        hog.connect(str(srv.path))
        hog.setblocking(False)
        try:
            for _ in range(200):
                hog.send(b'{"cmd":"status"}\n')
                time.sleep(0.002)
        except (BrokenPipeError, ConnectionResetError):
            pass  # dropped by the server, as intended
        else:
            pytest.fail("the server kept a client that reads nothing")
        finally:
            hog.close()
        assert send_request(srv.path, {"cmd": "paths"})["ok"]


hostile_numbers = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1" * 400,
                                   "-" + "1" * 400, "1" * 5000, "-0.0", "0", "1e-400"])


@settings(max_examples=300, deadline=None)
@example([("cmd", '"status"'), ("timeout_s", "1" * 400)])  # OverflowError: no reply at all
@given(st.lists(st.tuples(st.sampled_from(["cmd", "timeout_s", "path_id", "select", "data_b64",
                                           "x"]),
                          hostile_numbers | json_values.map(json.dumps)
                          | st.sampled_from([json.dumps(c.value) for c in OperatorCommand])),
                max_size=5))
def test_any_request_line_parses_or_says_why_and_has_a_bounded_deadline(
        members: list[tuple[str, str]]) -> None:
    line = ("{" + ",".join(f'"{k}":{v}' for k, v in members) + "}").encode()
    try:
        request = parse_request(line)
    except ValueError as exc:
        assert str(exc)
        return
    assert request["cmd"] in tuple(OperatorCommand)
    assert 100.0 <= request_deadline(request, 100.0) <= 100.0 + MAX_DEADLINE_S
