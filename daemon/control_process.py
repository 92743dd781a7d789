"""The control plane as a separate process: socket server, request parsing, path store.

The loop's process keeps only :class:`ControlLink`, the parent end of a
``SOCK_SEQPACKET`` socketpair: bounded messages (pickled tuples of at most
:data:`IPC_MAX_BYTES`), non-blocking, at most ``max_messages`` read per period.
Everything heavy -- JSON of any size, base64, path validation and precomputation,
listing the store -- happens in the child (``python -m daemon.control_process``),
whose GIL is not the loop's.

Messages, child -> loop::

    ("ready", pid, prepared | None)          once, after start-up (prepared: the active path)
    ("failed", reason)                       start-up failed; the child exits
    ("cmd", rid, cmd, deadline, peer)        start|pause|resume|stop|reset
    ("set_path", rid, prepared, deadline, peer)
    ("cancel", rid)                          the client went away (never sent for a stop)

loop -> child::

    ("config", cfg, load_active)             first message, and again after a reload
    ("reply", rid, reply)
    ("snapshot", status, t)                  the loop's status, published at a bounded rate

``prepared`` is ``(file, path_id)``: the child pickles whatever
``path_validator(cfg)`` returned into ``file`` (a ``.prepared-*`` file in the
store's directory); the loop unpickles it only when it will accept the path.
Deadlines are ``time.monotonic()`` values (one clock for both processes).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import pickle
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

IPC_MAX_BYTES = 1 << 20  # one message; a status snapshot is a few kB
OUTBOX_LIMIT = 256  # loop-side messages waiting for the child to read (replies, snapshots)
MAX_MESSAGES_PER_PERIOD = 32  # > the requests that can be in flight (one per connection)
START_TIMEOUT_S = 600.0  # the child's imports in a slow VM (TCG: ~15-25x slower)
RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 5.0)

Prepared = tuple[str, str]  # (pickle file, store path id)


def ipc_pair() -> tuple[socket.socket, socket.socket]:
    """(loop end, child end): a SOCK_SEQPACKET pair; the loop end is non-blocking."""
    loop_end, child_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    loop_end.setblocking(False)
    return loop_end, child_end


def encode(message: tuple[Any, ...]) -> bytes:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    if len(data) > IPC_MAX_BYTES:
        raise ValueError(f"IPC message of {len(data)} bytes (limit {IPC_MAX_BYTES})")
    return data


def load_prepared(file: str) -> Any:
    """The loop's side of a hand-over: read and unpickle a prepared path, remove the file."""
    try:
        with open(file, "rb") as f:
            return pickle.load(f)  # written by our own child process, never by a client
    finally:
        with contextlib.suppress(OSError):
            os.unlink(file)


