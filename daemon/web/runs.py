"""The runs page's data: mowerd's telemetry database, opened read-only, and the reports.

Every call opens the database read-only (``open_store``: ``mode=ro``; mowerd's WAL lets a
reader in while it writes) and closes it again, so the web process holds no lock and no
stale view.  Reports (the PNGs and summary.json of ``mowerctl report``) are written once per
finished run into the web app's own cache directory; CSV / JSON exports are streamed.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

from daemon.telemetry.export import TABLES, write_export
from daemon.telemetry.store import open_store

REPORT_PNGS = ("path", "tracking_errors", "track_speeds", "fix_quality", "fuel_level",
               "vibration_spectrum")
EXPORTS = tuple(TABLES)
MAX_RUNS_LISTED = 200


def list_runs(db: Path) -> list[dict[str, Any]]:
    """The newest runs first (at most :data:`MAX_RUNS_LISTED`); [] while there is no db."""
    if not db.is_file():
        return []
    with open_store(db) as store:
        cur = store.conn.execute(
            "SELECT id, path_id, controller, wall_start, duration_s, distance_m, outcome "
            "FROM runs ORDER BY id DESC LIMIT ?", (MAX_RUNS_LISTED,))
        names = [d[0] for d in cur.description]
        return [dict(zip(names, row, strict=True)) for row in cur.fetchall()]


def run_report(db: Path, run_id: int, cache: Path) -> dict[str, Any] | None:
    """The run's summary, its report written under ``cache/run-ID`` when the run has ended
    (a run still going is summarised, not cached); None for an unknown run."""
    from daemon.telemetry.report import run_summary, write_report

    out = cache / f"run-{run_id}"
    if (out / "summary.json").is_file():
        return json.loads((out / "summary.json").read_text())
    with open_store(db) as store:
        run = store.run(run_id)
        if run is None:
            return None
        if run.get("t_end") is None:
            return run_summary(store, run_id)
        return write_report(store, run_id, out)


def report_png(cache: Path, run_id: int, name: str) -> Path | None:
    path = cache / f"run-{run_id}" / f"{name}.png"
    return path if name in REPORT_PNGS and path.is_file() else None


def export_text(db: Path, run_id: int, what: str, fmt: str) -> str:
    """One run's table ``what`` (``mowerctl export --what``) as CSV or JSON Lines."""
    out = io.StringIO()
    with open_store(db) as store:
        write_export(store, what, fmt, out, [run_id])
    return out.getvalue()


def run_path_xy(db: Path, path_id: str) -> tuple[list[float], list[float]] | None:
    """The path ``path_id`` as the newest run that followed it recorded it, if one did."""
    if not db.is_file():
        return None
    with open_store(db) as store:
        row = store.conn.execute("SELECT id FROM runs WHERE path_id = ? ORDER BY id DESC "
                                 "LIMIT 1", (path_id,)).fetchone()
        xy = None if row is None else store.planned_path(int(row[0]))
    return None if xy is None else ([float(v) for v in xy[0]], [float(v) for v in xy[1]])
