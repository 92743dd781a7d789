"""Process-level SIL on SocketCAN vcan0: ``mowerd`` and the plant as separate processes.

One plant process (``python -m hil.plant --can-interface socketcan``, NMEA into a
pty, ground truth as JSON lines) and one ``mowerd --config`` process (the SIL
config written from daemon/examples/sil.toml) serve the whole module; the tests
run in file order, each starting from rest in IDLE and leaving it so.  Paths
are short rows starting where the machine stands.  Every check of motion is
made on the plant's ground truth or on frames seen on vcan0.

Inside the TCG VM Python runs ~20x slower (``MOWERD_SLOWDOWN``): waits are
scaled, and so are the daemon's input-age timeouts and overrun limit (the same
detection logic with limits the VM can keep); physical durations (metres at
0.5 m/s) are not.
"""

from __future__ import annotations

import base64
import dataclasses
import itertools
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from silproc import (
    PLANT_ORIGIN,
    BusListener,
    TruthTail,
    sil_overrides,
    sil_toml,
    socket_capable_dir,
    straight_path,
)

from daemon.config import Cia402Config, SafetyConfig, load_config
from daemon.config_docs import EXAMPLES_DIR
from daemon.service.control_socket import ControlClientError, send_request
from dbc import CIA402_EDS_PATH, load_database
from drivers.e2e import E2ECodec
from drivers.gnss.enu import GeoOrigin
from hil.plant.motor_controller import PERIOD_WINDOW, command_timeout_s

pytestmark = pytest.mark.vcan

CHANNEL = os.environ.get("MOWERD_VCAN_CHANNEL", "vcan0")
CODEC = E2ECodec(load_database())
TRACK_CMD = CODEC.frame_id("TRACK_CMD")
TRACK_FB = CODEC.frame_id("TRACK_FB")
SPEED = 0.5
AT_REST_MPS = 0.01
MOTOR_CMD_TIMEOUT_S = 0.2  # the plant's motor controller (hil/plant/motor_controller.py)
# What a stalled loop may latch once it runs again (the first condition of that iteration in
# the supervisor's order): its own stall (loop.max_stall_s), the motor controller's timeout,
# the inputs it missed (frames dropped from a full socket buffer jump the counters), or,
# after a stall of seconds, the first fix far from the pose dead-reckoned across it.
STALL_FAULTS = ("LOOP_OVERRUN", "MOTOR_CMD_TIMEOUT", "TRACK_FB_COUNTER", "IMU_COUNTER",
                "REMOTE_COUNTER", "GNSS_JUMP")
# the field example's SCHED_FIFO priority of the loop thread
FIELD_RT_PRIORITY = load_config(EXAMPLES_DIR / "field-g33.toml").loop.realtime_priority
PLANT_RT_PRIORITY = FIELD_RT_PRIORITY + 10  # the plant's, in the VM (Sil.start_plant)
WAIT_CAP_S = 150.0  # no single wait lasts longer, however slow the VM
# ... but mowerd's start-up (imports, the config, the bus): 52-61 s in a TCG VM at slowdown
# 22-33 with the code on the guest's page cache (hil/vm/guest.sh), over 220 s without at
# 26.7; it gives up at once if mowerd exits.
# Two start-ups and a scenario stay within pytest-timeout's 480 s.
START_CAP_S = 220.0
CMD_TIMEOUT_PERIODS = 10.0  # in the VM: also >= 10 measured command periods (200 ms at 50 Hz)
STOP_DECEL_MPS2 = 1.5  # its STOP braking
DRIVE, STOP, ESTOP = 1, 0, 2


def config_max(section: type, key: str) -> float:
    """The upper end of a config key's allowed range (daemon/config.py's ``hi``)."""
    return float(next(f.metadata["hi"] for f in dataclasses.fields(section) if f.name == key))


CONSUMER_MAX_S = config_max(Cia402Config, "consumer_ms") / 1000
SDO_TIMEOUT_MAX_S = config_max(Cia402Config, "sdo_timeout_s")


def _speed(row: dict[str, float]) -> float:
    """The faster track's |speed|: zero only when both tracks are at rest."""
    return max(abs(row["v_left"]), abs(row["v_right"]))


