"""Streaming export of telemetry tables as CSV or JSON Lines.

Rows are formatted by SQLite itself (``printf`` / ``json_object``)
and pulled with ``fetchmany``, so memory stays bounded and a 1.8 M-row track
exports in seconds.  Column names carry their units (``t_s``, ``xte_m``).
Times ``t_s`` are seconds since the run's start.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from daemon.atomicfile import new_file_mode
from daemon.telemetry.store import TelemetryStore

_FETCH = 10_000


@dataclass(frozen=True)
class Column:
    name: str  # with unit suffix
    sql: str
    kind: str = "real"  # real | int | text | json
    decimals: int = 4


def _c(name: str, sql: str, decimals: int = 4) -> Column:
    return Column(name, sql, "real", decimals)


def _i(name: str, sql: str) -> Column:
    return Column(name, sql, "int")


def _t(name: str, sql: str) -> Column:
    return Column(name, sql, "text")


@dataclass(frozen=True)
class Table:
    columns: tuple[Column, ...]
    source: str  # FROM ... (the run filter is appended as "AND <run_col> IN (...)")
    run_col: str
    order: str


_REL_T = "{}.t - r.t_start"

TABLES: dict[str, Table] = {
    "track": Table((
        _i("run_id", "s.run_id"), _c("t_s", _REL_T.format("s"), 3), _c("e_m", "s.e", 3),
        _c("n_m", "s.n", 3), _c("heading_rad", "s.heading", 5), _c("speed_mps", "s.speed", 3),
        _c("xte_m", "s.xte", 4), _c("heading_err_rad", "s.heading_err", 5),
        _c("progress_m", "s.progress", 3), _c("left_cmd_mps", "s.left_cmd", 3),
        _c("right_cmd_mps", "s.right_cmd", 3), _c("left_fb_mps", "s.left_fb", 3),
        _c("right_fb_mps", "s.right_fb", 3), _i("fix_quality", "s.fix_quality"),
        _c("corr_age_s", "s.corr_age", 2), _i("deck_on", "s.deck_on"),
        _c("heading_std_rad", "s.heading_std", 5),
        _c("lateral_velocity_mps", "s.lateral_velocity", 4)),
        "samples s JOIN runs r ON r.id = s.run_id WHERE 1", "s.run_id", "s.run_id, s.t"),
    "runs": Table((
        _i("run_id", "r.id"), _t("path_id", "r.path_id"), _t("controller", "r.controller"),
        _t("start_utc", "strftime('%Y-%m-%dT%H:%M:%fZ', r.wall_start, 'unixepoch')"),
        _c("duration_s", "r.duration_s", 3), _t("outcome", "r.outcome"),
        _c("distance_m", "r.distance_m", 3), _c("fuel_g_percent", "st.fuel_g_percent", 3),
        _c("fuel_h1_m", "st.fuel_h1_m", 4), _c("fuel_h2_m", "st.fuel_h2_m", 4),
        _c("fuel_l", "st.fuel_litres", 3), _c("mean_vibration_hz", "st.mean_vibration_hz", 2),
        _c("time_fixed_s", "st.time_fixed_s", 2), _c("time_float_s", "st.time_float_s", 2),
        _c("time_single_s", "st.time_single_s", 2), _c("time_nofix_s", "st.time_nofix_s", 2),
        _i("float_fix_recoveries", "st.float_fix_recoveries"),
        _i("gnss_jumps_rejected", "st.gnss_jumps_rejected"),
        _c("max_correction_age_s", "st.max_correction_age_s", 2),
        _c("longest_iteration_s", "st.longest_iteration_s", 5),
        _i("samples_dropped", "st.samples_dropped"),
        Column("stops_by_cause", "st.stops_by_cause", "json")),
        "runs r LEFT JOIN run_stats st ON st.run_id = r.id WHERE 1", "r.id", "r.id"),
    "fuel": Table((
        _i("run_id", "f.run_id"), _c("t_s", _REL_T.format("f"), 3),
        _c("level_m", "f.level_m", 5), _i("engine_running", "f.engine_running"),
        _i("stationary", "f.stationary")),
        "fuel_samples f JOIN runs r ON r.id = f.run_id WHERE 1", "f.run_id", "f.run_id, f.t"),
    "vibration": Table((
        _i("run_id", "v.run_id"), _c("t_start_s", "v.t_start - r.t_start", 3),
        _c("t_end_s", "v.t_end - r.t_start", 3), _i("n_samples", "v.n"),
        _c("rms_x_mps2", "v.rms_x", 4), _c("rms_y_mps2", "v.rms_y", 4),
        _c("rms_z_mps2", "v.rms_z", 4), _c("dominant_hz", "v.dominant_hz", 3),
        _c("mean_hz", "v.mean_hz", 3)),
        "vibration_windows v JOIN runs r ON r.id = v.run_id WHERE 1", "v.run_id",
        "v.run_id, v.t_start"),
    "faults": Table((
        _i("run_id", "ev.run_id"), _c("t_s", "coalesce(ev.t - r.t_start, ev.t)", 3),
        _t("kind", "ev.kind"), _t("code", "ev.code"), _t("detail", "ev.detail")),
        "events ev LEFT JOIN runs r ON r.id = ev.run_id WHERE 1", "ev.run_id",
        "ev.run_id, ev.t"),
}
FORMATS = ("csv", "json")


def _fmt(c: Column) -> str:
    return {"real": f"%.{c.decimals}f", "int": "%d"}.get(c.kind, "%s")


def _all_finite(columns: Sequence[Column]) -> str:
    """True for a row the single-printf fast path prints right (printf shows NULL as 0).

    One sum instead of a test per field: NULL or infinity anywhere makes the sum NULL or
    infinite (SQLite has no NaN: inf - inf is NULL); a huge finite sum only costs speed.
    """
    numeric = [f"({c.sql})" for c in columns if c.kind in ("real", "int")]
    return f"abs({' + '.join(numeric)}) < 1e300" if numeric else "1"


def _csv_text(sql: str) -> str:
    return f"'\"' || replace({sql}, '\"', '\"\"') || '\"'"  # RFC 4180 quoting


def _csv_line(columns: Sequence[Column]) -> str:
    # One printf per row is ~3x faster than per-field formatting; rows holding a NULL
    # number take the per-field path, which writes an empty field.
    fast = "printf('" + ",".join(_fmt(c) for c in columns) + "', " + ", ".join(
        _csv_text(c.sql) if c.kind in ("text", "json") else c.sql for c in columns) + ")"
    slow = " || ',' || ".join(
        f"coalesce({_csv_text(c.sql)}, '')" if c.kind in ("text", "json") else
        f"iif(({c.sql}) IS NULL, '', printf('{_fmt(c)}', {c.sql}))" for c in columns)
    return f"CASE WHEN {_all_finite(columns)} THEN {fast} ELSE {slow} END"


def _json_line(columns: Sequence[Column]) -> str:
    def value(c: Column) -> str:
        return {"text": f"json_quote({c.sql})", "json": f"coalesce({c.sql}, 'null')"}.get(
            c.kind, c.sql)

    fast = "printf('{" + ",".join(f'"{c.name}":{_fmt(c)}' for c in columns) + "}', " + \
        ", ".join(value(c) for c in columns) + ")"
    def slow_value(c: Column) -> str:  # JSON has neither NaN nor infinity: null
        return {"json": f"json({c.sql})", "real": f"iif(abs({c.sql}) = 9e999, NULL, {c.sql})"
                }.get(c.kind, c.sql)

    slow = "json_object(" + ", ".join(f"'{c.name}', {slow_value(c)}" for c in columns) + ")"
    return f"CASE WHEN {_all_finite(columns)} THEN {fast} ELSE {slow} END"


def select_sql(what: str, fmt: str, run_ids: Sequence[int] | None) -> str:
    """The query yielding one formatted line per row."""
    table = TABLES[what]
    expr = _csv_line(table.columns) if fmt == "csv" else _json_line(table.columns)
    where = ""
    if run_ids is not None:
        where = f" AND {table.run_col} IN ({','.join(str(int(i)) for i in run_ids)})"
    return f"SELECT {expr} FROM {table.source}{where} ORDER BY {table.order}"


def header(what: str) -> str:
    return ",".join(c.name for c in TABLES[what].columns)


def write_export(store: TelemetryStore, what: str, fmt: str, out: TextIO,
                 run_ids: Sequence[int] | None = None) -> int:
    """Stream the rows into ``out``; return the number of data rows written."""
    n = 0
    if fmt == "csv":
        out.write(header(what) + "\n")
    cur = store.conn.execute(select_sql(what, fmt, run_ids))
    while rows := cur.fetchmany(_FETCH):
        out.write("\n".join(r[0] for r in rows))
        out.write("\n")
        n += len(rows)
    return n


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[TextIO]:
    """A text file that appears at ``path`` only when the block succeeds (temp + rename)."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent or ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
            os.fchmod(f.fileno(), new_file_mode())  # mkstemp makes it 0600
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
