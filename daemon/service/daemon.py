"""mowerd's composition root: real I/O around :class:`~daemon.core.loop.GuidanceCore`.

:func:`run` opens the GNSS serial port, the CAN bus, the path store, the
telemetry writer and the control socket, then runs the control loop on the
monotonic clock with absolute deadlines (:class:`~daemon.core.timing.RateKeeper`).
It speaks systemd's notify protocol: ``READY=1`` once config, DBC, bus and path
store are up; ``WATCHDOG=1`` from the loop itself, only after a healthy
iteration (at most every half ``WATCHDOG_USEC``); ``STOPPING=1`` on shutdown.

Signals only set flags (:class:`ServiceFlags`); the loop acts on them:

* SIGTERM/SIGINT: a controlled stop (``core.request(OperatorCommand.STOP)``), the loop keeps
  running until the tracks are commanded to rest and a TRACK_CMD with mode STOP
  (or ESTOP) was sent, bounded by ``safety.stop_within_s`` + :data:`STOP_MARGIN_S`;
  then exit 0 (1 when the bound passed first).
* SIGHUP: reload the config file when IDLE, FINISHED or FAULT.  A config that
  fails validation is refused and logged, the running one stays.  The new config
  gets a fresh core (IDLE, like a restart) with the active path loaded again.

The loop never touches a client: the control socket, request parsing, the path
store and upload validation run in a child process (:mod:`daemon.service.control_process`,
started by :meth:`Service.open`, restarted if it dies, ended when mowerd ends).
The loop keeps :class:`~daemon.service.control_process.ControlLink`: per period it reads
at most a bounded batch of motion commands and prepared paths, decides (a
request past its deadline is not carried out, ``stop`` always is), answers, and
publishes its status for ``status`` requests at a bounded rate.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import signal
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from daemon.commands import LOOP_COMMANDS, OperatorCommand, parse_command
from daemon.config import Config, ConfigError, load_config
from daemon.core.loop import GuidanceCore
from daemon.core.timing import Clock, RateKeeper
from daemon.core.timing import _percentile as percentile
from daemon.recording.tap import RecordingTap
from daemon.service import sdnotify
from daemon.service.clock import MonotonicClock
from daemon.service.control_process import ControlLink, LoopRequest, discard_prepared, load_prepared
from daemon.service.control_socket import bind_control_socket
from daemon.service.logs import get_logger, log_status
from daemon.service.realtime import Companions, Scheduling, schedule_loop_thread
from daemon.telemetry.run_recorder import RunRecorder
from daemon.telemetry.writer import TelemetryWriter
from drivers.canbus import CanBus, ManagedBus
from drivers.gnss.reader import GnssReader
from drivers.imu_serial import SerialImuReader
from drivers.values import RUN_STATES, STOP_STATES, MachineState

S = MachineState
EXIT_OK = 0
EXIT_FAILURE = 1
STOP_MARGIN_S = 0.5  # beyond safety.stop_within_s: a few periods to send the final STOP
GNSS_LINK_LOG_S = 1.0  # at most one GNSS port line per second (a flapping port)
RELOAD_STATES = frozenset({S.IDLE, S.FINISHED, S.FAULT})
# A SIGHUP cannot swap these under a running daemon (open files, the socket, the writer).
RESTART_SECTIONS = ("files", "telemetry", "recording", "imu")
STATUS_PUBLISH_S = 0.1  # the status snapshot for the control process, at most this stale
ITERATION_WINDOW = 500  # iterations kept for the iteration-latency statistics
COMPANIONS_EVERY_S = 1.0  # how often the loop puts threads started since below itself


def freeze_heap() -> None:
    """Exclude every object alive now from the cyclic GC (``gc.freeze``).

    A full (generation 2) collection walks every tracked object: with the DBC, the core
    and the libraries loaded that is ~15 ms here and several hundred ms in the vcan0 VM,
    an overrun of the 20 ms period whenever it happens. What start-up built lives as
    long as the process; frozen, a full collection walks only what the loop allocated
    since, which stays small.
    """
    gc.collect()
    gc.freeze()


class StartupError(Exception):
    """An input the daemon cannot run without; the message names it."""


@dataclasses.dataclass
class ServiceFlags:
    """Set by signal handlers (or tests), acted on by the loop."""

    stop: bool = False
    reload: bool = False


def _differs(a: object, b: object) -> bool:
    """Config sections compared by repr: NaN settings (``nan`` = unset) equal themselves."""
    return repr(a) != repr(b)


class Service:
    """The daemon: ``open()`` the edges, ``run_loop()`` until stopped, ``close()``.

    ``notify`` and ``clock`` are the process's by default; tests pass their own.
    """

    def __init__(self, cfg: Config, *, config_path: str | None = None,
                 clock: Clock | None = None,
                 notify: Callable[[str], bool] = sdnotify.notify,
                 wall_clock: Callable[[], float] = time.time,
                 log_options: tuple[str, bool | None] = ("info", None)) -> None:
        self.cfg = cfg
        self.config_path = config_path
        self.clock = clock or MonotonicClock()
        self.flags = ServiceFlags()
        self.log = get_logger("mowerd.service")
        self._notify = notify
        self._wall_clock = wall_clock
        self._log_options = log_options
        self.reloads = 0
        self.reloads_refused = 0
        self.tap: RecordingTap | None = None
        self.bus: ManagedBus | None = None
        self.reader: GnssReader | None = None
        self.imu_reader: SerialImuReader | None = None  # [imu] source = "witmotion"
        self.writer: TelemetryWriter | None = None
        self.recorder: RunRecorder | None = None
        self.core: GuidanceCore | None = None
        self.control: ControlLink | None = None
        self._listener: socket.socket | None = None
        self.rk: RateKeeper | None = None
        self._notify_failed_logged = False
        self._gnss_link: tuple[bool, str | None] = (False, None)  # last logged (connected, error)
        self._gnss_link_seen: tuple[bool, str | None] = self._gnss_link
        self._gnss_link_logged_t = -math.inf
        self._gnss_link_changes = 0  # changes since the last line
        self._last_state: MachineState | None = None
        self._stop_deadline: float | None = None
        self.core_path_id: str | None = None  # store id of the path loaded into the core
        # Wall-clock time from a period's scheduled start to its last frame sent (GIL waits
        # and late wake-ups included), for the last ITERATION_WINDOW periods.
        self.iterations: deque[float] = deque(maxlen=ITERATION_WINDOW)
        self.iteration_max_s = 0.0  # since start
        self._next_publish = -math.inf
        self.requests_expired = 0
        self.scheduling: Scheduling | None = None  # the loop thread's, once it runs
        self.companions = Companions()  # the process's other threads, one below the loop
        self._next_companions = -math.inf  # when the loop next looks for new threads

    # ------------------------------------------------------------------ start-up

    def open(self) -> None:
        """Open every edge; StartupError naming the one that failed.  Sends READY=1."""
        cfg = self.cfg
        self.tap = RecordingTap.for_config(cfg, self.clock.now(), wall_clock=self._wall_clock)
        self.bus = self._new_bus(cfg)  # opened last: frames must not pile up during start-up
        self.reader = self._new_reader(cfg)  # opened (and re-opened) by poll()
        if cfg.imu.source == "witmotion":  # opened (and re-opened) by poll() as well
            self.imu_reader = SerialImuReader.from_config(cfg.imu)
        self._start_control(cfg)  # first: its imports overlap the rest of the start-up
        if cfg.telemetry.enabled:
            self.writer = TelemetryWriter.for_config(cfg)
            self.writer.start()  # never raises: a bad disk clears writer.healthy
            self.recorder = RunRecorder(self.writer, cfg, self._wall_clock)
        try:
            self.core = self._new_core(cfg)  # loads the DBC (the frame codecs are built here)
        except Exception as exc:  # a broken DBC or install: name it instead of a traceback
            raise StartupError(f"guidance core (DBC): {type(exc).__name__}: {exc}") from exc
        assert self.control is not None
        try:
            prepared = self.control.wait_ready()
        except RuntimeError as exc:
            raise StartupError(str(exc)) from exc
        if prepared is not None:  # the stored active path, validated by the control process
            refusal = self._set_path(*prepared)  # a new core is IDLE: never refused
            assert refusal is None, refusal
        self._open_bus(self.bus, cfg)
        self.rk = RateKeeper(cfg.loop.rate_hz, self.clock,
                             reanchor_periods=cfg.loop.reanchor_periods)
        self.log.info("ready", config=self.config_path, can=f"{cfg.can.interface}:"
                      f"{cfg.can.channel}", gnss=cfg.gnss.port, socket=cfg.files.control_socket,
                      rate_hz=cfg.loop.rate_hz, controller=cfg.control.controller,
                      active_path=self.core.path.path_id if self.core.path else None,
                      watchdog_s=sdnotify.watchdog_interval())
        assert self.control is not None
        self.control.publish(self.status(), time.monotonic())  # status works from READY on
        self.control.flush()
        self._send_notify("READY=1")
        self._send_notify(f"STATUS={self.core.sm.state.name}")

    def _new_bus(self, cfg: Config) -> ManagedBus:
        bus = CanBus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate,
                     backoff_s=cfg.can.reopen_backoff_s,
                     backoff_max_s=cfg.can.reopen_backoff_max_s)
        return bus if self.tap is None else self.tap.wrap_bus(bus)  # [recording]: every frame

    def _new_reader(self, cfg: Config) -> GnssReader:
        reader = GnssReader.from_config(cfg.gnss)
        if self.tap is not None:
            self.tap.tap_gnss(reader)  # [recording]: the raw bytes as read
        return reader

    def _open_bus(self, bus: ManagedBus, cfg: Config) -> None:
        if not bus.open(self.clock.now()):
            raise StartupError(f"CAN {cfg.can.interface}:{cfg.can.channel}: {bus.last_error}")

    def _start_control(self, cfg: Config) -> None:
        """Bind the control socket here (errors name it) and start the control process."""
        try:  # telemetry and recordings live there too: it must exist before they open
            os.makedirs(os.path.join(cfg.files.state_dir, "paths"), exist_ok=True)
        except OSError as exc:
            raise StartupError(f"path store {cfg.files.state_dir}: {exc.strerror or exc}") from exc
        try:
            listener = bind_control_socket(cfg.files.control_socket)
        except OSError as exc:  # FileExistsError: another daemon; PermissionError; no dir
            raise StartupError(f"control socket {cfg.files.control_socket}: {exc}") from exc
        self._listener = listener
        self.control = ControlLink(listener, log=self.log, log_options=self._log_options)
        try:
            self.control.start(cfg, load_active=True)
        except OSError as exc:
            raise StartupError(f"control process: {exc}") from exc

    def _new_core(self, cfg: Config) -> GuidanceCore:
        """A fresh core (state IDLE, no path), never started."""
        assert self.bus is not None and self.reader is not None
        self.core_path_id = None
        return GuidanceCore(cfg, self.bus, self.reader, imu=self.imu_reader,
                            observer=self.recorder, log=get_logger("mowerd.core"))

    def _set_path(self, file: str, path_id: str) -> str | None:
        """A prepared path into the core; the refusal, or None.  Loaded only if accepted."""
        core = self.core
        assert core is not None
        if core.sm.state in RUN_STATES:  # core.set_path refuses these
            discard_prepared(file)
            return f"path change refused: state {core.sm.state.name}"
        try:
            path = load_prepared(file)
        except Exception as exc:  # a lost or broken hand-over file: refused, never raised
            return f"prepared path unreadable: {type(exc).__name__}: {exc}"
        refusal = core.set_path(path)
        if refusal is None:
            self.core_path_id = path_id
        return refusal

    # ------------------------------------------------------------------ the loop

    def _schedule(self, cfg: Config) -> None:
        """The loop thread's scheduling per ``loop.realtime_priority`` and the process's GIL
        switch interval; a refusal is logged (and shown in ``status``), and the loop runs on
        at normal priority."""
        self.scheduling = schedule_loop_thread(cfg.loop.realtime_priority)
        fifo = self.scheduling.policy == "fifo" and self.scheduling.priority > 1
        self.companions.update(self.scheduling.priority - 1 if fifo else 0)
        sys.setswitchinterval(cfg.loop.gil_switch_interval_s)  # for the whole process
        if self.scheduling.error is not None:
            self.log.error("realtime_refused", error=self.scheduling.error)
        elif cfg.loop.realtime_priority:
            self.log.info("realtime", policy=self.scheduling.policy,
                          priority=self.scheduling.priority)

    def run_loop(self) -> int:
        """Run until a stop request has brought the tracks to rest; the exit code."""
        assert self.core is not None and self.rk is not None
        self._schedule(self.cfg)
        watchdog = sdnotify.watchdog_interval()
        ping_every = watchdog / 2 if watchdog else None
        last_ping = -math.inf
        iteration_s = 0.0
        freeze_heap()
        period_start = self.clock.now()
        while True:
            now = self.clock.now()
            core = self.core
            if self.flags.reload:
                self.flags.reload = False
                self._reload()
                freeze_heap()  # the new core's objects too
                core = self.core
            if self.flags.stop and self._stop_deadline is None:
                self._begin_shutdown(now)
            if self.recorder is not None:
                self.recorder.iteration_s = iteration_s
            errors_before = core.counters.internal_errors
            send_failures_before = core.counters.send_failures
            self._serve_control(now)
            core = self.core
            core.overrun_streak = self.rk.overrun_streak
            core.telemetry_degraded = self.writer is not None and not self.writer.healthy
            core.step(now)
            sent = self.clock.now()
            self.iterations.append(sent - period_start)
            self.iteration_max_s = max(self.iteration_max_s, sent - period_start)
            self._after_step(now)
            healthy = core.counters.internal_errors == errors_before
            if ping_every is not None and healthy and now - last_ping >= ping_every:
                last_ping = now
                self._send_notify("WATCHDOG=1")
            if self._stop_deadline is not None:
                cmd = core.tracks.last  # what went to the bus, after the slew limit
                if core.tracks.at_rest and core.counters.send_failures == send_failures_before:
                    self.log.info("stopped", state=core.sm.state.name, mode=cmd.mode.name)
                    return EXIT_OK
                if now >= self._stop_deadline:
                    self.log.error("stop_timeout", state=core.sm.state.name,
                                   left_mps=cmd.left_mps, right_mps=cmd.right_mps,
                                   mode=cmd.mode.name)
                    return EXIT_FAILURE
            iteration_s = self.clock.now() - now
            period_start = self.rk.next_deadline
            self.rk.keep_time()
            period_start = min(period_start, self.clock.now())  # re-anchored: it starts now

    def _after_step(self, now: float) -> None:
        core = self.core
        assert core is not None and self.control is not None
        state = core.sm.state
        if state is not self._last_state or now >= self._next_publish:
            self._next_publish = now + STATUS_PUBLISH_S
            self.control.publish(self.status(), time.monotonic())
        self.control.flush()
        self._record_corrections(now)
        if state is not self._last_state:
            self._last_state = state
            self._send_notify(f"STATUS={state.name}")
        self._log_gnss_link(now)
        if now >= self._next_companions:
            self._next_companions = now + COMPANIONS_EVERY_S
            self.companions.update(self.companions.priority)  # threads started since

    def _record_corrections(self, now: float) -> None:
        """Each change of mowerd-ntrip's state or reason, as the control process read it
        (:mod:`daemon.service.control_process`), is a telemetry event ("corrections")."""
        assert self.control is not None
        changes = self.control.corrections_changes
        while changes:
            shown = changes.popleft()
            if self.writer is not None:
                self.writer.event(now, "corrections", shown["state"],
                                  str(shown.get("reason") or shown.get("error") or ""))

    def _log_gnss_link(self, now: float) -> None:
        """One line per change of the GNSS port's condition (opened, or why not), not per retry."""
        reader = self.reader
        assert reader is not None
        link = (reader.connected, reader.last_error)
        if link != self._gnss_link_seen:
            self._gnss_link_seen = link
            self._gnss_link_changes += 1
        if link == self._gnss_link or now - self._gnss_link_logged_t < GNSS_LINK_LOG_S:
            return  # logged when the rate allows, if the condition still differs then
        changes, self._gnss_link_changes = self._gnss_link_changes, 0
        self._gnss_link, self._gnss_link_logged_t = link, now
        if link[0]:
            self.log.info("gnss_port_open", port=reader.port, changes=changes)
        else:
            self.log.warning("gnss_port_unavailable", port=reader.port, error=link[1],
                             retry_in_s=round(max(reader.next_open_at - now, 0.0), 3),
                             changes=changes)

    def _begin_shutdown(self, now: float) -> None:
        core = self.core
        assert core is not None
        self._stop_deadline = now + self.cfg.safety.stop_within_s + STOP_MARGIN_S
        self.log.info("shutdown", state=core.sm.state.name)
        self._send_notify("STOPPING=1")
        if core.sm.state in STOP_STATES:
            core.request(OperatorCommand.STOP, now, peer="SIGTERM")

    def _send_notify(self, message: str) -> None:
        if not self._notify(message) and not self._notify_failed_logged:
            self._notify_failed_logged = True
            self.log.debug("sd_notify_unavailable", message=message)

    # ------------------------------------------------------------------ reload

    def _reload(self) -> None:
        """SIGHUP: a validated new config, applied only while nothing moves."""
        core = self.core
        assert core is not None and self.bus is not None and self.reader is not None
        state = core.sm.state
        refusal: str | None = None
        new: Config | None = None
        if state not in RELOAD_STATES:
            refusal = f"state {state.name} (reload only in IDLE, FINISHED or FAULT)"
        elif self.config_path is None:
            refusal = "no config file to reload"
        else:
            try:
                new = load_config(self.config_path)
            except ConfigError as exc:
                refusal = "invalid config: " + "; ".join(exc.errors)
        if new is not None:
            changed = [s for s in RESTART_SECTIONS
                       if _differs(getattr(new, s), getattr(self.cfg, s))]
            if changed:
                refusal = f"[{'], ['.join(changed)}] changed: restart mowerd to apply"
        if refusal is not None or new is None:
            self.reloads_refused += 1
            self.log.warning("reload_refused", config=self.config_path, reason=refusal,
                             state=state.name)
            return
        if _differs(new.can, self.cfg.can):
            bus = self._new_bus(new)
            try:
                self._open_bus(bus, new)
            except StartupError as exc:
                self.reloads_refused += 1
                self.log.warning("reload_refused", config=self.config_path, reason=str(exc))
                return
            self.bus.shutdown()
            self.bus = bus
        if _differs(new.gnss, self.cfg.gnss):
            self.reader.close()
            self.reader = self._new_reader(new)
        self.core = self._new_core(new)
        assert self.control is not None
        self.control.reconfigure(new)  # it re-validates the active path and hands it over
        if _differs(new.loop, self.cfg.loop):
            self.rk = RateKeeper(new.loop.rate_hz, self.clock,
                                 reanchor_periods=new.loop.reanchor_periods)
            self._schedule(new)
        self.cfg = new
        self.reloads += 1
        self.log.info("config_reloaded", config=self.config_path, from_state=state.name)

    # ------------------------------------------------------------------ control requests

    def _serve_control(self, now: float) -> int:
        """The requests the control process forwarded (a bounded batch); how many."""
        control = self.control
        assert control is not None
        requests = control.poll(time.monotonic())
        replies = [(request.rid, self._serve(request)) for request in requests]
        if replies:  # the status first: a client told "started" then sees the new state
            self._next_publish = now + STATUS_PUBLISH_S
            control.publish(self.status(), time.monotonic())
        for rid, reply in replies:
            control.reply(rid, reply)
        return len(requests)

    def _serve(self, request: LoopRequest) -> dict[str, Any]:
        """Loop thread: one request.  Past its deadline nothing is done, except a stop."""
        core = self.core
        assert core is not None
        late = time.monotonic() > request.deadline
        if request.op == "set_path":
            file, path_id = request.arg
            if late:
                discard_prepared(file)
                self.requests_expired += 1
                return {"ok": False, "error": "deadline passed before the control loop took"
                        " the path; the active path is unchanged"}
            refusal = self._set_path(file, path_id)
            return {"ok": False, "error": refusal} if refusal else {"ok": True}
        try:
            cmd = parse_command(request.arg, LOOP_COMMANDS)
        except ValueError as exc:
            return {"ok": False, "error": str(exc)}
        if late and cmd is not OperatorCommand.STOP:  # stopping is always safe, however late
            self.requests_expired += 1
            return {"ok": False, "state": core.sm.state.name,
                    "error": f"deadline passed before the control loop took '{cmd}';"
                    " nothing was done"}
        if self._stop_deadline is not None and cmd in (OperatorCommand.START,
                                                       OperatorCommand.RESUME):
            return {"ok": False, "state": core.sm.state.name, "error": "mowerd is shutting down"}
        return core.request(cmd, self.clock.now(), peer=request.peer)

    def status(self) -> dict[str, Any]:
        """The ``status`` reply: the core's status, loop timing, telemetry and service health."""
        core, rk = self.core, self.rk
        assert core is not None and rk is not None and self.reader is not None
        stats = rk.stats()
        reply: dict[str, Any] = {"ok": True, **core.status(), "active_path_id": self.core_path_id}
        iterations = sorted(self.iterations)
        reply["loop"] = {**dataclasses.asdict(stats), "rate_hz": 1.0 / rk.period,
                         "iteration_p99_s": percentile(iterations, 0.99),
                         "iteration_max_s": iterations[-1] if iterations else 0.0,
                         "iteration_max_since_start_s": self.iteration_max_s,
                         "scheduling": (None if self.scheduling is None
                                        else dataclasses.asdict(self.scheduling)),
                         "companions": self.companions.status()}
        fix = core.tick.fix
        reply["fix_lat_lon"] = ([fix.lat, fix.lon] if fix is not None and fix.has_position
                                else None)
        writer = self.writer
        reply["telemetry"] = ({"enabled": False} if writer is None
                              else {"enabled": True, **writer.status()})
        reply["logging"] = log_status()
        reply["gnss"] = {"port": self.reader.port, "connected": self.reader.connected,
                         **self.reader.counters}
        if self.imu_reader is not None:
            reply["imu_serial"] = {"port": self.imu_reader.port,
                                   "connected": self.imu_reader.connected,
                                   "last_error": self.imu_reader.last_error,
                                   **self.imu_reader.counters}
        reply["service"] = {"config": self.config_path, "reloads": self.reloads,
                            "reloads_refused": self.reloads_refused,
                            "shutting_down": self._stop_deadline is not None,
                            "requests_expired": self.requests_expired}
        control = self.control
        reply["control"] = None if control is None else {
            "pid": control.pid, "ready": control.ready, **control.counters}
        return reply

    # ------------------------------------------------------------------ shutdown

    def close(self) -> None:
        """Release everything ``open()`` acquired (safe after a partial open)."""
        self.companions.restore()
        if self.control is not None:
            self.control.close()
        if self._listener is not None:
            self._listener.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.cfg.files.control_socket)
        if self.writer is not None:
            self.writer.close()
        if self.reader is not None:
            self.reader.close()
        if self.imu_reader is not None:
            self.imu_reader.close()
        if self.bus is not None:
            self.bus.shutdown()
        if self.tap is not None:
            self.tap.close()


def install_signal_handlers(flags: ServiceFlags) -> None:
    """SIGTERM/SIGINT request the controlled stop, SIGHUP a reload; the loop acts."""

    def stop(_signum: int, _frame: object) -> None:
        flags.stop = True

    def reload(_signum: int, _frame: object) -> None:
        flags.reload = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGHUP, reload)


def run(cfg: Config, config_path: str | None = None, *,
        service: Service | None = None,
        log_options: tuple[str, bool | None] = ("info", None)) -> int:
    """Run mowerd with ``cfg`` until SIGTERM; the process exit code.

    ``service`` lets a test hold the object (to set its flags); signal handlers
    are installed only when called from the main thread.
    """
    service = service or Service(cfg, config_path=config_path, log_options=log_options)
    if threading.current_thread() is threading.main_thread():
        install_signal_handlers(service.flags)
    try:
        service.open()
    except StartupError as exc:
        service.log.error("startup_failed", error=str(exc))
        service.close()
        return EXIT_FAILURE
    try:
        return service.run_loop()
    finally:
        service.close()
