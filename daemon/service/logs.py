"""Structured logging for mowerd (structlog), written by a thread that nobody waits for.

``configure_logging()`` once at start-up, then ``get_logger("mowerd.<part>")`` anywhere: the
name is the part of mowerd (``mowerd.core``, ``mowerd.service``, ``mowerd.control``,
``mowerd.telemetry``), not the module, so a part's events keep their ``logger`` when its
modules move.
Output goes to stdout: one JSON object per line when stdout is not a TTY
(journald under systemd collects it), structlog's console renderer on a TTY.
Every event carries ``timestamp`` (ISO 8601, UTC), ``level``, ``logger`` and
``event``.

A logging call renders its line and puts it on a bounded queue
(:class:`LogSink`); one output thread writes the queue to stdout.  A stdout
that blocks (a pipe nobody reads, journald stalled), is closed or fails (full
disk) never blocks or raises into the caller -- the control loop, the socket
server: a full queue drops the line and counts it, a failed write counts its
lines, and once lines can be written again the thread writes one
``log_lines_dropped`` line ("N lines dropped") where the gap is.  That report
is never queued behind anything (it cannot be dropped by a full queue); if its
own write fails its count is carried into the next one.  :func:`log_status`
gives the counters for the ``status`` reply; at exit the queue is flushed for
at most :data:`FLUSH_TIMEOUT_S`.  Records of the standard ``logging`` module
(python-can's, for instance) at WARNING and above take the same way.

The logging rule: log one event per state change, fault, operator command or
I/O incident (port vanished, bus re-opened) -- never one event per loop
iteration at INFO or above.  Per-iteration values go to telemetry, not to the log.
"""

from __future__ import annotations

import argparse
import atexit
import collections
import logging
import os
import sys
import threading
from collections.abc import Callable
from typing import Any, TextIO

import structlog

LEVELS = ("debug", "info", "warning", "error", "critical")
QUEUE_LINES = 4096  # lines waiting for the output thread; more are dropped and counted
FLUSH_TIMEOUT_S = 2.0  # at exit, the longest wait for the queue to reach stdout
REPORT_EVENT = "log_lines_dropped"


def _plain_report(n: int) -> str:
    return f"{REPORT_EVENT}: {n} lines dropped\n"


class LogSink:
    """Rendered lines -> a bounded queue -> one output thread -> a stream.

    ``stream`` None: the current ``sys.stdout`` at each write.  A stream with a
    file descriptor is written with ``os.write`` (no Python-level lock is held
    while the thread waits on a full pipe, so nothing else can get stuck behind
    it, interpreter shutdown included); one without (a test's StringIO) with
    ``write`` + ``flush``.  Memory is bounded: at most ``max_lines`` waiting plus
    the batch being written.
    """

    def __init__(self, max_lines: int = QUEUE_LINES, stream: TextIO | None = None,
                 report: Callable[[int], str] = _plain_report):
        if max_lines < 1:
            raise ValueError(f"log queue size {max_lines} is not positive")
        self.max_lines = max_lines
        self.stream = stream
        self.report = report  # renders the "N lines dropped" line
        self._lines: collections.deque[str] = collections.deque()
        self._cond = threading.Condition()
        self._pending_drops = 0  # lines dropped by a full queue since the last batch was taken
        self._carried = 0  # lines lost by failed writes, not yet reported (output thread only)
        self._writing = False  # the thread holds a batch it has not finished writing
        self._thread: threading.Thread | None = None
        self.dropped_queue_full = 0
        self.dropped_write = 0
        self.written = 0
        self.reports = 0
        self.write_errors = 0
        self.last_error: str | None = None

    # ------------------------------------------------------------------ callers

    def put(self, line: str) -> bool:
        """Queue one line (with its newline); never blocks.  False: dropped (counted)."""
        with self._cond:
            if len(self._lines) >= self.max_lines:
                self.dropped_queue_full += 1
                self._pending_drops += 1
                return False
            self._lines.append(line)
            if self._thread is None:
                self._start()
            self._cond.notify()
        return True

    def status(self) -> dict[str, Any]:
        with self._cond:
            queued = len(self._lines)
            pending = self._pending_drops + self._carried
        return {"queued": queued, "queue_lines": self.max_lines, "written": self.written,
                "dropped": self.dropped_queue_full + self.dropped_write,
                "dropped_queue_full": self.dropped_queue_full,
                "dropped_write": self.dropped_write, "dropped_unreported": pending,
                "reports": self.reports, "write_errors": self.write_errors,
                "last_error": self.last_error}

    def flush(self, timeout_s: float) -> bool:
        """Wait until every queued line was written (or failed); bounded by ``timeout_s``."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._thread is None or not (self._lines or self._writing), timeout_s)

    # ------------------------------------------------------------------ output thread

    def _start(self) -> None:
        """Under the lock: start the output thread (a failure leaves it to the next put)."""
        thread = threading.Thread(target=self._run, name="log-output", daemon=True)
        try:
            thread.start()
        except RuntimeError as exc:  # can't start new thread: lines wait in the bounded queue
            self.last_error = f"{type(exc).__name__}: {exc}"
            return
        self._thread = thread

    def _run(self) -> None:
        while True:
            with self._cond:
                self._writing = False
                self._cond.notify_all()  # flush() waiters
                self._cond.wait_for(lambda: self._lines)  # a failed report waits for a line
                batch = list(self._lines)
                self._lines.clear()
                # every line lost so far was lost after the lines in this batch and
                # before any later one: the report goes right after the batch
                drops, self._pending_drops = self._pending_drops, 0
                self._writing = True
            self._emit(batch, drops)

    def _emit(self, batch: list[str], drops: int) -> None:
        """Write a batch; ``drops`` (queue full) were lost after its lines, and lines lost
        by failed writes before it (``_carried``) are reported ahead of it."""
        carried, self._carried = self._carried, 0
        if carried:
            self._report(carried)
        if batch and not self._write("".join(batch)):
            self.dropped_write += len(batch)
            self._carried += len(batch)
        else:
            self.written += len(batch)
        if drops:
            self._report(drops)

    def _report(self, n: int) -> None:
        """The "N lines dropped" line; if it cannot be written its count is carried on."""
        if self._write(self.report(n)):
            self.reports += 1
        else:
            self._carried += n

    def _write(self, text: str) -> bool:
        stream = self.stream if self.stream is not None else sys.stdout
        try:
            try:
                fd = stream.fileno()
            except (AttributeError, OSError, ValueError):  # no descriptor, or closed
                fd = None
            if fd is None:
                stream.write(text)
                stream.flush()
            else:
                data = memoryview(text.encode("utf-8", "backslashreplace"))
                while data:
                    data = data[os.write(fd, data):]
        except (OSError, ValueError) as exc:  # EPIPE, EBADF, ENOSPC; ValueError: closed file
            self.write_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        return True


_SINK = LogSink()


class SinkLogger:
    """structlog's output end: the rendered line goes to the sink, never to a blocking write."""

    def msg(self, message: str) -> None:
        _SINK.put(message + "\n")

    debug = info = warning = warn = error = err = critical = exception = fatal = msg