def discard_prepared(file: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(file)


# =============================================================================== loop side


@dataclass(frozen=True)
class LoopRequest:
    """One request for the loop, as read from the child."""

    op: str  # "cmd" | "set_path"
    rid: int
    arg: Any  # the command name, or a Prepared
    deadline: float
    peer: str


class ControlLink:
    """The loop's end: spawns the child, restarts it if it dies, reads bounded batches.

    Every method is non-blocking except :meth:`wait_ready` (start-up only) and
    :meth:`close`.
    """

    def __init__(self, listener: socket.socket, *, log: Any,
                 log_options: tuple[str, bool | None] = ("info", None),
                 clock: Callable[[], float] = time.monotonic):
        self._listener = listener
        self._log = log
        self._log_options = log_options
        self._clock = clock
        self._sock: socket.socket | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._cfg: Any = None
        self._outbox: deque[bytes] = deque()
        self._restart_at: float | None = None
        self._closing = False
        self.ready = False
        self.counters = {"starts": 0, "exits": 0, "messages_in": 0, "messages_out": 0,
                         "dropped_out": 0, "cancelled": 0, "bad_messages": 0}

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self, cfg: Any, *, load_active: bool) -> None:
        self._cfg = cfg
        loop_end, child_end = ipc_pair()
        level, as_json = self._log_options
        argv = [sys.executable, "-m", "daemon.control_process",
                "--listen-fd", str(self._listener.fileno()),
                "--ipc-fd", str(child_end.fileno()), "--log-level", level]
        if as_json is not None:
            argv.append("--log-json" if as_json else "--no-log-json")
        try:
            self._proc = subprocess.Popen(
                argv, pass_fds=(self._listener.fileno(), child_end.fileno()),
                stdin=subprocess.DEVNULL, close_fds=True)
        finally:
            child_end.close()
        self._sock = loop_end
        self.ready = False
        self.counters["starts"] += 1
        self._outbox.clear()
        self._queue(("config", cfg, load_active))
        self.flush()

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> Prepared | None:
        """Start-up only: block until the child is serving; its prepared active path."""
        assert self._sock is not None
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RuntimeError(f"control process did not start within {timeout_s:g} s")
            self._sock.settimeout(remaining)
            try:
                data = self._sock.recv(IPC_MAX_BYTES)
            except TimeoutError:
                continue
            finally:
                self._sock.setblocking(False)
            if not data:
                code = self._proc.wait() if self._proc is not None else None
                raise RuntimeError(f"control process exited during start-up (code {code})")
            message = pickle.loads(data)
            if message[0] == "failed":
                raise RuntimeError(str(message[1]))
            if message[0] == "ready":
                self.ready = True
                return message[2]

    def poll(self, now: float, max_messages: int = MAX_MESSAGES_PER_PERIOD
             ) -> list[LoopRequest]:
        """At most ``max_messages`` requests waiting now (cancelled ones left out)."""
        if self._sock is None:
            self._maybe_restart(now)
            return []
        requests: list[LoopRequest] = []
        cancelled: set[int] = set()
        for _ in range(max_messages):
            try:
                data = self._sock.recv(IPC_MAX_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self._child_gone(now)
                break
            self.counters["messages_in"] += 1
            try:
                message = pickle.loads(data)
                kind = message[0]
                if kind in ("cmd", "set_path"):
                    requests.append(LoopRequest(kind, *message[1:5]))
                elif kind == "cancel":
                    cancelled.add(message[1])
                elif kind == "ready":
                    self.ready = True
                    if message[2] is not None:  # a restarted child does not hand one over
                        discard_prepared(message[2][0])
                else:
                    self.counters["bad_messages"] += 1
            except Exception:  # a malformed message costs itself, never the loop
                self.counters["bad_messages"] += 1
        if cancelled:
            kept = [r for r in requests if r.rid not in cancelled or r.arg == "stop"]
            self.counters["cancelled"] += len(requests) - len(kept)
            requests = kept
        return requests

    def reply(self, rid: int, reply: dict[str, Any]) -> None:
        self._queue(("reply", rid, reply))

    def publish(self, status: dict[str, Any], t: float) -> None:
        self._queue(("snapshot", status, t))

    def reconfigure(self, cfg: Any) -> None:
        """After a reload: the child re-validates the active path and hands it over again."""
        self._cfg = cfg
        self._queue(("config", cfg, True))

    def flush(self) -> None:
        """Send what is queued, as far as the socket takes it now."""
        while self._outbox and self._sock is not None:
            try:
                self._sock.send(self._outbox[0])
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # the child is gone: poll() notices the EOF
            self._outbox.popleft()
            self.counters["messages_out"] += 1

    def _queue(self, message: tuple[Any, ...]) -> None:
        try:
            data = encode(message)
        except Exception:
            self.counters["dropped_out"] += 1
            return
        if len(self._outbox) >= OUTBOX_LIMIT:
            self._outbox.popleft()
            self.counters["dropped_out"] += 1
        self._outbox.append(data)

    def _child_gone(self, now: float) -> None:
        code = self._proc.poll() if self._proc is not None else None
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self.ready = False
        self.counters["exits"] += 1
        if self._closing:
            return
        backoff = RESTART_BACKOFF_S[min(self.counters["exits"] - 1, len(RESTART_BACKOFF_S) - 1)]
        self._restart_at = now + backoff
        self._log.error("control_process_exited", pid=self.pid, code=code,
                        restart_in_s=backoff)

    def _maybe_restart(self, now: float) -> None:
        if self._closing or self._restart_at is None or now < self._restart_at:
            return
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()  # its end is closed: it is of no use any more
        if self._proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(timeout=0)
        self._restart_at = None
        try:
            self.start(self._cfg, load_active=False)
        except OSError as exc:
            self._restart_at = now + RESTART_BACKOFF_S[-1]
            self._log.error("control_process_start_failed", error=str(exc))
            return
        self._log.info("control_process_restarted", pid=self.pid)

    def close(self, timeout_s: float = 2.0) -> None:
        """Close the link (the child exits on EOF); kill it if it does not."""
        self._closing = True
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._proc is not None:
            try:
                self._proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()


# =============================================================================== child side


class _Plane:
    """The child: the socket server, the store, and the link to the loop."""

    def __init__(self, listener: socket.socket, ipc: socket.socket, log: Any):
        self._listener = listener
        self._ipc = ipc
        self._log = log
        self._send_lock = threading.Lock()
        self._rids = itertools.count(1)
        self._waiting: dict[int, Callable[[dict[str, Any]], None]] = {}
        self._wait_lock = threading.Lock()
        self._status: dict[str, Any] | None = None
        self._status_t = 0.0
        self._first_status = threading.Event()
        self._store: Any = None
        self._server: Any = None

    # --------------------------------------------------------------- start-up and the link

    def configure(self, cfg: Any, load_active: bool, *, first: bool) -> None:
        from daemon.pathstore import PathStore  # imported here: the loop never needs it

        store = PathStore.from_config(cfg)
        store.discard_prepared()
        self._store = store
        if first:
            from daemon.control_socket import ControlServer, request_limit

            self._server = ControlServer(
                cfg.files.control_socket, self._handle, listener=self._listener,
                max_request_bytes=request_limit(cfg.files.max_upload_bytes))
            self._server.start()
        prepared = self._prepare_active() if load_active else None
        if first:
            self._send(("ready", os.getpid(), prepared))
        elif prepared is not None:  # after a reload: hand the active path over again
            threading.Thread(target=self._hand_over_prepared, args=(prepared,),
                             daemon=True).start()

    def _prepare_active(self) -> Prepared | None:
        from daemon.pathstore import PathRefusedError

        store = self._store
        try:
            path = store.load_active()
        except PathRefusedError as exc:
            self._log.warning("active_path_unusable", path_id=store.active_id(),
                              reason=exc.reason)
            return None
        except OSError as exc:
            self._log.warning("active_path_unreadable", error=str(exc))
            return None
        if path is None:
            return None
        path_id = store.active_id()
        assert path_id is not None
        return store.write_prepared(path), path_id

    def _hand_over_prepared(self, prepared: Prepared) -> None:
        done = threading.Event()
        self._call("set_path", prepared, time.monotonic() + 10.0, "reload",
                   lambda _reply: done.set())
        done.wait(30.0)

    def run(self) -> None:
        """Read the loop's messages until it closes the link."""
        while True:
            try:
                data = self._ipc.recv(IPC_MAX_BYTES)
            except InterruptedError:
                continue
            except OSError:
                data = b""
            if not data:
                return
            message = pickle.loads(data)
            kind = message[0]
            if kind == "reply":
                with self._wait_lock:
                    on_reply = self._waiting.pop(message[1], None)
                if on_reply is not None:
                    on_reply(message[2])
            elif kind == "snapshot":
                self._status, self._status_t = message[1], message[2]
                self._first_status.set()
            elif kind == "config":
                self.configure(message[1], message[2], first=False)

    def close(self) -> None:
        if self._server is not None:
            self._server.close()

    def _send(self, message: tuple[Any, ...]) -> bool:
        with self._send_lock:
            try:
                self._ipc.send(encode(message), socket.MSG_DONTWAIT)
            except (BlockingIOError, OSError, ValueError):
                return False
        return True

    def _call(self, op: str, arg: Any, deadline: float, peer: str,
              on_reply: Callable[[dict[str, Any]], None]) -> int | None:
        rid = next(self._rids)
        with self._wait_lock:
            self._waiting[rid] = on_reply
        if not self._send((op, rid, arg, deadline, peer)):
            with self._wait_lock:
                self._waiting.pop(rid, None)
            on_reply({"ok": False, "error": "daemon busy: the control loop is not reading"
                      " its requests; nothing was done"})
            return None
        return rid

    # --------------------------------------------------------------- requests

    def _handle(self, request: dict[str, Any], ctx: Any) -> Any:
        from daemon.control_socket import Pending

        cmd = request["cmd"]
        peer = ctx.peer
        if cmd == "status":
            reply = self._status_reply()
            self._log.debug("control_request", cmd=cmd, uid=peer.uid, gid=peer.gid,
                            pid=peer.pid, ok=reply["ok"], state=reply.get("state"))
            return reply
        if cmd in ("paths", "upload", "select"):  # the server runs these in its worker
            reply = self._path_request(request, ctx)
            level = self._log.debug if cmd == "paths" else self._log.info
            level("control_request", cmd=cmd, uid=peer.uid, gid=peer.gid, pid=peer.pid,
                  ok=reply.get("ok"), error=reply.get("error"))
            return reply
        pending = Pending()

        def answer(reply: dict[str, Any]) -> None:
            self._log.info("control_request", cmd=cmd, uid=peer.uid, gid=peer.gid,
                           pid=peer.pid, ok=reply.get("ok"), error=reply.get("error"),
                           state=reply.get("state"))
            pending.respond(reply)

        rid = self._call("cmd", cmd, ctx.deadline, f"uid={peer.uid} gid={peer.gid} "
                         f"pid={peer.pid}", answer)
        if rid is not None:
            pending.on_cancel = lambda: self._send(("cancel", rid))
        return pending

    def _status_reply(self) -> dict[str, Any]:
        self._first_status.wait(0.5)  # mowerd publishes one before READY=1: start-up only
        if self._status is None:
            return {"ok": False, "error": "no status from the control loop yet"}
        return {**self._status, "ok": True,
                "status_age_s": round(max(0.0, time.monotonic() - self._status_t), 4)}

    def _path_request(self, request: dict[str, Any], ctx: Any) -> dict[str, Any]:
        from daemon.pathstore import serve_path_request
        from daemon.states import MachineState

        status = self._status or {}
        state = MachineState[status.get("state", "IDLE")]
        fix = status.get("fix_lat_lon")
        store = self._store
        peer = ctx.peer

        def activate(path_id: str, path: Any) -> str | None:
            return self._activate(store, path_id, path, ctx.deadline,
                                  f"uid={peer.uid} gid={peer.gid} pid={peer.pid}")

        reply, _ = serve_path_request(
            store, request, state=state, fix_lat_lon=tuple(fix) if fix else None,
            following=status.get("active_path_id"), activate=activate,
            expired=ctx.expired)
        return reply

    def _activate(self, store: Any, path_id: str, path: Any, deadline: float, peer: str
                  ) -> str | None:
        """Hand a validated path to the loop; the store records it only if the loop took it."""
        file = store.write_prepared(path)
        done = threading.Event()
        result: list[dict[str, Any]] = []

        def on_reply(reply: dict[str, Any]) -> None:
            if reply.get("ok"):
                store.commit_active(path_id)  # also when the waiter below gave up
                if self._status is not None:
                    self._status = {**self._status, "active_path_id": path_id}
            else:
                discard_prepared(file)
            result.append(reply)
            done.set()

        self._call("set_path", (file, path_id), deadline, peer, on_reply)
        if not done.wait(max(0.0, deadline - time.monotonic()) + 5.0):
            return "the control loop did not answer; the path was not made active"
        reply = result[0]
        return None if reply.get("ok") else str(reply.get("error"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m daemon.control_process",
                                 description="mowerd's control plane (started by mowerd)")
    ap.add_argument("--listen-fd", type=int, required=True)
    ap.add_argument("--ipc-fd", type=int, required=True)
    ap.add_argument("--log-level", default="info")
    ap.add_argument("--log-json", action=argparse.BooleanOptionalAction, default=None)
    args = ap.parse_args(argv)
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_IGN)  # mowerd decides; this process ends on EOF
    from daemon.logs import configure_logging, get_logger

    configure_logging(args.log_level, args.log_json)
    log = get_logger("mowerd.control")
    ipc = socket.socket(fileno=args.ipc_fd)
    listener = socket.socket(fileno=args.listen_fd)
    data = ipc.recv(IPC_MAX_BYTES)
    if not data:
        return 1
    _, cfg, load_active = pickle.loads(data)
    plane = _Plane(listener, ipc, log)
    try:
        plane.configure(cfg, load_active, first=True)
    except Exception as exc:  # name it to the loop, which fails its start-up with it
        reason = f"control process: {type(exc).__name__}: {exc}"
        with contextlib.suppress(OSError, ValueError):
            ipc.send(encode(("failed", reason)))
        return 1
    log.info("control_process_ready", pid=os.getpid(), socket=cfg.files.control_socket)
    try:
        plane.run()
    finally:
        plane.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