def _ground_speed(row: dict[str, float]) -> float:
    """|speed| of the machine's centre, what a speed limit limits (a steering correction
    speeds one track up and slows the other: in a loaded VM, with late commands, the
    faster track reached 0.81 m/s at a commanded 0.5 m/s)."""
    return abs(row["v_left"] + row["v_right"]) / 2.0


class Sil:
    """The running plant + mowerd pair and what the tests do with them."""

    def __init__(self, tmp: Path, logs: Path, slowdown: float, tracks: str = "mowerd"):
        self.tracks = tracks  # tracks.adapter and the plant's --tracks device model
        self.tmp = tmp
        self.logs = logs
        self.slowdown = slowdown
        self.in_vm = in_vm = slowdown >= 3
        # Inside the VM the limits follow what the machine can do (docs/service.md, "the
        # vcan0 tier"): the daemon runs at 20 Hz and the plant's I/O loop at 50 Hz; the motor
        # controller's command timeout is 0.2 s x slowdown, and at least 10 of the
        # daemon's *measured* command periods (hil.plant.motor_controller.command_timeout_s),
        # so a VM that runs the daemon slower than its nominal rate is not a fault, while a
        # real stall (test_daemon_stall_...) still is.
        self.cmd_timeout_s = MOTOR_CMD_TIMEOUT_S * (slowdown if in_vm else 1.0)
        self.cmd_timeout_periods = CMD_TIMEOUT_PERIODS if in_vm else 0.0
        self.plant_period_s = 0.02 if in_vm else 0.005
        # the plant's sensor streams at a quarter rate in the VM (IMU 25 Hz, TRACK_FB 25 Hz,
        # truth 25 Hz): at full rate the plant alone needs most of a VM's CPU
        self.sensor_rates = {"--imu-rate": 25, "--feedback-rate": 25, "--truth-rate": 25} \
            if in_vm else {}
        self.fb_period_s = 1.0 / self.sensor_rates.get("--feedback-rate", 50)
        self.socket = tmp / "control.sock"
        self.pty = tmp / "gnss.pty"
        self.truth = TruthTail(tmp / "truth.jsonl")
        # The daemon's input-age limits and overrun limit, stretched for a slow VM.
        self.timeouts = {"gnss_s": min(10.0, 0.5 * max(1.0, slowdown / 4)),
                         "imu_s": min(2.0, 0.15 * slowdown),
                         "track_fb_s": min(2.0, 0.15 * slowdown)}
        self.rate_hz = 20.0 if in_vm else 50.0  # the config's lowest rate
        # (and the CiA 402 enable timeout below it: the enable handshake takes several loop
        # periods, about 1 s in the VM, as long as the other adapters take to reach speed;
        # at slowdown / 4 a VM run at 16.2 gave it 1.01 s, and CI failed TRACK_ENABLE_REFUSED)
        self.motor_mode_grace_s = min(5.0, 0.3 * max(1.0, slowdown / 2))
        # The device-side stop that ends DRIVE when mowerd dies: the plant's --cmd-timeout
        # (native, ODrive watchdog, VESC app timeout), or the CiA 402 drives' heartbeat
        # consumer, which mowerd writes over SDO (0x1016): the same stretched 200 ms, within
        # the 5 s that consumer_ms allows on a real machine.
        self.consumer_ms = round(min(self.cmd_timeout_s, CONSUMER_MAX_S) * 1000)
        self.device_stop_s = self.consumer_ms / 1000 if tracks == "cia402" else self.cmd_timeout_s
        self.config = tmp / "mowerd.toml"
        self.config.write_text(sil_toml(sil_overrides(
            tmp, interface="socketcan", channel=CHANNEL, gnss_port=self.pty,
            timeouts=self.timeouts,
            # load_config: timeouts.gnss_s + a stop from full speed must fit the stop bound
            safety={"stop_within_s": self.timeouts["gnss_s"] + 1.0,
                    "motor_mode_grace_s": self.motor_mode_grace_s},
            # a stalled loop: the same scaled limit as the motor controller's timeout
            loop={"rate_hz": self.rate_hz, "overrun_streak_limit": max(5, int(5 * slowdown)),
                  "max_stall_s": min(10.0, self.cmd_timeout_s),
                  # the field's SCHED_FIFO loop, ahead of the plant and the tests: the
                  # guest runs as root; on a host with vcan0 the tests may not
                  "realtime_priority": FIELD_RT_PRIORITY if in_vm else 0},
            files={"max_upload_bytes": 200_000},
            **({} if tracks == "mowerd" else {"tracks": self._tracks_section()}))))
        self.plant: subprocess.Popen[bytes] | None = None
        self.mowerd: subprocess.Popen[bytes] | None = None
        self.mowerd_log = logs / "mowerd.log"
        self.plant_log = logs / "plant.log"
        self.notes: list[str] = []
        self.starts = 0

    def _tracks_section(self) -> dict[str, Any]:
        """The adapter and its feedback age limits, stretched like ``track_fb_s``.  The
        device-side timeout is the plant's: ``--cmd-timeout`` (scaled) sets its watchdog /
        app timeout; mowerd's ``*_timeout_s`` of the device are not used by mowerd."""
        fb = max(0.25, self.timeouts["track_fb_s"])
        stretch = self.motor_mode_grace_s / SafetyConfig.motor_mode_grace_s
        return {"adapter": self.tracks,
                "odrive": {"heartbeat_timeout_s": fb, "encoder_timeout_s": fb},
                "vesc": {"status_timeout_s": fb},
                # mowerd writes consumer_ms to the drives; its SDO answers come late in the VM
                # (each retry costs a timeout, and its late answer is dropped as late_sdo):
                # stretched as far as the ranges go.  The enable timeout stays below the
                # grace it precedes.
                "cia402": {"consumer_ms": self.consumer_ms,
                           "sdo_timeout_s": min(SDO_TIMEOUT_MAX_S,
                                                Cia402Config.sdo_timeout_s * self.slowdown),
                           "enable_timeout_s": Cia402Config.enable_timeout_s * stretch,
                           "tpdo_timeout_s": fb,
                           "drive_heartbeat_timeout_s": max(
                               Cia402Config.drive_heartbeat_timeout_s, fb),
                           **({"eds": str(self._cia402_dcf())} if self.sensor_rates else {})}}

    def _cia402_dcf(self) -> Path:
        """The shipped EDS with TPDO1's event timer at the VM's feedback rate (mowerd writes
        it to the drives over SDO, 0x1800:5): 20 ms, two drives, is four times the native
        TRACK_FB rate the VM runs."""
        dcf = self.tmp / "cia402-vm.dcf"
        ms = round(1000 / self.sensor_rates["--feedback-rate"])
        text, n = re.subn(r"(\[1800sub5\][^\[]*?DefaultValue=)\d+", rf"\g<1>{ms}",
                          CIA402_EDS_PATH.read_text())
        assert n == 1, "dbc/cia402_drive.eds: no TPDO1 event timer [1800sub5]"
        dcf.write_text(text)
        return dcf

    # ------------------------------------------------------------------ processes

    def start_plant(self) -> None:
        # In the VM the plant, which stands for the machine and the world, runs SCHED_FIFO
        # above mowerd's loop (chrt execs it: the pid is the plant's): the world does not
        # slow down when the mower's computer is busy.
        world_first = ["chrt", "--fifo", str(PLANT_RT_PRIORITY)] if self.in_vm else []
        self.plant = subprocess.Popen(
            [*world_first, sys.executable, "-m", "hil.plant", "--can-interface", "socketcan",
             "--can-channel", CHANNEL, "--nmea-pty", str(self.pty), "--truth-log",
             str(self.truth.path), "--hdt", "--seed", "7",
             "--cmd-timeout", str(self.cmd_timeout_s),
             "--cmd-timeout-periods", str(self.cmd_timeout_periods),
             "--loop-period", str(self.plant_period_s), "--tracks", self.tracks,
             *(str(a) for kv in self.sensor_rates.items() for a in kv)],
            stdin=subprocess.PIPE, stderr=self.plant_log.open("ab"))

    def wait_plant(self) -> None:
        plant = self.plant
        assert plant is not None
        self.wait("the plant's pty", self.pty.exists, self.scaled(60),
                  fail=lambda: None if plant.poll() is None else f"plant exited {plant.returncode}")

    def start_mowerd(self) -> None:
        self.starts += 1
        notify = self.tmp / f"notify-{self.starts}.sock"
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(str(notify))
        threading.Thread(target=self._collect, args=(sock,), daemon=True).start()
        env = {**os.environ, "NOTIFY_SOCKET": str(notify)}
        self.mowerd = subprocess.Popen(
            [sys.executable, "-m", "daemon.service.main", "--config", str(self.config),
             "--log-json"],
            stdout=self.mowerd_log.open("ab"), stderr=subprocess.STDOUT, env=env)
        mowerd = self.mowerd

        def exited() -> str | None:
            return None if mowerd.poll() is None else f"mowerd exited {mowerd.returncode}"
        self.wait("mowerd READY=1", lambda: "READY=1" in self.notes,
                  min(60 * self.slowdown, max(60, START_CAP_S)), fail=exited)

    def _collect(self, sock: socket.socket) -> None:
        with sock:
            while True:
                self.notes.append(sock.recv(4096).decode())

    def plant_command(self, line: str) -> None:
        assert self.plant is not None and self.plant.stdin is not None
        self.plant.stdin.write(line.encode() + b"\n")
        self.plant.stdin.flush()

    def close(self) -> None:
        for proc in (self.mowerd, self.plant):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(self.scaled(10))
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()

    # ------------------------------------------------------------------ helpers

    def scaled(self, seconds: float) -> float:
        """A host-speed limit stretched by the slowdown, never beyond :data:`WAIT_CAP_S`: a
        failing scenario fails within minutes, whatever the VM's speed."""
        return min(seconds * self.slowdown, max(seconds, WAIT_CAP_S))

    def wait(self, what: str, cond: Callable[[], Any], timeout_s: float,
             poll_s: float = 0.2, fail: Callable[[], str | None] | None = None) -> Any:
        """Poll ``cond`` until it is truthy; ``fail`` (polled too) names a reason why it
        never will be, which ends the wait at once."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        while True:
            value = cond()
            if value:
                # Not print(): pytest's fd capture file lives on the VM's 9p TMPDIR, where
                # reading captured output back fails (ENOENT); the log dir is host-visible.
                self.progress(f"{what}: {time.monotonic() - t0:.1f} s")
                return value
            reason = fail() if fail is not None else None
            if reason is not None:
                raise AssertionError(f"gave up waiting for {what} after "
                                     f"{time.monotonic() - t0:.1f} s: {reason}\n"
                                     f"{self.diagnostics()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}\n"
                                     f"{self.diagnostics()}")
            time.sleep(poll_s)

    def progress(self, line: str) -> None:
        with (self.logs / "progress.txt").open("a") as fh:
            fh.write(line + "\n")

    def stopped_unexpectedly(self, *wanted: str) -> str | None:
        """The reason when mowerd is in FAULT or ESTOP and neither is ``wanted``."""
        s = self.status()
        if s["state"] in ("FAULT", "ESTOP") and s["state"] not in wanted:
            return f"mowerd went {s['state']} ({s.get('fault')}: {s.get('reasons')})"
        return None

    def diagnostics(self) -> str:
        """What a failure message carries: both processes' log tails and the loop's timing."""
        parts = [f"mowerd log ({self.mowerd_log}):", _tail(self.mowerd_log, 25),
                 f"plant log ({self.plant_log}):", _tail(self.plant_log, 10)]
        try:
            loop = self.status().get("loop")
            parts.append(f"mowerd loop: {loop}")
        except (ControlClientError, OSError) as exc:
            parts.append(f"mowerd status unavailable: {exc}")
        return "\n".join(parts)

    def expected_cmd_timeout(self, cmd_stamps: list[float]) -> float:
        """The plant's command timeout after these TRACK_CMD bus stamps (its own rule)."""
        intervals = [b - a for a, b in itertools.pairwise(cmd_stamps)]
        return command_timeout_s(self.cmd_timeout_s, self.cmd_timeout_periods,
                                 intervals[-PERIOD_WINDOW:])

    def log_tail(self) -> str:
        return _tail(self.mowerd_log, 15)

    def ask(self, **request: Any) -> dict[str, Any]:
        return send_request(self.socket, request, timeout_s=self.scaled(10))

    def status(self) -> dict[str, Any]:
        return self.ask(cmd="status")

    def upload(self, data: bytes, select: bool = True) -> dict[str, Any]:
        return self.ask(cmd="upload", data_b64=base64.b64encode(data).decode(), select=select)

    def row_path(self, length_m: float, name: str) -> bytes:
        """A straight row from where the machine stands, along its heading."""
        row = self.truth.last
        assert row is not None
        return straight_path(length_m, speed=SPEED, start=(row["e"], row["n"]),
                             heading_rad=row["heading"], name=name)

    def wait_ready_to_start(self) -> None:
        """IDLE, a fix, no active condition (fresh inputs after the last fault)."""
        last: list[dict[str, Any]] = []

        def ready() -> bool:
            s = self.status()
            if not last or s.get("reasons") != last[0].get("reasons"):
                self.progress(f"  status {s['state']}, fix {s['fix_quality']}: {s['reasons']}")
            last[:] = [s]
            return s["state"] == "IDLE" and s["fix_quality"] == 4 and not s["active_conditions"]
        if not ready() and last[0]["state"] in ("FAULT", "ESTOP", "FINISHED"):
            # A scenario that failed left its run behind: end it, so one failure does not
            # fail every scenario after it.
            self.ask(cmd="stop" if last[0]["state"] == "FINISHED" else "reset")
        elif any("counter" in r for r in last[0]["reasons"]):
            # Frames dropped while a slow VM started mowerd latch counter errors; an operator
            # reset acknowledges them (refused in IDLE, but the links are acknowledged).
            self.ask(cmd="reset")
        try:
            self.wait("IDLE with fresh inputs", ready, self.scaled(8))
        except AssertionError as exc:
            s = last[0] if last else {}
            raise AssertionError(f"{exc}\nlast status: state {s.get('state')}, fix "
                                 f"{s.get('fix_quality')}, {s.get('reasons')}") from None

    def drive(self, length_m: float, name: str) -> tuple[dict[str, float], dict[str, Any]]:
        """Upload a row from here, start, and return once the machine moves at speed."""
        self.wait_ready_to_start()
        reply = self.upload(self.row_path(length_m, name))
        assert reply["ok"], reply
        start_row = self.truth.last
        assert start_row is not None
        # In the VM the upload's parse (server thread, GIL) can stall the loop past the motor
        # controller's 200 ms command timeout: start once the inputs are fresh again.
        self.wait("start accepted", lambda: self.ask(cmd="start")["ok"], self.scaled(10), 0.5,
                  fail=self.stopped_unexpectedly)
        self.wait("the machine at speed", lambda: _speed(self.truth.last) > 0.8 * SPEED,
                  self.scaled(15), poll_s=0.1, fail=self.stopped_unexpectedly)
        return start_row, reply["path"]

    def wait_rest(self) -> dict[str, float]:
        return self.wait("the tracks at rest", lambda: (r := self.truth.last) is not None
                         and _speed(r) < AT_REST_MPS and r, self.scaled(10), poll_s=0.1)

    def wait_state(self, *states: str) -> dict[str, Any]:
        return self.wait(f"state {'/'.join(states)}", lambda: (s := self.status())["state"]
                         in states and s, self.scaled(10),
                         fail=lambda: self.stopped_unexpectedly(*states))

    def reset_to_idle(self) -> None:
        def reset() -> bool:
            if self.status()["state"] == "IDLE":
                return True
            self.ask(cmd="reset")
            return False
        self.wait("a reset to IDLE", reset, self.scaled(20), poll_s=0.5)


