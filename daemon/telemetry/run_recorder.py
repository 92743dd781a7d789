"""RunRecorder: what one :class:`~daemon.core.loop.GuidanceCore` does, into the telemetry writer.

A run begins when the machine engages (ARMED -> FOLLOWING) and ends at
FINISHED ("finished"), an operator stop ("stopped"), a fault ("fault") or an
e-stop ("estop"); a pause stays inside the run.  Every call made here is a
non-blocking put on the writer's queue, so the control loop never waits on the
disk; a failing disk shows up as ``writer.healthy == False``, and the recorder
logs each change of that degraded state once (``telemetry_degraded`` with the
reason, ``telemetry_recovered``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import structlog

from daemon.config import Config
from daemon.core.modes import Transition
from daemon.telemetry.records import TrackSample
from daemon.telemetry.stats import RunStatistics
from daemon.telemetry.vibration import VibrationWindower
from daemon.telemetry.writer import TelemetryWriter
from drivers.values import MachineState

if TYPE_CHECKING:
    from daemon.core.loop import GuidanceCore

S = MachineState
IMU_RATE_HZ = 100.0  # IMU_ACCEL / IMU_GYRO GenMsgCycleTime 10 ms
STATIONARY_MPS = 0.02
_OUTCOME = {S.FINISHED: "finished", S.IDLE: "stopped", S.FAULT: "fault", S.ESTOP: "estop"}


class RunRecorder:
    def __init__(self, writer: TelemetryWriter, cfg: Config,
                 wall_clock: Callable[[], float]) -> None:
        self.writer = writer
        self._wall_clock = wall_clock
        self._window_s = cfg.telemetry.vibration_window_s
        self._segment = cfg.telemetry.vibration_segment
        self.stats = RunStatistics()
        self.windower = VibrationWindower(IMU_RATE_HZ, self._window_s, self._segment)
        self.iteration_s = 0.0  # the loop driver sets the last iteration's work time
        self._jumps_seen = 0
        self._fuel_t: float | None = None
        self._degraded_since: float | None = None
        # what daemon.service.logs.get_logger returns (telemetry sits below the service)
        self.log = structlog.get_logger().bind(logger="mowerd.telemetry")

    def on_transition(self, core: GuidanceCore, tr: Transition, now: float) -> None:
        self.writer.event(now, "state", tr.to_state.name, tr.reason)
        if tr.fault is not None:
            self.writer.event(now, "fault", tr.fault.name, tr.reason)
        if tr.to_state is S.FOLLOWING and tr.from_state is S.ARMED:
            self._begin(core, now)
        elif self.writer.run_id is not None and tr.to_state in (S.PAUSED, S.FAULT, S.ESTOP,
                                                                 S.IDLE):
            cause = tr.fault.name if tr.fault is not None else tr.to_state.name.lower()
            self.stats.stopped(cause)
            self.writer.event(now, "stop", cause, tr.reason)
        outcome = _OUTCOME.get(tr.to_state)
        if outcome is not None and self.writer.run_id is not None:
            self.writer.end_run(now, outcome, self.stats.snapshot())

    def _begin(self, core: GuidanceCore, now: float) -> None:
        path = core.path
        planned = (path.x.tolist(), path.y.tolist()) if path is not None else None
        self.writer.begin_run(path.path_id if path is not None else "", core.controller.name,
                              now, self._wall_clock(), planned,
                              path.planner if path is not None else None)
        self.stats = RunStatistics()
        self.windower.reset()
        self._jumps_seen = core.estimator.counters.jumps_rejected

    def _check_health(self, now: float) -> None:
        """Log the edges of the writer's degraded state (a state, not a fault: nothing stops)."""
        w = self.writer
        reason = w.degraded_reason
        if reason is not None and self._degraded_since is None:
            self._degraded_since = now
            self.log.error("telemetry_degraded", db=w.path, reason=reason, dropped=w.dropped,
                           write_errors=w.write_errors)
        elif reason is None and self._degraded_since is not None:
            self.log.info("telemetry_recovered", db=w.path, dropped=w.dropped,
                          write_errors=w.write_errors,
                          degraded_s=round(now - self._degraded_since, 3))
            self._degraded_since = None

    def on_tick(self, core: GuidanceCore, now: float) -> None:
        self._check_health(now)
        imu = core.inputs.drain_imu()
        if self.writer.run_id is None:
            return
        t = core.tick
        fix = t.fix
        quality = fix.quality if fix is not None else 0
        age = fix.age_s if fix is not None else None
        self.stats.tick(now, quality, age, self.iteration_s)
        jumps = core.estimator.counters.jumps_rejected
        for _ in range(jumps - self._jumps_seen):
            self.stats.gnss_jump_rejected()
        self._jumps_seen = jumps
        pose, err, fb = t.pose, t.tracking, core.tracks.feedback
        if pose is not None and pose.valid:
            self.writer.sample(TrackSample(
                now, pose.e, pose.n, pose.heading, pose.speed,
                err.xte if err is not None else math.nan,
                err.heading_error if err is not None else math.nan,
                err.s if err is not None else math.nan,
                t.command.left_mps, t.command.right_mps,
                fb.left_mps if fb is not None else None,
                fb.right_mps if fb is not None else None, quality, age, t.deck_on,
                pose.std_heading_rad if math.isfinite(pose.std_heading_rad) else None,
                pose.lateral_velocity))
        fuel = core.inputs.fuel
        if fuel is not None and fuel.t_rx != self._fuel_t:
            self._fuel_t = fuel.t_rx
            speed = abs(pose.speed) if pose is not None else 0.0
            self.writer.fuel(fuel, stationary=speed < STATIONARY_MPS)
        for sample in imu:
            window = self.windower.feed(sample)
            if window is not None:
                self.writer.vibration(window)
