"""The control process's worker: a process of its own for every heavy request.

The control process (:mod:`daemon.service.control_process`) keeps its selectors thread
for the socket's I/O, small lines and ``stop``; everything that holds the GIL
for long runs here, in ``python -m daemon.service.control_worker`` (a child of the
control process, a grandchild of mowerd): JSON of every line longer than the
server's ``inline_bytes``, and the ``commands`` given to :class:`WorkerLink`
(the path store's ``paths``, ``upload``, ``select``: base64, validation, store
reads and writes, the prepared-path pickle, and the encoding of their replies).
So a ``stop`` never waits for this work: not for its GIL, and, with the worker
at ``nice`` +10, not for its CPU either.

:class:`WorkerLink` is the control process's end.  It is driven by the
:class:`~daemon.service.control_socket.ControlServer` selectors thread alone: jobs are
queued (at most ``max_queued`` queued or in flight, more are refused and
counted), written without blocking from a bounded outbox (a 10 MB line goes out
as the socket takes it), and the results read without blocking.  A worker that
dies is restarted after 0.5, 1, 2, then 5 s; its requests in flight get an
error reply, and requests that arrive meanwhile are refused, never left silent.

Frames, both ways, over a ``SOCK_STREAM`` socketpair: ``!II`` (head length,
body length), the pickled head, then the body's raw bytes (a request line or an
encoded reply, so big payloads are never pickled)::

    link -> worker  ("setup", commands, setup)         first, and after a reload
                    ("job", jid, arrival, peer, snapshot, deadline, request) + line
                    ("cancel", jid)                    the client went away
    worker -> link  ("reply", jid) + encoded reply line
                    ("request", jid, request, deadline)  for the control process's
                                                          handler (a :class:`Forward`)

A job carries either the raw ``line`` of a client (parsed here) or an internal
``request`` (``deadline`` given).  A parsed line whose command is not one of
``commands`` comes back as ``{"cmd": ...}`` with its deadline, for the control
process's handler (those commands take no argument).  ``snapshot`` is what the
control process knew of the loop's status when the job was queued.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import itertools
import pickle
import select
import selectors
import socket
import struct
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from daemon.commands import OperatorCommand
from daemon.service.control_process import (
    RESTART_BACKOFF_S,
    add_log_options,
    begin_child,
    end_child,
    log_args,
)
from daemon.service.control_socket import (
    PeerCred,
    encode_reply,
    error_reply,
    parse_request,
    request_deadline,
)
from daemon.service.sockio import drain

HEADER = struct.Struct("!II")
MAX_QUEUED_JOBS = 32  # queued or in flight; > the clients that can each have one in flight
MAX_RESULT_BYTES = 64 << 20  # a frame from the worker larger than this: it is broken
READ_PER_CALL = 1 << 20  # bytes read from the worker per selector event
WORKER_NICE = 10  # the worker's niceness relative to the control process
REAP_S = 2.0  # a worker whose link broke and that has not exited by then is killed


@dataclass(frozen=True)
class Forward:
    """A worker handler's answer: ``request`` goes on to the control process's handler."""

    request: dict[str, Any]


@dataclass(frozen=True)
class WorkerContext:
    """What a worker handler knows about a request besides its JSON."""

    peer: PeerCred
    arrival: float
    deadline: float  # time.monotonic(): one clock for the processes of mowerd
    snapshot: dict[str, Any]  # the control process's view of the loop's status

    def expired(self) -> bool:
        return time.monotonic() > self.deadline


WorkerHandler = Callable[[dict[str, Any], WorkerContext], dict[str, Any] | Forward]


def _frame(head: tuple[Any, ...], body: bytes = b"") -> list[memoryview]:
    data = pickle.dumps(head, protocol=pickle.HIGHEST_PROTOCOL)
    parts = [memoryview(HEADER.pack(len(data), len(body)) + data)]
    if body:
        parts.append(memoryview(body))
    return parts


# =============================================================================== link side


@dataclass(eq=False)
class _Job:
    jid: int
    key: Any  # the server's: whom the result is for
    cmd: str  # for messages: "?" while a line is unparsed
    line: bytes | None
    request: dict[str, Any] | None
    arrival: float
    deadline: float | None
    peer: PeerCred


class WorkerLink:
    """The control process's end of its worker: spawn, frames both ways, restart.

    Used by one thread only (the server's selectors thread, after :meth:`attach`).
    ``factory`` is ``"module:function"``: the worker imports it and calls it with
    ``setup`` to get its :data:`WorkerHandler`.  ``snapshot()`` is called for each job.
    """

    def __init__(self, factory: str, setup: Any, *, commands: frozenset[str], log: Any,
                 snapshot: Callable[[], dict[str, Any]] = dict,
                 log_options: tuple[str, bool | None] = ("info", None),
                 max_queued: int = MAX_QUEUED_JOBS, nice: int = WORKER_NICE,
                 clock: Callable[[], float] = time.monotonic):
        self.commands = commands
        self._factory = factory
        self._setup = setup
        self._log = log
        self._snapshot = snapshot
        self._log_options = log_options
        self._max_queued = max_queued
        self._nice = nice
        self._clock = clock
        self._selector: selectors.BaseSelector | None = None
        self._sock: socket.socket | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._events = 0
        self._jids = itertools.count(1)
        self._queue: deque[_Job] = deque()  # not yet written
        self._sent: dict[int, _Job] = {}  # written (or being written), no result yet
        self._by_key: dict[Any, _Job] = {}  # not cancelled
        self._control: deque[list[memoryview]] = deque()  # setup, cancels: before the next job
        self._out: deque[memoryview] = deque()  # the frames being written
        self._inbuf = bytearray()
        self._lost_at: float | None = None  # the link broke; the process not yet reaped
        self._restart_at: float | None = None
        self._failures = 0  # exits since the last result: the back-off's index
        self._closing = False
        self.counters = {"starts": 0, "exits": 0, "jobs": 0, "results": 0, "dropped": 0,
                         "refused_down": 0, "cancelled": 0, "failed": 0, "bad_messages": 0}

    # ------------------------------------------------------------------ lifecycle

    def attach(self, selector: selectors.BaseSelector) -> None:
        """Start the worker; its socket is watched by ``selector`` (data ``"worker"``)."""
        self._selector = selector
        self._spawn()

    def configure(self, setup: Any) -> None:
        """A new setup (a reload): sent before the next job, and to every restarted worker."""
        self._setup = setup
        if self._sock is not None:
            self._control.append(_frame(("setup", self.commands, setup)))
            self._flush()

    def close(self, timeout_s: float = 2.0) -> None:
        """Close the link (the worker exits on EOF); kill it if it does not."""
        self._closing = True
        self._unwatch()
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        end_child(self._proc, timeout_s)

    def status(self) -> dict[str, Any]:
        pid = self._proc.pid if self._proc is not None and self._sock is not None else None
        return {"pid": pid, "nice": self._nice,
                "queued": len(self._queue), "in_flight": len(self._sent), **self.counters}

    def _spawn(self) -> subprocess.Popen[bytes] | None:
        """Start a worker; its process, or None when it could not be started."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        argv = [sys.executable, "-m", "daemon.service.control_worker", "--link-fd",
                str(theirs.fileno()), "--factory", self._factory, "--nice", str(self._nice),
                *log_args(self._log_options)]
        try:
            proc = subprocess.Popen(argv, pass_fds=(theirs.fileno(),),
                                    stdin=subprocess.DEVNULL, close_fds=True)
        except OSError as exc:
            ours.close()
            self._restart_at = self._clock() + RESTART_BACKOFF_S[-1]
            self._log.error("control_worker_start_failed", error=str(exc))
            return None
        finally:
            theirs.close()
        ours.setblocking(False)
        self._sock, self._proc = ours, proc
        self._restart_at = None
        self._inbuf.clear()
        self._out.clear()
        self._control.clear()
        self._control.append(_frame(("setup", self.commands, self._setup)))
        self.counters["starts"] += 1
        self._flush()
        return proc

    # ------------------------------------------------------------------ jobs

    def submit(self, key: Any, *, peer: PeerCred, arrival: float, line: bytes | None = None,
               request: dict[str, Any] | None = None, deadline: float | None = None,
               cmd: str = "?") -> str | None:
        """Queue a job (a client's ``line``, or an internal ``request`` with its
        ``deadline``); None, or why it was refused."""
        if self._sock is None:
            self.counters["refused_down"] += 1
            return ("the control worker is restarting (it exited); nothing was done,"
                    " try again")
        if len(self._queue) + len(self._sent) >= self._max_queued:
            self.counters["dropped"] += 1
            return (f"daemon busy: {self._max_queued} requests wait for the control worker;"
                    " nothing was done")
        job = _Job(next(self._jids), key, cmd, line, request, arrival, deadline, peer)
        self._queue.append(job)
        self._by_key[key] = job
        self.counters["jobs"] += 1
        self._flush()
        return None

    def cancel(self, key: Any) -> None:
        """The client of ``key`` went away: a queued job is dropped, the worker drops its own
        queued copy; a result that still comes is returned (the server decides)."""
        job = self._by_key.pop(key, None)
        if job is None:
            return
        if job.jid in self._sent:
            self._control.append(_frame(("cancel", job.jid)))
            self._flush()
        else:
            self._queue.remove(job)
        self.counters["cancelled"] += 1

    # ------------------------------------------------------------------ I/O

    def on_io(self, events: int) -> list[tuple[Any, str, Any]]:
        """The selector saw ``events`` on the worker's socket: results ``(key, kind, value)``
        -- ``("reply", bytes)`` or ``("request", (request, deadline))``."""
        results: list[tuple[Any, str, Any]] = []
        if events & selectors.EVENT_READ:
            self._read(results)
        if events & selectors.EVENT_WRITE:
            self._flush()
        return results

    def tick(self) -> None:
        """Timers: reap a worker that is gone, restart it when its back-off has passed."""
        now = self._clock()
        if self._lost_at is not None and self._proc is not None:
            code = self._proc.poll()
            if code is None:
                if now - self._lost_at >= REAP_S:
                    self._proc.kill()
                return
            backoff = RESTART_BACKOFF_S[min(self._failures, len(RESTART_BACKOFF_S)) - 1]
            self._log.error("control_worker_exited", pid=self._proc.pid, code=code,
                            restart_in_s=backoff)
            self._lost_at = None
            self._restart_at = now + backoff
        if (self._sock is None and not self._closing and self._restart_at is not None
                and now >= self._restart_at):
            self._proc = None
            proc = self._spawn()
            if proc is not None:
                self._log.info("control_worker_restarted", pid=proc.pid)

    def _read(self, results: list[tuple[Any, str, Any]]) -> None:
        assert self._sock is not None
        gone = drain(self._sock, self._inbuf, READ_PER_CALL)
        self._parse(results)
        if gone:
            self._lost(results)

    def _parse(self, results: list[tuple[Any, str, Any]]) -> None:
        buf = self._inbuf
        while len(buf) >= HEADER.size:
            head_len, body_len = HEADER.unpack_from(buf)
            end = HEADER.size + head_len + body_len
            if end > MAX_RESULT_BYTES:
                self.counters["bad_messages"] += 1
                self._lost(results)
                return
            if len(buf) < end:
                return
            try:
                head = pickle.loads(buf[HEADER.size:HEADER.size + head_len])
                kind, job = head[0], self._sent.pop(head[1])
            except Exception:  # a malformed frame costs itself
                self.counters["bad_messages"] += 1
                del buf[:end]
                continue
            body = bytes(buf[HEADER.size + head_len:end])
            del buf[:end]
            self._by_key.pop(job.key, None)
            self._failures = 0
            self.counters["results"] += 1
            if kind == "request":
                results.append((job.key, "request", (head[2], head[3])))
            else:
                results.append((job.key, "reply", body))

    def _flush(self) -> None:
        """Write what is waiting, as far as the socket takes it now; one job frame at a time."""
        while self._sock is not None:
            if not self._out:
                if self._control:
                    self._out.extend(self._control.popleft())
                elif self._queue:
                    job = self._queue.popleft()
                    self._sent[job.jid] = job
                    self._out.extend(_frame(
                        ("job", job.jid, job.arrival, job.peer, self._snapshot(),
                         job.deadline, job.request), job.line or b""))
                else:
                    break
            try:
                sent = self._sock.send(self._out[0])
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # the worker is gone: the reading side sees the EOF
                self._out.clear()
                break
            if sent < len(self._out[0]):
                self._out[0] = self._out[0][sent:]
                break
            self._out.popleft()
        self._watch()

    def _lost(self, results: list[tuple[Any, str, Any]]) -> None:
        """The link broke: every job gets an error reply; the worker is reaped in tick()."""
        self._unwatch()
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()  # without its link it is of no use
        self._lost_at = self._clock()
        self._failures += 1
        self.counters["exits"] += 1
        for job in [*self._sent.values(), *self._queue]:
            self.counters["failed"] += 1
            results.append((job.key, "reply", encode_reply(error_reply(
                f"internal error: the control worker exited while serving {str(job.cmd)!r}; it"
                " is restarted (check `paths` before repeating an upload or select)"))))
        self._sent.clear()
        self._queue.clear()
        self._by_key.clear()
        self._control.clear()
        self._out.clear()
        self._inbuf.clear()

    def _watch(self) -> None:
        if self._selector is None or self._sock is None:
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if self._out else 0)
        if events == self._events:
            return
        if self._events == 0:
            self._selector.register(self._sock, events, "worker")
        else:
            self._selector.modify(self._sock, events, "worker")
        self._events = events

    def _unwatch(self) -> None:
        if self._selector is not None and self._sock is not None and self._events:
            with contextlib.suppress(KeyError, ValueError):
                self._selector.unregister(self._sock)
        self._events = 0


