"""Export speed: a 10-hour run at 50 Hz (1.8 M track rows) as CSV and JSON Lines.

Builds the database (executemany in one transaction), then times, in the same
run, the raw sqlite read of the same rows (reference) and `mowerctl export`'s
streaming writer for CSV and JSON into a file, best of ``--repeat`` runs.
Prints a table with ratios.

    .venv/bin/python benchmarks/export.py [--hours 10] [--rate 50] [--repeat 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from daemon.telemetry.export import atomic_output, write_export
from daemon.telemetry.store import TelemetryStore, open_store

_COLUMNS = "s.run_id, s.t, s.e, s.n, s.heading, s.speed, s.xte, s.heading_err, s.progress, " \
    "s.left_cmd, s.right_cmd, s.left_fb, s.right_fb, s.fix_quality, s.corr_age"


def build(db: Path, n_rows: int, rate_hz: float) -> float:
    t0 = time.perf_counter()
    with TelemetryStore.open(db) as store, store.transaction():
        store.insert_run(1, "bench", "fsmc", 0.0, time.time(), None)

        def rows() -> Iterator[tuple[float, ...]]:  # a lawn-mower pattern: 50 m lanes at 0.5 m/s
            for i in range(n_rows):
                t = i / rate_hz
                s = 0.5 * t
                lane, along = divmod(s, 50.0)
                e = along if int(lane) % 2 == 0 else 50.0 - along
                yield (1, t, e, 2.0 * lane, 0.0, 0.5, 0.01 * math.sin(t), 0.001, s, 0.5, 0.5,
                       0.49, 0.51, 4, 1.0)

        store.insert_samples(rows())
        store.finish_run(1, n_rows / rate_hz, "finished", None, 0)
    return time.perf_counter() - t0


def raw_read(db: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    with open_store(db) as store:
        cur = store.conn.execute(f"SELECT {_COLUMNS} FROM samples s JOIN runs r "
                                 "ON r.id = s.run_id ORDER BY s.run_id, s.t")
        n = 0
        while rows := cur.fetchmany(10_000):
            n += len(rows)
    return time.perf_counter() - t0, n


def export(db: Path, fmt: str, out: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    with open_store(db) as store, atomic_output(out) as f:
        n = write_export(store, "track", fmt, f, [1])
    return time.perf_counter() - t0, n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--keep", type=Path, help="build in this directory and keep the files")
    ap.add_argument("--repeat", type=int, default=2, help="best of N timings (shared machine)")
    args = ap.parse_args(argv)
    n_rows = int(args.hours * 3600 * args.rate)
    with tempfile.TemporaryDirectory() as tmp:
        d = args.keep or Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        db = d / "bench.sqlite"
        db.unlink(missing_ok=True)
        t_build = build(db, n_rows, args.rate)
        print(f"built {n_rows} track rows in {t_build:.1f} s "
              f"({db.stat().st_size / 1e6:.0f} MB)")
        t_raw, n_raw = min(raw_read(db) for _ in range(args.repeat))
        print(f"{'what':<28}{'rows':>10}{'seconds':>10}{'x raw read':>12}{'MB':>8}")
        print(f"{'raw sqlite read (reference)':<28}{n_raw:>10}{t_raw:>10.2f}{1.0:>12.2f}"
              f"{'':>8}")
        for fmt in ("csv", "json"):
            out = d / f"track.{'csv' if fmt == 'csv' else 'jsonl'}"
            t, n = min(export(db, fmt, out) for _ in range(args.repeat))
            print(f"{'export track ' + fmt:<28}{n:>10}{t:>10.2f}{t / t_raw:>12.2f}"
                  f"{out.stat().st_size / 1e6:>8.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
