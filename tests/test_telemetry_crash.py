"""kill -9 of a process writing telemetry: the database stays intact and keeps every commit."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

from daemon.telemetry import TelemetryStore

CHILD = textwrap.dedent("""
    import sys, time
    from dataclasses import replace
    from daemon.config import TelemetryConfig
    from daemon.telemetry import TelemetryWriter, TrackSample
    cfg = replace(TelemetryConfig(), sample_rate_hz=100.0, commit_interval_s=0.05)
    w = TelemetryWriter(sys.argv[1], cfg)
    w.start()
    w.begin_run("crash", "fsmc", 0.0, time.time())
    i = 0
    while True:
        for _ in range(20):
            w.sample(TrackSample(i * 0.01, i * 0.005, 0.0, 0.0, 0.5, 0.0, 0.0, i * 0.005,
                                 0.5, 0.5, 0.5, 0.5, 4, 1.0))
            i += 1
        print(w.committed_samples, i, flush=True)
        time.sleep(0.01)
""")


def test_sigkill_leaves_an_intact_database_with_every_committed_sample(tmp_path: Path) -> None:
    db = tmp_path / "crash.sqlite"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(db)], stdout=subprocess.PIPE,
                             text=True, cwd=Path(__file__).resolve().parents[1])
    assert child.stdout is not None
    committed = sent = 0
    try:
        for line in child.stdout:
            committed, sent = map(int, line.split())
            if committed >= 400:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
    assert child.returncode == -signal.SIGKILL
    assert committed >= 400

    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    with TelemetryStore.open(db) as store:
        assert store.conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        n = store.conn.execute("SELECT count(*) FROM samples").fetchone()[0]
        run = store.run(1)
    # every sample the child saw committed is there; nothing beyond what it sent
    assert committed <= n <= sent + 20 * 1000
    assert run is not None and run["outcome"] == "aborted"
    assert run["duration_s"] > 0
