"""The last finished run's summary, read from mowerd's telemetry database (read only)."""

from __future__ import annotations

import sqlite3
from typing import Any

from daemon.mqtt.contract import run_payload
from daemon.telemetry.store import StoreError, TelemetryStore, open_store

RECENT_RUNS = 8  # the newest runs looked at for the last finished one


class RunSummaries:
    """Opens the database on first use and again after an error; an error is logged once
    per kind and never raised (the bridge goes on without run summaries)."""

    def __init__(self, path: str, log: Any) -> None:
        self.path = path
        self.log = log
        self._store: TelemetryStore | None = None
        self._error: str | None = None

    def latest(self) -> dict[str, Any] | None:
        """The ``run`` payload of the newest finished run; None when there is none."""
        try:
            if self._store is None:
                self._store = open_store(self.path)
            for run_id in reversed(self._store.run_ids()[-RECENT_RUNS:]):
                run = self._store.run(run_id)
                if run is not None and run.get("t_end") is not None:
                    self._ok()
                    return run_payload(run)
            self._ok()
            return None
        except (StoreError, sqlite3.Error) as exc:
            self._failed(str(exc))
            return None

    def _ok(self) -> None:
        if self._error is not None:
            self.log.info("mqtt_runs_readable", db=self.path)
        self._error = None

    def _failed(self, error: str) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None
        if error != self._error:
            self.log.warning("mqtt_runs_unreadable", db=self.path, error=error)
        self._error = error

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None
