"""``mowerctl bench spin|timeout`` against the plant's motor controller (hil/plant) on a
python-can ``virtual`` bus: the plant runs in a thread of this process at real time, so
the checks read the report's behaviour (signs, ratios, flags), with generous limits where
a time is involved."""

from __future__ import annotations

import json
import math
import queue
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from daemon.cli import main
from daemon.cli.bench import Run, spin_report, timeout_report
from drivers.values import DriveMode, MotorFaults, TrackFeedback
from hil.plant.__main__ import build_parser
from hil.plant.__main__ import run as run_plant


@pytest.fixture
def plant(tmp_path: Path) -> Iterator[str]:
    channel = f"bench-{uuid.uuid4().hex}"
    args = build_parser().parse_args(["--can-interface", "virtual", "--can-channel", channel,
                                      "--nmea-pty", str(tmp_path / "gnss.pty"), "--seed", "5",
                                      "--no-remote"])
    stop = threading.Event()
    thread = threading.Thread(target=run_plant, args=(args, queue.Queue(), stop), daemon=True)
    # The bench listens for the motor controller for LISTEN_S only, as on a real bus: the
    # plant must be up first (its set-up is slow on a loaded machine).
    with can.Bus(interface="virtual", channel=channel) as probe:
        thread.start()
        deadline = time.monotonic() + 120.0
        while probe.recv(1.0) is None:
            assert time.monotonic() < deadline and thread.is_alive(), "the plant never sent"
    try:
        yield channel
    finally:
        stop.set()
        thread.join(30)


def _bench(capsys: pytest.CaptureFixture[str], channel: str, *argv: str) -> tuple[int, Any]:
    rc = main(["bench", *argv, "--can-interface", "virtual", "--can-channel", channel,
               "--yes", "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out) if out.strip().startswith("{") else out


def test_spin_left_moves_the_left_track_forward(plant: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    rc, report = _bench(capsys, plant, "spin", "--track", "left", "--speed", "0.2",
                        "--duration", "2")
    assert rc == 0, report
    left, right = report["tracks"]["left"], report["tracks"]["right"]
    assert left["commanded_mps"] == 0.2 and 0.9 <= left["ratio"] <= 1.1
    assert abs(right["measured_mps"]) < 0.05 and "DRIVE" in report["modes"]


def test_spin_backwards_both(plant: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc, report = _bench(capsys, plant, "spin", "--track", "both", "--speed", "-0.15",
                        "--duration", "2")
    assert rc == 0, report
    assert all(report["tracks"][s]["measured_mps"] < -0.1 for s in ("left", "right"))


def test_timeout_the_controller_stops_by_itself(plant: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    rc, report = _bench(capsys, plant, "timeout", "--speed", "0.2", "--spin-s", "1.5",
                        "--expect-timeout-s", "1.0")  # generous: the plant shares this CPU
    assert rc == 0, report
    assert report["timeout_flag_seen"] is True and report["flagged_after_s"] >= 0.15
    assert report["at_rest_after_s"] >= report["flagged_after_s"]
    assert report["latch_cleared_by_stop"] is True


def test_refuses_without_a_motor_controller(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "spin", "--track", "left", "--can-interface", "virtual",
               "--can-channel", f"empty-{uuid.uuid4().hex}", "--yes"])
    assert rc == 3 and "no TRACK_FB" in capsys.readouterr().err


@pytest.mark.parametrize("speed", ["0.5", "0", "nan"])
def test_refuses_a_speed_above_the_bench_limit(speed: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "spin", "--track", "left", "--speed", speed, "--yes"]) == 2
    assert "--max-speed" in capsys.readouterr().err


# --------------------------------------------------------------------------- verdicts


def _run(left: float, right: float, *, faults: MotorFaults = MotorFaults.NONE) -> Run:
    return Run(feedback=[TrackFeedback(t / 50, left, right, faults, DriveMode.DRIVE)
                         for t in range(100)])


@pytest.mark.parametrize(("left", "right", "problem"), [
    (-0.2, 0.0, "LEFT track turned the wrong way"),
    (0.0, 0.0, "LEFT track did not move"),
    (0.3, 0.0, "speed scale off: measured / commanded = 1.50"),
    (0.2, 0.2, "RIGHT track moved"),
])
def test_spin_verdicts_say_what_to_check(left: float, right: float, problem: str) -> None:
    report = spin_report(_run(left, right), "left", 0.2, 1.0, 2.0)
    assert any(problem in p for p in report["problems"]), report["problems"]


def test_spin_verdict_names_faults_and_passes_a_good_run() -> None:
    assert spin_report(_run(0.2, 0.0), "left", 0.2, 1.0, 2.0)["problems"] == []
    bad = spin_report(_run(0.2, 0.0, faults=MotorFaults.OVERTEMP), "left", 0.2, 1.0, 2.0)
    assert any("OVERTEMP" in p for p in bad["problems"])


def test_timeout_verdict_when_the_controller_keeps_driving() -> None:
    run = _run(0.2, 0.2)
    run.last_cmd_t = 1.0
    report = timeout_report(run, 0.2)
    assert report["flagged_after_s"] is None and not math.isnan(report["feedback_frames"])
    assert any("did not react" in p for p in report["problems"])
