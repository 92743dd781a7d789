"""In-process software-in-the-loop: the daemon's real code against the plant.

The daemon side is exactly what ships: :class:`~daemon.core.loop.GuidanceCore`
with a python-can ``virtual`` bus (:class:`~drivers.canbus.CanBus`) and a
:class:`~drivers.gnss.reader.GnssReader` reading real NMEA bytes from a pty.
The plant (``hil.plant``) sits on the other end of both wires.  Time is a
:class:`~daemon.core.timing.SimClock` driven by the daemon's own
:class:`~daemon.core.timing.RateKeeper`, so a 10-minute run takes seconds and is
reproducible from the seed.  Metrics are computed from the plant's ground truth.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import structlog

from daemon.commands import OperatorCommand
from daemon.config import Config
from daemon.core.control import effective_gauge_m
from daemon.core.guidance import PathTracker, PoseInput, wrap_angle
from daemon.core.loop import GuidanceCore, TickObserver
from daemon.core.metrics import (
    chattering,
    mean_speed,
    recovery,
    saturated,
    steady_margins,
    steady_mask,
    steady_xte,
    straight_sections,
    time_in,
    xte_stats,
)
from daemon.core.timing import RateKeeper, SimClock
from daemon.paths.model import ReferencePath
from daemon.planning.coverage.driven import DrivenCoverage, driven_coverage, mission_field
from daemon.planning.coverage.region import FieldModel
from daemon.planning.grid import MapError
from daemon.recording.tap import RecordingTap
from drivers.canbus import CanBus, Frame, virtual_channel_name
from drivers.gnss.reader import GnssReader
from drivers.imu_serial import SerialImuReader
from drivers.values import MachineState
from hil.plant.drive_models import bus_id, drive_model_for, plant_id
from hil.plant.gnss import GnssParams
from hil.plant.imu import ImuParams
from hil.plant.injection import PLANT_FAULTS, FaultSpec
from hil.plant.plant import Plant, SensorsConfig
from hil.plant.vehicle import PlantParams
from hil.plant.wires import NmeaPty, Remote
from hil.scenarios import Scenario

HARNESS_FAULTS = {
    "estop": "the operator remote holds EStop",
    "loop-overrun": "every daemon iteration takes SLOW_ITERATION_PERIODS periods (simulated work)",
    "loop-stall": "the daemon does not run for DUR s (default STALL_S), as under SIGSTOP; the "
                  "plant and its sensors go on",
}
SIM_FAULTS = (*PLANT_FAULTS, *HARNESS_FAULTS)
SLOW_ITERATION_PERIODS = 1.5  # every iteration overruns: the streak grows (re-anchors included)
STALL_S = 1.0  # a loop-stall without +DUR
REMOTE_PERIOD_S = 0.05  # REMOTE_CMD GenMsgCycleTime
AT_REST_MPS = 0.01
REST_AFTER_STOP_S = 2.0
START_RETRY_S = 0.5  # the SIL operator presses start again while it is refused


@dataclass(frozen=True)
class SilOptions:
    seed: int = 0
    faults: tuple[FaultSpec, ...] = ()
    gnss_sigma_m: float = 0.015
    gnss_latency_s: float = 0.05
    gnss_rate_hz: float = 10.0
    max_duration_s: float | None = None  # None: from the path length and speed
    start_delay_s: float = 0.5  # the operator presses start after this long
    dual_antenna: bool = True  # HDT heading: a single antenna gives no heading at standstill
    # (then the operator stands still until the gyro is calibrated and starts with align)
    end_at_rest_s: float | None = REST_AFTER_STOP_S  # halted and at rest this long ends the run
    # (None: run to max_duration_s, e.g. to reset and start again from on_tick)
    record_dir: str | Path | None = None  # record the daemon's CAN frames and GNSS reads here
    record_format: str = "blf"  # (daemon.recording.tap; for mowerctl replay)
    imu: str = "can"  # "witmotion": the plant's IMU is a WitMotion sensor on a second pty


@dataclass
class SilResult:
    scenario: str
    controller: str
    completed: bool
    stop_reason: str
    duration_s: float
    metrics: dict[str, Any]
    faults: list[dict[str, Any]]
    series: dict[str, np.ndarray] = field(repr=False)
    path: ReferencePath = field(repr=False)
    final_status: dict[str, Any] = field(repr=False, default_factory=dict)
    recording_error: str | None = None  # why SilOptions.record_dir is incomplete, if it is
    # a coverage mission: its field, and the ground the deck swept (truth: the plant's pose
    # and deck; estimated: the daemon's pose and deck command)
    field_model: FieldModel | None = field(repr=False, default=None)
    coverage: DrivenCoverage | None = field(repr=False, default=None)

    def summary(self) -> dict[str, Any]:
        """The ``mowerctl sim --json`` object."""
        return {"scenario": self.scenario, "controller": self.controller,
                "completed": self.completed, "stop_reason": self.stop_reason,
                "duration_s": round(self.duration_s, 3), **self.metrics, "faults": self.faults}


def plant_params_for(cfg: Config, base: PlantParams) -> PlantParams:
    """The plant's geometry and limits made to match the daemon's vehicle config, and its
    motor controller the device ``tracks.adapter`` names (unless ``base`` sets one)."""
    half = cfg.vehicle.track_gauge_m / 2
    scale = base.y_icr_left_m / (base.track_gauge_m / 2)  # keep the preset's ICR spread
    return dataclasses.replace(
        base, track_gauge_m=cfg.vehicle.track_gauge_m, track_length_m=cfg.vehicle.track_length_m,
        y_icr_left_m=half * scale, y_icr_right_m=-half * scale,
        drive_model=base.drive_model or drive_model_for(cfg))




def sil_config(cfg: Config, channel: str, pty_path: str, gnss: GnssParams) -> Config:
    """``cfg`` wired to the in-process SIL: virtual bus, the pty, the plant's origin."""
    return dataclasses.replace(
        cfg,
        can=dataclasses.replace(cfg.can, interface="virtual", channel=channel),
        gnss=dataclasses.replace(
            cfg.gnss, port=pty_path, origin_lat_deg=gnss.origin_lat_deg,
            origin_lon_deg=gnss.origin_lon_deg,
            origin_alt_m=gnss.origin_alt_m, antenna_forward_m=gnss.antenna_forward_m,
            antenna_left_m=gnss.antenna_left_m, latency_s=gnss.latency_s))


