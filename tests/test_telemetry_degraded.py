"""Telemetry problems of every kind are a named degraded state of the writer, never an exception.

Issue 10, item 9: a database with ``user_version=99`` raised SchemaError out of
``TelemetryWriter.start()`` and mowerd never started.  Each class of problem
here: the writer starts, loop-side calls return at once, ``degraded_reason``
names the problem and ``healthy`` is False; where the problem goes away, the
writer recovers by itself.  Checks wait for conditions (bounded).
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import structlog
from helpers import wait_until

from daemon.config import Config, TelemetryConfig
from daemon.telemetry import SCHEMA_VERSION, TelemetryStore, TelemetryWriter, TrackSample
from daemon.telemetry.run_recorder import RunRecorder
from daemon.telemetry.schema import migrate, schema_version

NOW = 1.8e9
WAIT_S = 10.0
FAST = replace(TelemetryConfig(), sample_rate_hz=100.0, commit_interval_s=0.02)


def sample(t: float) -> TrackSample:
    return TrackSample(t, t, 0.0, 0.0, 0.5, 0.01, 0.0, t, 0.5, 0.5, 0.49, 0.51, 4, 1.2)


def wait(what: str, cond: Callable[[], Any]) -> None:
    wait_until(what, cond, WAIT_S)


def started(writer: TelemetryWriter) -> TelemetryWriter:
    """``writer`` started, once its thread's first open attempt is over (start() waits for
    it at most OPEN_WAIT_S: on a loaded machine that bound may pass first)."""
    writer.start()
    wait("the first open attempt", writer._opened.is_set)
    return writer


def one_run(writer: TelemetryWriter, t: float) -> int:
    """A run of one sample; its id."""
    run_id = writer.begin_run("p", "fsmc", t, NOW)
    writer.sample(sample(t))
    writer.end_run(t + 0.1, "finished")
    return run_id


def exercise_loop_side(writer: TelemetryWriter, planned_points: int = 2) -> None:
    """Every call the control loop makes; each must return (no disk wait, no exception)."""
    writer.begin_run("p", "fsmc", 0.0, NOW, ([0.0] * planned_points, [0.0] * planned_points))
    for i in range(20):
        writer.sample(sample(i * 0.01))
    writer.event(0.0, "fault", "GNSS_TIMEOUT", "x")
    writer.end_run(0.2, "fault")
    assert isinstance(writer.status(), dict)


def newer_schema(db: Path) -> None:
    with sqlite3.connect(db) as conn:
        conn.execute("PRAGMA user_version = 99")


def conflicting_tables(db: Path) -> None:  # version 0, but a foreign "runs" table
    with sqlite3.connect(db) as conn:
        conn.execute("CREATE TABLE runs (x)")


def version_without_tables(db: Path) -> None:  # claims the current version, has no tables
    with sqlite3.connect(db) as conn:
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")


def not_a_database(db: Path) -> None:
    db.write_bytes(b"this is no SQLite file, " * 200)


def a_directory(db: Path) -> None:
    db.mkdir()


@pytest.mark.parametrize(("prepare", "reason"), [
    (newer_schema, "schema version 99 is newer"),
    (conflicting_tables, "table runs already exists"),
    (version_without_tables, "no such table: runs"),
    (not_a_database, "file is not a database"),
    (a_directory, "unable to open database file"),
])
def test_an_unusable_database_degrades_the_writer_instead_of_raising(
        tmp_path: Path, prepare: Callable[[Path], None], reason: str) -> None:
    db = tmp_path / "telemetry.sqlite"
    prepare(db)
    writer = TelemetryWriter(db, FAST, wall_clock=lambda: NOW)
    started(writer)  # start() never raises
    try:
        assert not writer.healthy
        assert writer.degraded_reason is not None and reason in writer.degraded_reason
        exercise_loop_side(writer)
        wait("the dropped samples counted", lambda: writer.dropped_write >= 1)
        status = writer.status()
        assert status["healthy"] is False and reason in status["degraded_reason"]
        assert writer._thread is not None and writer._thread.is_alive()  # it keeps retrying
    finally:
        writer.close()
    if prepare is newer_schema:  # nothing was written into a database of a newer mowerd
        with sqlite3.connect(db) as conn:
            assert schema_version(conn) == 99
            assert conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0] == 0


def test_an_older_schema_is_migrated_and_healthy(tmp_path: Path) -> None:
    db = tmp_path / "telemetry.sqlite"
    conn = sqlite3.connect(db, isolation_level=None)
    migrate(conn, target=1)
    conn.close()
    writer = TelemetryWriter(db, FAST, wall_clock=lambda: NOW)
    started(writer)
    try:
        assert writer.healthy, writer.degraded_reason
        exercise_loop_side(writer)
        wait("the samples committed", lambda: writer.committed_samples == 20)
    finally:
        writer.close()


def read_only(path: str) -> sqlite3.Connection:  # a read-only mount or directory
    return sqlite3.connect(f"file:{path}?mode=ro", uri=True, check_same_thread=False)


def full_disk(path: str) -> sqlite3.Connection:  # SQLITE_FULL, the real error path
    conn = sqlite3.connect(path, check_same_thread=False)
    conn.execute("PRAGMA max_page_count = 1")  # clamped to the pages in use: no growth
    return conn


@pytest.mark.parametrize(("connect", "reason"), [(read_only, "readonly database"),
                                                 (full_disk, "database or disk is full")])
def test_a_failing_write_degrades_and_counts_the_lost_samples(
        tmp_path: Path, connect: Callable[[str], sqlite3.Connection], reason: str) -> None:
    db = tmp_path / "telemetry.sqlite"
    TelemetryStore.open(db).close()
    writer = started(TelemetryWriter(db, FAST, connect=connect, wall_clock=lambda: NOW))
    try:
        exercise_loop_side(writer, planned_points=5000)  # ~100 KB of planned path: new pages
        wait("degraded", lambda: not writer.healthy)
        assert reason in (writer.degraded_reason or "")
        wait("samples counted lost", lambda: writer.dropped_write == 20)
    finally:
        writer.close()


def test_a_database_locked_by_another_process_degrades_then_recovers(tmp_path: Path) -> None:
    db = tmp_path / "telemetry.sqlite"
    with sqlite3.connect(db) as conn:
        conn.execute("CREATE TABLE placeholder (x)")  # a rollback-journal database
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sqlite3, sys; c = sqlite3.connect(sys.argv[1], isolation_level=None); "
         "c.execute('BEGIN EXCLUSIVE'); print('locked', flush=True); sys.stdin.readline()",
         str(db)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "locked\n"

        def impatient(path: str) -> sqlite3.Connection:
            return sqlite3.connect(path, timeout=0.05, check_same_thread=False)

        writer = TelemetryWriter(db, FAST, connect=impatient, wall_clock=lambda: NOW)
        started(writer)
        try:
            assert "database is locked" in (writer.degraded_reason or "")
            exercise_loop_side(writer)
            assert holder.stdin is not None
            holder.stdin.write("\n")
            holder.stdin.close()
            assert holder.wait(WAIT_S) == 0
            wait("the re-opened writer", lambda: writer._open_ok)
            run_id = one_run(writer, 5.0)
            wait("healthy again", lambda: writer.healthy and writer.committed_samples == 1)
        finally:
            writer.close()
    finally:
        holder.kill()
        holder.wait()
    assert run_id == 2  # the id handed out while the database was locked is not reused


class _HangingConnect:
    """A connect that hangs until released: a hung file system, or a lock held forever."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def __call__(self, path: str) -> sqlite3.Connection:
        self.release.wait(WAIT_S)
        return sqlite3.connect(path, check_same_thread=False)