# =============================================================================== worker side


class _Worker:
    """The worker process: one job at a time, the link read between jobs (for cancels)."""

    def __init__(self, sock: socket.socket, factory: str, log: Any):
        self._sock = sock
        self._factory = factory
        self._log = log
        self._handler: WorkerHandler | None = None
        self._setup_error = "no setup received"
        self._commands: frozenset[str] = frozenset()
        self._jobs: deque[tuple[tuple[Any, ...], bytearray]] = deque()

    def run(self) -> None:
        """Serve jobs until the link closes."""
        while True:
            if not self._jobs and not self._receive():
                return
            while select.select([self._sock], [], [], 0)[0]:  # cancels for queued jobs
                if not self._receive():
                    return
            if self._jobs:
                head, line = self._jobs.popleft()
                self._send(*self._serve(head, line))

    def _receive(self) -> bool:
        """One frame; False when the link closed."""
        header = self._recv_exact(HEADER.size)
        if header is None:
            return False
        head_len, body_len = HEADER.unpack(header)
        head_data = self._recv_exact(head_len)
        body = self._recv_exact(body_len)
        if head_data is None or body is None:
            return False
        head = pickle.loads(head_data)  # written by our own control process
        kind = head[0]
        if kind == "job":
            self._jobs.append((head, body))
        elif kind == "cancel":
            self._jobs = deque(job for job in self._jobs if job[0][1] != head[1])
        elif kind == "setup":
            self._configure(head[1], head[2])
        return True

    def _recv_exact(self, n: int) -> bytearray | None:
        buf = bytearray(n)
        view = memoryview(buf)
        got = 0
        while got < n:
            k = self._sock.recv_into(view[got:])
            if k == 0:
                return None
            got += k
        return buf

    def _configure(self, commands: frozenset[str], setup: Any) -> None:
        self._commands = commands
        module, _, name = self._factory.partition(":")
        try:
            self._handler = getattr(importlib.import_module(module), name)(setup)
        except Exception as exc:  # named in every reply until a setup works
            self._handler = None
            self._setup_error = f"{type(exc).__name__}: {exc}"
            self._log.error("control_worker_setup_failed", error=self._setup_error)

    def _serve(self, head: tuple[Any, ...], line: bytearray
               ) -> tuple[tuple[Any, ...], bytes]:
        _, jid, arrival, peer, snapshot, deadline, request = head
        try:
            if request is None:
                try:
                    request = parse_request(line)
                except ValueError as exc:
                    return ("reply", jid), encode_reply(error_reply(str(exc)))
                cmd = request["cmd"]
                deadline = request_deadline(request, arrival)
                if cmd not in self._commands:  # light: the control process carries it out
                    return ("request", jid, {"cmd": cmd}, deadline), b""
            cmd = request["cmd"]
            if time.monotonic() > deadline:
                return ("reply", jid), encode_reply(error_reply(
                    f"deadline passed before the control worker took {str(cmd)!r}; nothing"
                    " was done"))
            if self._handler is None:
                return ("reply", jid), encode_reply(error_reply(
                    f"internal error: the control worker has no handler ({self._setup_error})"))
            result = self._handler(request, WorkerContext(peer, arrival, deadline, snapshot))
            if isinstance(result, Forward):
                return ("request", jid, result.request, deadline), b""
            return ("reply", jid), encode_reply(result)
        except Exception as exc:  # the handler's bug costs one request, not the worker
            return ("reply", jid), encode_reply(error_reply(
                f"internal error in the control worker: {type(exc).__name__}: {exc}"))

    def _send(self, head: tuple[Any, ...], body: bytes) -> None:
        for part in _frame(head, body):
            self._sock.sendall(part)