class _Series:
    """Per-tick samples, appended to lists and turned into arrays at the end."""

    COLUMNS = ("t", "e", "n", "heading", "speed", "xte", "heading_err", "s", "omega_cmd",
               "left_cmd", "right_cmd", "omega_sent", "left_fb", "right_fb", "fix_quality",
               "state", "est_e", "est_n", "deck_on", "deck_true", "course_err")

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []

    def arrays(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(self.COLUMNS))
        return {c: data[:, i] for i, c in enumerate(self.COLUMNS)}


def _truth_tracker(cfg: Config, path: ReferencePath) -> PathTracker:
    g = dataclasses.replace(cfg.guidance, search_window_m=max(cfg.guidance.search_window_m, 5.0))
    return PathTracker(path, g, cfg.vehicle, cfg.control.speed_mps)


def _virtual_pair() -> tuple[CanBus, CanBus]:
    """The daemon's and the plant's end of one python-can ``virtual`` channel.

    The plant's end keeps the frames' simulated send times as their timestamps.
    Otherwise python-can stamps them with wall-clock time, the daemon pairs the IMU
    halves by that stamp, and a run would depend on how loaded the machine is.
    """
    channel = virtual_channel_name("mowerd-sil")
    daemon = CanBus("virtual", channel)
    plant = CanBus("virtual", channel, bus_factory=lambda: can.Bus(
        interface="virtual", channel=channel, ignore_config=True, preserve_timestamps=True))
    daemon.open(0.0)
    plant.open(0.0)
    return daemon, plant


