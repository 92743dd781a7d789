"""Telemetry store: schema migrations, runs, aborted runs, retention, writer failure paths."""

from __future__ import annotations

import sqlite3
from dataclasses import replace
from pathlib import Path

import pytest
from helpers import wait_until

from daemon.config import TelemetryConfig
from daemon.telemetry import (
    SCHEMA_VERSION,
    RunStatistics,
    SchemaError,
    StoreError,
    TelemetryStore,
    TelemetryWriter,
    TrackSample,
    open_store,
)
from daemon.telemetry.schema import MIGRATIONS, migrate, schema_version
from drivers.values import FuelSample

NOW = 1.8e9
WAIT_S = 10.0


def sample(t: float, e: float = 0.0) -> TrackSample:
    return TrackSample(t, e, 0.0, 0.0, 0.5, 0.01, 0.0, e, 0.5, 0.5, 0.49, 0.51, 4, 1.2)


def fill_run(store: TelemetryStore, run_id: int, wall: float, n: int = 100,
             finish: bool = True) -> None:
    with store.transaction():
        store.insert_run(run_id, "p", "fsmc", 0.0, wall, None)
        store.insert_samples(sample(i * 0.1, i * 0.05).row(run_id) for i in range(n))
        if finish:
            store.finish_run(run_id, n * 0.1, "finished", None, 0)


def test_migrates_a_v1_database_keeping_its_rows(tmp_path: Path) -> None:
    db = tmp_path / "v1.sqlite"
    conn = sqlite3.connect(db, isolation_level=None)
    migrate(conn, target=1)
    conn.execute("INSERT INTO runs VALUES (7, 'old', 'pid', ?, 10.0, 25.0, 'finished')", (NOW,))
    conn.execute("INSERT INTO samples (run_id, t, e, n) VALUES (7, 10.0, 1.0, 2.0)")
    conn.close()
    with TelemetryStore.open(db) as store:
        assert schema_version(store.conn) == SCHEMA_VERSION == len(MIGRATIONS)
        run = store.run(7)
        assert run is not None and run["duration_s"] == pytest.approx(15.0)
        assert run["outcome"] == "finished"
        assert store.track(7)["e"].tolist() == [1.0]


def test_refuses_a_newer_schema(tmp_path: Path) -> None:
    db = tmp_path / "new.sqlite"
    conn = sqlite3.connect(db)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(SchemaError, match="newer"):
        TelemetryStore.open(db)
    with pytest.raises(StoreError, match="newer"):
        open_store(db)


def test_open_store_names_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no such telemetry database"):
        open_store(tmp_path / "nope.sqlite")


def test_unfinished_run_is_closed_as_aborted_at_its_last_sample(tmp_path: Path) -> None:
    db = tmp_path / "t.sqlite"
    with TelemetryStore.open(db) as store, store.transaction():
        store.insert_run(1, "p", "fsmc", 100.0, NOW, None)
        store.insert_samples([sample(100.0).row(1), sample(104.5, 2.0).row(1)])
    with TelemetryStore.open(db) as store:
        run = store.run(1)
    assert run is not None
    assert run["outcome"] == "aborted"
    assert run["duration_s"] == pytest.approx(4.5)
    assert run["distance_m"] == pytest.approx(2.0)


def test_retention_deletes_old_runs_then_oldest_above_the_size_limit(tmp_path: Path) -> None:
    cfg = replace(TelemetryConfig(), retention_days=10.0, max_db_mb=10.0)
    with TelemetryStore.open(tmp_path / "t.sqlite", cfg) as store:
        fill_run(store, 1, NOW - 11 * 86400)
        fill_run(store, 2, NOW - 5 * 86400)
        fill_run(store, 3, NOW - 1 * 86400)
        assert store.apply_retention(NOW) == [1]
        assert store.run_ids() == [2, 3]
        # a big run being recorded pushes the used size above 10 MB: the oldest go first,
        # the current one stays
        fill_run(store, 4, NOW, n=120_000, finish=False)
        assert store.used_bytes() > 10e6
        deleted = store.apply_retention(NOW)
        assert deleted == [2, 3]
        assert store.run_ids() == [4] and store.over_quota()
        with store.transaction():  # the distance is summed in chunks of 50 000 rows
            store.finish_run(4, 1.0, "finished", None, 0)
        run = store.run(4)
        assert run is not None and run["distance_m"] == pytest.approx(0.05 * 119_999)


