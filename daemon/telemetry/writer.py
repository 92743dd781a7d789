"""The telemetry writer thread: the control loop's only way to the disk.

The loop calls :meth:`TelemetryWriter.sample` & co.; each is a non-blocking
put on a bounded queue (a full queue drops the record and counts it).  The
thread opens the database itself and batches records, committing at least
every ``commit_interval_s``, so a ``kill -9`` loses at most that much.

Any telemetry problem is a *degraded state*, never an exception into the
daemon: a database that cannot be opened (unreadable, not a database, newer or
broken schema, locked, read-only), a failing write (full disk, I/O error), the
file deleted or replaced under the open connection, the size limit, a writer
that does not keep up, or the thread dying.  :attr:`degraded_reason` names it
(None when healthy); the thread drops what it cannot write (counted), re-opens
with a backoff and carries on.
"""

from __future__ import annotations

import contextlib
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from daemon.config import Config, TelemetryConfig
from daemon.telemetry.records import TrackSample
from daemon.telemetry.stats import RunStats
from daemon.telemetry.store import Connect, StoreError, TelemetryStore
from daemon.telemetry.vibration import VibrationWindow
from drivers.values import FuelSample

_RUN, _SAMPLE, _EVENT, _FUEL, _VIB, _END = range(6)
_MAX_BATCH = 5000
OPEN_WAIT_S = 1.0  # start() waits this long for the thread's first open (a locked db: no longer)
REOPEN_MAX_S = 30.0  # re-open attempts back off from commit_interval_s up to this