def run_sil(cfg: Config, scenario: Scenario, plant_base: PlantParams,
            options: SilOptions = SilOptions(), *,
            observer: TickObserver | None = None,
            on_tick: Callable[[GuidanceCore, Plant, float], None] | None = None) -> SilResult:
    """Drive ``scenario`` with the real daemon code against the plant; metrics from truth."""
    for spec in options.faults:
        if spec.kind not in SIM_FAULTS:
            raise ValueError(f"unknown fault kind {spec.kind!r}")
    gnss = dataclasses.replace(GnssParams(), fixed_sigma_m=options.gnss_sigma_m,
                               latency_s=options.gnss_latency_s, rate_hz=options.gnss_rate_hz,
                               hdt=options.dual_antenna)
    imu = dataclasses.replace(ImuParams(), protocol=options.imu)
    plant = Plant(plant_params_for(cfg, plant_base), SensorsConfig(gnss=gnss, imu=imu),
                  seed=options.seed,
                  start=(scenario.start_e, scenario.start_n, scenario.start_heading),
                  keep_truth=False)
    remote = Remote()
    for spec in options.faults:
        if spec.kind == "estop":
            remote.estop_windows.append(_window(spec))
        elif spec.kind not in HARNESS_FAULTS:
            plant.schedule_fault(spec)

    with tempfile.TemporaryDirectory(prefix="mowerd-sil-") as tmp:
        pty = NmeaPty(Path(tmp) / "gnss.pty", settle=True)  # simulated time: see NmeaPty
        imu_pty = (NmeaPty(Path(tmp) / "imu.pty", settle=True) if options.imu == "witmotion"
                   else None)
        daemon_bus, plant_bus = _virtual_pair()
        tap = None if options.record_dir is None else RecordingTap.starting(
            options.record_dir, 0.0, fmt=options.record_format)  # the SimClock starts at 0
        try:
            run_cfg = sil_config(cfg, daemon_bus.channel, str(pty.link), gnss)
            imu_reader = None
            if imu_pty is not None:
                run_cfg = dataclasses.replace(run_cfg, imu=dataclasses.replace(
                    run_cfg.imu, source="witmotion", port=str(imu_pty.link)))
                imu_reader = SerialImuReader.from_config(run_cfg.imu)
            reader = GnssReader.from_config(run_cfg.gnss)
            if tap is not None:
                tap.tap_gnss(reader)
            core = GuidanceCore(run_cfg, daemon_bus if tap is None else tap.wrap_bus(daemon_bus),
                                reader, imu=imu_reader, observer=observer,
                                log=structlog.get_logger("mowerd.sil"))
            refusal = core.set_path(scenario.path)
            if refusal:
                raise ValueError(refusal)
            result = _loop(run_cfg, scenario, plant, core, plant_bus, (pty, imu_pty), remote,
                           options, on_tick)
        finally:
            if tap is not None:
                tap.close()
            daemon_bus.shutdown()
            plant_bus.shutdown()
            pty.close()
            if imu_reader is not None:
                imu_reader.close()
            if imu_pty is not None:
                imu_pty.close()
    _add_coverage(result, cfg)
    if tap is not None:
        result.recording_error = tap.last_error or (
            f"{tap.counters.dropped} items not recorded (queue full)" if tap.counters.dropped
            else None)
    return result


def _add_coverage(result: SilResult, cfg: Config) -> None:
    """A coverage mission's driven coverage into the metrics (``coverage``: truth,
    ``coverage_estimated``: the daemon's), with the deck width of the config."""
    try:
        model = mission_field(result.path.planner)
    except MapError as exc:
        result.metrics["coverage"] = {"error": str(exc)}
        return
    if model is None:
        return
    a, width = result.series, cfg.vehicle.deck_width_m
    truth = driven_coverage(a["e"], a["n"], a["deck_true"] > 0.5, model, width)
    estimated = driven_coverage(a["est_e"], a["est_n"], a["deck_on"] > 0.5, model, width)
    result.field_model, result.coverage = model, truth
    result.metrics["coverage"] = truth.as_json()
    result.metrics["coverage_estimated"] = estimated.as_json()


