"""Run telemetry: SQLite store, writer thread, per-run statistics, fuel and vibration."""

from daemon.telemetry.records import OUTCOMES, TrackSample
from daemon.telemetry.schema import SCHEMA_VERSION, SchemaError
from daemon.telemetry.stats import RunStatistics, RunStats
from daemon.telemetry.store import StoreError, TelemetryStore, open_store
from daemon.telemetry.writer import TelemetryWriter

__all__ = ["OUTCOMES", "SCHEMA_VERSION", "RunStatistics", "RunStats", "SchemaError",
           "StoreError", "TelemetryStore", "TelemetryWriter", "TrackSample", "open_store"]