def _tail(path: Path, n: int) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:]) or "(empty)"
    except FileNotFoundError:
        return "(no log)"


def running_sil(slowdown: float, logs: Path, tracks: str = "mowerd") -> Iterator[Sil]:
    """The plant and mowerd started (``tracks``: the adapter and its device model), stopped
    after the ``yield``."""
    try:
        probe = can.Bus(interface="socketcan", channel=CHANNEL)
    except (OSError, can.CanError) as exc:
        pytest.fail(f"{CHANNEL} unusable ({exc}); run the vcan tier with make test-vcan")
    probe.shutdown()
    tmp = socket_capable_dir("mowerd-sil-")  # sockets, state and logs: a tmpfs in the VM
    s = Sil(tmp, logs, slowdown, tracks)  # logs: visible from the host
    try:
        s.start_plant()  # both start at once: imports dominate start-up in the VM
        s.start_mowerd()
        s.wait_plant()
        yield s
    finally:
        s.close()
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def sil(slowdown: float, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Sil]:
    yield from running_sil(slowdown, tmp_path_factory.mktemp("sil-logs"))


def _cross_track(row: dict[str, float], start: dict[str, float]) -> float:
    h = start["heading"]
    return -(row["e"] - start["e"]) * math.sin(h) + (row["n"] - start["n"]) * math.cos(h)