def _window(spec: FaultSpec) -> tuple[float, float]:
    return spec.t_start, spec.t_start + spec.duration if spec.duration is not None else math.inf


def _loop(cfg: Config, scenario: Scenario, plant: Plant, core: GuidanceCore, plant_bus: Any,
          ptys: tuple[NmeaPty, NmeaPty | None], remote: Remote, options: SilOptions,
          on_tick: Callable[[GuidanceCore, Plant, float], None] | None) -> SilResult:
    pty, imu_pty = ptys
    clock = SimClock(0.0)
    rk = RateKeeper(cfg.loop.rate_hz, clock, reanchor_periods=cfg.loop.reanchor_periods)
    path = scenario.path
    speed = max(min(cfg.control.speed_mps, cfg.vehicle.max_speed_mps), 0.05)
    t_max = options.max_duration_s or (10.0 + 2.5 * path.length_m / speed)
    truth_tracker = _truth_tracker(cfg, path)
    series = _Series()
    next_remote = 0.0
    start, next_start = OperatorCommand.START, options.start_delay_s
    if not options.dual_antenna:  # one antenna: calibrate the gyro standing, then the creep
        start = OperatorCommand.ALIGN
        next_start = max(next_start, cfg.estimation.bias_calibration_s + START_RETRY_S)
    started = False
    rest_since: float | None = None
    stop_reason = "timeout"
    completed = False
    fault_starts = sorted({s.t_start for s in options.faults})
    # when the machine first came to rest, halted (FAULT, ESTOP, ...: not the end of the
    # path), at or after each injection time
    stopped_at: dict[float, float | None] = dict.fromkeys(fault_starts)
    slow = [_window(s) for s in options.faults if s.kind == "loop-overrun"]
    stalls = sorted((s.t_start, s.duration or STALL_S) for s in options.faults
                    if s.kind == "loop-stall")
    gauge = effective_gauge_m(cfg.vehicle, cfg.control)

    while True:
        now = clock.now()
        out = plant.advance(now)
        for t_frame, frame_id, data in out.can_frames:
            arbitration_id, extended = bus_id(frame_id)
            plant_bus.send(Frame(timestamp=t_frame, arbitration_id=arbitration_id, data=data,
                                 is_extended_id=extended), now)
        if now >= next_remote and "can-bus-off" not in plant.active_faults:
            next_remote = now + REMOTE_PERIOD_S
            t_frame, frame_id, data = remote.frame(plant, now)
            plant_bus.send(Frame(timestamp=t_frame, arbitration_id=frame_id, data=data,
                                 is_extended_id=False), now)
        if out.nmea:
            pty.write(b"".join(sentence for _t, sentence in out.nmea))
        if out.imu_serial and imu_pty is not None:
            imu_pty.write(b"".join(packets for _t, packets in out.imu_serial))

        if not started and now >= next_start:
            started = core.request(start, now, peer="sil")["ok"]
            next_start = now + START_RETRY_S
        core.overrun_streak = rk.overrun_streak  # as of the end of the previous iteration
        core.step(now)

        for msg in plant_bus.poll(now):
            plant.receive(plant_id(msg.arbitration_id, msg.is_extended_id), bytes(msg.data), now)
        if on_tick is not None:
            on_tick(core, plant, now)

        truth = plant.truth
        true_speed = math.hypot(truth.vx, truth.vy)
        err = truth_tracker.update(PoseInput(truth.e, truth.n, truth.heading, truth.vx))
        tick = core.tick
        fb = core.tracks.feedback
        state = core.sm.state
        series.rows.append((
            now, truth.e, truth.n, truth.heading, true_speed, err.xte, err.heading_error, err.s,
            tick.control.omega if tick.control is not None else math.nan,
            tick.command.left_mps, tick.command.right_mps,
            (core.tracks.last.right_mps - core.tracks.last.left_mps) / gauge,
            fb.left_mps if fb is not None else math.nan,
            fb.right_mps if fb is not None else math.nan,
            tick.fix.quality if tick.fix is not None else 0, float(int(state)),
            tick.pose.e if tick.pose is not None else math.nan,
            tick.pose.n if tick.pose is not None else math.nan, float(tick.deck_on),
            float(plant.deck_on),
            # the velocity direction's error (the paper's phi): heading error plus crab angle
            wrap_angle(err.heading_error + math.atan2(truth.vy, truth.vx))
            if true_speed > AT_REST_MPS else math.nan))

        halted = started and state not in (MachineState.FOLLOWING, MachineState.ARMED,
                                           MachineState.ALIGNING)
        if halted and state is not MachineState.FINISHED and true_speed < AT_REST_MPS:
            for t0 in fault_starts:
                if now >= t0 and stopped_at[t0] is None:
                    stopped_at[t0] = now
        if state is MachineState.FINISHED and true_speed < AT_REST_MPS:
            completed, stop_reason = True, "finished"
            break
        if halted and true_speed < AT_REST_MPS and options.end_at_rest_s is not None:
            rest_since = now if rest_since is None else rest_since
            if now - rest_since >= options.end_at_rest_s:
                fault = core.sm.fault_code
                stop_reason = fault.name if fault is not None else state.name
                break
        else:
            rest_since = None
        if now >= t_max:
            break
        if any(a <= now < b for a, b in slow):  # the work of this iteration took too long
            clock.advance(SLOW_ITERATION_PERIODS * rk.period)
        while stalls and now >= stalls[0][0]:  # stopped after this iteration: the next one
            clock.advance(stalls.pop(0)[1])  # starts late, its inputs queued on the bus / pty
        rk.keep_time()

    arrays = series.arrays()
    # injected: the run lasted until the fault's time; stopped_after_s: from the injection
    # until the machine was at rest, halted (None: it did not stop for it, e.g. it crept on
    # under rtk.policy "creep", or the fault came after the run)
    faults = [{"kind": s.kind, "t": s.t_start, "injected": now >= s.t_start,
               "stopped_after_s": (round(stop - s.t_start, 3)
                                   if (stop := stopped_at[s.t_start]) is not None else None)}
              for s in options.faults]
    return SilResult(scenario.name, core.controller.name, completed, stop_reason,
                     float(arrays["t"][-1]) if len(arrays["t"]) else 0.0,
                     tracking_metrics(arrays, scenario, cfg, options.faults), faults, arrays,
                     path, core.status())