class FlakyConnection(sqlite3.Connection):
    """A connection whose writes fail while ``fail`` is set (a failing disk)."""

    fail = False

    def executemany(self, sql: str, rows, /):  # type: ignore[override]
        if FlakyConnection.fail:
            raise sqlite3.OperationalError("disk I/O error")
        return super().executemany(sql, rows)


def flaky_connect(path: str) -> sqlite3.Connection:
    return sqlite3.connect(path, factory=FlakyConnection, check_same_thread=False)


def test_failing_disk_clears_healthy_drops_samples_and_recovers(tmp_path: Path) -> None:
    cfg = replace(TelemetryConfig(), sample_rate_hz=100.0, commit_interval_s=0.05)
    writer = TelemetryWriter(tmp_path / "t.sqlite", cfg, connect=flaky_connect,
                             wall_clock=lambda: NOW)
    writer.start()
    try:
        writer.begin_run("p", "fsmc", 0.0, NOW)
        for i in range(10):
            assert writer.sample(sample(i * 0.01))
        wait_until("10 samples committed", lambda: writer.committed_samples == 10, WAIT_S)
        assert writer.healthy
        FlakyConnection.fail = True
        for i in range(10, 20):
            writer.sample(sample(i * 0.01))
        wait_until("degraded", lambda: not writer.healthy, WAIT_S)
        wait_until("10 samples counted lost", lambda: writer.dropped_write == 10, WAIT_S)
        assert writer.last_error and "disk I/O error" in writer.last_error
        FlakyConnection.fail = False
        for i in range(20, 25):
            writer.sample(sample(i * 0.01))
        wait_until("15 samples committed", lambda: writer.committed_samples == 15, WAIT_S)
        assert writer.healthy and writer.write_errors >= 1
    finally:
        FlakyConnection.fail = False
        writer.close()


def test_unopenable_database_never_raises_into_the_loop(tmp_path: Path) -> None:
    target = tmp_path / "is-a-directory"
    target.mkdir()
    writer = TelemetryWriter(target, TelemetryConfig(), wall_clock=lambda: NOW)
    writer.start()
    try:
        assert not writer.healthy
        writer.begin_run("p", "fsmc", 0.0, NOW)
        assert writer.sample(sample(0.0))
        writer.event(0.0, "fault", "GNSS_TIMEOUT")
        writer.end_run(1.0, "fault")
        wait_until("a sample counted lost", lambda: writer.dropped_write >= 1, WAIT_S)
    finally:
        writer.close()
    assert not writer.healthy


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    cfg = replace(TelemetryConfig(), queue_size=64, sample_rate_hz=100.0)
    writer = TelemetryWriter(tmp_path / "t.sqlite", cfg)  # not started: nobody drains
    writer.begin_run("p", "fsmc", 0.0, NOW)
    accepted = sum(writer.sample(sample(i * 0.01)) for i in range(100))
    assert accepted == 63 and writer.dropped_queue_full == 37 == writer.dropped


def test_samples_are_kept_at_the_configured_rate(tmp_path: Path) -> None:
    cfg = replace(TelemetryConfig(), sample_rate_hz=10.0)
    writer = TelemetryWriter(tmp_path / "t.sqlite", cfg)
    assert not writer.sample(sample(0.0))  # no run yet
    writer.begin_run("p", "fsmc", 0.0, NOW)
    kept = [i for i in range(100) if writer.sample(sample(i * 0.02))]  # 50 Hz for 2 s
    assert len(kept) == 20 and kept[:3] == [0, 5, 10]