def _along(row: dict[str, float], start: dict[str, float]) -> float:
    h = start["heading"]
    return (row["e"] - start["e"]) * math.cos(h) + (row["n"] - start["n"]) * math.sin(h)


# ---------------------------------------------------------------------- scenarios


def test_nominal_run_follows_the_uploaded_row(sil: Sil) -> None:
    assert sil.notes.index("READY=1") >= 0
    sil.wait_ready_to_start()
    length = 8.0
    path_file = sil.tmp / "row.json"
    path_file.write_bytes(sil.row_path(length, "nominal"))
    start = sil.truth.last
    assert start is not None
    ctl = [str(Path(sys.executable).parent / "mowerctl"), "upload", str(path_file), "--select",
           "--socket", str(sil.socket), "--config", str(sil.config)]
    done = subprocess.run(ctl, capture_output=True, timeout=sil.scaled(20))
    assert done.returncode == 0, done.stderr.decode()
    sil.wait("start accepted", lambda: sil.ask(cmd="start")["ok"], sil.scaled(10), 0.5)
    sil.wait("FINISHED", lambda: sil.status()["state"] == "FINISHED",
             length / SPEED + sil.scaled(15), poll_s=0.5, fail=sil.stopped_unexpectedly)
    end = sil.wait_rest()
    rows = [r for r in sil.truth.update() if r["t"] >= start["t"]]
    xte = max(abs(_cross_track(r, start)) for r in rows)
    # 0.15 m where the loop keeps its 50 Hz; in the VM it runs at 20 Hz and, on a loaded host,
    # overruns most periods (a late command steers late): half the OFF_PATH limit there
    limit = 0.25 if sil.slowdown >= 3 else 0.15
    assert xte < limit, f"max |cross-track| {xte:.3f} m (limit {limit} m)"
    assert abs(_along(end, start) - length) < 0.3
    assert max(_ground_speed(r) for r in rows) < SPEED + 0.15
    assert sil.status()["telemetry"]["healthy"] is True
    assert sil.ask(cmd="stop")["ok"]  # FINISHED -> IDLE for the next scenario