# =============================================================================== the path store


def path_handler(config: Any) -> WorkerHandler:
    """mowerd's worker handler: the path store of ``config``.

    Client commands :data:`daemon.commands.PATH_COMMANDS`; an activation comes back as a
    ``set_path`` :class:`Forward` (the prepared path's file and id, the replies for the
    loop's yes and no).  Internal ones from the control process: ``startup`` (remove what an
    earlier control process left; with ``load_active`` validate the stored active
    path), ``prepare_active`` (after a reload), ``settle`` (the loop's verdict on a
    ``set_path``: record the path as active, or discard its file; the client's reply).
    """
    from daemon.paths.store import (
        Activation,
        PathRefusedError,
        PathStore,
        path_request,
        refusal_reply,
    )
    from daemon.service.control_process import discard_prepared
    from daemon.service.logs import get_logger
    from drivers.values import MachineState

    store = PathStore.from_config(config)
    log = get_logger("mowerd.control")

    def settle(activation: dict[str, Any], loop: dict[str, Any]) -> dict[str, Any]:
        file, path_id = activation["prepared"]
        if not loop.get("ok"):
            discard_prepared(file)
            return refusal_reply(activation["refused"], str(loop.get("error")))
        try:
            store.commit_active(path_id)
        except (OSError, PathRefusedError) as exc:
            return refusal_reply(activation["refused"], f"the loop follows it, but recording"
                                 f" it as active failed: {exc}")
        return activation["accepted"]

    def handle(request: dict[str, Any], ctx: WorkerContext) -> dict[str, Any] | Forward:
        cmd = request["cmd"]
        if cmd == "startup":
            store.discard_prepared()
            return {"ok": True, "prepared": (_prepare_active(store, log)
                                             if request["load_active"] else None)}
        if cmd == "prepare_active":
            return {"ok": True, "prepared": _prepare_active(store, log)}
        if cmd == "settle":
            cmd = request["activation"]["of"]
            result: dict[str, Any] | Activation = settle(request["activation"], request["loop"])
        else:
            snapshot = ctx.snapshot
            fix = snapshot.get("fix_lat_lon")
            result = path_request(store, request,
                                  state=MachineState[snapshot.get("state", "IDLE")],
                                  fix_lat_lon=(fix[0], fix[1]) if fix else None,
                                  following=snapshot.get("active_path_id"),
                                  expired=ctx.expired)
        if isinstance(result, Activation):
            return Forward({"cmd": "set_path", "of": cmd,
                            "prepared": (store.write_prepared(result.path), result.path_id),
                            "accepted": result.accepted, "refused": result.refused})
        peer = ctx.peer
        level = log.debug if cmd == OperatorCommand.PATHS else log.info
        level("control_request", cmd=cmd, uid=peer.uid, gid=peer.gid, pid=peer.pid,
              ok=result.get("ok"), error=result.get("error"))
        return result

    return handle