def tracking_metrics(a: dict[str, np.ndarray], scenario: Scenario, cfg: Config,
                     faults: Sequence[FaultSpec] = ()) -> dict[str, Any]:
    """Truth metrics over the FOLLOWING period (``daemon.core.metrics``): xte statistics,
    the steady xte and speed over the middle of the straights, the recovery from the
    scenario's disturbance (and from a ``lateral-push``), chattering with the time
    saturated, the mean speed reached, and the paper's Table 3 over a U-turn."""
    following = a["state"] == float(MachineState.FOLLOWING)
    metrics: dict[str, Any] = dict.fromkeys(
        ("xte_rms_m", "xte_max_m", "xte_p95_m", "heading_rms_deg", "steady_xte_rms_m",
         "steady_speed_mps", "mean_speed_mps", "chattering", "time_saturated_s",
         "recovery", "push_recovery", "turn_deviation"))
    if not following.any():
        return metrics
    t, s, xte = a["t"][following], a["s"][following], a["xte"][following]
    stats = xte_stats(xte)
    herr = a["heading_err"][following]
    metrics["xte_rms_m"], metrics["xte_max_m"] = stats["rms_m"], stats["max_m"]
    metrics["xte_p95_m"] = stats["p95_m"]
    metrics["heading_rms_deg"] = round(math.degrees(float(np.sqrt(np.mean(herr ** 2)))), 4)
    speed = a["speed"][following]
    sections = straight_sections(scenario.path.s, scenario.path.kind)
    lead, tail = steady_margins(cfg.control.speed_mps, cfg.vehicle.max_accel_mps2,
                                cfg.guidance.approach_decel_mps2)
    steady = steady_xte(s, xte, sections, lead, tail)
    if steady is not None:
        metrics["steady_xte_rms_m"] = steady["rms_m"]
        metrics["steady_speed_mps"] = _round(mean_speed(speed[steady_mask(s, sections, lead,
                                                                          tail)]))
    metrics["mean_speed_mps"] = _round(mean_speed(speed))
    metrics["chattering"] = chattering(t, a["omega_cmd"][following])
    sat = saturated(a["omega_cmd"][following], a["omega_sent"][following],
                    cfg.control.max_yaw_rate_rps)
    metrics["time_saturated_s"] = round(time_in(t, sat), 3)
    t0 = disturbance_time(t, s, scenario)
    if t0 is not None:
        metrics["recovery"] = recovery(t, xte, t0).as_dict()
    pushes = [f.t_start for f in faults if f.kind == "lateral-push"]
    if pushes:
        metrics["push_recovery"] = recovery(t, xte, pushes[0]).as_dict()
    metrics["turn_deviation"] = turn_deviation(a, scenario, following)
    return metrics