def test_bad_uploads_are_refused_and_the_active_path_stays(sil: Sil) -> None:
    sil.wait_ready_to_start()
    active = sil.ask(cmd="paths")["active"]
    assert active is not None
    far = straight_path(8.0, name="far", origin=GeoOrigin(  # ~11 km north of the fix
        PLANT_ORIGIN.origin_lat_deg + 0.1, PLANT_ORIGIN.origin_lon_deg, 20.0))
    sharp = straight_path(8.0, speed=3.0, name="too-fast")
    cases = {
        "not base64": {"data_b64": "@@@"},
        "not a path file": {"data_b64": base64.b64encode(b"{\"hello\": 1}").decode()},
        "too fast": {"data_b64": base64.b64encode(sharp).decode()},
        "origin far away": {"data_b64": base64.b64encode(far).decode()},
        "too large": {"data_b64": base64.b64encode(b" " * 201_000).decode()},
    }
    for what, body in cases.items():
        reply = sil.ask(cmd="upload", select=True, **body)
        assert reply["ok"] is False and reply["error"], (what, reply)
    assert sil.ask(cmd="select", path_id="0123456789abcdef")["ok"] is False
    assert sil.ask(cmd="paths")["active"] == active
    assert sil.status()["active_path_id"] == active


def test_gnss_silent_stops_with_gnss_timeout(sil: Sil) -> None:
    sil.drive(10.0, "gnss-silent")
    at_fault = sil.truth.last
    sil.plant_command(f"fault gnss-dropout {max(3.0, 2 * sil.timeouts['gnss_s'] + 1):.1f}")
    status = sil.wait_state("FAULT")
    assert status["fault"] == "GNSS_TIMEOUT"
    rest = sil.wait_rest()
    budget = SPEED * (sil.timeouts["gnss_s"] + 1.0) + 0.5  # timeout + 1 s ramp, + a poll
    assert _along(rest, at_fault) < budget
    sil.reset_to_idle()