def _prepare_active(store: Any, log: Any) -> tuple[str, str] | None:
    """The stored active path validated and pickled for the loop: (file, id), or None."""
    from daemon.paths.store import PathRefusedError

    try:
        path = store.load_active()
    except PathRefusedError as exc:
        log.warning("active_path_unusable", path_id=store.active_id(), reason=exc.reason)
        return None
    except OSError as exc:
        log.warning("active_path_unreadable", error=str(exc))
        return None
    if path is None:
        return None
    path_id = store.active_id()
    assert path_id is not None
    return store.write_prepared(path), path_id


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m daemon.service.control_worker",
                                 description="mowerd's control worker (started by the control"
                                 " process)")
    ap.add_argument("--link-fd", type=int, required=True)
    ap.add_argument("--factory", required=True, help="module:function making the handler")
    ap.add_argument("--nice", type=int, default=WORKER_NICE)
    add_log_options(ap)
    args = ap.parse_args(argv)
    begin_child(args, args.nice)  # the control process decides: EOF ends it
    from daemon.service.logs import get_logger

    log = get_logger("mowerd.control")
    sock = socket.socket(fileno=args.link_fd)
    sock.setblocking(True)
    with contextlib.suppress(OSError):  # a broken link: the control process is gone
        _Worker(sock, args.factory, log).run()
    return 0


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy's: a handler imports
    # daemon.service.control_worker, and its Forward must be the class _Worker checks for.
    from daemon.service.control_worker import main as imported_main

    sys.exit(imported_main())
