"""Live coverage in the real service (the rig of service_rig.py): a coverage mission's figures
in ``status`` while it mows, and a stopped or killed coverage process costs the loop nothing
(it ticks, ``stop`` works, the figures only grow old)."""

from __future__ import annotations

import os
import re
import signal
import socket
from pathlib import Path

import numpy as np
import shapely
from helpers import wait_until
from service_rig import Rig, upload, wait_fix
from vcan.silproc import PLANT_GEO_ORIGIN

from daemon.cli.ctl import format_status
from daemon.paths.codec import dump_path
from daemon.paths.model import PathSegment, ReferencePath
from daemon.planning.fields import dump_boundary, load_field
from daemon.service.coverage_process import CoverageLink

DECK_M = 1.2


def lane_mission(tmp: Path, length_m: float = 30.0) -> bytes:
    """One mown lane east from the plant's start, as a coverage mission of a field around it
    (the planner's fields that :func:`~daemon.planning.coverage.driven.mission_field` reads)."""
    field = tmp / "lane-field.geojson"
    field.write_bytes(dump_boundary(shapely.box(-4.0, -4.0, length_m + 4.0, 4.0),
                                    PLANT_GEO_ORIGIN, "lane"))
    s = np.linspace(0.0, length_m, int(length_m / 0.25) + 1)
    n = len(s)
    planner = {"name": "coverage", "deck_width_m": DECK_M, "overlap_m": 0.1, "reach_m": 0.75,
               "min_turn_radius_m": 2.0, "margin_m": 0.2,
               "field": {"source": str(field), "sha256": load_field(field).sha256}}
    return dump_path(ReferencePath(s, np.zeros(n), np.zeros(n), np.zeros(n), s.copy(),
                                   np.full(n, 0.5), ("mow",) * n, PLANT_GEO_ORIGIN, planner,
                                   "lane", (PathSegment("mow", True, "forward", 0.5, 0, n - 1),)))


def coverage(r: Rig) -> dict:
    return r.ask(cmd="status")["coverage"]


def test_a_coverage_mission_shows_its_live_coverage(rig: Rig) -> None:
    r = rig
    wait_fix(r)
    assert coverage(r)["state"] == "none"
    assert upload(r, lane_mission(r.tmp))["ok"]
    assert r.ask(cmd="start")["ok"]
    wait_until("some ground mown", lambda: (coverage(r).get("mown_m2") or 0.0) > 2 * DECK_M)
    status = r.ask(cmd="status")
    c = status["coverage"]
    assert c["state"] == "running" and c["run"] == 1 and c["deck_width_m"] == DECK_M
    assert c["mowable_m2"] > 0 and 0.0 < c["coverage_pct"] < 100.0
    assert c["age_s"] is not None and c["age_s"] >= 0.0
    assert status["control"]["coverage"]["samples"] > 0
    summary = format_status(status)
    assert re.search(r"coverage\s+\d+\.\d+ % of \d+ m² mowable, \d+\.\d m² mown, overlap "
                     r"\d+\.\d %, as of \d+\.\d s ago", summary), summary
    assert r.ask(cmd="stop")["ok"]
    wait_until("the run's figures kept", lambda: coverage(r)["state"] == "ended")


def test_a_stopped_coverage_process_never_holds_the_loop(rig: Rig) -> None:
    """SIGSTOP the coverage process mid-run: the loop ticks on, ``stop`` is carried out, the
    figures only grow old; after SIGCONT they are current again.  Killed, it is restarted."""
    r = rig
    wait_fix(r)
    assert upload(r, lane_mission(r.tmp))["ok"]
    assert r.ask(cmd="start")["ok"]
    wait_until("the run measured", lambda: coverage(r)["state"] == "running"
               and coverage(r)["age_s"] is not None)
    pid = r.ask(cmd="status")["control"]["coverage"]["pid"]
    os.kill(pid, signal.SIGSTOP)
    try:
        before = r.ask(cmd="status")
        frozen = before["coverage"]["mown_m2"]
        ticks = before["counters"]["core"]["ticks"]
        wait_until("the loop ticking on", lambda: r.ask(cmd="status")["counters"]["core"][
            "ticks"] > ticks + 50)
        assert r.ask(cmd="stop")["ok"]
        wait_until("IDLE", lambda: r.state() == "IDLE")
        stalled = r.ask(cmd="status")
        assert stalled["coverage"]["mown_m2"] == frozen  # nothing new: the process is stopped
        assert stalled["coverage"]["age_s"] > before["coverage"]["age_s"]
        assert stalled["control"]["coverage"]["samples"] > before["control"]["coverage"][
            "samples"]  # still handed on, without waiting
    finally:
        os.kill(pid, signal.SIGCONT)
    wait_until("the run's end seen", lambda: coverage(r)["state"] == "ended")
    os.kill(pid, signal.SIGKILL)
    wait_until("a restarted coverage process", lambda: r.ask(cmd="status")["control"][
        "coverage"]["pid"] not in (pid, None))
    assert r.ask(cmd="status")["control"]["coverage"]["exits"] == 1


class _Log:
    def error(self, *_args: object, **_kw: object) -> None:
        pass


def test_feeding_a_coverage_process_that_does_not_read_drops_and_never_waits() -> None:
    link = CoverageLink("/nonexistent", log=_Log())
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    link._sock = ours  # a peer that never reads
    status = {"state": "FOLLOWING", "active_path_id": "a", "deck_on": True,
              "pose": {"e_m": 1.0, "n_m": 2.0}}
    for k in range(20000):
        link.feed(status, float(k))
    assert link.counters["dropped"] > 0
    assert link.counters["samples"] + link.counters["dropped"] == 20000
    ours.close()
    theirs.close()


def test_closing_the_link_ends_its_reading_thread_before_the_socket_closes(tmp_path) -> None:
    """A socket closed under a thread still reading it lets the read land on whatever takes
    the descriptor next; close() ends the thread first."""
    link = CoverageLink(str(tmp_path), log=_Log())
    link.start()
    proc = link._proc
    assert proc is not None and link._reader.is_alive()
    link.close()
    assert not link._reader.is_alive()
    assert link._sock is None and proc.poll() is not None