def test_rtk_float_creeps_and_finishes(sil: Sil) -> None:
    start, _ = sil.drive(9.0, "rtk-float")
    sil.plant_command("fault rtk-float 3")
    sil.wait("the float fix", lambda: sil.truth.last["fix_quality"] == 5, sil.scaled(5), 0.1)
    sil.wait("RTK fixed again", lambda: sil.truth.last["fix_quality"] == 4, sil.scaled(10), 0.2,
             fail=sil.stopped_unexpectedly)
    float_rows = [r for r in sil.truth.update() if r["t"] > start["t"] and r["fix_quality"] == 5]
    creep = [r for r in float_rows if r["t"] > float_rows[0]["t"] + 1.0]
    assert creep and max(_ground_speed(r) for r in creep) < 0.2 + 0.05
    sil.wait("FINISHED", lambda: sil.status()["state"] == "FINISHED", 20 + sil.scaled(10), 0.5,
             fail=sil.stopped_unexpectedly)
    assert sil.ask(cmd="stop")["ok"]


def test_feedback_loss_stops_with_track_fb_timeout(sil: Sil) -> None:
    sil.drive(10.0, "fb-loss")
    sil.plant_command(f"fault feedback-loss {max(2.0, 2 * sil.timeouts['track_fb_s']):.1f}")
    assert sil.wait_state("FAULT")["fault"] == "TRACK_FB_TIMEOUT"
    sil.wait_rest()
    sil.reset_to_idle()


