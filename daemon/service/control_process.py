"""The control plane as a separate process: socket server, request parsing, path store.

The loop's process keeps only :class:`ControlLink`, the parent end of a
``SOCK_SEQPACKET`` socketpair: bounded messages (pickled tuples of at most
:data:`IPC_MAX_BYTES`), non-blocking, at most ``max_messages`` read per period.
Everything else happens in the child (``python -m daemon.service.control_process``), whose
GIL is not the loop's: its selectors thread serves the clients (small lines,
``status``, the motion commands and ``stop``), and everything heavy -- JSON of long
lines, base64, path validation and precomputation, the store -- happens in the
child's own worker process (:mod:`daemon.service.control_worker`), whose GIL is not the
selectors thread's either.

Messages, child -> loop::

    ("ready", pid, prepared | None)          once, after start-up (prepared: the active path)
    ("failed", reason)                       start-up failed; the child exits
    ("cmd", rid, cmd, deadline, peer)        one of daemon.commands.LOOP_COMMANDS
    ("set_path", rid, prepared, deadline, peer)
    ("cancel", rid)                          the client went away (never sent for a stop)
    ("corrections", shown)                   mowerd-ntrip's state changed (for telemetry)

loop -> child::

    ("config", cfg, load_active)             first message, and again after a reload
    ("reply", rid, reply)
    ("snapshot", status, t)                  the loop's status, published at a bounded rate

``prepared`` is ``(file, path_id)``: the worker pickles whatever
``path_validator(cfg)`` returned into ``file`` (a ``.prepared-*`` file in the
store's directory); the loop unpickles it only when it will accept the path, and
the worker records it as active only once the loop said so.
Deadlines are ``time.monotonic()`` values (one clock for both processes).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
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

from daemon.commands import PATH_COMMANDS, OperatorCommand

IPC_MAX_BYTES = 1 << 20  # one message; a status snapshot is a few kB
OUTBOX_LIMIT = 256  # loop-side messages waiting for the child to read (replies, snapshots)
MAX_MESSAGES_PER_PERIOD = 32  # > the requests that can be in flight (one per connection)
START_TIMEOUT_S = 600.0  # the child's imports in a slow VM (TCG: ~15-25x slower)
RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 5.0)
CORRECTIONS_READ_S = 1.0  # mowerd-ntrip's state file is read this often (here, not in the loop)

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


def log_args(log_options: tuple[str, bool | None]) -> list[str]:
    """The ``--log-level`` / ``--log-json`` arguments of a child process of mowerd."""
    level, as_json = log_options
    args = ["--log-level", level]
    if as_json is not None:
        args.append("--log-json" if as_json else "--no-log-json")
    return args


def add_log_options(ap: argparse.ArgumentParser) -> None:
    """The options :func:`log_args` gives a child process of mowerd."""
    ap.add_argument("--log-level", default="info")
    ap.add_argument("--log-json", action=argparse.BooleanOptionalAction, default=None)


def begin_child(args: argparse.Namespace, nice: int = 0) -> None:
    """A child process of mowerd starts: signals ignored (its parent decides; it ends on its
    link's EOF), ``nice`` lowered, logging configured as :func:`log_args` asked."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_IGN)
    if nice:
        os.nice(nice)
    from daemon.service.logs import configure_logging

    configure_logging(args.log_level, args.log_json)


def end_child(proc: subprocess.Popen[bytes] | None, timeout_s: float) -> None:
    """After closing its link: wait for the child to exit (it does on EOF), else kill it."""
    if proc is None:
        return
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


# =============================================================================== loop side


@dataclass(frozen=True)
class LoopRequest:
    """One request for the loop, as read from the child."""

    op: str  # "cmd" | "set_path"
    rid: int
    arg: Any  # the OperatorCommand, or a Prepared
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
        # mowerd-ntrip's state at each change the child saw, for the loop to record
        self.corrections_changes: deque[dict[str, Any]] = deque(maxlen=16)
        self.counters = {"starts": 0, "exits": 0, "messages_in": 0, "messages_out": 0,
                         "dropped_out": 0, "cancelled": 0, "bad_messages": 0}

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self, cfg: Any, *, load_active: bool) -> None:
        self._cfg = cfg
        loop_end, child_end = ipc_pair()
        argv = [sys.executable, "-m", "daemon.service.control_process",
                "--listen-fd", str(self._listener.fileno()),
                "--ipc-fd", str(child_end.fileno()), *log_args(self._log_options)]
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
                elif kind == "corrections":
                    self.corrections_changes.append(dict(message[1]))
                elif kind == "ready":
                    self.ready = True
                    if message[2] is not None:  # a restarted child does not hand one over
                        discard_prepared(message[2][0])
                else:
                    self.counters["bad_messages"] += 1
            except Exception:  # a malformed message costs itself, never the loop
                self.counters["bad_messages"] += 1
        if cancelled:
            kept = [r for r in requests
                    if r.rid not in cancelled or r.arg == OperatorCommand.STOP]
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
        end_child(self._proc, timeout_s)


