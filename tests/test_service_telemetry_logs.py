"""The real service (daemon.service.daemon.run, in-process rig) with broken telemetry or a
blocked stdout.

Issue 10, item 9: a telemetry database with ``user_version=99`` put mowerd in a
crash loop (uncaught SchemaError, exit 1, no READY).  Item 10: with stdout
piped into a reader that never reads, 128 refused ``pause`` requests blocked
the logger; the socket went silent and watchdog pings stopped.
"""

from __future__ import annotations

import sqlite3
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

import can
import pytest
import structlog
from helpers import CODEC, WAIT_S, wait_until
from service_rig import Rig, upload, wait_fix
from vcan.silproc import straight_path

from daemon.service.logs import QUEUE_LINES, configure_logging, flush_logging

STATUS_ID = CODEC.frame_id("MOWERD_STATUS")


@pytest.fixture(autouse=True)
def _reset_logging() -> Iterator[None]:
    yield
    flush_logging(WAIT_S)
    configure_logging("info", queue_lines=QUEUE_LINES)
    structlog.reset_defaults()


def newer_schema_db(tmp: Path) -> None:
    state = tmp / "state"
    state.mkdir(exist_ok=True)
    with sqlite3.connect(state / "telemetry.sqlite") as conn:
        conn.execute("PRAGMA user_version = 99")


def mowerd_status_signals(channel: str) -> dict[str, int]:
    """The signals of the next MOWERD_STATUS frame on the bus."""
    with can.Bus(interface="virtual", channel=channel) as bus:
        for _ in range(10_000):
            msg = bus.recv(WAIT_S)
            assert msg is not None, "no frame on the bus"
            if msg.arbitration_id == STATUS_ID:
                return dict(CODEC.decode(msg.arbitration_id, bytes(msg.data)).signals)
    raise AssertionError("no MOWERD_STATUS frame")


@pytest.mark.parametrize("before_start", [newer_schema_db])
def test_a_newer_telemetry_schema_is_a_visible_degraded_state_not_a_failed_start(
        rig: Rig) -> None:
    r = rig
    wait_until("READY=1", lambda: "READY=1" in r.notes)
    wait_until("WATCHDOG=1", lambda: "WATCHDOG=1" in r.notes)
    status = wait_until("the writer's first open attempt", lambda: "not opened yet" not in (
        (s := r.ask(cmd="status"))["telemetry"]["degraded_reason"] or "") and s)
    telemetry = status["telemetry"]
    assert telemetry["enabled"] and telemetry["healthy"] is False
    assert "schema version 99 is newer" in telemetry["degraded_reason"]
    assert status["state"] == "IDLE" and status["fault"] == "NONE"

    signals = mowerd_status_signals(r.service.cfg.can.channel)
    assert signals["TelemetryDegraded"] == 1 and signals["FaultCode"] == 0

    # degraded telemetry does not stop the machine: it engages and follows a path
    wait_fix(r)
    assert upload(r, straight_path(30.0))["ok"]
    assert r.ask(cmd="start")["ok"]
    wait_until("FOLLOWING", lambda: r.state() == "FOLLOWING")
    assert r.ask(cmd="stop")["ok"]
    with sqlite3.connect(r.tmp / "state" / "telemetry.sqlite") as conn:  # left as it was
        assert conn.execute("PRAGMA user_version").fetchone()[0] == 99


def small_log_queue(_tmp: Path) -> None:
    configure_logging("info", force_json=True, queue_lines=64)


@pytest.mark.parametrize("before_start", [small_log_queue])
def test_a_stdout_nobody_reads_never_silences_the_socket_or_the_watchdog(
        rig: Rig, full_pipe: tuple[int, TextIO]) -> None:
    r = rig
    wait_until("READY=1", lambda: "READY=1" in r.notes)
    _, sys.stdout = full_pipe  # from here on every log line meets a full pipe
    for _ in range(128):
        reply = r.ask(cmd="pause")
        assert reply["ok"] is False and reply["state"] == "IDLE"
    pings = r.notes.count("WATCHDOG=1")
    wait_until("watchdog pings after the flood", lambda: r.notes.count("WATCHDOG=1") > pings + 2)
    logging = r.ask(cmd="status")["logging"]
    assert logging["dropped_queue_full"] > 0 and logging["queued"] == logging["queue_lines"] == 64
    assert logging["dropped_unreported"] > 0  # reported once the pipe is read again
