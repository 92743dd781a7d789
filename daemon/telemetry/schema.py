"""Telemetry database schema: a list of migration steps, versioned by PRAGMA user_version.

Step i (0-based) takes a database from version i to version i + 1.  Never edit
a released step; append a new one.  ``docs/telemetry.md`` documents the tables.
"""

from __future__ import annotations

import sqlite3

MIGRATIONS: tuple[tuple[str, ...], ...] = (
    # v1: runs, time series, events
    (
        """CREATE TABLE runs (
            id INTEGER PRIMARY KEY,
            path_id TEXT NOT NULL,
            controller TEXT NOT NULL,
            wall_start REAL NOT NULL,
            t_start REAL NOT NULL,
            t_end REAL,
            outcome TEXT)""",
        """CREATE TABLE samples (
            run_id INTEGER NOT NULL, t REAL NOT NULL,
            e REAL, n REAL, heading REAL, speed REAL,
            xte REAL, heading_err REAL, progress REAL,
            left_cmd REAL, right_cmd REAL, left_fb REAL, right_fb REAL,
            fix_quality INTEGER, corr_age REAL)""",
        "CREATE INDEX samples_run_t ON samples (run_id, t)",
        """CREATE TABLE events (
            run_id INTEGER, t REAL NOT NULL, kind TEXT NOT NULL, code TEXT NOT NULL,
            detail TEXT NOT NULL DEFAULT '')""",
    ),
    # v2: run totals, fuel, vibration, per-run statistics, planned paths
    (
        "ALTER TABLE runs ADD COLUMN duration_s REAL",
        "ALTER TABLE runs ADD COLUMN distance_m REAL",
        "UPDATE runs SET duration_s = t_end - t_start WHERE t_end IS NOT NULL",
        "CREATE INDEX events_run_t ON events (run_id, t)",
        """CREATE TABLE fuel_samples (
            run_id INTEGER NOT NULL, t REAL NOT NULL, level_m REAL NOT NULL,
            engine_running INTEGER NOT NULL, stationary INTEGER NOT NULL)""",
        "CREATE INDEX fuel_run_t ON fuel_samples (run_id, t)",
        """CREATE TABLE vibration_windows (
            run_id INTEGER NOT NULL, t_start REAL NOT NULL, t_end REAL NOT NULL,
            n INTEGER NOT NULL, rms_x REAL, rms_y REAL, rms_z REAL,
            dominant_hz REAL, mean_hz REAL, df_hz REAL, psd BLOB)""",
        "CREATE INDEX vibration_run_t ON vibration_windows (run_id, t_start)",
        """CREATE TABLE run_stats (
            run_id INTEGER PRIMARY KEY,
            time_fixed_s REAL, time_float_s REAL, time_single_s REAL, time_nofix_s REAL,
            float_fix_recoveries INTEGER, gnss_jumps_rejected INTEGER,
            max_correction_age_s REAL, longest_iteration_s REAL,
            stops_by_cause TEXT, samples_dropped INTEGER,
            fuel_h1_m REAL, fuel_h2_m REAL, fuel_g_percent REAL, fuel_litres REAL,
            mean_vibration_hz REAL)""",
        "CREATE TABLE run_paths (run_id INTEGER PRIMARY KEY, planned_json TEXT NOT NULL)",
    ),
    # v3: the deck as commanded, per sample (a mission's driven coverage)
    ("ALTER TABLE samples ADD COLUMN deck_on INTEGER",),
    # v4: the estimator's heading uncertainty and drift state per sample
    (
        "ALTER TABLE samples ADD COLUMN heading_std REAL",
        "ALTER TABLE samples ADD COLUMN lateral_velocity REAL",
    ),
)

SCHEMA_VERSION = len(MIGRATIONS)


class SchemaError(RuntimeError):
    """The database was written by a newer mowerd, or is not a telemetry database."""


def schema_version(conn: sqlite3.Connection) -> int:
    return int(conn.execute("PRAGMA user_version").fetchone()[0])


def migrate(conn: sqlite3.Connection, target: int = SCHEMA_VERSION) -> int:
    """Apply the missing steps, one transaction each; return the version reached.

    ``conn`` must be in autocommit mode (``isolation_level=None``).
    """
    version = schema_version(conn)
    if version > SCHEMA_VERSION:
        raise SchemaError(f"schema version {version} is newer than this mowerd "
                          f"(knows up to {SCHEMA_VERSION})")
    for step in range(version, target):
        conn.execute("BEGIN IMMEDIATE")
        try:
            for statement in MIGRATIONS[step]:
                conn.execute(statement)
            conn.execute(f"PRAGMA user_version = {step + 1}")
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
    return max(version, target)
