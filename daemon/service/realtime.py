"""Real-time scheduling of the loop thread (``loop.realtime_priority``).

On a 2-core mower computer the loop shares the CPUs with the control process, the
telemetry writer and whatever a client makes them do; under CFS its wake-ups wait
behind them.  ``SCHED_FIFO`` for the loop thread alone puts its wake-ups ahead of every
normal task.  ``SCHED_RESET_ON_FORK`` keeps the priority from spreading: threads and
processes the loop thread starts later (a restarted control process) run at normal
priority.  The unit grants the priority with ``LimitRTPRIO=`` (docs/service.md); the
kernel's RT throttling (``sched_rt_runtime_us``) bounds a runaway at 95 % of a CPU.
"""

from __future__ import annotations

import contextlib
import os
import resource
import threading
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Scheduling:
    """What the loop thread runs under; ``error`` says why a wanted priority is missing."""

    policy: str
    priority: int
    error: str | None = None


def current() -> Scheduling:
    """The calling thread's policy and priority."""
    policy = os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK
    names = {os.SCHED_OTHER: "other", os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr",
             os.SCHED_BATCH: "batch", os.SCHED_IDLE: "idle"}
    return Scheduling(names.get(policy, str(policy)), os.sched_getparam(0).sched_priority)


def schedule_loop_thread(priority: int) -> Scheduling:
    """Make the calling thread ``SCHED_FIFO`` at ``priority``, or normal again for 0.

    Never raises: when the kernel refuses (no ``CAP_SYS_NICE``, ``RLIMIT_RTPRIO`` below
    ``priority``, a seccomp filter), the thread keeps its scheduling and ``error`` names
    the cause and the fix.
    """
    if priority == 0 and current().policy != "fifo":
        return current()
    policy = os.SCHED_FIFO | os.SCHED_RESET_ON_FORK if priority else os.SCHED_OTHER
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except OSError as exc:
        now = current()
        limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        return Scheduling(now.policy, now.priority,
                          f"SCHED_FIFO priority {priority} refused ({exc.strerror}; "
                          f"RLIMIT_RTPRIO {limit}): set LimitRTPRIO={priority} in the "
                          "unit (systemd/mowerd.service) or loop.realtime_priority = 0")
    return current()


class Companions:
    """The other Python threads of the loop's process, scheduled one below the loop.

    They share the loop's GIL (the log output, the telemetry writer, the recording tap, a
    library's thread).  One preempted by a normal task while it holds the GIL keeps the
    loop waiting until the scheduler runs it again, whatever the loop's priority: at
    normal priority that is the residual inversion of one process with one GIL.  While
    the loop runs ``SCHED_FIFO`` at P, :meth:`update` puts every other thread of the
    process at ``SCHED_FIFO`` P-1 (with ``SCHED_RESET_ON_FORK``): no normal task preempts
    one while it holds the GIL, and the switch interval still hands it back to the loop.
    The loop thread calls it at start, after a reload and once a second (a thread started
    since runs at most that long at its old priority); :meth:`restore` puts each thread
    back as it found it.  Never raises.
    """

    def __init__(self) -> None:
        self.priority = 0
        self.error: str | None = None
        self._before: dict[int, tuple[int, int]] = {}  # native id -> (policy, priority) found

    def update(self, priority: int) -> None:
        """Threads not yet at ``priority`` to it (0: back to how they were)."""
        if priority != self.priority:
            self.restore()
            self.priority = priority
        if priority == 0:
            return
        me = threading.get_native_id()
        threads = {t.native_id: t for t in threading.enumerate() if t.native_id is not None}
        for ended in self._before.keys() - threads.keys():  # its id may be another's later
            del self._before[ended]
        for tid, thread in threads.items():
            if tid == me or tid in self._before:
                continue
            try:
                found = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
                os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                                      os.sched_param(priority))
            except ProcessLookupError:  # it ended meanwhile
                continue
            except OSError as exc:
                self.error = f"thread {thread.name}: SCHED_FIFO {priority} refused ({exc.strerror})"
                continue
            self._before[tid] = found

    def restore(self) -> None:
        for tid, (policy, priority) in self._before.items():
            with contextlib.suppress(OSError):  # ended, or not ours to change any more
                os.sched_setscheduler(tid, policy, os.sched_param(priority))
        self._before.clear()

    def status(self) -> dict[str, Any]:
        return {"priority": self.priority, "threads": len(self._before), "error": self.error}