# =============================================================================== child side


class _Plane:
    """The child: the socket server and its worker process, and the link to the loop.

    The path store is the worker's (:func:`daemon.service.control_worker.path_handler`): this
    process never parses a path, and never imports the store.
    """

    def __init__(self, listener: socket.socket, ipc: socket.socket, log: Any,
                 log_options: tuple[str, bool | None]):
        self._listener = listener
        self._ipc = ipc
        self._log = log
        self._log_options = log_options
        self._send_lock = threading.Lock()
        self._rids = itertools.count(1)
        self._waiting: dict[int, Callable[[dict[str, Any]], None]] = {}
        self._wait_lock = threading.Lock()
        self._status: dict[str, Any] | None = None
        self._status_t = 0.0
        self._status_lock = threading.Lock()
        self._status_waiting: list[Any] = []  # Pendings of status requests before the first
        self._server: Any = None
        self._worker: Any = None
        self._corrections_file: str | None = None
        self._corrections: dict[str, Any] | None = None  # as last read, for status
        self._coverage: Any = None  # the live coverage process's link (coverage_process)

    # --------------------------------------------------------------- start-up and the link

    def configure(self, cfg: Any, load_active: bool, *, first: bool) -> None:
        self._corrections_file = cfg.gnss.corrections_state_file
        if not first:  # a reload: the worker re-opens the store, the active path goes again
            self._server.configure_worker(cfg)
            if load_active:
                self._server.ask_worker({"cmd": "prepare_active"}, self._hand_over_prepared)
            return
        from daemon.service.control_socket import ControlServer, request_limit
        from daemon.service.control_worker import WorkerLink

        self._worker = WorkerLink("daemon.service.control_worker:path_handler", cfg,
                                  commands=PATH_COMMANDS, log=self._log,
                                  snapshot=self._snapshot, log_options=self._log_options)
        self._server = ControlServer(
            cfg.files.control_socket, self._handle, listener=self._listener,
            max_request_bytes=request_limit(cfg.files.max_upload_bytes),
            worker=self._worker, discard=self._discard)
        self._server.start()
        started = threading.Event()
        result: list[dict[str, Any]] = []

        def done(data: bytes) -> None:
            result.append(json.loads(data))
            started.set()

        # The store's leftovers go first; the active path, if asked, is validated meanwhile.
        self._server.ask_worker({"cmd": "startup", "load_active": load_active}, done)
        if not started.wait(START_TIMEOUT_S):
            raise RuntimeError(f"control worker did not start within {START_TIMEOUT_S:g} s")
        if not result[0].get("ok"):
            raise RuntimeError(str(result[0].get("error")))
        prepared = result[0].get("prepared")
        from daemon.service.coverage_process import CoverageLink

        self._coverage = CoverageLink(cfg.files.state_dir, log=self._log,
                                      log_options=self._log_options)
        self._coverage.start()
        self._send(("ready", os.getpid(), tuple(prepared) if prepared else None))
        threading.Thread(target=self._watch_corrections, name="corrections",
                         daemon=True).start()

    def _watch_corrections(self) -> None:
        """mowerd-ntrip's published state, read here once a second, so that no file (on
        whatever filesystem the config names) is ever read by the loop's process; each
        change of its state or reason goes to the loop, which records it in telemetry."""
        from drivers.gnss.corrections import read_state

        while True:
            file = self._corrections_file
            assert file is not None
            shown = read_state(file, time.monotonic())
            before = self._corrections or {"state": "absent"}  # what status showed so far
            self._corrections = shown
            if (shown["state"], shown.get("reason")) != (before["state"], before.get("reason")):
                self._send(("corrections", shown))
            time.sleep(CORRECTIONS_READ_S)

    def _hand_over_prepared(self, data: bytes) -> None:
        """After a reload (server thread): the re-validated active path to the loop."""
        prepared = json.loads(data).get("prepared")
        if prepared:
            file, path_id = prepared
            self._call("set_path", (file, path_id), time.monotonic() + 10.0, "reload",
                       lambda reply: None if reply.get("ok") else discard_prepared(file))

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
                with self._status_lock:
                    self._status, self._status_t = message[1], message[2]
                    waiting, self._status_waiting = self._status_waiting, []
                for pending in waiting:
                    pending.respond(self._status_reply())
                if self._coverage is not None:
                    self._coverage.feed(message[1], message[2])
            elif kind == "config":
                self.configure(message[1], message[2], first=False)

    def close(self) -> None:
        if self._server is not None:
            self._server.close()
        if self._coverage is not None:
            self._coverage.close()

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

    def _snapshot(self) -> dict[str, Any]:
        """What the worker needs of the loop's status for a path request."""
        status = self._status or {}
        return {"state": status.get("state", "IDLE"), "fix_lat_lon": status.get("fix_lat_lon"),
                "active_path_id": status.get("active_path_id")}

    def _handle(self, request: dict[str, Any], ctx: Any) -> Any:
        """Server thread: every request but the worker's (``paths``, ``upload``, ``select``);
        the worker's ``set_path`` for a path that is to become active."""
        from daemon.service.control_socket import Pending

        cmd = request["cmd"]
        peer = ctx.peer
        if cmd == OperatorCommand.STATUS:
            with self._status_lock:
                if self._status is None:  # start-up: answered with mowerd's first status
                    pending = Pending()
                    self._status_waiting.append(pending)
                    return pending
            reply = self._status_reply()
            self._log.debug("control_request", cmd=cmd, uid=peer.uid, gid=peer.gid,
                            pid=peer.pid, ok=reply["ok"], state=reply.get("state"))
            return reply
        who = f"uid={peer.uid} gid={peer.gid} pid={peer.pid}"
        pending = Pending()
        if cmd == "set_path":
            self._set_path(request, ctx.deadline, who, pending)
            return pending

        def answer(reply: dict[str, Any]) -> None:
            self._log.info("control_request", cmd=cmd, uid=peer.uid, gid=peer.gid,
                           pid=peer.pid, ok=reply.get("ok"), error=reply.get("error"),
                           state=reply.get("state"))
            pending.respond(reply)

        rid = self._call("cmd", cmd, ctx.deadline, who, answer)
        if rid is not None:
            pending.on_cancel = lambda: self._send(("cancel", rid))
        return pending

    def _set_path(self, request: dict[str, Any], deadline: float, who: str,
                  pending: Any) -> None:
        """The loop decides; the worker then records an accepted path as active (or discards
        the refused one's file) and words the reply."""
        file, path_id = request["prepared"]

        def on_reply(reply: dict[str, Any]) -> None:
            if reply.get("ok") and self._status is not None:  # `paths` names it from now on
                self._status = {**self._status, "active_path_id": path_id}
            self._server.ask_worker({"cmd": "settle", "activation": request, "loop": reply},
                                    lambda data: pending.respond(json.loads(data)))

        self._call("set_path", (file, path_id), deadline, who, on_reply)

    def _discard(self, request: dict[str, Any]) -> None:
        """A worker's request whose client went away before it could be carried out."""
        if request.get("cmd") == "set_path":
            discard_prepared(request["prepared"][0])

    def _status_reply(self) -> dict[str, Any]:
        status = self._status
        assert status is not None
        control = {**(status.get("control") or {}), "worker": self._worker.status()}
        corrections = self._corrections or {"state": "absent", "file": self._corrections_file}
        now = time.monotonic()
        coverage = self._coverage
        if coverage is not None:
            control["coverage"] = coverage.status()
        if self._server is not None:
            control["server"] = dict(self._server.counters)
        return {**status, "ok": True, "control": control, "corrections": corrections,
                "coverage": None if coverage is None else coverage.shown(now),
                "status_age_s": round(max(0.0, now - self._status_t), 4)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m daemon.service.control_process",
                                 description="mowerd's control plane (started by mowerd)")
    ap.add_argument("--listen-fd", type=int, required=True)
    ap.add_argument("--ipc-fd", type=int, required=True)
    add_log_options(ap)
    args = ap.parse_args(argv)
    begin_child(args)  # mowerd decides; this process ends on EOF
    from daemon.service.logs import get_logger

    log = get_logger("mowerd.control")
    ipc = socket.socket(fileno=args.ipc_fd)
    listener = socket.socket(fileno=args.listen_fd)
    data = ipc.recv(IPC_MAX_BYTES)
    if not data:
        return 1
    _, cfg, load_active = pickle.loads(data)
    plane = _Plane(listener, ipc, log, (args.log_level, args.log_json))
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
