"""The loop thread's real-time scheduling (``loop.realtime_priority``)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
import service_rig as rig_module
from helpers import wait_until
from service_rig import running_rig

import daemon.service.realtime as realtime
from daemon.service.realtime import Scheduling, schedule_loop_thread


def _in_thread(fn: Any) -> Any:
    """``fn()`` on a fresh thread (scheduling is per thread; the test's own stays as it is)."""
    out: list[Any] = []
    thread = threading.Thread(target=lambda: out.append(fn()))
    thread.start()
    thread.join()
    return out[0]


def _fifo_allowed() -> bool:
    def attempt() -> bool:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except OSError:
            return False
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True
    return bool(_in_thread(attempt))


def _refuse(*_args: Any) -> None:
    raise PermissionError(1, "Operation not permitted")


needs_fifo = pytest.mark.skipif(not _fifo_allowed(),
                                reason="SCHED_FIFO not permitted here (no CAP_SYS_NICE or "
                                       "RLIMIT_RTPRIO)")


def test_priority_zero_leaves_a_normal_thread_alone() -> None:
    assert _in_thread(lambda: schedule_loop_thread(0)) == Scheduling("other", 0)


def test_a_refusal_is_reported_with_the_fix_and_changes_nothing(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(realtime.os, "sched_setscheduler", _refuse)
    got = _in_thread(lambda: schedule_loop_thread(20))
    assert (got.policy, got.priority) == ("other", 0)
    assert got.error is not None and "LimitRTPRIO=20" in got.error
    assert "Operation not permitted" in got.error


@needs_fifo
def test_fifo_for_the_loop_thread_only_and_not_for_what_it_starts() -> None:
    def body() -> tuple[Scheduling, Scheduling, str, Scheduling]:
        mine = schedule_loop_thread(7)
        child_thread = _in_thread(realtime.current)
        child_process = subprocess.run(
            [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
            capture_output=True, text=True, check=True).stdout.strip()
        back = schedule_loop_thread(0)
        return mine, child_thread, child_process, back

    mine, child_thread, child_process, back = _in_thread(body)
    assert mine == Scheduling("fifo", 7)
    assert child_thread == Scheduling("other", 0)  # SCHED_RESET_ON_FORK
    assert child_process == str(os.SCHED_OTHER)
    assert back == Scheduling("other", 0)


def _rig_with_priority(monkeypatch: pytest.MonkeyPatch, priority: int) -> None:
    limits = {**rig_module.LIVE_LIMITS,
              "loop": {**rig_module.LIVE_LIMITS["loop"], "realtime_priority": priority}}
    monkeypatch.setattr(rig_module, "LIVE_LIMITS", limits)


def test_service_runs_on_and_says_why_when_the_priority_is_refused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _rig_with_priority(monkeypatch, 20)
    monkeypatch.setattr(realtime.os, "sched_setscheduler", _refuse)
    with running_rig(tmp_path, monkeypatch) as r:
        wait_until("the loop running", lambda: r.ask(cmd="status")["loop"]["frames"] > 10)
        scheduling = r.ask(cmd="status")["loop"]["scheduling"]
    assert scheduling["policy"] == "other"
    assert "LimitRTPRIO=20" in scheduling["error"]


@needs_fifo
def test_service_loop_runs_fifo_and_its_control_process_does_not(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _rig_with_priority(monkeypatch, 7)
    with running_rig(tmp_path, monkeypatch) as r:
        wait_until("the loop running", lambda: r.ask(cmd="status")["loop"]["frames"] > 10)
        status = r.ask(cmd="status")
        control_policy = os.sched_getscheduler(status["control"]["pid"])
    assert status["loop"]["scheduling"] == {"policy": "fifo", "priority": 7, "error": None}
    assert control_policy & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER


def test_service_sets_the_gil_switch_interval(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    limits = {**rig_module.LIVE_LIMITS,
              "loop": {**rig_module.LIVE_LIMITS["loop"], "gil_switch_interval_s": 0.001}}
    monkeypatch.setattr(rig_module, "LIVE_LIMITS", limits)
    before = sys.getswitchinterval()
    try:
        with running_rig(tmp_path, monkeypatch) as r:
            wait_until("the loop running", lambda: r.ask(cmd="status")["loop"]["frames"] > 10)
            assert sys.getswitchinterval() == pytest.approx(0.001)
    finally:
        sys.setswitchinterval(before)


@needs_fifo
def test_companions_run_one_below_the_loop_and_are_put_back() -> None:
    """A thread of the loop's process that holds the GIL while a normal task preempts it
    keeps the loop waiting: while the loop is FIFO P, every other thread runs FIFO P-1,
    threads started later too (at the next update), and all are put back after."""
    started = threading.Event()
    release = threading.Event()
    policy: list[Scheduling] = []

    def companion() -> None:
        started.set()
        release.wait(10.0)
        policy.append(realtime.current())
        release.clear()
        release.wait(10.0)
        policy.append(realtime.current())

    def body() -> tuple[dict[str, Any], dict[str, Any]]:
        loop = schedule_loop_thread(7)
        assert loop == Scheduling("fifo", 7)
        companions = realtime.Companions()
        companions.update(6)
        thread = threading.Thread(target=companion)  # started after the first update
        thread.start()
        started.wait(10.0)
        companions.update(6)
        during = companions.status()
        release.set()
        wait_until("the companion's first look", lambda: len(policy) == 1)
        companions.restore()
        release.set()
        thread.join(10.0)
        schedule_loop_thread(0)
        return during, companions.status()

    during, after = _in_thread(body)
    assert policy[0] == Scheduling("fifo", 6)
    assert policy[1] == Scheduling("other", 0)
    assert during["priority"] == 6 and during["threads"] >= 1 and during["error"] is None
    assert after["threads"] == 0


@needs_fifo
def test_service_runs_its_other_threads_one_below_the_loop(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _rig_with_priority(monkeypatch, 7)
    with running_rig(tmp_path, monkeypatch) as r:
        wait_until("the loop running", lambda: r.ask(cmd="status")["loop"]["frames"] > 10)
        companions = r.ask(cmd="status")["loop"]["companions"]
        here = realtime.current()
    assert companions["priority"] == 6 and companions["threads"] >= 1
    assert companions["error"] is None
    assert here == Scheduling("fifo", 6)  # this test's thread is one of the service's process
    assert realtime.current() == Scheduling("other", 0)  # put back when the service closed


@needs_fifo
def test_companions_forget_a_thread_that_ended(monkeypatch) -> None:
    """An ended thread's id may be another task's later: it is not put back at restore.
    (Judged by the ids restore touches, not by counts: other tests' threads come and go.)"""
    release = threading.Event()
    restored: list[int] = []
    setscheduler = os.sched_setscheduler

    def body() -> int | None:
        schedule_loop_thread(7)
        companions = realtime.Companions()
        thread = threading.Thread(target=release.wait, args=(10.0,))
        thread.start()
        companions.update(6)
        release.set()
        thread.join(10.0)
        companions.update(6)

        def record(tid: int, policy: int, param: Any) -> None:
            restored.append(tid)
            setscheduler(tid, policy, param)

        monkeypatch.setattr(realtime.os, "sched_setscheduler", record)
        companions.restore()
        monkeypatch.setattr(realtime.os, "sched_setscheduler", setscheduler)
        schedule_loop_thread(0)
        return thread.native_id

    ended = _in_thread(body)
    assert ended is not None and ended not in restored