class _StdlibForwarder(logging.Handler):
    """``logging`` records (libraries) into structlog, so they take the sink's way too."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            get_logger(record.name).log(record.levelno, record.getMessage(),
                                        exc_info=record.exc_info or None)
        except Exception:  # logging must never raise into the library that logged
            self.handleError(record)


_FORWARDER = _StdlibForwarder(logging.WARNING)


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """``--log-level`` and ``--log-json``: every daemon's (mowerd, mowerd-ntrip) options for
    :func:`configure_logging`."""
    parser.add_argument("--log-level", default="info", choices=LEVELS)
    parser.add_argument("--log-json", action=argparse.BooleanOptionalAction, default=None,
                        help="JSON log lines (default: JSON unless stdout is a TTY)")


def configure_logging(level: str = "info", force_json: bool | None = None, *,
                      queue_lines: int = QUEUE_LINES) -> None:
    """Set up structlog.  ``force_json`` None: JSON unless stdout is a TTY."""
    if level not in LEVELS:
        raise ValueError(f"log level {level!r} is not one of {', '.join(LEVELS)}")
    as_json = (not sys.stdout.isatty()) if force_json is None else force_json
    renderer: Any = (structlog.processors.JSONRenderer() if as_json
                     else structlog.dev.ConsoleRenderer())
    processors: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
        structlog.processors.format_exc_info,
        renderer,
    ]

    def report(n: int) -> str:
        event: Any = {"event": REPORT_EVENT, "logger": __name__, "dropped": n,
                      "message": f"{n} lines dropped"}
        for proc in processors[1:]:
            event = proc(None, "warning", event)
        return f"{event}\n"

    with _SINK._cond:
        _SINK.max_lines = queue_lines
        _SINK.report = report
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(getattr(logging, level.upper())),
        logger_factory=lambda *_args: SinkLogger(),
        cache_logger_on_first_use=False,
    )
    root = logging.getLogger()
    if _FORWARDER not in root.handlers:
        root.addHandler(_FORWARDER)


def log_status() -> dict[str, Any]:
    """The logging counters of the ``status`` reply."""
    return _SINK.status()


def flush_logging(timeout_s: float = FLUSH_TIMEOUT_S) -> bool:
    """Wait (bounded) until queued lines are written; False when the bound passed first."""
    return _SINK.flush(timeout_s)


atexit.register(flush_logging)


def get_logger(name: str) -> Any:
    """A bound structlog logger whose events carry ``logger=name``."""
    return structlog.get_logger().bind(logger=name)
