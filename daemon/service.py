"""mowerd's composition root: real I/O around :class:`~daemon.runtime.GuidanceCore`.

:func:`run` opens the GNSS serial port, the CAN bus, the path store, the
telemetry writer and the control socket, then runs the control loop on the
monotonic clock with absolute deadlines (:class:`~daemon.ratekeeper.RateKeeper`).
It speaks systemd's notify protocol: ``READY=1`` once config, DBC, bus and path
store are up; ``WATCHDOG=1`` from the loop itself, only after a healthy
iteration (at most every half ``WATCHDOG_USEC``); ``STOPPING=1`` on shutdown.

Signals only set flags (:class:`ServiceFlags`); the loop acts on them:

* SIGTERM/SIGINT: a controlled stop (``core.request("stop")``), the loop keeps
  running until the tracks are commanded to rest and a TRACK_CMD with mode STOP
  (or ESTOP) was sent, bounded by ``safety.stop_within_s`` + :data:`STOP_MARGIN_S`;
  then exit 0 (1 when the bound passed first).
* SIGHUP: reload the config file when IDLE, FINISHED or FAULT.  A config that
  fails validation is refused and logged, the running one stays.  The new config
  gets a fresh core (IDLE, like a restart) with the active path loaded again.

The loop never touches a socket: the control server runs in its own thread and
hands motion commands and ``status`` to the loop through a
:class:`~daemon.control_socket.LoopMailbox`.  Path uploads are parsed in the
server thread; a path that became active is handed to the loop the same way.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

from daemon import sdnotify
from daemon.clock import Clock, MonotonicClock
from daemon.config import Config, ConfigError, load_config
from daemon.control_socket import ControlServer, LoopMailbox, PeerCred, request_limit
from daemon.logs import get_logger, log_status
from daemon.pathstore import PathRefusedError, PathStore, serve_path_request
from daemon.ratekeeper import RateKeeper
from daemon.recorder import RunRecorder
from daemon.recording_tap import RecordingTap
from daemon.runtime import GuidanceCore
from daemon.states import MachineState
from daemon.telemetry.writer import TelemetryWriter
from drivers.canbus import CanBus
from drivers.gnss.reader import GnssReader
from drivers.records import DriveMode

S = MachineState
EXIT_OK = 0
EXIT_FAILURE = 1
STOP_MARGIN_S = 0.5  # beyond safety.stop_within_s: a few periods to send the final STOP
GNSS_LINK_LOG_S = 1.0  # at most one GNSS port line per second (a flapping port)
RELOAD_STATES = frozenset({S.IDLE, S.FINISHED, S.FAULT})
STOP_STATES = frozenset({S.ARMED, S.FOLLOWING, S.PAUSED, S.FINISHED})  # where "stop" applies
# A SIGHUP cannot swap these under a running daemon (open files, the socket, the writer).
RESTART_SECTIONS = ("files", "telemetry", "recording")
_SET_PATH = "set_path"  # mailbox-internal request; the socket server never forwards it
MOTION_COMMANDS = frozenset({"start", "pause", "resume", "stop", "reset"})


class StartupError(Exception):
    """An input the daemon cannot run without; the message names it."""


@dataclasses.dataclass
class ServiceFlags:
    """Set by signal handlers (or tests), acted on by the loop."""

    stop: bool = False
    reload: bool = False


@dataclasses.dataclass(frozen=True)
class LoopSnapshot:
    """What the control-socket thread may know about the loop (replaced whole, each tick)."""

    state: MachineState = S.IDLE
    fix_lat_lon: tuple[float, float] | None = None


def _peer_text(peer: PeerCred) -> str:
    return f"uid={peer.uid} gid={peer.gid} pid={peer.pid}"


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
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.cfg = cfg
        self.config_path = config_path
        self.clock = clock or MonotonicClock()
        self.flags = ServiceFlags()
        self.log = get_logger("mowerd.service")
        self._notify = notify
        self._wall_clock = wall_clock
        self.mailbox = LoopMailbox()
        self.snapshot = LoopSnapshot()
        self.reloads = 0
        self.reloads_refused = 0
        self.tap: RecordingTap | None = None
        self.bus: CanBus | None = None
        self.reader: GnssReader | None = None
        self.store: PathStore | None = None
        self.writer: TelemetryWriter | None = None
        self.recorder: RunRecorder | None = None
        self.core: GuidanceCore | None = None
        self.server: ControlServer | None = None
        self.rk: RateKeeper | None = None
        self._notify_failed_logged = False
        self._gnss_link: tuple[bool, str | None] = (False, None)  # last logged (connected, error)
        self._gnss_link_seen = self._gnss_link
        self._gnss_link_logged_t = -math.inf
        self._gnss_link_changes = 0  # changes since the last line
        self._last_state: MachineState | None = None
        self._stop_deadline: float | None = None
        self.core_path_id: str | None = None  # store id of the path loaded into the core

    # ------------------------------------------------------------------ start-up

    def open(self) -> None:
        """Open every edge; StartupError naming the one that failed.  Sends READY=1."""
        cfg = self.cfg
        self.tap = RecordingTap.for_config(cfg, self.clock.now(), wall_clock=self._wall_clock)
        self.bus = self._new_bus(cfg)  # opened last: frames must not pile up during start-up
        self.reader = self._new_reader(cfg)  # opened (and re-opened) by poll()
        try:
            self.store = PathStore.from_config(cfg)
        except OSError as exc:
            raise StartupError(f"path store {cfg.files.state_dir}: {exc.strerror or exc}") from exc
        if cfg.telemetry.enabled:
            self.writer = TelemetryWriter.for_config(cfg)
            self.writer.start()  # never raises: a bad disk clears writer.healthy
            self.recorder = RunRecorder(self.writer, cfg, self._wall_clock)
        try:
            self.core = self._new_core(cfg)  # loads the DBC (the frame codecs are built here)
        except Exception as exc:  # a broken DBC or install: name it instead of a traceback
            raise StartupError(f"guidance core (DBC): {type(exc).__name__}: {exc}") from exc
        self.server = ControlServer(cfg.files.control_socket, self._handle,
                                    max_request_bytes=request_limit(cfg.files.max_upload_bytes))
        try:
            self.server.start()
        except OSError as exc:  # FileExistsError: another daemon; PermissionError; no dir
            self.server = None
            raise StartupError(f"control socket {cfg.files.control_socket}: {exc}") from exc
        self._open_bus(self.bus, cfg)
        self.rk = RateKeeper(cfg.loop.rate_hz, self.clock,
                             reanchor_periods=cfg.loop.reanchor_periods)
        self.log.info("ready", config=self.config_path, can=f"{cfg.can.interface}:"
                      f"{cfg.can.channel}", gnss=cfg.gnss.port, socket=cfg.files.control_socket,
                      rate_hz=cfg.loop.rate_hz, controller=cfg.control.controller,
                      active_path=self.core.path.path_id if self.core.path else None,
                      watchdog_s=sdnotify.watchdog_interval())
        self._send_notify("READY=1")
        self._send_notify(f"STATUS={self.core.sm.state.name}")

    def _new_bus(self, cfg: Config) -> CanBus:
        bus = CanBus(cfg.can.interface, cfg.can.channel, cfg.can.bitrate,
                     backoff_s=cfg.can.reopen_backoff_s,
                     backoff_max_s=cfg.can.reopen_backoff_max_s)
        return bus if self.tap is None else self.tap.wrap_bus(bus)  # [recording]: every frame

    def _new_reader(self, cfg: Config) -> GnssReader:
        reader = GnssReader.from_config(cfg.gnss)
        if self.tap is not None:
            self.tap.tap_gnss(reader)  # [recording]: the raw bytes as read
        return reader

    def _open_bus(self, bus: CanBus, cfg: Config) -> None:
        if not bus.open(self.clock.now()):
            raise StartupError(f"CAN {cfg.can.interface}:{cfg.can.channel}: {bus.last_error}")

    def _new_core(self, cfg: Config) -> GuidanceCore:
        """A fresh core (state IDLE) with the store's active path loaded, never started."""
        assert self.bus is not None and self.reader is not None and self.store is not None
        core = GuidanceCore(cfg, self.bus, self.reader, observer=self.recorder,
                            log=get_logger("mowerd.core"))
        try:
            path = self.store.load_active()
        except PathRefusedError as exc:
            self.log.warning("active_path_unusable", path_id=self.store.active_id(),
                             reason=exc.reason)
            path = None
        except OSError as exc:
            self.log.warning("active_path_unreadable", error=str(exc))
            path = None
        self.core_path_id = None
        if path is not None:
            refusal = core.set_path(path)  # a new core is IDLE: never refused
            assert refusal is None, refusal
            self.core_path_id = self.store.active_id()
        return core

    # ------------------------------------------------------------------ the loop

    def run_loop(self) -> int:
        """Run until a stop request has brought the tracks to rest; the exit code."""
        assert self.core is not None and self.rk is not None
        watchdog = sdnotify.watchdog_interval()
        ping_every = watchdog / 2 if watchdog else None
        last_ping = -math.inf
        iteration_s = 0.0
        while True:
            now = self.clock.now()
            core = self.core
            if self.flags.reload:
                self.flags.reload = False
                self._reload()
                core = self.core
            if self.flags.stop and self._stop_deadline is None:
                self._begin_shutdown(now)
            if self.recorder is not None:
                self.recorder.iteration_s = iteration_s
            errors_before = core.counters.internal_errors
            send_failures_before = core.counters.send_failures
            self.mailbox.serve(self._serve)
            core.overrun_streak = self.rk.overrun_streak
            core.telemetry_degraded = self.writer is not None and not self.writer.healthy
            core.step(now)
            self._after_step(now)
            healthy = core.counters.internal_errors == errors_before
            if ping_every is not None and healthy and now - last_ping >= ping_every:
                last_ping = now
                self._send_notify("WATCHDOG=1")
            if self._stop_deadline is not None:
                cmd = core.tick.command
                at_rest = (cmd.left_mps == 0.0 and cmd.right_mps == 0.0
                           and cmd.mode in (DriveMode.STOP, DriveMode.ESTOP))
                if at_rest and core.counters.send_failures == send_failures_before:
                    self.log.info("stopped", state=core.sm.state.name, mode=cmd.mode.name)
                    return EXIT_OK
                if now >= self._stop_deadline:
                    self.log.error("stop_timeout", state=core.sm.state.name,
                                   left_mps=cmd.left_mps, right_mps=cmd.right_mps,
                                   mode=cmd.mode.name)
                    return EXIT_FAILURE
            iteration_s = self.clock.now() - now
            self.rk.keep_time()

    def _after_step(self, now: float) -> None:
        core = self.core
        assert core is not None
        fix = core.tick.fix
        fix_ll = (fix.lat, fix.lon) if fix is not None and fix.has_position else None
        state = core.sm.state
        self.snapshot = LoopSnapshot(state, fix_ll)  # type: ignore[arg-type]
        if state is not self._last_state:
            self._last_state = state
            self._send_notify(f"STATUS={state.name}")
        self._log_gnss_link(now)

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
            core.request("stop", now, peer="SIGTERM")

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
        self.store = PathStore.from_config(new)
        self.core = self._new_core(new)
        if _differs(new.loop, self.cfg.loop):
            self.rk = RateKeeper(new.loop.rate_hz, self.clock,
                                 reanchor_periods=new.loop.reanchor_periods)
        self.cfg = new
        self.reloads += 1
        self.log.info("config_reloaded", config=self.config_path, from_state=state.name,
                      active_path=self.core.path.path_id if self.core.path else None)

    # ------------------------------------------------------------------ control socket

    def _handle(self, request: dict[str, Any], peer: PeerCred) -> dict[str, Any]:
        """Server thread: path commands here, everything else through the loop."""
        cmd = request["cmd"]
        if cmd in ("paths", "upload", "select"):
            reply = self._path_request(request, peer)
        else:
            reply = self.mailbox.submit(request, peer)
        level = self.log.debug if cmd in ("status", "paths") else self.log.info
        level("control_request", cmd=cmd, uid=peer.uid, gid=peer.gid, pid=peer.pid,
              ok=reply.get("ok"), error=reply.get("error"), state=reply.get("state"))
        return reply

    def _path_request(self, request: dict[str, Any], peer: PeerCred) -> dict[str, Any]:
        store = self.store
        if store is None:
            return {"ok": False, "error": "path store not open"}
        snap = self.snapshot
        changes_active = request["cmd"] == "select" or (
            request["cmd"] == "upload" and request.get("select") is True)
        if changes_active and snap.state is S.ARMED:  # the store only guards FOLLOWING/PAUSED
            return {"ok": False, "error": "path change refused: state ARMED (stop first)"}
        reply, path = serve_path_request(store, request, state=snap.state,
                                         fix_lat_lon=snap.fix_lat_lon)
        if path is not None:
            handed = self.mailbox.submit({"cmd": _SET_PATH, "path": path,
                                          "path_id": reply["path"]["path_id"]}, peer)
            if not handed["ok"]:
                return {"ok": False, "error": f"path stored as active but not loaded: "
                        f"{handed['error']}"}
        return reply

    def _serve(self, request: dict[str, Any], peer: PeerCred) -> dict[str, Any]:
        """Loop thread: one mailbox request."""
        core = self.core
        assert core is not None
        cmd = request["cmd"]
        if cmd == "status":
            return self.status()
        if cmd == _SET_PATH:
            refusal = core.set_path(request["path"])
            if refusal:
                return {"ok": False, "error": refusal}
            self.core_path_id = request["path_id"]
            return {"ok": True}
        if cmd in MOTION_COMMANDS:
            if self._stop_deadline is not None and cmd in ("start", "resume"):
                return {"ok": False, "state": core.sm.state.name,
                        "error": "mowerd is shutting down"}
            return core.request(cmd, self.clock.now(), peer=_peer_text(peer))
        return {"ok": False, "error": f"not a loop command: {cmd!r}"}

    def status(self) -> dict[str, Any]:
        """The ``status`` reply: the core's status, loop timing, telemetry and service health."""
        core, rk = self.core, self.rk
        assert core is not None and rk is not None and self.reader is not None
        stats = rk.stats()
        reply: dict[str, Any] = {"ok": True, **core.status(), "active_path_id": self.core_path_id}
        reply["loop"] = {**dataclasses.asdict(stats), "rate_hz": 1.0 / rk.period}
        writer = self.writer
        reply["telemetry"] = ({"enabled": False} if writer is None
                              else {"enabled": True, **writer.status()})
        reply["logging"] = log_status()
        reply["gnss"] = {"port": self.reader.port, "connected": self.reader.connected,
                         **self.reader.counters}
        reply["service"] = {"config": self.config_path, "reloads": self.reloads,
                            "reloads_refused": self.reloads_refused,
                            "shutting_down": self._stop_deadline is not None}
        return reply

    # ------------------------------------------------------------------ shutdown

    def close(self) -> None:
        """Release everything ``open()`` acquired (safe after a partial open)."""
        if self.server is not None:
            self.server.close()
        if self.writer is not None:
            self.writer.close()
        if self.reader is not None:
            self.reader.close()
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
        service: Service | None = None) -> int:
    """Run mowerd with ``cfg`` until SIGTERM; the process exit code.

    ``service`` lets a test hold the object (to set its flags); signal handlers
    are installed only when called from the main thread.
    """
    service = service or Service(cfg, config_path=config_path)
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
