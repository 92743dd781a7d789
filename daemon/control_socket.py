"""The control socket: newline-delimited JSON over a Unix stream socket.

Protocol (one request per line, one reply line per request, in order)::

    -> {"cmd": "status"}
    <- {"ok": true, ...}
    -> {"cmd": "upload", "data_b64": "<base64 of the path file>", "select": false}
    <- {"ok": false, "error": "path origin is 812 m from the current fix, ..."}

Commands: see :data:`COMMANDS`.  An upload carries the file's exact bytes in
base64 (not the JSON document inline) so the store's content id is the SHA-256
of the operator's file.  Every request reaches the daemon's ``handler`` with
the peer's credentials (SO_PEERCRED), so it can log who asked.

Threading: :class:`ControlServer` runs one selectors loop in its own thread and
calls ``handler`` there, never in the control loop.  Commands that must act on
the loop go through :class:`LoopMailbox`: the server thread waits (bounded) for
the reply while the loop calls :meth:`LoopMailbox.serve` once per tick, which
never blocks.  A slow or stuck client only ever costs its own connection.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import json
import os
import queue
import selectors
import socket
import stat
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

COMMANDS = ("status", "paths", "upload", "select", "start", "pause", "resume", "stop", "reset")
REQUEST_MARGIN_BYTES = 4096  # room for the JSON around a base64 upload


@dataclass(frozen=True)
class PeerCred:
    """Who is on the other end of a connection (SO_PEERCRED)."""

    pid: int
    uid: int
    gid: int


Handler = Callable[[dict[str, Any], PeerCred], dict[str, Any]]


def request_limit(max_upload_bytes: int) -> int:
    """Largest request line accepted for uploads of ``max_upload_bytes`` (base64 + margin)."""
    return -(-max_upload_bytes // 3) * 4 + REQUEST_MARGIN_BYTES


def upload_bytes(request: dict[str, Any]) -> bytes:
    """The path file carried by an upload request; ValueError naming the problem."""
    encoded = request.get("data_b64")
    if not isinstance(encoded, str):
        raise ValueError("upload: 'data_b64' must be the path file in base64")
    try:
        return base64.b64decode(encoded, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise ValueError(f"upload: 'data_b64' is not valid base64 ({exc})") from None


def error_reply(message: str) -> dict[str, Any]:
    return {"ok": False, "error": message}


def _peer_cred(sock: socket.socket) -> PeerCred:
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", raw)
    return PeerCred(pid=pid, uid=uid, gid=gid)


def _encode(reply: dict[str, Any]) -> bytes:
    return json.dumps(reply, separators=(",", ":"), allow_nan=False).encode() + b"\n"


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    peer: PeerCred
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    last_active: float = 0.0
    closing: bool = False  # close once outbuf is flushed


class ControlServer:
    """Unix socket server; ``start()`` binds and runs it in a daemon thread."""

    def __init__(
        self,
        path: str | Path,
        handler: Handler,
        *,
        max_request_bytes: int,
        max_clients: int = 8,
        idle_timeout_s: float = 60.0,
        max_reply_backlog_bytes: int = 16_000_000,
        mode: int = 0o660,
    ):
        self.path = Path(path)
        self._handler = handler
        self._max_request = max_request_bytes
        self._max_clients = max_clients
        self._idle_timeout_s = idle_timeout_s
        self._max_backlog = max_reply_backlog_bytes
        self._mode = mode
        self._selector = selectors.DefaultSelector()
        self._clients: dict[int, _Client] = {}
        self._wake_r, self._wake_w = socket.socketpair()
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        self._remove_stale_socket()
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        listener.bind(str(self.path))
        os.chmod(self.path, self._mode)
        listener.listen(self._max_clients)
        listener.setblocking(False)
        self._listener = listener
        self._selector.register(listener, selectors.EVENT_READ, "accept")
        self._selector.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread = threading.Thread(target=self._run, name="control-socket", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for client in list(self._clients.values()):
            self._drop(client)
        if self._listener is not None:
            self._listener.close()
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        self._selector.close()
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> ControlServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _remove_stale_socket(self) -> None:
        """A socket file left by a crashed daemon is removed; a live one is an error."""
        try:
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise FileExistsError(f"{self.path} exists and is not a socket")
        except FileNotFoundError:
            return
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
            try:
                probe.connect(str(self.path))
            except (ConnectionRefusedError, FileNotFoundError):
                self.path.unlink(missing_ok=True)
                return
        raise FileExistsError(f"{self.path}: another daemon is listening")

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, events in self._selector.select(timeout=1.0):
                if key.data == "accept":
                    self._accept()
                elif key.data == "wake":
                    self._wake_r.recv(64)
                else:
                    client = self._clients.get(key.fd)
                    if client is None:
                        continue
                    try:
                        self._service(client, events)
                    except Exception:  # a bug here costs one connection, not the server
                        self._drop(client)
            self._expire_idle()

    def _accept(self) -> None:
        assert self._listener is not None
        try:
            sock, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        client = _Client(sock=sock, peer=_peer_cred(sock), last_active=time.monotonic())
        self._clients[sock.fileno()] = client
        self._selector.register(sock, selectors.EVENT_READ, "client")
        if len(self._clients) > self._max_clients:
            client.closing = True
            self._reply(client, error_reply(f"too many clients (limit {self._max_clients})"))

    def _service(self, client: _Client, events: int) -> None:
        if events & selectors.EVENT_READ and not client.closing:
            try:
                chunk = client.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                chunk = None
            except OSError:
                chunk = b""
            if chunk == b"":
                self._drop(client)
                return
            if chunk:
                client.last_active = time.monotonic()
                client.inbuf += chunk
                self._handle_lines(client)
        if events & selectors.EVENT_WRITE or client.outbuf:
            self._flush(client)

    def _handle_lines(self, client: _Client) -> None:
        while not client.closing:
            end = client.inbuf.find(b"\n")
            if end < 0:
                if len(client.inbuf) > self._max_request:
                    client.closing = True  # the rest of the line is not worth reading
                    self._reply(client, error_reply(
                        f"request larger than {self._max_request} bytes"))
                return
            line = bytes(client.inbuf[:end])
            del client.inbuf[: end + 1]
            if len(line) > self._max_request:
                self._reply(client, error_reply(f"request larger than {self._max_request} bytes"))
                continue
            if line.strip():
                self._reply(client, self._dispatch(line, client.peer))

    def _dispatch(self, line: bytes, peer: PeerCred) -> dict[str, Any]:
        try:
            request = json.loads(line)
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            return error_reply(f"malformed JSON: {str(exc)[:200]}")
        if not isinstance(request, dict):
            return error_reply("a request must be a JSON object like {\"cmd\": \"status\"}")
        cmd = request.get("cmd")
        if "cmd" not in request:
            return error_reply("request has no 'cmd'; expected one of " + ", ".join(COMMANDS))
        if cmd not in COMMANDS:
            return error_reply(f"unknown command {str(cmd)[:40]!r}; expected one of "
                               + ", ".join(COMMANDS))
        try:
            reply = self._handler(request, peer)
        except Exception as exc:  # the handler's bug must not take the socket down
            return error_reply(f"internal error in {cmd}: {type(exc).__name__}: {exc}")
        if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
            return error_reply(f"internal error in {cmd}: handler reply lacks a boolean 'ok'")
        return reply

    def _reply(self, client: _Client, reply: dict[str, Any]) -> None:
        try:
            data = _encode(reply)
        except (TypeError, ValueError) as exc:
            data = _encode(error_reply(f"internal error: reply not serialisable: {exc}"))
        client.outbuf += data
        if len(client.outbuf) > self._max_backlog:  # it does not read its replies
            self._drop(client)
            return
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        if client.sock.fileno() < 0:
            return
        try:
            sent = client.sock.send(client.outbuf) if client.outbuf else 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(client)
            return
        del client.outbuf[:sent]
        if client.closing and not client.outbuf:
            self._drop(client)
            return
        wanted = (0 if client.closing else selectors.EVENT_READ) | (
            selectors.EVENT_WRITE if client.outbuf else 0)
        self._selector.modify(client.sock, wanted, "client")

    def _expire_idle(self) -> None:
        deadline = time.monotonic() - self._idle_timeout_s
        for client in list(self._clients.values()):
            if client.last_active < deadline:
                self._drop(client)

    def _drop(self, client: _Client) -> None:
        client.closing = True
        fd = client.sock.fileno()
        if fd >= 0:
            self._clients.pop(fd, None)
            with contextlib.suppress(KeyError, ValueError):
                self._selector.unregister(client.sock)
            client.sock.close()


class _Pending:
    """One request waiting for the loop; whoever claims it first (loop or timeout) wins."""

    def __init__(self, request: dict[str, Any], peer: PeerCred):
        self.request = request
        self.peer = peer
        self.reply: dict[str, Any] | None = None
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._state = "waiting"  # -> "running" (loop took it) | "abandoned" (timed out)

    def claim(self, new_state: str) -> bool:
        with self._lock:
            if self._state != "waiting":
                return False
            self._state = new_state
            return True


class LoopMailbox:
    """Hands requests from the server thread to the control loop, one tick at a time."""

    def __init__(self, *, reply_timeout_s: float = 2.0, capacity: int = 16):
        self._timeout_s = reply_timeout_s
        self._queue: queue.Queue[_Pending] = queue.Queue(maxsize=capacity)

    def submit(self, request: dict[str, Any], peer: PeerCred) -> dict[str, Any]:
        """Server-thread side (usable as a ``Handler``): wait for the loop's reply.

        A request the loop has not taken within the timeout is withdrawn, so it
        never takes effect after the client was told it failed.
        """
        pending = _Pending(request, peer)
        try:
            self._queue.put_nowait(pending)
        except queue.Full:
            return error_reply("daemon busy: too many commands waiting for the control loop")
        if pending.done.wait(self._timeout_s):
            assert pending.reply is not None
            return pending.reply
        if pending.claim("abandoned"):
            return error_reply(f"control loop did not take {request.get('cmd')!r} within "
                               f"{self._timeout_s:g} s; nothing was done")
        pending.done.wait()  # the loop took it just now: it is running, answer with its result
        assert pending.reply is not None
        return pending.reply

    def serve(self, handle: Handler, max_requests: int = 2) -> int:
        """Loop side, once per tick: run up to ``max_requests`` waiting requests; never blocks.

        ``handle`` exceptions become error replies.  Returns how many were run.
        """
        served = 0
        while served < max_requests:
            try:
                pending = self._queue.get_nowait()
            except queue.Empty:
                break
            if not pending.claim("running"):
                continue
            try:
                pending.reply = handle(pending.request, pending.peer)
            except Exception as exc:  # never into the loop
                pending.reply = error_reply(f"internal error: {type(exc).__name__}: {exc}")
            pending.done.set()
            served += 1
        return served


class ControlClientError(Exception):
    """The daemon could not be asked; the message says why in operator terms."""


def send_request(path: str | Path, request: dict[str, Any], *, timeout_s: float = 30.0
                 ) -> dict[str, Any]:
    """Send one request and return the reply; ControlClientError when it cannot."""
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(timeout_s)
            sock.connect(str(path))
            # A refused request may be answered (and the socket closed) before it is all
            # sent: still read that reply.
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                sock.sendall(_encode(request))
            reply = bytearray()
            while not reply.endswith(b"\n"):
                try:
                    chunk = sock.recv(65536)
                except ConnectionResetError:
                    break
                if not chunk:
                    break
                reply += chunk
    except FileNotFoundError:
        raise ControlClientError(f"{path}: no such socket (is mowerd running?"
                                 " systemctl status mowerd)") from None
    except PermissionError:
        raise ControlClientError(f"{path}: permission denied (join group mowerd:"
                                 " sudo usermod -aG mowerd $USER, then log in again)") from None
    except ConnectionRefusedError:
        raise ControlClientError(f"{path}: connection refused (stale socket;"
                                 " mowerd is not running)") from None
    except TimeoutError:
        raise ControlClientError(f"{path}: no reply within {timeout_s:g} s") from None
    except OSError as exc:
        raise ControlClientError(f"{path}: {exc.strerror or exc}") from None
    if not reply.endswith(b"\n"):
        raise ControlClientError(f"{path}: the daemon closed the connection without a reply")
    try:
        decoded = json.loads(reply)
    except ValueError as exc:
        raise ControlClientError(f"{path}: unreadable reply ({exc})") from None
    if not isinstance(decoded, dict) or not isinstance(decoded.get("ok"), bool):
        raise ControlClientError(f"{path}: reply is not an {{\"ok\": ...}} object")
    return decoded