def test_a_hanging_open_never_blocks_start_or_the_loop_side(tmp_path: Path) -> None:
    hang = _HangingConnect()
    cfg = replace(FAST, queue_size=64)
    writer = TelemetryWriter(tmp_path / "t.sqlite", cfg, connect=hang, wall_clock=lambda: NOW)
    writer.start()  # returns after OPEN_WAIT_S although the open has not finished
    try:
        assert not hang.release.is_set()
        assert "not opened yet" in (writer.degraded_reason or "")
        writer.begin_run("p", "fsmc", 0.0, NOW)
        offered = [writer.sample(sample(i * 0.01)) for i in range(100)]  # all return at once
        assert offered.count(False) == writer.dropped_queue_full == 100 - 63
        hang.release.set()
        wait("healthy", lambda: writer._open_ok)
        assert writer.run_id == 1
    finally:
        hang.release.set()
        writer.close()


class _StallingConnection(sqlite3.Connection):
    """A connection whose writes hang until ``go`` (a disk that stopped answering)."""

    entered = threading.Event()
    go = threading.Event()

    def executemany(self, sql: str, rows, /):  # type: ignore[override]
        _StallingConnection.entered.set()
        _StallingConnection.go.wait(WAIT_S)
        return super().executemany(sql, rows)


def test_a_writer_that_does_not_keep_up_is_degraded_until_it_commits(tmp_path: Path) -> None:
    _StallingConnection.entered.clear()
    _StallingConnection.go.clear()
    cfg = replace(FAST, queue_size=64)

    def stalling(path: str) -> sqlite3.Connection:
        return sqlite3.connect(path, factory=_StallingConnection, check_same_thread=False)

    writer = TelemetryWriter(tmp_path / "t.sqlite", cfg, connect=stalling,
                             wall_clock=lambda: NOW)
    started(writer)
    try:
        assert writer.healthy
        writer.begin_run("p", "fsmc", 0.0, NOW)
        writer.sample(sample(0.0))
        assert _StallingConnection.entered.wait(WAIT_S)  # the thread hangs in its commit
        offered = [writer.sample(sample(0.01 + i * 0.01)) for i in range(100)]
        assert offered.count(False) == writer.dropped_queue_full == 100 - 64
        assert "queue full" in (writer.degraded_reason or "")
        _StallingConnection.go.set()
        wait("healthy after a commit", lambda: writer.healthy)
    finally:
        _StallingConnection.go.set()
        writer.close()


