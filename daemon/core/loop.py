"""One control period of mowerd: drivers in, estimation, guidance, control, safety, frames out.

:class:`GuidanceCore` owns the pure pieces (estimator, tracker, controller,
supervisor, state machine) and the already-opened edges it is handed (a
:class:`~drivers.canbus.BusPort`, a :class:`GnssSource` and, with a serial IMU, an
:class:`ImuSource`).
It never reads a clock: the composition root (``daemon.service.daemon`` on the mower,
``hil.sil`` in SIL) passes ``now`` to :meth:`GuidanceCore.step` once per
period and operator requests to :meth:`GuidanceCore.request`.

No exception escapes :meth:`step`: anything unexpected latches
``FaultCode.INTERNAL`` and the tracks are commanded to an e-stop.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import can
import structlog

from daemon.commands import LOOP_COMMANDS, OperatorCommand, parse_command
from daemon.config import Config
from daemon.core.alignment import (
    AlignmentCreep,
    alignment_failure,
    alignment_problems,
    straight_lead_m,
)
from daemon.core.command import ESTOPPED, STOPPED, creep_limit, stop_step
from daemon.core.control import (
    Controller,
    ControlOutput,
    VehicleState,
    effective_gauge_m,
    limit_lateral_accel,
    make_controller,
    mix,
)
from daemon.core.engage import engage_point, engage_problems, pivot_problems
from daemon.core.estimation import GnssPositionENU, Pose, PoseEstimator
from daemon.core.guidance import PathTracker, TrackingError, pivot_speed, pivot_yaw_rate
from daemon.core.modes import Outcome, StateMachine, Transition
from daemon.core.plausibility import ScaleMonitor
from daemon.core.progress import ProgressMonitor, ProgressSample, expected_progress, past_end_m
from daemon.core.safety import (
    SafetyAction,
    SafetyInputs,
    SafetySupervisor,
    SafetyVerdict,
    deck_allowed,
    loop_stalled,
)
from daemon.core.tracks import make_track_drive
from daemon.paths.model import PreparedPath, ReferencePath, prepare_path
from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.canbus import BusPort
from drivers.freshness import LinkStatus
from drivers.gnss.enu import GeoOrigin, LocalFrame
from drivers.gnss.freshness import UtcMonitor
from drivers.implement import ImplementCommander
from drivers.status import StatusBroadcaster
from drivers.values import (
    RUN_STATES,
    DriveMode,
    FaultCode,
    GnssAccuracy,
    GnssFix,
    GnssHeading,
    GnssRecord,
    GnssVelocity,
    MachineState,
    MotorFaults,
    TrackCommand,
)
from drivers.witmotion import ImuEvent

S = MachineState
Op = OperatorCommand
STATUS_PERIOD_S = 0.1  # MOWERD_STATUS and IMPLEMENT_CMD: 10 Hz (GenMsgCycleTime 100 ms)


class GnssSource(Protocol):
    def poll(self, now: float) -> list[GnssRecord]: ...


class ImuSource(Protocol):
    """A serial IMU (``[imu] source = "witmotion"``): its events of one period."""

    def poll(self, now: float) -> list[ImuEvent]: ...


class TickObserver(Protocol):
    """Telemetry hook: called once per period with what the core decided (never blocks)."""

    def on_tick(self, core: GuidanceCore, now: float) -> None: ...

    def on_transition(self, core: GuidanceCore, transition: Transition, now: float) -> None: ...


@dataclass
class TickState:
    """What the last period saw and decided (read by status, telemetry and SIL metrics)."""

    now: float = math.nan
    pose: Pose | None = None
    tracking: TrackingError | None = None
    control: ControlOutput | None = None
    # what this period asked the tracks for, before the tracks driver's clamp and slew
    # limit; what went to the bus -- *the* command of the status reply and of the at-rest
    # check -- is tracks.last (the status shows this one as requested_command)
    command: TrackCommand = STOPPED
    verdict: SafetyVerdict | None = None
    fix: GnssFix | None = None  # latest GGA
    position_fix_t: float | None = None  # t_rx of the latest GGA with a position
    deck_on: bool = False


@dataclass
class CoreCounters:
    ticks: int = 0
    internal_errors: int = 0
    frames_sent: int = 0
    send_failures: int = 0
    gnss_records: int = 0
    fixes_without_frame: int = 0  # positions that arrived before an ENU origin was known
    operator_requests: int = 0
    refusals: int = 0
    stops_by_cause: dict[str, int] = field(default_factory=dict)


class GuidanceCore:
    def __init__(self, cfg: Config, bus: BusPort, gnss: GnssSource, *,
                 imu: ImuSource | None = None,
                 controller: Controller | None = None,
                 observer: TickObserver | None = None,
                 log: Any = None) -> None:
        self.cfg = cfg
        self.bus = bus
        self.gnss = gnss
        self.log = log or structlog.get_logger("mowerd.core")
        self.observer = observer
        t = cfg.timeouts
        self.imu = imu  # the serial IMU, if any; IMU frames on the bus are then ignored
        self.inputs = CanInputs(InputTimeouts(t.imu_s, t.track_fb_s, t.remote_s),
                                imu_on_can=cfg.imu.source == "can")
        self.estimator = PoseEstimator.from_config(cfg)
        self.supervisor = SafetySupervisor(cfg)
        self.gnss_time = UtcMonitor(cfg.timeouts.gnss_stale_s)  # GNSS_STALE
        self.sm = StateMachine()
        self.controller = controller or make_controller(cfg.control.controller, cfg.control,
                                                         cfg.vehicle)
        self.tracks = make_track_drive(cfg, self.inputs)  # the track-drive port
        self.status_tx = StatusBroadcaster()
        self.implement_tx = ImplementCommander()
        self.gauge_m = effective_gauge_m(cfg.vehicle, cfg.control)
        self.path: PreparedPath | None = None
        self.tracker: PathTracker | None = None
        self.frame: LocalFrame | None = None
        if not math.isnan(cfg.gnss.origin_lat_deg):
            self.frame = LocalFrame(GeoOrigin(cfg.gnss.origin_lat_deg, cfg.gnss.origin_lon_deg,
                                              cfg.gnss.origin_alt_m))
        self.tick = TickState()
        self.counters = CoreCounters()
        self.overrun_streak = 0
        self.telemetry_degraded = False  # set by the loop driver; MOWERD_STATUS TelemetryDegraded
        self._last_step_t: float | None = None
        self._next_status_t = -math.inf
        self._std_m: float | None = None  # latest GST horizontal std
        self.progress = ProgressMonitor(cfg.safety, self.gauge_m)
        tr = cfg.tracks
        self.scale = ScaleMonitor(tr.scale_tolerance, tr.scale_window_s, tr.scale_min_speed_mps)
        self._ground: GnssVelocity | None = None  # latest valid RMC/VTG speed over ground
        self._no_progress: str | None = None  # the progress monitor's finding this tick
        self._loop_gap_s = 0.0  # since the previous step: a stalled loop shows here
        self._mode_mismatch_since: float | None = None  # DRIVE sent, TRACK_FB not in DRIVE
        self._remote_estop = False  # the REMOTE_CMD e-stop level (the last frame's flag)
        self._estop_pulse = False  # some REMOTE_CMD frame of this period asked for an e-stop
        self._last_internal_error: str | None = None
        self.creep: AlignmentCreep | None = None  # the alignment creep of this run, if any

    # ------------------------------------------------------------------ paths

    def set_path(self, path: ReferencePath) -> str | None:
        """Make ``path`` the active path; returns a refusal reason or None.

        O(1) for a path prepared for this configuration (what ``path_validator``
        returns); a plain path (in-process callers) is prepared here.
        """
        if self.sm.state in RUN_STATES:
            return f"path change refused: state {self.sm.state.name}"
        path = prepare_path(path, self.cfg.guidance, self.cfg.vehicle, self.cfg.control.speed_mps)
        self.path = path
        self.tracker = None
        if path.origin is not None and math.isnan(self.cfg.gnss.origin_lat_deg):
            self.frame = LocalFrame(path.origin)
        self.log.info("path_selected", path_id=path.path_id, length_m=round(path.length_m, 2),
                      points=len(path))
        return None

    # ------------------------------------------------------------------ operator

    def request(self, cmd: OperatorCommand, now: float, peer: str = "") -> dict[str, Any]:
        """Operator command (control socket, SIL, replay): one of :data:`LOOP_COMMANDS`."""
        self.counters.operator_requests += 1
        try:
            cmd = parse_command(cmd, LOOP_COMMANDS)
        except ValueError as exc:
            return {"ok": False, "error": str(exc)}
        outcome: Outcome
        if cmd is Op.STOP:  # first, and without any evaluation that could hold it up
            outcome = self.sm.stop()
        elif cmd is Op.START:
            outcome = self.sm.start(self.path is not None,
                                    self._evaluate(now, commit=False).active,
                                    self._start_problems())
            if outcome.accepted:
                self._arm()
        elif cmd is Op.ALIGN:
            outcome = self.sm.align(self.path is not None,
                                    self._evaluate(now, commit=False).active,
                                    self._align_problems())
            if outcome.accepted:
                self.tracker = None
                p = self.path
                assert p is not None  # align refuses without a path
                self.creep = AlignmentCreep(self.cfg.alignment, now,
                                            (float(p.x[0]), float(p.y[0]), float(p.heading[0])))
        elif cmd is Op.PAUSE:
            outcome = self.sm.pause()
        elif cmd is Op.RESUME:
            verdict = self._evaluate(now, commit=False)
            outcome = self.sm.resume(verdict.ready, "; ".join(verdict.reasons) or "not ready")
        else:  # Op.RESET
            # decided on the links as the reset's acknowledgement would leave them; a refused
            # reset changes nothing (no latch acknowledged, no bus fault cleared)
            outcome = self.sm.reset(self._evaluate(now, commit=False, acknowledged=True).active)
            if outcome.accepted:
                self.inputs.acknowledge()
                self.tracks.acknowledge()
                self.bus.clear_fault()
        self._record(outcome, now, source=peer or "operator", command=cmd.value)
        if outcome.accepted:
            return {"ok": True, "state": self.sm.state.name, "reason": outcome.reason}
        self.counters.refusals += 1
        return {"ok": False, "state": self.sm.state.name, "error": outcome.reason}

    def _arm(self) -> None:
        """ARMED: a fresh tracker from the path's start, the controller's memory cleared."""
        if self.path is not None:
            self.tracker = PathTracker.for_prepared(self.path)
            self.controller.reset()

    def _align_problems(self) -> tuple[str, ...]:
        """Why the alignment creep may not start here (:func:`alignment_problems`)."""
        p = self.path
        if p is None:
            return ()
        pose = self.estimator.pose
        return alignment_problems(pose, math.hypot(pose.e - float(p.x[0]), pose.n - float(p.y[0])),
                                  straight_lead_m(p.s, p.heading, p.curvature), self.cfg)

    def _alignment(self, now: float) -> None:
        """ALIGNING: at rest after the creep, take its heading (ARMED) or latch ALIGNMENT;
        latch it too when the creep takes longer than ``alignment.timeout_s``."""
        creep, p = self.creep, self.path
        if self.sm.state is not S.ALIGNING or creep is None or p is None:
            return
        if not creep.covered:
            if creep.timed_out(now):
                self._record(self.sm.fault(FaultCode.ALIGNMENT, (
                    f"the creep covered {creep.travelled_m:.2f} m of "
                    f"{creep.cfg.distance_m:g} m in {creep.cfg.timeout_s:g} s")), now,
                    source="alignment")
            return
        if self.tracks.last.left_mps or self.tracks.last.right_mps or not self._feedback_still():
            return  # stopping: decide at rest
        pose = self.estimator.pose
        point = engage_point(p.x, p.y, p.s, p.heading, pose.e, pose.n, pose.heading,
                             0.0, self.cfg.guidance.acquire_window_m)
        why = alignment_failure(pose, point, self.cfg.safety)
        if why is not None:
            self._record(self.sm.fault(FaultCode.ALIGNMENT, why), now, source="alignment")
            return
        outcome = self.sm.aligned(math.degrees(point.heading_error_rad))
        self._record(outcome, now, source="alignment")
        if outcome.accepted:
            self._arm()

    # ------------------------------------------------------------------ the period

    def step(self, now: float) -> None:
        """One control period at time ``now``.  Never raises."""
        self.counters.ticks += 1
        try:
            self._step(now)
        except Exception as exc:  # the loop must survive anything
            self.counters.internal_errors += 1
            self._fail_safe(f"{type(exc).__name__}: {exc}", now)

    def _fail_safe(self, error: str, now: float) -> None:
        """After an unexpected error: latch INTERNAL, e-stop the tracks, deck off.

        The e-stop becomes the last command (the next periods hold it, not a ramp from the
        command before the error).  Sending comes before logging, and nothing that fails
        here escapes.
        """
        outcome = self.sm.fault(FaultCode.INTERNAL, error)
        self.tick.command, self.tick.deck_on = ESTOPPED, False
        try:
            self._send_command(ESTOPPED, now, dt=0.0)
            self._send(self.implement_tx.command(False), now)
        except Exception:  # nothing more can be sent this period
            self.counters.send_failures += 1
        if not outcome.accepted and error == self._last_internal_error:
            return  # the same error again while latched: counted, not logged every period
        self._last_internal_error = error
        try:
            self.log.error("internal_error", error=error, state=self.sm.state.name,
                           count=self.counters.internal_errors)
            self._record(outcome, now)
        except Exception:  # a failing logger or observer must not stop the loop
            self.counters.internal_errors += 1

    def _step(self, now: float) -> None:
        dt = 0.0 if self._last_step_t is None else now - self._last_step_t
        self._last_step_t = now
        self._loop_gap_s = dt
        t = self.tick
        t.now = now
        self._read_can(now)
        self._remote_requests(now)
        pose, tracking = self._estimate(now)
        verdict = self._decide(now, tracking)
        t.command = self._command(verdict, tracking, pose, dt)
        self._send_command(t.command, now, dt)
        self._send_deck_and_status(now, verdict)
        if self.observer is not None:
            self.observer.on_tick(self, now)

    def _read_can(self, now: float) -> None:
        """The frames (and serial IMU packets) received since the last period; is the motor
        controller out of DRIVE while DRIVE is commanded (since when)?"""
        for msg in self.bus.poll(now):
            if not self.tracks.feed(msg, now):
                self.inputs.feed(msg, now)
        if self.imu is not None:
            self.inputs.feed_serial_imu(self.imu.poll(now), now)
        fb = self.tracks.feedback
        if self.tick.command.mode is DriveMode.DRIVE and fb is not None \
                and fb.mode is not DriveMode.DRIVE:
            if self._mode_mismatch_since is None:
                self._mode_mismatch_since = now
        else:
            self._mode_mismatch_since = None

    def _remote_requests(self, now: float) -> None:
        """REMOTE_CMD of this period: the e-stop level and pulse, pause and resume edges."""
        remote = self.inputs.drain_remote()
        if remote is None:
            return
        self._remote_estop = remote.last.estop  # edges of every frame count, not only the last
        self._estop_pulse = remote.estop
        if remote.pause:  # pause wins over a resume in the same period
            if self.sm.state is S.FOLLOWING:
                self._record(self.sm.pause(), now, source="remote", command=Op.PAUSE.value)
        elif remote.resume and self.sm.state is S.PAUSED:
            v = self._evaluate(now, commit=False)
            self._record(self.sm.resume(v.ready, "; ".join(v.reasons) or "not ready"), now,
                         source="remote", command=Op.RESUME.value)

    def _estimate(self, now: float) -> tuple[Pose, TrackingError | None]:
        """The pose (odometry and IMU, then this period's GNSS records) and, during a run,
        the tracking error against the path; feeds the progress monitor."""
        self.estimator.predict(now, self.tracks.feedback, self.inputs.latest_imu)
        for rec in self.gnss.poll(now):
            self.counters.gnss_records += 1
            self._gnss(rec)
        pose = self.estimator.pose
        tracking = None
        if self.tracker is not None and pose.valid and self.sm.state in RUN_STATES:
            tracking = self.tracker.update(pose)
        self.tick.pose, self.tick.tracking = pose, tracking
        self._no_progress = self._check_progress(now, tracking, pose)
        self._check_scale(now)
        return pose, tracking

    def _check_scale(self, now: float) -> None:
        """Feed the speed scale check (TRACK_SCALE) while FOLLOWING on a DRIVE command."""
        fb, g = self.tracks.feedback, self._ground
        if self.sm.state is not S.FOLLOWING or self.tick.command.mode is not DriveMode.DRIVE:
            self.scale.reset()
            return
        fresh = g is not None and now - g.t_rx <= self.cfg.timeouts.gnss_s
        self.scale.update(self._loop_gap_s,
                          g.speed_mps if fresh and g is not None else None,
                          None if fb is None else abs(0.5 * (fb.left_mps + fb.right_mps)))

    def _decide(self, now: float, tracking: TrackingError | None) -> SafetyVerdict:
        """The supervisor's verdict, and the state machine's transitions it and the path's
        end cause."""
        verdict = self._evaluate(now)
        self.tick.verdict = verdict
        self._record(self.sm.apply(verdict), now, source="safety")
        self._estop_pulse = False  # latched by now: later requests see the level only
        if self.sm.state is S.FOLLOWING and tracking is not None and tracking.finished:
            self._record(self.sm.finished(), now, source="guidance")
        self._alignment(now)
        return verdict

    def _send_deck_and_status(self, now: float, verdict: SafetyVerdict) -> None:
        """The deck interlock on the state after this period's transitions; MOWERD_STATUS and
        IMPLEMENT_CMD at 10 Hz, and at once when the deck changes."""
        t = self.tick
        deck_was_on = t.deck_on
        t.deck_on = (deck_allowed(self.sm.state, verdict.rtk_fix_held, bool(verdict.active))
                     and t.tracking is not None and t.tracking.deck)  # a mowing segment
        if now >= self._next_status_t or deck_was_on != t.deck_on:  # deck off: at once
            self._next_status_t = now + STATUS_PERIOD_S
            self._send_status(now)

    def _gnss(self, rec: GnssRecord) -> None:
        t = self.tick
        if isinstance(rec, GnssFix):
            t.fix = rec
            if not rec.has_position:
                return
            t.position_fix_t = rec.t_rx
            if not self.gnss_time.observe(rec.utc, rec.t_rx):
                return  # stale content (repeated, old or undated): not fused
            if self.frame is None:
                self.counters.fixes_without_frame += 1
                return
            assert rec.lat is not None and rec.lon is not None
            e, n, _ = self.frame.to_enu(rec.lat, rec.lon, self.frame.origin.alt_m)
            self.estimator.correct_position(GnssPositionENU(
                rec.t_rx, float(e), float(n), rec.quality, rec.age_s, self._std_m))
        elif isinstance(rec, GnssVelocity):
            self.estimator.correct_course(rec)
            if rec.valid and rec.speed_mps is not None:
                self._ground = rec
        elif isinstance(rec, GnssHeading):
            self.estimator.correct_heading(rec)
        elif (isinstance(rec, GnssAccuracy) and rec.std_lat_m is not None
              and rec.std_lon_m is not None):
            self._std_m = math.hypot(rec.std_lat_m, rec.std_lon_m) / math.sqrt(2.0)

    def _check_progress(self, now: float, tracking: TrackingError | None,
                        pose: Pose) -> str | None:
        """Feed the progress monitor; progress is expected while FOLLOWING on a DRIVE command."""
        fb = self.tracks.feedback
        driving = (self.sm.state is S.FOLLOWING and tracking is not None and fb is not None
                   and self.path is not None and self.tick.command.mode is DriveMode.DRIVE)
        if not driving:
            self.progress.reset()
            return None
        assert tracking is not None and fb is not None and self.path is not None
        kind = expected_progress("pivot" if tracking.pivot_rad is not None
                                 else self.path.kind[tracking.index])
        return self.progress.update(ProgressSample(now, kind, tracking.s, pose.heading,
                                                   fb.left_mps, fb.right_mps, True,
                                                   pose.std_pos_m))

    def _start_problems(self) -> tuple[str, ...]:
        """Why ``start`` may not engage here: the pose against the tracker's acquire window.

        Without a valid pose the start is accepted and ARMED waits (engage checks again).
        """
        pose = self.estimator.pose
        if self.path is None or not pose.valid:
            return ()
        p = self.path
        point = engage_point(p.x, p.y, p.s, p.heading, pose.e, pose.n, pose.heading,
                             0.0, self.cfg.guidance.acquire_window_m)
        return engage_problems(point, pose.std_heading_rad, self.cfg.safety)

    def _path_checks(self) -> tuple[float | None, tuple[str, ...]]:
        """(distance beyond the path's end while FOLLOWING on its last segment, why the pose
        may not engage / resume at the tracker's match while ARMED / PAUSED -- or, stopped
        in a pivot, go on turning at its point: :func:`pivot_problems`)."""
        t, p, state = self.tick, self.path, self.sm.state
        pose = t.pose
        if t.tracking is None or p is None or pose is None or not pose.valid:
            return None, ()
        if state is S.FOLLOWING:
            if t.tracking.index < len(p) - 2:
                return None, ()
            return past_end_m(float(p.x[-1]), float(p.y[-1]), float(p.heading[-1]), pose.e,
                              pose.n), ()
        if state in (S.ARMED, S.PAUSED):
            at = self.tracker.pivot_point if self.tracker is not None else None
            if t.tracking.pivot_rad is not None and at is not None:  # stopped in a pivot
                return None, pivot_problems(math.hypot(pose.e - at[0], pose.n - at[1]), at[2],
                                            t.tracking.pivot_rad, pose.std_heading_rad,
                                            self.cfg.safety)
            s = t.tracking.s
            facing = pose.heading + (math.pi if t.tracking.reverse else 0.0)
            point = engage_point(p.x, p.y, p.s, p.heading, pose.e, pose.n, facing, s, s)
            return None, engage_problems(point, pose.std_heading_rad, self.cfg.safety)
        return None, ()

    def _evaluate(self, now: float, *, commit: bool = True,
                  acknowledged: bool = False) -> SafetyVerdict:
        """The supervisor's verdict; ``commit`` False for requests (the debounce is kept),
        ``acknowledged``: with the link latches and the bus fault as a reset leaves them."""
        t = self.tick
        fb = self.tracks.feedback
        fix = t.fix
        if acknowledged:
            imu, _, remote = self.inputs.statuses_if_acknowledged(now)
            track_fb = self.tracks.status_if_acknowledged(now)
        else:
            imu, track_fb, remote = (self.inputs.imu_status(now), self.tracks.status(now),
                                     self.inputs.remote_status(now))
        beyond, unfit = self._path_checks()
        inputs = SafetyInputs(
            state=self.sm.state,
            gnss_t_rx=t.position_fix_t,
            fix_quality=fix.quality if fix is not None else 0,
            correction_age_s=fix.age_s if fix is not None else None,
            imu=imu,
            track_fb=track_fb,
            remote=remote,
            motor_faults=fb.faults if fb is not None else MotorFaults.NONE,
            remote_estop=self._remote_estop or self._estop_pulse,
            can_bus_fault=self.bus.bus_fault and not acknowledged,
            estimator_valid=self.estimator.pose.valid,
            gnss_jump_streak=self.estimator.jump_streak,
            overrun_streak=self.overrun_streak,
            xte_m=(t.tracking.xte if t.tracking is not None and self.sm.state is S.FOLLOWING
                   else None),
            past_end_m=beyond,
            no_progress=self._no_progress if self.sm.state is S.FOLLOWING else None,
            engage_problems=unfit,
            loop_gap_s=self._loop_gap_s,
            motor_mode_mismatch_s=(0.0 if self._mode_mismatch_since is None
                                   else now - self._mode_mismatch_since),
            motor_mode=fb.mode.name if fb is not None else "none",
            gnss_stale=self.gnss_time.stale(now),
            track_problem=None if acknowledged else self.tracks.problem(),
            track_scale=self.scale.finding if self.sm.state is S.FOLLOWING else None,
        )
        if commit:
            return self.supervisor.evaluate(inputs, now)
        return self.supervisor.check(inputs, now)

    def _command(self, verdict: SafetyVerdict, tracking: TrackingError | None, pose: Pose,
                 dt: float) -> TrackCommand:
        last = self.tracks.last  # what went out after the ramp, not what was asked for
        self.tick.control = None
        if verdict.action is SafetyAction.ESTOP or self.sm.state is S.ESTOP:
            return ESTOPPED
        if last.mode is DriveMode.ESTOP and self.sm.state is not S.FAULT:
            # The e-stop was reset.  The motor controller latches an ESTOP and ignores DRIVE
            # until it sees a STOP, so one STOP goes out before any DRIVE.
            return STOPPED
        creep = None
        if self.sm.state is S.ALIGNING and self.creep is not None:
            creep = self.creep.command(dt, pose)
        if (verdict.action is SafetyAction.STOP or not self.sm.moving_allowed
                or (creep is None and (tracking is None or tracking.finished))):
            if not self.tracks.at_rest and (loop_stalled(self._loop_gap_s, self.cfg)
                                            or self._measured_at_rest()):
                # The drive stopped on its own: after a stall its command timeout did (and
                # the feedback read in this period is a backlog from before), or its fresh
                # feedback is at rest.  The stop does not ramp from a speed the tracks no
                # longer have: that ramp would drive them again (a VESC or ODrive follows a
                # STOP's speed).
                self.tracks.reset()
                return STOPPED
            return stop_step(last, self.cfg.vehicle.max_decel_mps2, dt)
        if creep is not None:
            out = ControlOutput(*creep)
        else:
            assert tracking is not None
            if tracking.pivot_rad is not None:  # on the spot: the heading still to turn
                # (the point hold's speed within the verdict's limit already: creep_limit
                # would scale the turn down with it, to none at a creep speed of 0)
                out = ControlOutput(
                    pivot_speed(tracking, pose.lateral_velocity, verdict.speed_limit_mps),
                    pivot_yaw_rate(tracking.pivot_rad, tracking.pivot_rate_rps))
            elif tracking.reverse:  # the law of a machine facing the other way: speed and
                # drift (the body axes turned by pi) negated
                ahead = self.controller.step(
                    tracking, VehicleState(-pose.speed, pose.yaw_rate, -pose.lateral_velocity),
                    dt)
                out = ControlOutput(-ahead.v, ahead.omega)
            else:
                out = self.controller.step(tracking, VehicleState(pose.speed, pose.yaw_rate,
                                                                  pose.lateral_velocity), dt)
            self.tick.control = out
        v, w = creep_limit(out.v, out.omega, verdict.speed_limit_mps)
        vehicle = self.cfg.vehicle
        speeds = mix(limit_lateral_accel(ControlOutput(v, w), vehicle.max_lateral_accel_mps2),
                     self.gauge_m, vehicle.max_track_speed_mps)
        return TrackCommand(speeds.left_mps, speeds.right_mps, DriveMode.DRIVE)

    def _feedback_still(self) -> bool:
        """The track adapter's feedback has both tracks below ``estimation.still_speed_mps``."""
        fb = self.tracks.feedback
        return fb is not None and max(abs(fb.left_mps), abs(fb.right_mps)) \
            < self.cfg.estimation.still_speed_mps

    def _measured_at_rest(self) -> bool:
        """:meth:`_feedback_still`, in fresh, healthy feedback."""
        return self._feedback_still() and self.tracks.status(self.tick.now) is LinkStatus.OK

    # ------------------------------------------------------------------ output

    def _send(self, msg: can.Message | None, now: float) -> None:
        if msg is None:
            self.counters.send_failures += 1
            return
        if self.bus.send(msg, now):
            self.counters.frames_sent += 1
        else:
            self.counters.send_failures += 1

    def _send_command(self, cmd: TrackCommand, now: float, dt: float) -> None:
        frames = self.tracks.command(cmd.left_mps, cmd.right_mps, cmd.mode, dt)
        if frames is None:
            self._send(None, now)
            return
        for msg in frames:
            self._send(msg, now)

    def _send_status(self, now: float) -> None:
        t = self.tick
        fault = self.sm.fault_code or FaultCode.NONE
        xte = t.tracking.xte if t.tracking is not None else 0.0
        progress = 100.0 * t.tracking.progress if t.tracking is not None else 0.0
        quality = t.fix.quality if t.fix is not None else 0
        self._send(self.status_tx.encode(self.sm.state, fault, xte, progress, quality,
                                         self.telemetry_degraded), now)
        self._send(self.implement_tx.command(t.deck_on), now)

    def _record(self, outcome: Outcome | None, now: float, **context: Any) -> None:
        """Log every transition and refusal once; count stops by cause; tell telemetry."""
        if outcome is None:
            return
        if isinstance(outcome, Transition):
            if outcome.to_state in (S.FAULT, S.ESTOP, S.IDLE, S.PAUSED):
                cause = outcome.fault.name if outcome.fault is not None else outcome.to_state.name
                stops = self.counters.stops_by_cause
                stops[cause] = stops.get(cause, 0) + 1
            self.log.info("state_change", from_state=outcome.from_state.name,
                          to_state=outcome.to_state.name, reason=outcome.reason,
                          fault=outcome.fault.name if outcome.fault is not None else None,
                          **context)
            if self.observer is not None:
                self.observer.on_transition(self, outcome, now)
        else:
            self.log.info("request_refused", state=outcome.state.name, request=outcome.event,
                          reason=outcome.reason, **context)

    # ------------------------------------------------------------------ status

    def status(self) -> dict[str, Any]:
        """The ``status`` reply of the control socket (JSON-ready)."""
        t = self.tick
        pose = t.pose
        fix = t.fix
        return {
            "state": self.sm.state.name,
            "fault": (self.sm.fault_code or FaultCode.NONE).name,
            "active_conditions": [c.name for c in t.verdict.active] if t.verdict else [],
            "reasons": list(t.verdict.reasons) if t.verdict else [],
            "fix_quality": fix.quality if fix is not None else 0,
            "correction_age_s": fix.age_s if fix is not None else None,
            "pose": None if pose is None or not pose.valid else {
                "e_m": round(pose.e, 3), "n_m": round(pose.n, 3),
                "heading_deg": round(math.degrees(pose.heading), 2),
                "speed_mps": round(pose.speed, 3), "std_pos_m": round(pose.std_pos_m, 3),
                "std_heading_deg": round(math.degrees(pose.std_heading_rad), 3),
                "lateral_velocity_mps": round(pose.lateral_velocity, 4),
                "gyro_bias_rps": round(pose.gyro_bias, 5), "slip": round(pose.slip, 4)},
            "heading": _heading_json(pose),
            "alignment": None if self.creep is None or self.sm.state is not S.ALIGNING else {
                "travelled_m": round(self.creep.travelled_m, 3),
                "distance_m": self.creep.cfg.distance_m},
            "progress": round(t.tracking.progress, 4) if t.tracking is not None else None,
            "xte_m": round(t.tracking.xte, 3) if t.tracking is not None else None,
            "command": _command_json(self.tracks.last),  # as sent, after clamp and slew
            "requested_command": _command_json(t.command),
            "deck_on": t.deck_on,
            "fuel": None if self.inputs.fuel is None else {  # the FUEL frame's last values
                "level_mm": round(self.inputs.fuel.level_mm, 1),
                "engine_running": self.inputs.fuel.engine_running},
            "counters": {
                "core": asdict(self.counters),
                "estimator": asdict(self.estimator.counters),
                "gnss_time": asdict(self.gnss_time.counters),
                "bus": asdict(self.bus.counters),
                "links": {name: asdict(m.counters) for name, m in self.inputs.monitors.items()},
                "tracks": {"adapter": self.tracks.name, **self.tracks.counters()},
            },
        }


def _heading_json(pose: Pose | None) -> dict[str, Any]:
    """The heading's uncertainty (null while unknown) and the gyro calibration: what a
    single-antenna machine waits for."""
    if pose is None:
        return {"std_deg": None, "gyro_bias_calibrated": False}
    std = pose.std_heading_rad
    return {"std_deg": round(math.degrees(std), 3) if math.isfinite(std) else None,
            "gyro_bias_calibrated": pose.bias_calibrated}


def _command_json(cmd: TrackCommand) -> dict[str, Any]:
    return {"left_mps": round(cmd.left_mps, 3), "right_mps": round(cmd.right_mps, 3),
            "mode": cmd.mode.name}