def test_run_round_trip_with_statistics_fuel_and_events(tmp_path: Path) -> None:
    cfg = replace(TelemetryConfig(), sample_rate_hz=100.0, fuel_full_height_m=0.32,
                  fuel_tank_area_m2=0.1, fuel_settle_window_s=1.0)
    writer = TelemetryWriter(tmp_path / "t.sqlite", cfg, wall_clock=lambda: NOW)
    writer.start()
    stats = RunStatistics()
    run_id = writer.begin_run("orchard-1", "fsmc", 50.0, NOW, ([0.0, 10.0], [0.0, 0.0]))
    for i in range(101):
        t = 50.0 + i * 0.1
        q = 5 if 30 <= i < 40 else 4
        writer.sample(replace(sample(t, i * 0.1), fix_quality=q))
        stats.tick(t, q, 1.0, 0.002)
        slosh = 0.004 if i % 2 else -0.004
        level_mm = (0.30 - 0.0002 * i + (0.0 if i < 10 or i > 90 else slosh)) * 1000
        writer.fuel(FuelSample(t, level_mm, True), stationary=i < 10 or i > 90)
    stats.stopped("OFF_PATH")
    writer.event(60.0, "state", "FINISHED")
    writer.end_run(60.0, "finished", stats.snapshot())
    writer.close()
    with open_store(tmp_path / "t.sqlite") as store:
        run = store.run(run_id)
        assert run is not None
        assert (run["path_id"], run["controller"], run["outcome"]) == ("orchard-1", "fsmc",
                                                                       "finished")
        assert run["duration_s"] == pytest.approx(10.0)
        assert run["distance_m"] == pytest.approx(10.0)
        assert run["time_float_s"] == pytest.approx(1.0)
        assert run["time_fixed_s"] == pytest.approx(9.0)
        assert run["float_fix_recoveries"] == 1
        assert run["stops_by_cause"] == {"OFF_PATH": 1}
        # medians of the first/last second of stationary samples: 0.30-0.0002*4.5, *95.5
        assert run["fuel_h1_m"] == pytest.approx(0.2991, abs=1e-4)
        assert run["fuel_h2_m"] == pytest.approx(0.2809, abs=1e-4)
        assert run["fuel_g_percent"] == pytest.approx(0.0182 / 0.32 * 100, abs=0.05)
        assert run["fuel_litres"] == pytest.approx(1.82, abs=0.02)
        x, y = store.planned_path(run_id) or ((), ())
        assert list(x) == [0.0, 10.0] and list(y) == [0.0, 0.0]
        assert len(store.track(run_id)["t"]) == 101


def test_run_ids_handed_out_while_the_db_was_unreadable_are_never_reused(tmp_path: Path) -> None:
    db = tmp_path / "t.sqlite"
    with TelemetryStore.open(db) as store:
        fill_run(store, 1, NOW, n=5)
    calls = []

    def connect_failing_twice(path: str) -> sqlite3.Connection:
        calls.append(path)
        if len(calls) <= 2:  # start() and the thread's first attempt
            raise sqlite3.OperationalError("unable to open database file")
        return sqlite3.connect(path, check_same_thread=False)

    cfg = replace(TelemetryConfig(), sample_rate_hz=100.0, commit_interval_s=0.05)
    writer = TelemetryWriter(db, cfg, connect=connect_failing_twice, wall_clock=lambda: NOW)
    writer.start()
    try:
        assert writer.begin_run("p", "fsmc", 0.0, NOW) == 1  # the db could not be read
        writer.sample(sample(0.0))
        writer.end_run(1.0, "finished")
        wait_until("three connects and a sample counted lost",
                   lambda: len(calls) >= 3 and writer.dropped_write >= 1, WAIT_S)
        second = writer.begin_run("p", "fsmc", 2.0, NOW)
        writer.sample(sample(2.0))
        writer.end_run(3.0, "finished")
    finally:
        writer.close()
    assert second == 2
    with open_store(db) as store:
        assert len(store.track(1)["t"]) == 5  # the old run 1 is untouched
        assert len(store.track(2)["t"]) == 1


def test_a_new_run_ends_the_open_one_as_aborted(tmp_path: Path) -> None:
    writer = TelemetryWriter(tmp_path / "t.sqlite", TelemetryConfig(), wall_clock=lambda: NOW)
    writer.start()
    first = writer.begin_run("p", "fsmc", 0.0, NOW)
    writer.sample(sample(0.0))
    second = writer.begin_run("p", "fsmc", 5.0, NOW)
    writer.end_run(6.0, "finished")
    writer.close()
    assert writer.run_id is None
    with open_store(tmp_path / "t.sqlite") as store:
        a, b = store.run(first), store.run(second)
    assert a is not None and (a["outcome"], a["duration_s"]) == ("aborted", 5.0)
    assert b is not None and (b["outcome"], b["duration_s"]) == ("finished", 1.0)
