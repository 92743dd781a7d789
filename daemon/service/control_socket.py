"""The control socket: newline-delimited JSON over a Unix stream socket.

Protocol (one request per line, one reply line per request, in order)::

    -> {"cmd": "status"}
    <- {"ok": true, ...}
    -> {"cmd": "upload", "data_b64": "<base64 of the path file>", "select": false,
        "timeout_s": 10}
    <- {"ok": false, "error": "path origin is 812 m from the current fix, ..."}

Commands: :class:`daemon.commands.OperatorCommand`.  An upload carries the file's exact
bytes in base64 (not the JSON document inline) so the store's content id is the SHA-256
of the operator's file.  Every request reaches the daemon's ``handler`` with a
:class:`RequestContext`: the peer's credentials (SO_PEERCRED), and the request's
deadline (``timeout_s`` of the request, else :data:`DEFAULT_DEADLINE_S`, from
the moment its line was complete).

Serving rules (the server runs one selectors loop in its own thread):

* fair: one request in flight per client, clients taken round robin, one line
  each per round, so a client pipelining thousands of lines delays nobody else;
* heavy work -- every line longer than ``inline_bytes`` and the worker's
  ``commands`` -- goes to a worker process (``worker``, a
  :class:`~daemon.service.control_worker.WorkerLink`) as raw bytes, so no parse,
  validation or big reply ever holds the selectors loop or its GIL; without a
  worker everything is handled on the selectors thread;
* a handler may answer later (it returns a :class:`Pending`); a client that
  goes away cancels its deferred request (``Pending.on_cancel``), except a
  ``stop``, which is always carried out;
* idle limits count from the last complete line, not from any byte;
* with every client slot taken, a new connection is still accepted on
  probation: its first line is read within ``probation_s``; a ``stop`` is
  served, anything else takes the slot of a client idle for ``evict_idle_s``
  or gets "too many clients".  So a full client table never blocks a stop;
* all clients together get at most ``request_rate`` lines a second (a token bucket
  of ``request_burst``); past it lines wait, except a ``stop``, which never does.  A
  client hammering requests back to back otherwise keeps this process and itself
  waking each other thousands of times a second, and the kernel's own work at normal
  priority -- the tty flip-buffer kworker that delivers the GNSS bytes -- then waited
  up to 460 ms for a CPU (docs/service.md, "The tty kworker, starved").
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import selectors
import socket
import stat
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daemon.commands import OperatorCommand, expected, parse_command
from daemon.service.sockio import drain

if TYPE_CHECKING:
    from daemon.service.control_worker import WorkerLink

REQUEST_MARGIN_BYTES = 4096  # room for the JSON around a base64 upload
DEFAULT_DEADLINE_S = 5.0  # a request without "timeout_s" must be carried out within this
MAX_DEADLINE_S = 300.0  # the longest "timeout_s" honoured
PROBATION_LINE_BYTES = 4096  # the first line of a connection on probation
READ_PER_ROUND = 262144  # bytes read from one client per round
MAX_QUEUED_LINES = 64  # complete lines held per client before its socket is not read
REQUEST_RATE = 200.0  # lines served per second, all clients together (stops exempt)
REQUEST_BURST = 50  # lines served at once after a quiet spell
IDLE_SELECT_S = 0.1  # the selectors loop's timeout when nothing is waiting


@dataclass(frozen=True)
class PeerCred:
    """Who is on the other end of a connection (SO_PEERCRED)."""

    pid: int
    uid: int
    gid: int


class Pending:
    """A reply that comes later: ``respond()`` from any thread, once."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._deliver: Callable[[Pending, dict[str, Any]], None] | None = None
        self._early: dict[str, Any] | None = None
        self.cancelled = False
        self.on_cancel: Callable[[], object] | None = None  # its result is ignored

    def respond(self, reply: dict[str, Any]) -> None:
        with self._lock:
            deliver = self._deliver
            if deliver is None:
                self._early = reply
                return
        deliver(self, reply)

    def _attach(self, deliver: Callable[[Pending, dict[str, Any]], None]) -> None:
        with self._lock:
            self._deliver = deliver
            early, self._early = self._early, None
        if early is not None:
            deliver(self, early)

    def _cancel(self) -> None:
        if self.cancelled:
            return
        self.cancelled = True
        if self.on_cancel is not None:
            self.on_cancel()


