"""daemon.service.logs: a stdout that blocks, fails or is closed never blocks or raises into a
caller.

Issue 10, item 10: with stdout piped into a reader that never reads, 128 refused
``pause`` requests blocked the logger.  Here the pipe is filled up to its
capacity before the test logs anything, so every write to it blocks; the
checks wait for conditions (bounded), never for a fixed time.
"""

from __future__ import annotations

import io
import json
import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any, TextIO

import pytest
import structlog
from helpers import wait_until

from daemon.service.logs import (
    FLUSH_TIMEOUT_S,
    REPORT_EVENT,
    configure_logging,
    flush_logging,
    get_logger,
    log_status,
)

WAIT_S = 10.0


def _delta(before: dict[str, Any], key: str) -> int:
    return log_status()[key] - before[key]


@pytest.fixture(autouse=True)
def _restore_logging() -> Iterator[None]:
    stdout = sys.stdout
    yield
    flush_logging(WAIT_S)
    sys.stdout = stdout
    structlog.reset_defaults()
    configure_logging("info", queue_lines=4096)  # the module's sink keeps its size otherwise
    structlog.reset_defaults()


def _read_lines(r: int, until: str) -> list[dict[str, Any]]:
    """Read the pipe (skipping the filler) until a JSON line with event ``until``."""
    os.set_blocking(r, False)
    buf = b""
    lines: list[dict[str, Any]] = []
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        try:
            buf += os.read(r, 1 << 20)
        except BlockingIOError:
            time.sleep(0.005)
        *done, buf = buf.split(b"\n")
        lines += [json.loads(line) for line in done if line]
        if any(line["event"] == until for line in lines):
            return lines
    raise AssertionError(f"no {until!r} line in {lines[-3:]}")


def test_a_pipe_nobody_reads_never_blocks_a_logging_call(
        full_pipe: tuple[int, TextIO]) -> None:
    """The observed case: 128 refused ``pause`` requests logged into a full pipe."""
    r, sys.stdout = full_pipe
    configure_logging("info", force_json=True)
    log = get_logger("mowerd.core")
    done = threading.Event()

    def refuse_128() -> None:
        for i in range(128):
            log.info("request_refused", state="IDLE", request="pause",
                     reason="not FOLLOWING", peer=f"uid=1000 n={i}")
        done.set()

    threading.Thread(target=refuse_128, daemon=True).start()
    assert done.wait(WAIT_S), "a logging call blocked on a stdout nobody reads"
    assert _read_lines(r, "request_refused")  # they did go to the pipe, once it was read


def test_a_full_queue_drops_counts_and_reports_the_gap_where_it_was(
        full_pipe: tuple[int, TextIO]) -> None:
    r, sys.stdout = full_pipe
    configure_logging("info", force_json=True, queue_lines=16)
    before = log_status()
    log = get_logger("t")
    log.info("first")
    wait_until("the output thread to take the first line", lambda: log_status()["queued"] == 0)
    # the output thread is stuck writing "first" into the full pipe from here on
    for i in range(100):
        log.info("line", i=i)  # returns at once: queued or dropped
    status = log_status()
    assert status["queued"] == 16
    assert _delta(before, "dropped_queue_full") == 84 and status["dropped_unreported"] == 84
    assert not flush_logging(0.05)  # bounded: the pipe is still full

    lines = _read_lines(r, "line")  # a reader comes: the pipe drains
    log.info("after")  # dropping has ended
    lines += _read_lines(r, "after")
    events = [(d["event"], d.get("i", d.get("dropped"))) for d in lines]
    assert events == ([("first", None)] + [("line", i) for i in range(16)]
                      + [(REPORT_EVENT, 84), ("after", None)])
    report = lines[17]
    assert report["message"] == "84 lines dropped" and report["level"] == "warning"
    assert flush_logging(WAIT_S)
    assert _delta(before, "reports") == 1 and log_status()["dropped_unreported"] == 0


@pytest.mark.parametrize("broken", ["closed file", "full disk", "reader gone"])
def test_a_failing_stdout_counts_the_lines_and_reports_them_once_it_works(
        broken: str) -> None:
    if broken == "closed file":
        stream: Any = io.StringIO()
        stream.close()
    elif broken == "full disk":
        stream = open("/dev/full", "w")  # noqa: SIM115 (closed below)
    else:
        r, w = os.pipe()
        os.close(r)
        stream = os.fdopen(w, "w")
    configure_logging("info", force_json=True)
    before = log_status()
    sys.stdout = stream
    get_logger("t").info("state_change", to_state="FAULT")  # must not raise
    assert flush_logging(WAIT_S)
    assert _delta(before, "dropped_write") == 1 and _delta(before, "write_errors") == 1
    assert log_status()["dropped_unreported"] == 1

    sys.stdout = good = io.StringIO()
    get_logger("t").info("next")
    assert flush_logging(WAIT_S)
    if not stream.closed:
        stream.close()
    lines = [json.loads(line) for line in good.getvalue().splitlines()]
    assert [(d["event"], d.get("dropped")) for d in lines] == [(REPORT_EVENT, 1), ("next", None)]
    assert log_status()["dropped_unreported"] == 0


def test_a_failed_drop_report_is_carried_into_the_next_one() -> None:
    configure_logging("info", force_json=True)
    sys.stdout = closed = io.StringIO()
    closed.close()
    log = get_logger("t")
    log.info("a")
    assert flush_logging(WAIT_S)
    log.info("b")  # its report of "a" fails too: now two lines are owed
    assert flush_logging(WAIT_S)
    assert log_status()["dropped_unreported"] == 2
    sys.stdout = good = io.StringIO()
    log.info("c")
    assert flush_logging(WAIT_S)
    lines = [json.loads(line) for line in good.getvalue().splitlines()]
    assert [(d["event"], d.get("dropped")) for d in lines] == [(REPORT_EVENT, 2), ("c", None)]


def test_stdlib_logging_of_libraries_takes_the_same_way() -> None:
    sys.stdout = out = io.StringIO()
    configure_logging("info", force_json=True)
    logging.getLogger("can.interfaces.socketcan").warning("bus %s is down", "can0")
    logging.getLogger("can.interfaces.socketcan").info("below WARNING: not forwarded")
    assert flush_logging(WAIT_S)
    (line,) = [json.loads(x) for x in out.getvalue().splitlines()]
    assert line["logger"] == "can.interfaces.socketcan" and line["event"] == "bus can0 is down"
    assert line["level"] == "warning"


def test_a_process_whose_stdout_nobody_reads_logs_and_exits_within_the_flush_bound() -> None:
    """A real mowerd-like process: stdout a pipe this test never reads; it must not hang."""

    code = ("import sys\n"
            "from daemon.service.logs import configure_logging, get_logger, log_status\n"
            "configure_logging('info', force_json=True)\n"
            "log = get_logger('mowerd.service')\n"
            "for i in range(20000):\n"
            "    log.info('request', cmd='pause', ok=False, i=i)\n"
            "dropped = log_status()['dropped_queue_full'] > 0\n"
            "print('logged', dropped, file=sys.stderr, flush=True)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.wait(WAIT_S + 2 * FLUSH_TIMEOUT_S) == 0  # the exit flush gave up in time
        assert proc.stderr is not None
        assert proc.stderr.read() == "logged True\n"  # every call returned, drops counted
    finally:
        proc.kill()
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        if proc.stderr is not None:
            proc.stderr.close()