def test_bad_crc_frames_on_the_bus_stop_the_machine(sil: Sil) -> None:
    sil.drive(10.0, "bad-crc")
    good = CODEC.encode("TRACK_FB", {"LeftSpeed": 0.5, "RightSpeed": 0.5, "ActualMode": DRIVE,
                                     "FaultOvercurrent": 0, "FaultStall": 0, "FaultOverTemp": 0,
                                     "FaultCmdTimeout": 0}, 0)
    bad = bytes([good[0] ^ 0x5A]) + good[1:]
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for _ in range(3):
            bus.send(can.Message(arbitration_id=TRACK_FB, data=bad, is_extended_id=False))
    status = sil.wait_state("FAULT")
    assert status["fault"] == "TRACK_FB_CRC", status
    assert status["counters"]["links"]["TRACK_FB"]["crc_errors"] >= 1
    sil.wait_rest()
    sil.reset_to_idle()


def test_remote_estop(sil: Sil) -> None:
    sil.drive(10.0, "estop")
    sil.plant_command("fault estop 1.5")
    status = sil.wait_state("ESTOP")
    assert status["command"]["mode"] == "ESTOP"
    sil.wait("the motor controller in ESTOP", lambda: sil.truth.last["mode"] == ESTOP,
             sil.scaled(5), 0.1)
    sil.wait_rest()
    assert sil.ask(cmd="start")["ok"] is False  # latched
    sil.reset_to_idle()


def test_daemon_stall_stops_the_tracks_and_latches_a_fault(sil: Sil) -> None:
    """A real stall of the daemon (SIGSTOP) while driving, three of the motor controller's
    (scaled, period-derived) command timeouts long: the timeout still fires and the
    tracks come to rest; once it runs again mowerd latches a fault and does not drive on."""
    sil.drive(10.0, "stall")
    listener = BusListener(CHANNEL, (TRACK_CMD, TRACK_FB))
    assert sil.mowerd is not None
    try:
        time.sleep(4.0)  # > 32 command periods: the plant's window of measured intervals
        timeout = sil.expected_cmd_timeout(listener.stamps(TRACK_CMD))
        stall = max(2.0, 3.0 * timeout)
        sil.progress(f"stall: timeout {timeout:.3f} s, stall {stall:.2f} s")
        sil.mowerd.send_signal(signal.SIGSTOP)
        try:
            time.sleep(stall)
            during = sil.truth.last
        finally:
            sil.mowerd.send_signal(signal.SIGCONT)
        status = sil.wait_state("FAULT")
        after = sil.truth.last
        time.sleep(1.0)
    finally:
        listener.close()
    assert during is not None and _speed(during) < AT_REST_MPS, during
    cmds = listener.decoded(CODEC, TRACK_CMD)
    gaps = [(b[0] - a[0], a[0]) for a, b in itertools.pairwise(cmds)]
    gap, t_last = max(gaps)
    assert gap >= stall * 0.9, f"no stall seen on the bus (longest gap {gap:.2f} s)"
    flagged = [t for t, sig in listener.decoded(CODEC, TRACK_FB)
               if t > t_last and sig["FaultCmdTimeout"] == 1]
    assert flagged, "the motor controller never reported CMD_TIMEOUT"
    assert flagged[0] - t_last <= timeout + sil.fb_period_s + sil.plant_period_s + sil.scaled(0.02)
    assert status["fault"] in STALL_FAULTS, status
    rows = [r for r in sil.truth.update() if r["t"] >= after["t"]]
    assert all(_speed(r) < AT_REST_MPS for r in rows), "the tracks moved after the stall"
    sil.reset_to_idle()


