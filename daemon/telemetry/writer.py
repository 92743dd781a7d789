"""The telemetry writer thread: the control loop's only way to the disk.

The loop calls :meth:`TelemetryWriter.sample` & co.; each is a non-blocking
put on a bounded queue (a full queue drops the record and counts it).  The
thread batches records and commits at least every ``commit_interval_s``, so a
``kill -9`` loses at most that much.  Any SQLite/OS error rolls the batch back,
counts its records as dropped and clears :attr:`healthy`; the thread keeps
going (re-opening the database) and never raises into the daemon.
"""

from __future__ import annotations

import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from daemon.config import Config, TelemetryConfig
from daemon.telemetry.records import TrackSample
from daemon.telemetry.stats import RunStats
from daemon.telemetry.store import Connect, TelemetryStore
from daemon.telemetry.vibration import VibrationWindow
from drivers.records import FuelSample

_RUN, _SAMPLE, _EVENT, _FUEL, _VIB, _END = range(6)
_MAX_BATCH = 5000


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
        # counters: written by one thread each, read by anyone
        self.dropped_queue_full = 0
        self.dropped_write = 0
        self.committed_samples = 0
        self.commits = 0
        self.write_errors = 0
        self.last_error: str | None = None
        self.over_quota = False
        self._write_ok = True

    @classmethod
    def for_config(cls, cfg: Config) -> TelemetryWriter:
        """The writer of ``cfg.telemetry.db`` (a relative name lives under files.state_dir)."""
        db = Path(cfg.telemetry.db)
        return cls(db if db.is_absolute() else Path(cfg.files.state_dir) / db, cfg.telemetry)

    # ------------------------------------------------------------------ status

    @property
    def healthy(self) -> bool:
        """False while writes fail or the size limit is reached: the logging fault flag."""
        return self._write_ok and not self.over_quota

    @property
    def dropped(self) -> int:
        return self.dropped_queue_full + self.dropped_write

    @property
    def run_id(self) -> int | None:
        return self._run_id

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Open (migrate, close aborted runs) on the caller's thread, then start the thread.

        A failing open only marks the writer unhealthy; the thread retries.
        """
        store = self._open(keep_runs_from=None)
        if store is not None:
            try:
                self._next_run_id = store.next_run_id()
                self._first_run_id = self._next_run_id
            except sqlite3.Error as exc:
                self._failed(exc, 0)
            store.close()
        self._thread = threading.Thread(target=self._main, name="telemetry-writer", daemon=True)
        self._thread.start()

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
            return False
        return True

    def begin_run(self, path_id: str, controller: str, t: float, t_wall: float,
                  planned_xy: tuple[Sequence[float], Sequence[float]] | None = None) -> int:
        """Start a run at loop time ``t`` (wall-clock epoch ``t_wall``); return its id.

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
        self._put((_RUN, run_id, path_id, controller, t, t_wall, planned_xy))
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
        except (sqlite3.Error, OSError) as exc:
            self._failed(exc, 0)
            return None

    def _open_in_thread(self) -> TelemetryStore | None:
        if self._first_run_id is not None:
            return self._open(keep_runs_from=self._first_run_id)
        store = self._open(keep_runs_from=None)  # start() could not read the database
        if store is not None:
            try:
                db_next = store.next_run_id()
            except sqlite3.Error as exc:
                self._failed(exc, 0)
                store.close()
                return None
            with self._id_lock:  # ids handed out so far may exist already: never reuse them
                self._lost_runs.update(range(1, self._next_run_id))
                self._next_run_id = max(self._next_run_id, db_next)
                self._first_run_id = self._next_run_id
        return store

    def _failed(self, exc: BaseException, n_lost: int) -> None:
        self._write_ok = False
        self.write_errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        self.dropped_write += n_lost

    def _lose(self, batch: list[tuple]) -> None:
        """Count a batch that cannot be written; remember runs whose begin is lost with it."""
        self._lost_runs.update(b[1] for b in batch if b[0] == _RUN)
        self.dropped_write += sum(1 for b in batch if b[0] == _SAMPLE)

    def _main(self) -> None:
        store = self._open_in_thread()
        next_retention = time.monotonic()
        while True:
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
            if store is None and batch:
                store = self._open_in_thread()
            if store is None:
                self._lose(batch)
            elif batch:
                store = self._flush(store, batch)
            if store is not None and time.monotonic() >= next_retention:
                next_retention = time.monotonic() + self.cfg.retention_check_s
                store = self._retention(store)
            if self._stop.is_set() and self._queue.empty():
                break
        if store is not None:
            store.close()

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
        self.commits += 1
        self._write_ok = True
        return store

    def _usable(self, store: TelemetryStore) -> TelemetryStore | None:
        """The store after an error, or None (closed) when its connection is broken."""
        try:
            store.conn.execute("SELECT 1").fetchone()
            return store
        except sqlite3.Error:
            store.close()
            return None

    def _retention(self, store: TelemetryStore) -> TelemetryStore | None:
        try:
            store.apply_retention(self._wall_clock())
            self.over_quota = store.over_quota()
        except (sqlite3.Error, OSError) as exc:
            self._failed(exc, 0)
            return self._usable(store)
        return store