class TelemetryWriter:
    def __init__(self, path: str | Path, cfg: TelemetryConfig | None = None, *,
                 connect: Connect = sqlite3.connect,
                 wall_clock: Callable[[], float] = time.time):
        """``wall_clock`` is read by the writer thread only, for the age retention."""
        self.path = str(path)
        self.cfg = cfg or TelemetryConfig()
        self._connect = connect
        self._wall_clock = wall_clock
        self._queue: queue.Queue[tuple] = queue.Queue(self.cfg.queue_size)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._run_id: int | None = None
        self._next_run_id = 1
        self._sample_period = 1.0 / self.cfg.sample_rate_hz
        self._next_sample_t = -float("inf")
        self._dropped_at_begin = 0
        self._id_lock = threading.Lock()
        self._first_run_id: int | None = None  # first id of this session, once the db was read
        self._lost_runs: set[int] = set()  # runs whose begin record never reached the disk
        self._opened = threading.Event()  # the thread's first open attempt is over
        self._file_id: tuple[int, int] | None = None  # (st_dev, st_ino) of the open database
        # counters and flags: written by one thread each, read by anyone
        self.dropped_queue_full = 0
        self.dropped_write = 0
        self.committed_samples = 0
        self.write_errors = 0
        self.last_error: str | None = None
        self.over_quota = False
        self._open_ok = False  # the database is open (False until the first open succeeded)
        self._write_ok = True  # the last write succeeded
        self._queue_dropping = False  # set by a put that found the queue full, until a commit

    @classmethod
    def for_config(cls, cfg: Config) -> TelemetryWriter:
        """The writer of ``cfg.telemetry.db`` (a relative name lives under files.state_dir)."""
        db = Path(cfg.telemetry.db)
        return cls(db if db.is_absolute() else Path(cfg.files.state_dir) / db, cfg.telemetry)

    # ------------------------------------------------------------------ status

    @property
    def degraded_reason(self) -> str | None:
        """Why records are being lost right now, or None: the telemetry-degraded state."""
        if self._thread is None:
            return f"writer not running: {self.last_error}" if self.last_error else \
                "writer not started"
        if not self._thread.is_alive() and not self._stop.is_set():
            return f"writer thread died: {self.last_error}"
        if not self._open_ok:
            return f"cannot open {self.path}: {self.last_error or 'not opened yet'}"
        if not self._write_ok:
            return f"write failed: {self.last_error}"
        if self.over_quota:
            return (f"database above telemetry.max_db_mb ({self.cfg.max_db_mb:g} MB): "
                    "samples dropped")
        if self._queue_dropping:
            return "queue full: the writer does not keep up, records dropped"
        return None

    @property
    def healthy(self) -> bool:
        """False while telemetry is degraded (see :attr:`degraded_reason`)."""
        return self.degraded_reason is None

    def status(self) -> dict[str, Any]:
        """The telemetry part of the daemon's ``status`` reply."""
        reason = self.degraded_reason
        return {"healthy": reason is None, "degraded_reason": reason, "db": self.path,
                "run_id": self.run_id, "dropped": self.dropped,
                "dropped_queue_full": self.dropped_queue_full,
                "dropped_write": self.dropped_write, "committed_samples": self.committed_samples,
                "write_errors": self.write_errors, "last_error": self.last_error,
                "over_quota": self.over_quota}

    @property
    def dropped(self) -> int:
        return self.dropped_queue_full + self.dropped_write

    @property
    def run_id(self) -> int | None:
        return self._run_id

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Start the thread; wait up to :data:`OPEN_WAIT_S` for it to open the database.

        Never raises: a database that cannot be opened (or a thread that cannot be
        started) leaves the writer degraded, and the thread keeps retrying.
        """
        thread = threading.Thread(target=self._main, name="telemetry-writer", daemon=True)
        try:
            thread.start()
        except RuntimeError as exc:  # can't start new thread
            self.write_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return
        self._thread = thread
        self._opened.wait(OPEN_WAIT_S)

    def close(self, timeout_s: float = 5.0) -> None:
        """Flush what is queued and stop the thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    # ------------------------------------------------------------------ loop-side API

    def _put(self, item: tuple) -> bool:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped_queue_full += 1
            self._queue_dropping = True
            return False
        return True

    def begin_run(self, path_id: str, controller: str, t: float, t_wall: float,
                  planned_xy: tuple[Sequence[float], Sequence[float]] | None = None,
                  planner: dict[str, Any] | None = None) -> int:
        """Start a run at loop time ``t`` (wall-clock epoch ``t_wall``); return its id.

        ``planner``: the path file's planner object, kept with ``planned_xy`` (reports draw
        the field from its map).

        A run still open is ended first, as "aborted" at ``t``.
        """
        if self._run_id is not None:
            self.end_run(t, "aborted")
        with self._id_lock:
            run_id = self._next_run_id
            self._next_run_id += 1
        self._run_id = run_id
        self._next_sample_t = -float("inf")
        self._dropped_at_begin = self.dropped
        self._put((_RUN, run_id, path_id, controller, t, t_wall, planned_xy, planner))
        return run_id

    def sample(self, s: TrackSample) -> bool:
        """Offer a time-series row; kept at ``sample_rate_hz``; False if skipped or dropped."""
        # 0.1 % tolerance: ticks on a grid of the same period must not lose to rounding
        if self._run_id is None or s.t < self._next_sample_t - 1e-3 * self._sample_period:
            return False
        nxt = self._next_sample_t + self._sample_period
        self._next_sample_t = nxt if nxt > s.t else s.t + self._sample_period
        return self._put((_SAMPLE, self._run_id, s))

    def event(self, t: float, kind: str, code: str, detail: str = "") -> bool:
        """A fault ("fault", "fault_clear"), state change ("state") or stop ("stop")."""
        return self._put((_EVENT, self._run_id, t, kind, code, detail))

    def fuel(self, f: FuelSample, stationary: bool) -> bool:
        if self._run_id is None:
            return False
        return self._put((_FUEL, self._run_id, f.t_rx, f.level_mm / 1000.0,
                          int(f.engine_running), int(stationary)))

    def vibration(self, w: VibrationWindow) -> bool:
        if self._run_id is None:
            return False
        return self._put((_VIB, self._run_id, w))

    def end_run(self, t: float, outcome: str, stats: RunStats | None = None) -> None:
        """Close the current run (outcome: see ``records.OUTCOMES``)."""
        if self._run_id is None:
            return
        dropped = self.dropped - self._dropped_at_begin
        self._put((_END, self._run_id, t, outcome, stats, dropped))
        self._run_id = None

    # ------------------------------------------------------------------ thread

    def _open(self, keep_runs_from: int | None) -> TelemetryStore | None:
        try:
            return TelemetryStore.open(self.path, self.cfg, connect=self._connect,
                                       keep_runs_from=keep_runs_from)
        except Exception as exc:  # SchemaError, sqlite3/OS errors, a broken connect: all degrade
            self._open_failed(exc)
            return None

    def _open_in_thread(self) -> TelemetryStore | None:
        """Open the store and agree on run ids with it (the first time, or on a new file)."""
        store = self._open(keep_runs_from=self._first_run_id)
        if store is None:
            return None
        try:
            db_next = store.next_run_id()
        except sqlite3.Error as exc:
            self._open_failed(exc)
            store.close()
            return None
        if self._first_run_id is None:  # first open, or the file was replaced
            with self._id_lock:  # ids handed out that the file holds already: never reuse them
                self._lost_runs.update(range(1, min(self._next_run_id, db_next)))
                self._next_run_id = max(self._next_run_id, db_next)
                self._first_run_id = self._next_run_id
        self._file_id = self._stat()
        self._open_ok = True
        return store

    def _stat(self) -> tuple[int, int] | None:
        try:
            st = os.stat(self.path)
        except OSError:
            return None
        return st.st_dev, st.st_ino

    def _replaced(self, store: TelemetryStore) -> TelemetryStore | None:
        """The store, or None (closed) when its file was deleted or replaced under it.

        SQLite keeps writing into an unlinked file without an error; records
        written there are lost, so the writer notices by the inode and starts a
        new file (runs begun in the old one are dropped, their ids not reused).
        """
        if self._file_id is None or self._stat() == self._file_id:
            return store
        with self._id_lock:  # runs begun so far have their begin record in the lost file
            self._lost_runs.update(range(1, self._next_run_id))
            self._first_run_id = None
        self._failed(StoreError(f"{self.path}: database file deleted or replaced while open"), 0)
        self._discard(store)
        return None

    def _open_failed(self, exc: BaseException) -> None:
        self._open_ok = False
        self.write_errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"

    def _failed(self, exc: BaseException, n_lost: int) -> None:
        self._write_ok = False
        self.write_errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        self.dropped_write += n_lost

    @staticmethod
    def _discard(store: TelemetryStore | None) -> None:
        if store is not None:
            with contextlib.suppress(sqlite3.Error):
                store.close()

    def _lose(self, batch: list[tuple]) -> None:
        """Count a batch that cannot be written; remember runs whose begin is lost with it."""
        self._lost_runs.update(b[1] for b in batch if b[0] == _RUN)
        self.dropped_write += sum(1 for b in batch if b[0] == _SAMPLE)

    def _collect(self) -> list[tuple]:
        """Records for one commit: until ``commit_interval_s`` passed or the batch is full."""
        deadline = time.monotonic() + self.cfg.commit_interval_s
        batch: list[tuple] = []
        while len(batch) < _MAX_BATCH:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                batch.append(self._queue.get(timeout=min(remaining, 0.05)))
            except queue.Empty:
                if self._stop.is_set():
                    break
        return batch

    def _main(self) -> None:
        store: TelemetryStore | None = None
        backoff = self.cfg.commit_interval_s
        next_open = next_retention = time.monotonic()
        while True:
            batch: list[tuple] = []
            try:
                if store is None and time.monotonic() >= next_open:
                    store = self._open_in_thread()
                    backoff = (self.cfg.commit_interval_s if store is not None
                               else min(2.0 * backoff, REOPEN_MAX_S))
                    next_open = time.monotonic() + backoff
                self._opened.set()
                batch = self._collect()
                if store is not None:
                    store = self._replaced(store)
                if store is None:
                    self._lose(batch)
                elif batch:
                    store = self._flush(store, batch)
                if store is not None and time.monotonic() >= next_retention:
                    next_retention = time.monotonic() + self.cfg.retention_check_s
                    store = self._retention(store)
            except Exception as exc:  # a bug must not end the thread: degrade, drop, re-open
                self._failed(exc, 0)
                self._lose(batch)
                self._discard(store)
                store = None
            if self._stop.is_set() and self._queue.empty():
                break
        self._discard(store)

    def _flush(self, store: TelemetryStore, batch: list[tuple]) -> TelemetryStore | None:
        """Write one batch in one transaction; on failure count it lost and keep going."""
        lost = self._lost_runs
        if lost:
            kept = [b for b in batch if b[1] not in lost]
            self.dropped_write += sum(1 for b in batch if b[0] == _SAMPLE and b[1] in lost)
            batch = kept
        samples = [b for b in batch if b[0] == _SAMPLE]
        if self.over_quota:
            self.dropped_write += len(samples)
            samples = []
        try:
            with store.transaction():
                for b in batch:
                    if b[0] == _RUN:
                        store.insert_run(*b[1:])
                store.insert_samples(b[2].row(b[1]) for b in samples)
                store.insert_events([b[1:] for b in batch if b[0] == _EVENT])
                store.insert_fuel([b[1:] for b in batch if b[0] == _FUEL])
                for b in batch:
                    if b[0] == _VIB:
                        store.insert_vibration(b[1], b[2])
                for b in batch:
                    if b[0] == _END:
                        store.finish_run(*b[1:])
        except (sqlite3.Error, OSError) as exc:
            self._failed(exc, 0)
            self._lose(batch if not self.over_quota else [b for b in batch if b[0] == _RUN])
            return self._usable(store)
        self.committed_samples += len(samples)
        self._write_ok = True
        self._queue_dropping = False
        return store

    def _usable(self, store: TelemetryStore) -> TelemetryStore | None:
        """The store after an error, or None (closed) when its connection is broken."""
        try:
            store.conn.execute("SELECT 1").fetchone()
            return store
        except sqlite3.Error:
            self._discard(store)
            return None

    def _retention(self, store: TelemetryStore) -> TelemetryStore | None:
        try:
            store.apply_retention(self._wall_clock())
            self.over_quota = store.over_quota()
        except (sqlite3.Error, OSError) as exc:
            self._failed(exc, 0)
            return self._usable(store)
        return store