def _round(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(x, digits)


def disturbance_time(t: np.ndarray, s: np.ndarray, scenario: Scenario) -> float | None:
    """When the scenario's disturbance acts: the turn start (``turn_start_s`` > 0: the first
    sample matched at or past it), else the start of following (an offset start, or a
    start on the path, which has nothing to recover from); None without a reference."""
    if scenario.turn_start_s is None or len(t) == 0:
        return None
    if scenario.turn_start_s <= 0.0:
        return float(t[0])
    after = s >= scenario.turn_start_s
    return float(t[np.argmax(after)]) if after.any() else None


def turn_deviation(a: dict[str, np.ndarray], scenario: Scenario,
                   following: np.ndarray) -> dict[str, float | None] | None:
    """The paper's Table 3 over the turn: the deviation angle sampled every tick, deg.

    The paper's deviation angle is that of the velocity direction (its phi, "the angle
    between the current velocity direction and the desired path"): the course error
    (``course_*``).  ``mean_deg`` / ``variance_deg2`` are on the heading error, as measured
    before; without drift (the paper's model) the two are the same."""
    kinds = np.array([k != "line" for k in scenario.path.kind])
    if scenario.name != "uturn" or not kinds.any():
        return None
    s_turn = scenario.path.s[kinds]
    s = a["s"][following]
    in_turn = (s >= s_turn[0]) & (s <= s_turn[-1])
    if not in_turn.any():
        return None
    dev = np.degrees([wrap_angle(x) for x in a["heading_err"][following][in_turn]])
    course = np.degrees(a["course_err"][following][in_turn])
    course = course[np.isfinite(course)]
    return {"samples": len(dev), "total_deg": round(float(np.sum(dev)), 3),
            "mean_deg": round(float(np.mean(dev)), 4),
            "variance_deg2": round(float(np.var(dev)), 4),
            "course_mean_deg": round(float(np.mean(course)), 4) if len(course) else None,
            "course_variance_deg2": round(float(np.var(course)), 4) if len(course) else None}


def parse_faults(texts: Sequence[str]) -> tuple[FaultSpec, ...]:
    """``KIND@T[+DUR]`` for each ``--fault``; ValueError naming the bad one."""
    return tuple(FaultSpec.parse(t, SIM_FAULTS) for t in texts)