@dataclass(frozen=True)
class RequestContext:
    """What the handler knows about a request besides its JSON."""

    peer: PeerCred
    arrival: float  # monotonic time its line was complete
    deadline: float  # monotonic time after which it must not be carried out (stop excepted)

    def expired(self, now: float | None = None) -> bool:
        return (time.monotonic() if now is None else now) > self.deadline


Reply = dict[str, Any] | Pending
Handler = Callable[[dict[str, Any], RequestContext], Reply]


def request_limit(max_upload_bytes: int) -> int:
    """Largest request line accepted for uploads of ``max_upload_bytes`` (base64 + margin)."""
    return -(-max_upload_bytes // 3) * 4 + REQUEST_MARGIN_BYTES


def request_deadline(request: dict[str, Any], arrival: float) -> float:
    """``arrival`` + the request's ``timeout_s`` (bounded), else + :data:`DEFAULT_DEADLINE_S`."""
    timeout = request.get("timeout_s")
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not (
            timeout >= 0.0):  # NaN too
        timeout = DEFAULT_DEADLINE_S
    return arrival + float(min(timeout, MAX_DEADLINE_S))  # bounded first: an int beyond a float


def error_reply(message: str) -> dict[str, Any]:
    return {"ok": False, "error": message}


def parse_request(line: bytes | bytearray) -> dict[str, Any]:
    """A request line as a dict whose ``cmd`` is an :class:`OperatorCommand`; ValueError with
    the reply's error."""
    try:
        request = json.loads(line)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ValueError(f"malformed JSON: {str(exc)[:200]}") from None
    if not isinstance(request, dict):
        raise ValueError("a request must be a JSON object like {\"cmd\": \"status\"}")
    if "cmd" not in request:
        raise ValueError(f"request has no 'cmd'; {expected()}")
    request["cmd"] = parse_command(request["cmd"])
    return request


def is_stop_line(line: bytes) -> bool:
    """Cheap pre-check: could this line be a ``stop``?  (Confirmed by parsing.)"""
    return len(line) <= PROBATION_LINE_BYTES and OperatorCommand.STOP.encode() in line


def is_stop(line: bytes) -> bool:
    """Is this line a ``stop`` request (the pre-check, then the parse)?"""
    if not is_stop_line(line):
        return False
    try:
        return bool(parse_request(line)["cmd"] == OperatorCommand.STOP)
    except ValueError:
        return False


def _peer_cred(sock: socket.socket) -> PeerCred:
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", raw)
    return PeerCred(pid=pid, uid=uid, gid=gid)


def _hung_up(sock: socket.socket) -> bool:
    """True when the peer closed both directions (POLLHUP), not just its writing side."""
    poller = select.poll()
    poller.register(sock, select.POLLOUT)
    return any(ev & (select.POLLHUP | select.POLLERR) for _, ev in poller.poll(0))


def encode_reply(reply: dict[str, Any]) -> bytes:
    return json.dumps(reply, separators=(",", ":"), allow_nan=False).encode() + b"\n"


def bind_control_socket(path: str | Path, *, mode: int = 0o660, backlog: int = 64
                        ) -> socket.socket:
    """Bind and listen at ``path`` (a stale socket file is replaced, a live one refused)."""
    path = Path(path)
    _remove_stale_socket(path)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    try:
        listener.bind(str(path))
        os.chmod(path, mode)
        listener.listen(backlog)
    except OSError:
        listener.close()
        raise
    return listener


def _remove_stale_socket(path: Path) -> None:
    """A socket file left by a crashed daemon is removed; a live one is an error."""
    try:
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise FileExistsError(f"{path} exists and is not a socket")
    except FileNotFoundError:
        return
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        try:
            probe.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            path.unlink(missing_ok=True)
            return
    raise FileExistsError(f"{path}: another daemon is listening")


@dataclass(eq=False)
class _Slot:
    """One request of a client, in order; ``data`` (the reply line) filled when known."""

    cmd: str
    arrival: float = 0.0
    data: bytes | None = None
    pending: Pending | None = None
    offloaded: bool = False  # with the worker
    cancelled: bool = False  # its client went away while it was with the worker


@dataclass(frozen=True)
class _Internal:
    """A job of the server's owner for the worker (``ask_worker``)."""

    done: Callable[[bytes], None]


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    peer: PeerCred
    last_line: float  # monotonic time of the last complete line (or of the accept)
    last_reply: float = -math.inf  # monotonic time the last reply was queued to it
    probation_until: float | None = None  # on probation (the table was full) until then
    inbuf: bytearray = field(default_factory=bytearray)
    scan_from: int = 0  # inbuf[:scan_from] holds no newline
    lines: deque[tuple[bytes, float]] = field(default_factory=deque)  # (line, arrival)
    slots: deque[_Slot] = field(default_factory=deque)  # taken, reply not yet written
    outbuf: bytearray = field(default_factory=bytearray)
    closing: bool = False  # close once outbuf is flushed
    eof: bool = False  # nothing more is read from it
    events: int = 0  # what the selector watches for

    @property
    def busy(self) -> bool:
        return any(s.data is None for s in self.slots)

    @property
    def quiet_since(self) -> float:
        """Idle limits count from its last complete line, or from our last reply to it: a
        client that has just been answered after a long request is not idle."""
        return max(self.last_line, self.last_reply)


class ControlServer:
    """Unix socket server; ``start()`` binds (or takes ``listener``) and runs in a thread.

    ``clock`` gives arrival times and so deadlines; with a ``worker`` it must be
    ``time.monotonic`` (the worker checks deadlines against its own monotonic clock).
    """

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
        listener: socket.socket | None = None,
        worker: WorkerLink | None = None,
        discard: Callable[[dict[str, Any]], None] = lambda _request: None,
        inline_bytes: int = 65536,
        probation_s: float = 0.5,
        max_probation: int = 16,
        evict_idle_s: float = 5.0,
        request_rate: float = REQUEST_RATE,
        request_burst: int = REQUEST_BURST,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.path = Path(path)
        self._handler = handler
        self._max_request = max_request_bytes
        self._max_clients = max_clients
        self._idle_timeout_s = idle_timeout_s
        self._max_backlog = max_reply_backlog_bytes
        self._mode = mode
        self._listener = listener
        self._owns_socket_file = listener is None
        self._worker = worker
        self._discard = discard
        self._inline_bytes = inline_bytes
        self._probation_s = probation_s
        self._max_probation = max_probation
        self._evict_idle_s = evict_idle_s
        self._clock = clock
        self._rate = request_rate
        self._burst = request_burst
        self._tokens = float(request_burst)
        self._tokens_t = clock()
        self._selector = selectors.DefaultSelector()
        self._clients: dict[int, _Client] = {}
        self._order: deque[int] = deque()  # round-robin order of client fds
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._done: deque[tuple[_Client, _Slot, dict[str, Any]]] = deque()  # other threads
        self._calls: deque[Callable[[], None]] = deque()  # from other threads, run here
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.counters = {"accepted": 0, "refused_full": 0, "evicted": 0, "expired_idle": 0,
                         "probation_stops": 0, "cancelled": 0, "throttled_rounds": 0}

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        if self._listener is None:
            self._listener = bind_control_socket(self.path, mode=self._mode)
        self._listener.setblocking(False)
        self._selector.register(self._listener, selectors.EVENT_READ, "accept")
        self._selector.register(self._wake_r, selectors.EVENT_READ, "wake")
        if self._worker is not None:
            self._worker.attach(self._selector)
        self._thread = threading.Thread(target=self._run, name="control-socket", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._worker is not None:
            self._worker.close()
        for client in list(self._clients.values()):
            self._drop(client)
        if self._listener is not None:
            self._listener.close()
            if self._owns_socket_file:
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

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def ask_worker(self, request: dict[str, Any], done: Callable[[bytes], None]) -> None:
        """Any thread: an internal ``request`` for the worker's handler; ``done(reply line)``
        is called on the server's thread (keep it short), with an error reply if the worker
        could not serve it."""
        self._call_soon(lambda: self._submit_internal(request, done))

    def configure_worker(self, setup: Any) -> None:
        """Any thread: a new setup for the worker (before its next job)."""
        assert self._worker is not None
        worker = self._worker
        self._call_soon(lambda: worker.configure(setup))

    def _call_soon(self, fn: Callable[[], None]) -> None:
        self._calls.append(fn)
        self._wake()

    def _submit_internal(self, request: dict[str, Any], done: Callable[[bytes], None]) -> None:
        now = self._clock()
        refusal = "no control worker" if self._worker is None else self._worker.submit(
            _Internal(done), peer=PeerCred(os.getpid(), os.getuid(), os.getgid()),
            arrival=now, request=request, deadline=now + MAX_DEADLINE_S,
            cmd=str(request.get("cmd")))
        if refusal is not None:
            done(encode_reply(error_reply(refusal)))

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        wait = IDLE_SELECT_S
        while not self._stop.is_set():
            for key, events in self._selector.select(timeout=wait):
                if key.data == "accept":
                    self._accept()
                elif key.data == "wake":
                    with contextlib.suppress(OSError):
                        self._wake_r.recv(4096)
                elif key.data == "worker":
                    assert self._worker is not None
                    self._from_worker(self._worker.on_io(events))
                else:
                    client = self._clients.get(key.fd)
                    if client is not None:
                        self._guard(client, self._io, client, events)
            while self._calls:
                self._calls.popleft()()
            self._complete_deferred()
            if self._worker is not None:
                self._worker.tick()
            wait = self._round()
            self._expire()

    def _guard(self, client: _Client, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # a bug here costs one connection, not the server
            self._drop(client)

    def _accept(self) -> None:
        assert self._listener is not None
        for _ in range(16):  # bounded per round: a connect storm cannot starve the clients
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            sock.setblocking(False)
            now = self._clock()
            client = _Client(sock=sock, peer=_peer_cred(sock), last_line=now)
            self.counters["accepted"] += 1
            regular = sum(1 for c in self._clients.values()
                          if c.probation_until is None and not c.closing)
            if regular >= self._max_clients:
                client.probation_until = now + self._probation_s
                on_probation = [c for c in self._clients.values()
                                if c.probation_until is not None and not c.closing]
                if len(on_probation) >= self._max_probation:
                    oldest = min(on_probation, key=lambda c: c.last_line)
                    self._refuse_full(oldest)
            self._clients[sock.fileno()] = client
            self._order.append(sock.fileno())
            self._set_events(client, selectors.EVENT_READ)
            self._guard(client, self._io, client, selectors.EVENT_READ)  # data may be there

    def _io(self, client: _Client, events: int) -> None:
        if events & selectors.EVENT_READ and not client.closing and not client.eof:
            self._read(client)
        if events & selectors.EVENT_WRITE or client.outbuf:
            self._flush(client)

    def _read(self, client: _Client) -> None:
        """Up to READ_PER_ROUND bytes; data and a close that are both there are seen together."""
        gone = drain(client.sock, client.inbuf, READ_PER_ROUND, peek_close=True)
        self._split_lines(client)
        if gone:
            self._gone(client)

    def _split_lines(self, client: _Client) -> None:
        buf = client.inbuf
        while True:
            end = buf.find(b"\n", client.scan_from)
            if end < 0:
                client.scan_from = len(buf)
                break
            with memoryview(buf) as view:  # one copy of a 10 MB line, not two
                line = view[:end].tobytes()
            del buf[: end + 1]
            client.scan_from = 0
            if line.strip():
                client.last_line = self._clock()
                client.lines.append((line, client.last_line))
        if (client.probation_until is not None and not client.lines
                and len(buf) > PROBATION_LINE_BYTES):
            self._make_slot(client)  # too long for a stop: it needs a slot of its own
            if client.closing:
                return
        limit = PROBATION_LINE_BYTES if client.probation_until is not None else self._max_request
        if len(buf) > limit:
            client.inbuf = bytearray()
            client.scan_from = 0
            client.lines.append((b"", self._clock()))  # "line too long": answered, then closed
            client.eof = True
        self._want(client)

    def _gone(self, client: _Client) -> None:
        """EOF: cancel what is in flight (a stop excepted), serve the stops still queued.

        A client that only shut down its writing side still reads: it is served in full.
        """
        client.eof = True
        if not _hung_up(client.sock):
            self._want(client)
            return
        for slot in client.slots:
            if slot.data is None and (slot.offloaded or (slot.pending is not None
                                                         and slot.cmd != OperatorCommand.STOP)):
                self.counters["cancelled"] += 1
                self._cancel(client, slot)
        stops = [(line, t) for line, t in client.lines if is_stop(line)]
        client.lines.clear()
        client.lines.extend(stops)
        if not client.lines and not client.busy:
            self._drop(client)
        else:
            self._want(client)

    # ------------------------------------------------------------------ requests

    def _round(self) -> float:
        """One line of every client that is not busy, round robin, within the request
        budget (a stop always); how long the selectors loop may wait before the next round
        (0 if lines are waiting and the budget has room)."""
        now = self._clock()
        self._tokens = min(float(self._burst), self._tokens + (now - self._tokens_t) * self._rate)
        self._tokens_t = now
        more = False
        waiting: int | None = None  # the first client the budget made wait: first next round
        for _ in range(len(self._order)):
            fd = self._order[0]
            self._order.rotate(-1)
            client = self._clients.get(fd)
            if client is None or client.closing or client.busy or not client.lines:
                continue
            line, arrival = client.lines[0]
            stop = is_stop(line)
            if self._tokens < 1.0 and not stop:
                if waiting is None:
                    waiting = fd
                continue
            if not stop:
                self._tokens -= 1.0
            client.lines.popleft()
            self._guard(client, self._take, client, line, arrival)
            more = more or bool(client.lines)
            if client.eof and not client.lines and not client.busy:
                client.closing = True
            self._guard(client, self._flush, client)
        if waiting is not None:
            self.counters["throttled_rounds"] += 1
            self._order.rotate(-self._order.index(waiting))
            return (1.0 - self._tokens) / self._rate
        return 0.0 if more else IDLE_SELECT_S

    def _take(self, client: _Client, line: bytes, arrival: float) -> None:
        if line == b"":
            limit = (PROBATION_LINE_BYTES if client.probation_until is not None
                     else self._max_request)
            client.closing = True
            self._answer(client, _Slot("?"), error_reply(f"request larger than {limit} bytes"))
            return
        if len(line) > self._max_request:
            self._answer(client, _Slot("?"),
                         error_reply(f"request larger than {self._max_request} bytes"))
            return
        if client.probation_until is not None and not self._admit(client, line):
            return
        if len(line) > self._inline_bytes and self._worker is not None:
            slot = _Slot("?", arrival)
            client.slots.append(slot)
            self._offload(client, slot, line)
            return
        self._dispatch(client, line, arrival)

    def _admit(self, client: _Client, line: bytes) -> bool:
        """A client on probation: a stop is served; otherwise a slot must be freed for it."""
        if is_stop(line):
            self.counters["probation_stops"] += 1
            client.eof = True  # served, then closed: it holds no slot
            return True
        return self._make_slot(client)

    def _make_slot(self, client: _Client) -> bool:
        """Promote a client on probation into the slot of a long-idle one, or refuse it."""
        now = self._clock()
        idle = [c for c in self._clients.values() if c.probation_until is None
                and not c.busy and not c.lines and now - c.quiet_since >= self._evict_idle_s]
        if not idle:
            self._refuse_full(client)
            return False
        victim = min(idle, key=lambda c: c.quiet_since)
        victim.closing = True
        victim.lines.clear()
        self.counters["evicted"] += 1
        self._answer(victim, _Slot("?"), error_reply(
            f"closed: no request for {now - victim.quiet_since:.0f} s while another client"
            " waited for a slot"))
        client.probation_until = None
        return True

    def _refuse_full(self, client: _Client) -> None:
        self.counters["refused_full"] += 1
        client.closing = True
        client.lines.clear()
        client.probation_until = None  # it is leaving: no longer counted on probation
        self._answer(client, _Slot("?"),
                     error_reply(f"too many clients (limit {self._max_clients})"))

    def _dispatch(self, client: _Client, line: bytes, arrival: float) -> None:
        slot = _Slot("?", arrival)
        client.slots.append(slot)
        try:
            request = parse_request(line)
        except ValueError as exc:
            self._fill(client, slot, error_reply(str(exc)))
            return
        slot.cmd = request["cmd"]
        if self._worker is not None and slot.cmd in self._worker.commands:
            self._offload(client, slot, line)
            return
        ctx = RequestContext(client.peer, arrival, request_deadline(request, arrival))
        reply = self._handle(client, slot, request, ctx)
        if reply is not None:
            self._fill(client, slot, reply)

    def _handle(self, client: _Client, slot: _Slot, request: dict[str, Any],
                ctx: RequestContext) -> dict[str, Any] | None:
        """Hand to the handler; a reply now, or None when it comes later."""
        cmd = request["cmd"]
        try:
            reply = self._handler(request, ctx)
        except Exception as exc:  # the handler's bug must not take the socket down
            return error_reply(f"internal error in {cmd}: {type(exc).__name__}: {exc}")
        if isinstance(reply, Pending):
            slot.pending = reply
            reply._attach(lambda _p, r: self._deliver(client, slot, r))
            if client.eof and cmd != OperatorCommand.STOP:
                reply._cancel()
            return None
        if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
            return error_reply(f"internal error in {cmd}: handler reply lacks a boolean 'ok'")
        return reply

    def _offload(self, client: _Client, slot: _Slot, line: bytes) -> None:
        """The line goes to the worker as it is; its result comes back in _from_worker."""
        assert self._worker is not None
        refusal = self._worker.submit((client, slot), peer=client.peer, arrival=slot.arrival,
                                      line=line, cmd=slot.cmd)
        if refusal is not None:
            self._fill(client, slot, error_reply(refusal))
            return
        slot.offloaded = True

    def _from_worker(self, results: list[tuple[Any, str, Any]]) -> None:
        """Results of the worker: reply lines to write, or requests for the handler.

        The request of a client that went away is discarded (``discard``), a stop excepted.
        """
        for key, kind, value in results:
            if isinstance(key, _Internal):
                key.done(value if kind == "reply" else encode_reply(error_reply(
                    "internal error: the control worker forwarded an internal request")))
                continue
            client, slot = key
            slot.offloaded = False
            if kind == "reply":
                if client.sock.fileno() >= 0:
                    self._guard(client, self._put, client, slot, value)
                continue
            request, deadline = value
            slot.cmd = str(request.get("cmd"))
            if (slot.cancelled or client.sock.fileno() < 0) and slot.cmd != OperatorCommand.STOP:
                self._guard(client, self._discard, request)
                if client.sock.fileno() >= 0:
                    self._guard(client, self._put, client, slot, b"")
                continue
            ctx = RequestContext(client.peer, slot.arrival, deadline)
            reply = self._handle(client, slot, request, ctx)
            if reply is not None and client.sock.fileno() >= 0:
                self._guard(client, self._fill, client, slot, reply)

    def _cancel(self, client: _Client, slot: _Slot) -> None:
        """The client went away: its request is not carried out (a stop excepted)."""
        if slot.offloaded:
            assert self._worker is not None
            slot.cancelled = True
            self._worker.cancel((client, slot))
        elif slot.pending is not None and slot.cmd != OperatorCommand.STOP:
            slot.pending._cancel()

    def _deliver(self, client: _Client, slot: _Slot, reply: dict[str, Any]) -> None:
        """Any thread: a reply is ready; the selectors loop writes it."""
        self._done.append((client, slot, reply))
        self._wake()

    def _complete_deferred(self) -> None:
        while self._done:
            client, slot, reply = self._done.popleft()
            if client.sock.fileno() >= 0:
                self._guard(client, self._fill, client, slot, reply)

    def _fill(self, client: _Client, slot: _Slot, reply: dict[str, Any]) -> None:
        try:
            data = encode_reply(reply)
        except (TypeError, ValueError) as exc:
            data = encode_reply(error_reply(f"internal error: reply not serialisable: {exc}"))
        self._put(client, slot, data)

    def _put(self, client: _Client, slot: _Slot, data: bytes) -> None:
        """A reply line is known; replies go out in the order of the requests."""
        slot.data = data
        while client.slots and client.slots[0].data is not None:
            client.outbuf += client.slots.popleft().data or b""
            client.last_reply = self._clock()
        if len(client.outbuf) > self._max_backlog:  # it does not read its replies
            self._drop(client)
            return
        if client.eof and not client.lines and not client.busy:
            client.closing = True
        self._flush(client)

    def _answer(self, client: _Client, slot: _Slot, reply: dict[str, Any]) -> None:
        client.slots.append(slot)
        self._fill(client, slot, reply)

    # ------------------------------------------------------------------ output, timers

    def _want(self, client: _Client) -> None:
        """Watch what this client needs: reading unless it is closing or has lines queued."""
        reading = not (client.closing or client.eof) and len(client.lines) < MAX_QUEUED_LINES
        self._set_events(client, (selectors.EVENT_READ if reading else 0)
                         | (selectors.EVENT_WRITE if client.outbuf else 0))

    def _set_events(self, client: _Client, events: int) -> None:
        if events == client.events or client.sock.fileno() < 0:
            return
        if client.events == 0:
            self._selector.register(client.sock, events, "client")
        elif events == 0:
            self._selector.unregister(client.sock)
        else:
            self._selector.modify(client.sock, events, "client")
        client.events = events

    def _flush(self, client: _Client) -> None:
        if client.sock.fileno() < 0:
            return
        try:
            sent = client.sock.send(client.outbuf) if client.outbuf else 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:  # the peer is gone: replies are lost, queued stops still run
            if not (client.eof and (client.lines or client.busy)):
                self._drop(client)
                return
            sent = len(client.outbuf)
        del client.outbuf[:sent]
        if client.closing and not client.outbuf:
            self._drop(client)
            return
        self._want(client)

    def _expire(self) -> None:
        now = self._clock()
        for client in list(self._clients.values()):
            if client.closing or client.busy or client.lines:
                continue
            if client.probation_until is not None and now > client.probation_until:
                self._refuse_full(client)
            elif (client.probation_until is None and not client.outbuf
                  and now - client.quiet_since > self._idle_timeout_s):
                self.counters["expired_idle"] += 1
                self._drop(client)

    def _drop(self, client: _Client) -> None:
        client.closing = True
        for slot in client.slots:
            if slot.data is None and not slot.cancelled:
                self._cancel(client, slot)
        fd = client.sock.fileno()
        if fd >= 0:
            self._clients.pop(fd, None)
            with contextlib.suppress(ValueError):
                self._order.remove(fd)
            with contextlib.suppress(KeyError, ValueError):
                self._selector.unregister(client.sock)
            client.sock.close()


class ControlClientError(Exception):
    """The daemon could not be asked; the message says why in operator terms."""


def client_deadline(timeout_s: float) -> float:
    """The ``timeout_s`` a client sends when it waits ``timeout_s``: a margin for the reply
    to travel back, so that nothing is done after the client gave up."""
    return max(0.0, timeout_s - min(0.5, 0.1 * timeout_s))


def send_request(path: str | Path, request: dict[str, Any], *, timeout_s: float = 30.0
                 ) -> dict[str, Any]:
    """Send one request and return the reply; ControlClientError when it cannot.

    The request carries ``timeout_s`` (unless it has one): the daemon never
    carries it out after the client has given up waiting (``stop`` excepted).
    """
    request = {"timeout_s": round(client_deadline(timeout_s), 3)} | request
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(timeout_s)
            sock.connect(str(path))
            # A refused request may be answered (and the socket closed) before it is all
            # sent: still read that reply.
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                sock.sendall(encode_reply(request))
            reply = bytearray()
            while b"\n" not in reply:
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
    line, newline, _later = reply.partition(b"\n")  # one reply per request: ours is the first
    if not newline:
        raise ControlClientError(f"{path}: the daemon closed the connection without a reply")
    try:
        decoded = json.loads(line)
    except ValueError as exc:
        raise ControlClientError(f"{path}: unreadable reply ({exc})") from None
    if not isinstance(decoded, dict) or not isinstance(decoded.get("ok"), bool):
        raise ControlClientError(f"{path}: reply is not an {{\"ok\": ...}} object")
    return decoded
