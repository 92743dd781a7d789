"""The telemetry database: one SQLite file in WAL mode.

:class:`TelemetryStore` wraps one connection and is used by one thread: the
writer thread while the daemon runs, or ``mowerctl export/report`` reading.
It never reads a clock: times come from the caller.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from daemon.config import TelemetryConfig
from daemon.telemetry.fuel import FuelSummary, summarize_fuel, tank_from_area
from daemon.telemetry.schema import SCHEMA_VERSION, SchemaError, migrate, schema_version
from daemon.telemetry.stats import RunStats
from daemon.telemetry.vibration import VibrationWindow

Connect = Callable[[str], sqlite3.Connection]

_CHUNK_ROWS = 50_000
_RUN_TABLES = ("samples", "events", "fuel_samples", "vibration_windows", "run_stats",
               "run_paths")


class StoreError(RuntimeError):
    """A telemetry database that cannot be opened or used (message names the file)."""


class TelemetryStore:
    def __init__(self, conn: sqlite3.Connection, path: str, cfg: TelemetryConfig):
        self.conn = conn
        self.path = path
        self.cfg = cfg

    # ------------------------------------------------------------------ opening

    @classmethod
    def open(cls, path: str | Path, cfg: TelemetryConfig | None = None, *,
             connect: Connect = sqlite3.connect, keep_runs_from: int | None = None
             ) -> TelemetryStore:
        """Open (creating and migrating) a store for writing; close left-open runs as aborted.

        ``connect(path)`` makes the connection (tests inject failing ones);
        ``keep_runs_from``: see :meth:`close_unfinished_runs`.
        """
        cfg = cfg or TelemetryConfig()
        conn = connect(str(path))
        try:
            conn.isolation_level = None
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute("PRAGMA synchronous = NORMAL")
            conn.execute("PRAGMA journal_size_limit = 8388608")
            conn.execute("PRAGMA busy_timeout = 2000")
            migrate(conn)
            store = cls(conn, str(path), cfg)
            store.close_unfinished_runs(keep_runs_from)
        except BaseException:
            conn.close()
            raise
        return store

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> TelemetryStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writing

    def next_run_id(self) -> int:
        return int(self.conn.execute("SELECT coalesce(max(id), 0) + 1 FROM runs").fetchone()[0])

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        """BEGIN ... COMMIT, rolled back when the block raises."""
        self.conn.execute("BEGIN")
        try:
            yield
        except BaseException:
            if self.conn.in_transaction:
                self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")

    def insert_run(self, run_id: int, path_id: str, controller: str, t_start: float,
                   wall_start: float, planned_xy: tuple[Sequence[float], Sequence[float]] | None,
                   planner: dict[str, Any] | None = None) -> None:
        """A new run; ``planned_xy`` and the path file's ``planner`` object go to run_paths."""
        self.conn.execute(
            "INSERT INTO runs (id, path_id, controller, wall_start, t_start) VALUES (?,?,?,?,?)",
            (run_id, path_id, controller, wall_start, t_start))
        if planned_xy is not None:
            x, y = planned_xy
            doc: dict[str, Any] = {"x": [float(v) for v in x], "y": [float(v) for v in y]}
            if planner:
                doc["planner"] = planner
            self.conn.execute("INSERT INTO run_paths VALUES (?, ?)", (run_id, json.dumps(doc)))

    def insert_samples(self, rows: Iterable[tuple]) -> None:
        self.conn.executemany(
            "INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", rows)

    def insert_events(self, rows: Iterable[tuple]) -> None:
        """Rows of (run_id | None, t, kind, code, detail)."""
        self.conn.executemany("INSERT INTO events VALUES (?,?,?,?,?)", rows)

    def insert_fuel(self, rows: Iterable[tuple]) -> None:
        """Rows of (run_id, t, level_m, engine_running, stationary)."""
        self.conn.executemany("INSERT INTO fuel_samples VALUES (?,?,?,?,?)", rows)

    def insert_vibration(self, run_id: int, w: VibrationWindow) -> None:
        df = float(w.freqs_hz[1] - w.freqs_hz[0]) if len(w.freqs_hz) > 1 else 0.0
        self.conn.execute(
            "INSERT INTO vibration_windows VALUES (?,?,?,?,?,?,?,?,?,?,?)",
            (run_id, w.t_start, w.t_end, w.n, *w.rms_mps2, w.dominant_hz, w.mean_hz, df,
             np.asarray(w.psd, dtype="<f4").tobytes()))

    def finish_run(self, run_id: int, t_end: float, outcome: str, stats: RunStats | None,
                   samples_dropped: int) -> None:
        """Close a run: duration, distance, fuel G, mean vibration and the statistics."""
        row = self.conn.execute("SELECT t_start FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            return
        t_start = row[0]
        distance = self._driven_distance(run_id)
        duration = max(0.0, t_end - t_start)
        self.conn.execute(
            "UPDATE runs SET t_end = ?, outcome = ?, duration_s = ?, distance_m = ? WHERE id = ?",
            (t_end, outcome, duration, distance, run_id))
        fuel = self._fuel_summary(run_id, duration, distance)
        mean_hz = self.conn.execute(
            "SELECT avg(mean_hz) FROM vibration_windows WHERE run_id = ?", (run_id,)).fetchone()[0]
        s = asdict(stats) if stats is not None else {}
        stops = s.pop("stops_by_cause", None)
        self.conn.execute(
            "INSERT OR REPLACE INTO run_stats VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            (run_id, s.get("time_fixed_s"), s.get("time_float_s"), s.get("time_single_s"),
             s.get("time_nofix_s"), s.get("float_fix_recoveries"), s.get("gnss_jumps_rejected"),
             s.get("max_correction_age_s"), s.get("longest_iteration_s"),
             None if stops is None else json.dumps(stops, sort_keys=True), samples_dropped,
             fuel and fuel.h1_m, fuel and fuel.h2_m, fuel and fuel.g_percent,
             fuel and fuel.litres, mean_hz))

    def _driven_distance(self, run_id: int) -> float:
        """Sum of sample-to-sample distances, in chunks (a 10 h run has millions of rows)."""
        total, last = 0.0, None
        for en in self._chunks("SELECT e, n FROM samples WHERE run_id = ? ORDER BY t",
                               (run_id,), 2):
            if last is not None:
                en = np.vstack([last, en])
            total += float(np.nansum(np.hypot(np.diff(en[:, 0]), np.diff(en[:, 1]))))
            last = en[-1:]
        return total

    def _chunks(self, sql: str, params: Sequence[Any], width: int) -> Iterator[np.ndarray]:
        cur = self.conn.execute(sql, params)
        while rows := cur.fetchmany(_CHUNK_ROWS):
            yield np.array(rows, dtype=float).reshape(-1, width)

    def _fuel_summary(self, run_id: int, duration: float, distance: float) -> FuelSummary | None:
        rows = np.array(self.conn.execute(
            "SELECT t, level_m, stationary FROM fuel_samples WHERE run_id = ? ORDER BY t",
            (run_id,)).fetchall(), dtype=float).reshape(-1, 3)
        if len(rows) == 0:
            return None
        return summarize_fuel(rows[:, 0], rows[:, 1], rows[:, 2] > 0,
                              full_height_m=self.cfg.fuel_full_height_m, duration_s=duration,
                              distance_m=distance, tank=tank_from_area(self.cfg.fuel_tank_area_m2),
                              window_s=self.cfg.fuel_settle_window_s)

    def close_unfinished_runs(self, keep_from: int | None = None) -> list[int]:
        """Close runs without an end (the daemon died) as "aborted", at their last record.

        Runs with ids >= ``keep_from`` (begun by the current writer) stay open.
        """
        open_runs = [r[0] for r in self.conn.execute(
            "SELECT id FROM runs WHERE t_end IS NULL AND id < coalesce(?, 1 << 62)",
            (keep_from,))]
        for run_id in open_runs:
            last = self.conn.execute(
                "SELECT max(t) FROM (SELECT max(t) AS t FROM samples WHERE run_id = ?1 "
                "UNION ALL SELECT max(t) FROM events WHERE run_id = ?1 "
                "UNION ALL SELECT t_start FROM runs WHERE id = ?1)", (run_id,)).fetchone()[0]
            with self.transaction():
                self.finish_run(run_id, last, "aborted", None, 0)
        return open_runs

    # ------------------------------------------------------------------ retention

    def used_bytes(self) -> int:
        """Bytes in use by pages (freed pages are reused, so the file stops growing here)."""
        pages = self.conn.execute("PRAGMA page_count").fetchone()[0]
        free = self.conn.execute("PRAGMA freelist_count").fetchone()[0]
        size = self.conn.execute("PRAGMA page_size").fetchone()[0]
        return int((pages - free) * size)

    def delete_run(self, run_id: int) -> None:
        for table in _RUN_TABLES:
            self.conn.execute(f"DELETE FROM {table} WHERE run_id = ?", (run_id,))
        self.conn.execute("DELETE FROM runs WHERE id = ?", (run_id,))

    def apply_retention(self, now_wall: float) -> list[int]:
        """Delete finished runs older than retention_days, then oldest first above max_db_mb.

        The run being recorded (unfinished) is never deleted.
        """
        cutoff = now_wall - self.cfg.retention_days * 86400.0
        limit = self.cfg.max_db_mb * 1e6
        finished = self.conn.execute(
            "SELECT id, wall_start FROM runs WHERE t_end IS NOT NULL ORDER BY wall_start, id"
        ).fetchall()
        deleted: list[int] = []
        for run_id, wall_start in finished:
            if wall_start >= cutoff and self.used_bytes() <= limit:
                break
            with self.transaction():
                self.delete_run(run_id)
            deleted.append(run_id)
        return deleted

    def over_quota(self) -> bool:
        return self.used_bytes() > self.cfg.max_db_mb * 1e6

    # ------------------------------------------------------------------ reading

    def run(self, run_id: int) -> dict[str, Any] | None:
        cur = self.conn.execute(
            "SELECT r.*, s.* FROM runs r LEFT JOIN run_stats s ON s.run_id = r.id WHERE r.id = ?",
            (run_id,))
        row = cur.fetchone()
        if row is None:
            return None
        doc = dict(zip([d[0] for d in cur.description], row, strict=True))
        doc.pop("run_id", None)
        if doc.get("stops_by_cause"):
            doc["stops_by_cause"] = json.loads(doc["stops_by_cause"])
        return doc

    def run_ids(self, since_wall: float | None = None, until_wall: float | None = None
                ) -> list[int]:
        return [r[0] for r in self.conn.execute(
            "SELECT id FROM runs WHERE wall_start >= coalesce(?, -1e300) "
            "AND wall_start <= coalesce(?, 1e300) ORDER BY id", (since_wall, until_wall))]

    def columns(self, sql: str, params: Sequence[Any], names: Sequence[str]
                ) -> dict[str, np.ndarray]:
        """Float columns (NULL -> NaN) of a query, built chunk by chunk."""
        parts = list(self._chunks(sql, params, len(names)))
        data = np.concatenate(parts) if parts else np.empty((0, len(names)))
        return {name: data[:, i] for i, name in enumerate(names)}

    def track(self, run_id: int, max_points: int | None = None) -> dict[str, np.ndarray]:
        """The run's time series as float arrays (NULL -> NaN); ``t`` relative to the start.

        With ``max_points``, a long run is thinned to about that many rows (every k-th
        row by rowid, in SQL) so plotting a 10-hour run stays small.
        """
        names = ("t", "e", "n", "heading", "speed", "xte", "heading_err", "progress",
                 "left_cmd", "right_cmd", "left_fb", "right_fb", "fix_quality", "corr_age",
                 "deck_on")
        stride = 1
        if max_points:
            n = self.conn.execute("SELECT count(*) FROM samples WHERE run_id = ?",
                                  (run_id,)).fetchone()[0]
            stride = max(1, -(-n // max_points))
        sql = ("SELECT s.t - r.t_start, " + ", ".join(f"s.{c}" for c in names[1:]) +
               " FROM samples s JOIN runs r ON r.id = s.run_id WHERE s.run_id = ?"
               " AND s.rowid % ? = 0 ORDER BY s.t")
        return self.columns(sql, (run_id, stride), names)

    def fuel_levels(self, run_id: int) -> dict[str, np.ndarray]:
        return self.columns(
            "SELECT f.t - r.t_start, f.level_m, f.stationary FROM fuel_samples f "
            "JOIN runs r ON r.id = f.run_id WHERE f.run_id = ? ORDER BY f.t", (run_id,),
            ("t", "level_m", "stationary"))

    def mean_spectrum(self, run_id: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The run's vibration PSD averaged over its windows: (freqs_hz, psd)."""
        spectra: dict[tuple[float, int], list[np.ndarray]] = {}
        for df, blob in self.conn.execute(
                "SELECT df_hz, psd FROM vibration_windows WHERE run_id = ?", (run_id,)):
            psd = np.frombuffer(blob, dtype="<f4")
            spectra.setdefault((df, len(psd)), []).append(psd)
        if not spectra:
            return None
        (df, n), group = max(spectra.items(), key=lambda kv: len(kv[1]))
        return np.arange(n) * df, np.mean(group, axis=0)

    def planned_path(self, run_id: int) -> tuple[np.ndarray, np.ndarray] | None:
        doc = self._run_path(run_id)
        if doc is None:
            return None
        return np.asarray(doc["x"], dtype=float), np.asarray(doc["y"], dtype=float)

    def path_planner(self, run_id: int) -> dict[str, Any] | None:
        """The ``planner`` object of the run's path file (map source, start, vias), if any."""
        doc = self._run_path(run_id)
        planner = None if doc is None else doc.get("planner")
        return planner if isinstance(planner, dict) else None

    def _run_path(self, run_id: int) -> dict[str, Any] | None:
        row = self.conn.execute("SELECT planned_json FROM run_paths WHERE run_id = ?",
                                (run_id,)).fetchone()
        return None if row is None else json.loads(row[0])


def open_store(path: str | Path, cfg: TelemetryConfig | None = None) -> TelemetryStore:
    """Open an existing store read-only (export, report); StoreError names the problem."""
    p = Path(path)
    if not p.is_file():
        raise StoreError(f"{p}: no such telemetry database")
    try:
        conn = sqlite3.connect(f"{p.resolve().as_uri()}?mode=ro", uri=True)
        conn.isolation_level = None
        version = schema_version(conn)
    except sqlite3.Error as exc:
        raise StoreError(f"{p}: cannot open as SQLite database: {exc}") from exc
    if version != SCHEMA_VERSION:
        conn.close()
        raise StoreError(f"{p}: schema version {version}, this mowerctl reads {SCHEMA_VERSION}"
                         " (start mowerd once to migrate)" if version < SCHEMA_VERSION else
                         f"{p}: schema version {version} is newer than this mowerctl")
    return TelemetryStore(conn, str(p), cfg or TelemetryConfig())


__all__ = ["SchemaError", "StoreError", "TelemetryStore", "open_store"]
