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

import os
import resource
from dataclasses import dataclass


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