def test_a_database_deleted_under_the_writer_is_noticed_and_started_anew(
        tmp_path: Path) -> None:
    db = tmp_path / "telemetry.sqlite"
    writer = TelemetryWriter(db, FAST, wall_clock=lambda: NOW)
    started(writer)
    try:
        first = writer.begin_run("p", "fsmc", 0.0, NOW)
        writer.sample(sample(0.0))
        wait("the first sample committed", lambda: writer.committed_samples == 1)
        for suffix in ("", "-wal", "-shm"):
            Path(f"{db}{suffix}").unlink(missing_ok=True)
        wait("degraded", lambda: "deleted or replaced" in (writer.degraded_reason or ""))
        writer.sample(sample(0.5))  # still the old run: its begin is in the deleted file
        writer.end_run(1.0, "finished")
        second = one_run(writer, 2.0)
        wait("healthy on the new file", lambda: writer.healthy and writer.committed_samples == 2)
    finally:
        writer.close()
    assert second == first + 1
    with TelemetryStore.open(db) as store:
        assert store.run_ids() == [second]
        assert len(store.track(second)["t"]) == 1


def test_over_the_size_limit_is_degraded(tmp_path: Path) -> None:
    cfg = replace(FAST, max_db_mb=0.001, retention_check_s=0.01)
    writer = TelemetryWriter(tmp_path / "t.sqlite", cfg, wall_clock=lambda: NOW)
    started(writer)
    try:
        writer.begin_run("p", "fsmc", 0.0, NOW, ([0.0] * 500, [0.0] * 500))
        writer.sample(sample(0.0))
        wait("over quota", lambda: writer.over_quota)
        assert "max_db_mb" in (writer.degraded_reason or "")
    finally:
        writer.close()


def test_an_unexpected_error_in_the_thread_degrades_it_and_it_keeps_writing(
        tmp_path: Path) -> None:
    writer = TelemetryWriter(tmp_path / "t.sqlite", FAST, wall_clock=lambda: NOW)
    started(writer)
    try:
        writer.begin_run("p", "fsmc", 0.0, NOW)
        writer.sample(sample(0.0))
        wait("the run committed", lambda: writer.committed_samples == 1)
        writer.vibration(SimpleNamespace())  # type: ignore[arg-type]  # no fields: a bug
        wait("degraded", lambda: "AttributeError" in (writer.degraded_reason or ""))
        assert writer._thread is not None and writer._thread.is_alive()
        writer.sample(sample(1.0))
        wait("healthy after the next commit",
             lambda: writer.healthy and writer.committed_samples == 2)
    finally:
        writer.close()


def test_the_recorder_logs_each_edge_of_the_degraded_state_once(tmp_path: Path) -> None:
    db = tmp_path / "telemetry.sqlite"
    newer_schema(db)
    writer = TelemetryWriter(db, FAST, wall_clock=lambda: NOW)
    started(writer)
    try:
        recorder = RunRecorder(writer, Config(), wall_clock=lambda: NOW)
        with structlog.testing.capture_logs() as logs:
            for i in range(5):
                recorder._check_health(i * 0.02)
            os.unlink(db)  # the newer database goes away: a fresh one is created
            wait("recovered", lambda: writer.healthy)
            for i in range(5, 10):
                recorder._check_health(i * 0.02)
    finally:
        writer.close()
    events = [(e["event"], e["log_level"]) for e in logs]
    assert events == [("telemetry_degraded", "error"), ("telemetry_recovered", "info")]
    assert "newer" in logs[0]["reason"] and logs[1]["degraded_s"] == pytest.approx(0.1)