def test_kill_9_tracks_stop_on_command_timeout_and_restart_is_idle(sil: Sil) -> None:
    sil.drive(10.0, "kill-9")
    listener = BusListener(CHANNEL, (TRACK_CMD, TRACK_FB))
    try:
        time.sleep(4.0)  # > 32 command periods: the plant's window of measured intervals
        assert sil.mowerd is not None
        sil.mowerd.send_signal(signal.SIGKILL)
        sil.mowerd.wait()
        sil.wait_rest()
        time.sleep(0.5)
    finally:
        listener.close()
    cmds = listener.decoded(CODEC, TRACK_CMD)
    assert cmds and cmds[-1][1]["DriveMode"] == DRIVE  # it died while driving
    t_last = cmds[-1][0]
    timeout = sil.expected_cmd_timeout([t for t, _ in cmds])
    fb_stop = [t for t, sig in listener.decoded(CODEC, TRACK_FB) if t > t_last and
               sig["ActualMode"] != DRIVE]
    assert fb_stop, "the motor controller never left DRIVE"
    # ActualMode reported in the first TRACK_FB (20 ms cycle) after the command timeout.
    assert fb_stop[0] - t_last <= timeout + sil.fb_period_s + sil.plant_period_s \
        + sil.scaled(0.02)
    # Ground truth: mode STOP at the timeout, the tracks braked to rest right after.
    rows = sil.truth.update()
    flip = next(i for i in range(len(rows) - 1, 0, -1)
                if rows[i]["mode"] != DRIVE and rows[i - 1]["mode"] == DRIVE)
    rest = next(r for r in rows[flip:] if _speed(r) < AT_REST_MPS)
    assert rest["t"] - rows[flip]["t"] <= SPEED / STOP_DECEL_MPS2 + 0.3  # + track lag

    sil.notes.clear()
    sil.start_mowerd()
    status = sil.status()
    assert status["state"] == "IDLE" and status["active_path_id"] is not None
    before = sil.truth.last
    time.sleep(2.0)
    after = sil.truth.update()
    assert all(_speed(r) < AT_REST_MPS for r in after if r["t"] >= before["t"])
    assert sil.status()["command"]["mode"] == "STOP"


def test_sigterm_while_driving_is_a_controlled_stop(sil: Sil) -> None:
    sil.drive(10.0, "sigterm")
    listener = BusListener(CHANNEL, (TRACK_CMD, TRACK_FB))
    try:
        assert sil.mowerd is not None
        sil.mowerd.send_signal(signal.SIGTERM)
        rc = sil.mowerd.wait(sil.scaled(10))
        sil.wait_rest()
    finally:
        listener.close()
    assert rc == 0, sil.log_tail()
    assert "STOPPING=1" in sil.notes
    cmds = listener.decoded(CODEC, TRACK_CMD)
    last = cmds[-1][1]
    assert (last["DriveMode"], last["LeftSpeed"], last["RightSpeed"]) == (STOP, 0.0, 0.0)
    # A ramp, not a timeout: the commanded speeds fell to zero before the last frame.
    driving = [sig for _t, sig in cmds if sig["DriveMode"] == DRIVE]
    assert driving and 0.0 < min(abs(s["LeftSpeed"]) for s in driving[-3:]) < SPEED
    with pytest.raises(ControlClientError):
        sil.status()
