"""Fault-and-flood benchmark: the loop's timing and a stop's latency while the control socket
and the GNSS line are flooded, side by side with the same run without the flood.

One process runs the real service (``daemon.service.daemon.run``, its control process as a child)
and the SIL plant on a python-can ``virtual`` bus, NMEA through a pty, in real time.  The
machine follows a straight row; every ``--cycle`` seconds a ``stop`` is sent and the run is
started again.  In the flood run, separate processes (so that they do not share the loop's
GIL) hammer the control socket for the whole window:

* a client pipelining ``status`` lines (and reading the replies),
* slow clients (requests sent, replies read a line per second),
* 8 clients dribbling one byte per second (the idle limit counts from the last line),
* the largest legal uploads back to back (a straight row across 95 % of the working
  area at the closest point spacing allowed, within ``files.max_upload_bytes``),
* ``paths`` with many stored paths (valid and invalid ones),
* 10 MB lines: junk, and valid JSON padded to 10 MB,

and junk is mixed into the GNSS line at the serial line rate.  Measured per run:

* longest loop iteration: wall-clock time from the period's scheduled start to its last
  frame sent (``Service.iterations``, so GIL waits and late wake-ups count);
* period jitter p99: |TRACK_CMD interval - period| at the bus;
* largest gap between ``WATCHDOG=1`` datagrams (``WATCHDOG_USEC`` = 2 s as in the unit);
* stop latency: from the client's send to the first TRACK_CMD of the stop ramp (both
  tracks slower than the frame before by half a period's deceleration) or mode STOP;
* the largest gap between GNSS fixes the loop received (the plant sends one every 100 ms).

Beside them, references from outside mowerd in the same run: host stalls (a SCHED_FIFO
probe process pinned to each CPU; the figures are given again on the iterations and stops
that no stall overlapped), the steal time the kernel counted in the window (the time the
hypervisor did not run a vCPU that wanted to run), and the kernel's tty delivery delay (a
probe process timing its own pty), which bounds how fresh any GNSS byte can be.

Usage: ``python benchmarks/fault_flood.py [--window 30] [--cycle 5] [--gnss-junk random]``
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import fcntl
import itertools
import json
import math
import multiprocessing as mp
import os
import queue
import random
import socket
import sys
import tempfile
import threading
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any
from unittest import mock

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from vcan.silproc import straight_path  # noqa: E402

from daemon.config import load_config  # noqa: E402
from daemon.config_docs import EXAMPLES, sil_toml  # noqa: E402
from daemon.service.control_socket import ControlClientError, send_request  # noqa: E402
from daemon.service.daemon import Service, run  # noqa: E402
from dbc import load_database  # noqa: E402
from drivers.values import GnssFix  # noqa: E402
from hil.live import NotifyListener, sil_overrides  # noqa: E402
from hil.plant import wires  # noqa: E402
from hil.plant.__main__ import build_parser  # noqa: E402
from hil.plant.__main__ import run as run_plant  # noqa: E402

TRACK_CMD = 0x100
LINE_RATE_BPS = 115200 // 10  # bytes per second of a 115200-baud serial line
BIG_LINE = 10_000_000
HOST_STALL_S = 0.005  # a FIFO probe's wake-up this late: the machine stalled, not mowerd
FLOOD_NICE = 0  # the flooding clients' niceness (--flood-nice); 0: level with mowerd
# as on the mower: the field example's loop scheduling
FIELD = EXAMPLES["field-g33.toml"].values
REALTIME_PRIORITY = FIELD["loop.realtime_priority"][0]
GIL_SWITCH_INTERVAL_S = FIELD["loop.gil_switch_interval_s"][0]


# ------------------------------------------------------------------ flood processes


def _connect(path: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(5.0)
    sock.connect(path)
    return sock


def _until(stop: Any, fn: Any) -> None:
    """Repeat ``fn`` until the window ends; a refused or dropped connection is part of it."""
    os.nice(int(os.environ.get("MOWERD_FLOOD_NICE", FLOOD_NICE)))
    while not stop.is_set():
        with contextlib.suppress(OSError, ValueError):
            fn()
        time.sleep(0.01)


def flood_pipeline(path: str, stop: Any) -> None:
    def once() -> None:
        with _connect(path) as sock, sock.makefile("rb") as reader:
            sock.sendall(b'{"cmd":"status"}\n' * 3000)
            for _ in range(3000):
                if not reader.readline() or stop.is_set():
                    return
    _until(stop, once)


def flood_slow(path: str, stop: Any) -> None:
    def once() -> None:
        with _connect(path) as sock, sock.makefile("rb") as reader:
            sock.sendall(b'{"cmd":"paths"}\n{"cmd":"status"}\n' * 20)
            while not stop.is_set() and reader.readline():
                time.sleep(1.0)
    _until(stop, once)


def flood_dribble(path: str, stop: Any) -> None:
    def once() -> None:
        socks = [_connect(path) for _ in range(8)]
        try:
            while not stop.is_set():
                for sock in socks:
                    sock.send(b" ")
                time.sleep(1.0)
        finally:
            for sock in socks:
                sock.close()
    _until(stop, once)


def flood_upload(path: str, stop: Any, length_m: float, spacing_m: float) -> None:
    bodies = [base64.b64encode(straight_path(length_m, name=f"max-{n}", spacing_m=spacing_m))
              for n in range(3)]
    n = 0

    def once() -> None:
        nonlocal n
        n += 1  # three files in turn: each upload is parsed and validated again
        body = bodies[n % len(bodies)]
        reply = send_request(path, {"cmd": "upload", "data_b64": body.decode()},
                             timeout_s=60.0)
        if not reply["ok"]:
            print(f"fault_flood: upload refused: {reply['error']}", file=sys.stderr)
    _until(stop, once)


def flood_paths(path: str, stop: Any) -> None:
    _until(stop, lambda: send_request(path, {"cmd": "paths"}, timeout_s=30.0))


def flood_big_lines(path: str, stop: Any) -> None:
    junk = bytes(random.Random(1).getrandbits(8) for _ in range(4096)).replace(b"\n", b" ")
    junk_line = junk * (BIG_LINE // len(junk)) + b"\n"
    padded = json.dumps({"cmd": "status", "pad": "x" * (BIG_LINE - 40)}).encode() + b"\n"

    def once() -> None:
        for line in (junk_line, padded):
            with _connect(path) as sock, sock.makefile("rb") as reader:
                sock.sendall(line)
                reader.readline()
    _until(stop, once)


# ------------------------------------------------------------------ the host


def host_probe(priority: int, cpu: int, stop: Any, out: Any, ready: Any) -> None:
    """The machine's own hiccups on one CPU, as a reference measured in the same run: a
    process of its own (no GIL shared with anything) pinned to ``cpu``, at SCHED_FIFO one
    above the loop, sleeping 1 ms at a time.  A wake-up more than ``HOST_STALL_S`` late is a
    stall no software in this machine caused (on this shared VM: the host not running that
    vCPU; one vCPU may stall while the other runs, so each CPU has its own probe); sent as
    (end, length)."""
    os.sched_setaffinity(0, {cpu})
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority + 1))
    ready.release()
    stalls = []
    while not stop.is_set():
        due = time.monotonic() + 0.001
        time.sleep(0.001)
        now = time.monotonic()
        if now - due > HOST_STALL_S:
            stalls.append((now, now - due + 0.001))
    _ordinary()
    out.put(stalls)


def _ordinary() -> None:
    """A probe back to normal scheduling before it reports and exits: its teardown at
    SCHED_FIFO above the loop would hold that CPU from the loop."""
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def tty_probe(priority: int, stop: Any, out: Any, ready: Any) -> None:
    """The kernel's tty delivery delay, as the GNSS bytes see it: every 100 ms a line is
    written into a pty of its own (at the plant's priority, one below the loop) and timed
    until the slave's line discipline holds it (``TIOCINQ``).  The flip-buffer work that
    moves it runs in a kworker at normal priority (see docs/service.md); sent as the list
    of delays."""
    import pty
    import termios
    import tty

    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, priority - 1)))
    master, slave = pty.openpty()
    tty.setraw(slave)
    ready.release()
    delays = []
    while not stop.is_set():
        os.write(master, b"$GNGGA,probe*00\r\n")
        t0 = time.monotonic()
        while not int.from_bytes(fcntl.ioctl(slave, termios.TIOCINQ, bytes(4)), "little"):
            time.sleep(0.0005)
        delays.append(time.monotonic() - t0)
        os.read(slave, 4096)
        time.sleep(0.1)
    _ordinary()
    out.put(delays)


def host_steal_s() -> float:
    """The time the hypervisor ran something else while one of this machine's vCPUs wanted
    to run ("steal" in /proc/stat, all CPUs together): the kernel's own account of the
    host stalls the probes see.  NaN where there is no such line."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def _overlaps(start: float, end: float, stalls: list[tuple[float, float]]) -> bool:
    return any(t - length < end and start < t for t, length in stalls)


# ------------------------------------------------------------------ the run


class GnssJunk:
    """Mixes junk into the plant's NMEA pty at the serial line rate (when switched on)."""

    def __init__(self, kind: str):
        self.on = False
        self.kind = kind
        self._last = time.monotonic()
        self._rng = random.Random(7)
        self.bytes = 0
        original = wires.NmeaPty.write
        junk = self

        def write(pty: wires.NmeaPty, data: bytes) -> None:
            original(pty, data)
            now = time.monotonic()
            n, junk._last = int((now - junk._last) * LINE_RATE_BPS), now
            if junk.on and n > 0:
                original(pty, junk.make(n))
                junk.bytes += n

        mock.patch.object(wires.NmeaPty, "write", write).start()  # for the rest of the run

    def make(self, n: int) -> bytes:
        if self.kind == "rtcm":
            return (b"\xd3\x03" * n)[:n]
        raw = bytes(self._rng.getrandbits(8) for _ in range(n))
        return raw.replace(b"\xd3", b"\x00").replace(b"$", b"#")  # random, not RTCM-framed


def _max_upload(files: Any) -> tuple[float, float]:
    """(length, spacing) of the largest legal straight path: it spans 95 % of the working
    area's radius, with points as close as allowed, unless that file would exceed ~97 % of
    the upload limit (then further apart)."""
    length = 0.95 * files.working_radius_m
    spacing = files.min_point_spacing_m * 1.001  # rounding must not bring two closer
    for _ in range(3):  # the digits per point vary with the spacing: converge on it
        size = len(straight_path(length, name="max-0", spacing_m=spacing))
        if size <= files.max_upload_bytes * 0.97:
            break
        spacing *= size / (files.max_upload_bytes * 0.97)
    return length, spacing


def _sil_config(tmp: Path, channel: str, pty: Path, args: argparse.Namespace) -> Any:
    config = tmp / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(
        tmp, interface="virtual", channel=channel, gnss_port=pty,
        files={"max_stored_paths": 20}, telemetry={"enabled": True},  # as deployed
        loop={"realtime_priority": args.realtime_priority,
              "gil_switch_interval_s": args.gil_switch_interval})))
    return config, load_config(config)


def _row_from_here(ask: Any, pose: Any, n: int) -> None:
    """Upload and select a row that starts where the machine stands, along its heading
    (retried while the flood holds every client slot)."""
    row = straight_path(60.0, start=(pose.e, pose.n), heading_rad=pose.heading,
                        name=f"row-{n}")
    body = base64.b64encode(row).decode()
    reply: dict[str, Any] = {"error": "no reply"}
    for _ in range(300):
        with contextlib.suppress(ControlClientError):  # queued behind the flood's uploads
            reply = ask(cmd="upload", data_b64=body, select=True)
            if reply["ok"]:
                return
        time.sleep(0.1)
    raise RuntimeError(f"the next row was refused: {reply['error']}")


def _store_paths(ask: Any, tmp: Path) -> None:
    """Many stored paths for `paths`, some no longer valid."""
    for i in range(40):
        ask(cmd="upload", data_b64=base64.b64encode(straight_path(5.0 + i, name=f"p{i}"))
            .decode())
    for i in range(5):
        bad = tmp / "state" / "paths" / f"{i:016x}.json"
        bad.write_bytes(b"{not a path")


def _start_flood(sock_path: str, upload: tuple[float, float], stop: Any) -> list[Any]:
    ctx = mp.get_context("spawn")
    procs = []
    for target, extra in ((flood_pipeline, ()), (flood_slow, ()), (flood_dribble, ()),
                          (flood_upload, upload), (flood_paths, ()),
                          (flood_big_lines, ())):
        proc = ctx.Process(target=target, args=(sock_path, stop, *extra), daemon=True)
        proc.start()
        procs.append(proc)
    return procs


def _end_flood(procs: list[Any], stop: Any) -> None:
    stop.set()
    for proc in procs:
        proc.join(10.0)
        if proc.is_alive():
            proc.kill()


def control_run(flood: bool, args: argparse.Namespace) -> dict[str, Any]:
    """``--control-only``: the control process alone, this script playing the loop's end of
    its link (polling every 0.5 ms, answering at once).  A stop every 0.5 s from a new
    connection; its latency is from the client's send to the loop end's receipt."""
    from daemon.service.control_process import ControlLink
    from daemon.service.control_socket import bind_control_socket
    from daemon.service.logs import get_logger

    tmp = Path(tempfile.mkdtemp(prefix="mowerd-control-flood-"))
    _, cfg = _sil_config(tmp, "unused", tmp / "unused.pty", args)
    (tmp / "state" / "paths").mkdir(parents=True, exist_ok=True)
    link = ControlLink(bind_control_socket(cfg.files.control_socket),
                       log=get_logger("fault_flood"))
    link.start(cfg, load_active=False)
    link.wait_ready()
    status = {"ok": True, "state": "IDLE", "fix_lat_lon": None, "active_path_id": None,
              "control": {}}
    seen: list[float] = []
    done = threading.Event()

    def loop_end() -> None:
        next_publish = 0.0
        while not done.is_set():
            now = time.monotonic()
            for request in link.poll(now):
                if request.arg == "stop":
                    seen.append(time.monotonic())
                link.reply(request.rid, {"ok": True, "state": "IDLE"})
            if now >= next_publish:
                link.publish(status, now)
                next_publish = now + 0.1
            link.flush()
            time.sleep(0.0005)

    thread = threading.Thread(target=loop_end, daemon=True)
    thread.start()
    sock_path = str(cfg.files.control_socket)

    def ask(**request: Any) -> dict[str, Any]:
        return send_request(sock_path, request, timeout_s=30.0)

    while not ask(cmd="status")["ok"]:
        time.sleep(0.05)
    _store_paths(ask, tmp)
    stop_flood = mp.get_context("spawn").Event()
    procs = _start_flood(sock_path, _max_upload(cfg.files), stop_flood) if flood else []
    time.sleep(2.0 if flood else 0.0)
    latencies: list[float] = []
    start = time.monotonic()
    while time.monotonic() - start < args.window:
        before = len(seen)
        with _connect(sock_path) as sock:
            sock.settimeout(30.0)
            t_send = time.monotonic()
            sock.sendall(b'{"cmd":"stop"}\n')
            with sock.makefile("rb") as reader:
                reader.readline()
        if len(seen) > before:
            latencies.append(seen[before] - t_send)
        time.sleep(0.5)
    _end_flood(procs, stop_flood)  # first: with the table full a status is refused
    worker = ask(cmd="status").get("control", {}).get("worker")
    cpu = sum(_cpu_s(pid) for pid in (link.pid, worker and worker["pid"]) if pid)
    done.set()
    thread.join(5.0)
    link.close()
    return {"stop_max": max(latencies, default=math.nan),
            "stop_p99": _pct(sorted(latencies), 0.99),
            "stop_p50": _pct(sorted(latencies), 0.5), "stops": len(latencies),
            "worker_jobs": worker["jobs"] if worker else "-",
            "control_cpu_s": round(cpu, 2)}


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _as_hardware(loop_priority: int, *plant_args: Any) -> None:
    """The plant thread: the machine's hardware, which shares the loop's GIL only because
    python-can's ``virtual`` bus is in-process.  With a real-time loop it runs SCHED_FIFO
    one below it: a plant thread preempted by the flood while it holds the GIL would
    delay the loop, which the mower's motor controller and receiver never do."""
    if loop_priority > 1:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(loop_priority - 1))
    run_plant(*plant_args)


def _as_observer(loop_priority: int) -> None:
    """This script's own threads (the client that starts and stops, the watchdog collector):
    other processes on the mower, in this one only to see the loop's frames as it sends
    them.  At normal priority the flood preempts them, and one preempted while it holds the
    GIL stalls the loop for a time slice of the flood (iterations of 40-70 ms, at 1-2 ms of
    loop CPU).  With a real-time loop they run SCHED_FIFO two below it, so that they give
    the GIL back within the switch interval as a real client never needs to;
    ``SCHED_RESET_ON_FORK``: threads and processes they start (the service's, the flood's)
    start at normal priority."""
    if loop_priority > 2:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                              os.sched_param(loop_priority - 2))


def one_run(flood: bool, args: argparse.Namespace, junk: GnssJunk) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="mowerd-flood-"))
    channel = f"flood-{uuid.uuid4().hex}"
    pty = tmp / "gnss.pty"
    notify = NotifyListener(tmp / "notify.sock",
                            on_start=lambda: _as_observer(args.realtime_priority))
    os.environ.update(NOTIFY_SOCKET=str(tmp / "notify.sock"), WATCHDOG_USEC="2000000",
                      WATCHDOG_PID=str(os.getpid()))
    plant_stop = threading.Event()
    plant_args = build_parser().parse_args([
        "--can-interface", "virtual", "--can-channel", channel, "--nmea-pty", str(pty),
        "--hdt", "--seed", "5"])
    plant = threading.Thread(target=_as_hardware, args=(args.realtime_priority, plant_args,
                                                        queue.Queue(), plant_stop), daemon=True)
    plant.start()
    while not pty.exists():
        time.sleep(0.01)
    config, cfg = _sil_config(tmp, channel, pty, args)
    # before the service runs: this process's threads share the loop's GIL, and encoding
    # the largest path holds it in one C call for hundreds of milliseconds
    upload = _max_upload(cfg.files)
    service = Service(cfg, config_path=str(config))
    thread = threading.Thread(target=lambda: run(cfg, service=service), daemon=True)
    thread.start()
    sock_path = str(tmp / "control.sock")
    while not (tmp / "control.sock").exists() or service.bus is None:
        time.sleep(0.01)
    sent: deque[tuple[float, bytes]] = deque()
    spans: deque[tuple[float, float]] = deque()  # (scheduled period start, TRACK_CMD sent)
    bus = service.bus
    original_send = bus.send

    def send(msg: Any, now: float) -> bool:  # the loop's own send: the time it hit the bus
        ok = original_send(msg, now)
        if msg.arbitration_id == TRACK_CMD:
            t = time.monotonic()
            sent.append((t, bytes(msg.data)))
            rk = service.rk  # the period this frame belongs to began one period before the next
            spans.append((t if rk is None else min(rk.next_deadline - rk.period, t), t))
        return ok

    bus.send = send  # type: ignore[method-assign]
    fixes: list[float] = []  # when the loop received each GGA position
    gnss = service.reader
    assert gnss is not None
    original_poll = gnss.poll

    def poll(now: float) -> list[Any]:
        records = original_poll(now)
        if any(isinstance(rec, GnssFix) for rec in records):
            fixes.append(time.monotonic())
        return records

    gnss.poll = poll  # type: ignore[method-assign]

    def ask(**request: Any) -> dict[str, Any]:
        return send_request(sock_path, request, timeout_s=10.0)

    def wait(what: str, cond: Any, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                core = service.core
                raise RuntimeError(f"timed out waiting for {what}: state "
                                   f"{core.sm.state.name if core else None}, "
                                   f"{core.status()['reasons'] if core else ''}")
            time.sleep(0.05)

    def state() -> str:
        return service.core.sm.state.name if service.core is not None else "?"

    def latched_fault() -> str:
        code = service.core.sm.fault_code if service.core is not None else None
        return code.name if code is not None else "?"

    wait("a fix", lambda: (s := ask(cmd="status"))["fix_quality"] == 4
         and not s["active_conditions"])
    _store_paths(ask, tmp)
    assert ask(cmd="upload", data_b64=base64.b64encode(straight_path(60.0)).decode(),
               select=True)["ok"]

    stop_flood = mp.get_context("spawn").Event()
    procs = _start_flood(sock_path, upload, stop_flood) if flood else []
    if flood:
        junk.on = True
        time.sleep(2.0)  # the flood is under way before measuring
    stop_spans: list[tuple[float, float]] = []  # (send, effect) of each stop
    latencies: list[float] = []
    period = 1.0 / cfg.loop.rate_hz
    decel = cfg.vehicle.max_decel_mps2
    db = load_database()
    spawn = mp.get_context("spawn")
    probe_stop, probe_out, tty_out = spawn.Event(), spawn.Queue(), spawn.Queue()
    ready = spawn.Semaphore(0)
    probes = [spawn.Process(target=host_probe, daemon=True,
                            args=(args.realtime_priority, cpu, probe_stop, probe_out, ready))
              for cpu in sorted(os.sched_getaffinity(0))]
    probes.append(spawn.Process(target=tty_probe, daemon=True,
                                args=(args.realtime_priority, probe_stop, tty_out, ready)))
    for probe in probes:
        probe.start()
    for _ in probes:  # every probe runs before the window opens
        if not ready.acquire(timeout=60.0):
            raise RuntimeError("a probe process did not start")
    time.sleep(0.5)
    window_start = time.monotonic()
    steal_start = host_steal_s()
    service.iterations = deque(maxlen=None)  # every iteration of the window
    pings_before = len(notify.arrivals("WATCHDOG=1"))
    sent_before = len(sent)
    refusals = 0
    faults: list[str] = []
    rows = itertools.count()
    while time.monotonic() - window_start < args.window:
        if state() == "IDLE" and latencies:
            # `start` engages a path near its beginning: a new row from here
            assert service.core is not None
            _row_from_here(ask, service.core.estimator.pose, next(rows))
        reply = ask(cmd="start")
        if not reply["ok"]:
            refusals += 1
            time.sleep(0.5)
            continue
        wait("FOLLOWING", lambda: state() in ("FOLLOWING", "FAULT"))
        if state() == "FAULT":  # e.g. an input timeout: named in the table, then reset
            faults.append(latched_fault())
            ask(cmd="reset")
            continue
        time.sleep(args.cycle)
        mark = len(sent)
        with _connect(sock_path) as sock:  # the stop, timed from its send
            t_send = time.monotonic()
            sock.sendall(b'{"cmd":"stop"}\n')
            with sock.makefile("rb") as reader:
                stop_reply = json.loads(reader.readline())
        if not stop_reply["ok"] and state() == "FAULT":  # faulted before the stop: no sample
            faults.append(latched_fault())
            ask(cmd="reset")
            continue
        wait("the stop", lambda: state() not in ("ARMED", "FOLLOWING", "PAUSED"))
        if state() == "FAULT":
            faults.append(latched_fault())
            ask(cmd="reset")
        frames = list(sent)[mark - 1:]
        latencies.append(_stop_latency(frames, t_send, db, period * decel / 2) - t_send)
        stop_spans.append((t_send, t_send + latencies[-1]))
    window_end = time.monotonic()
    steal = host_steal_s() - steal_start
    iterations = list(service.iterations)
    probe_stop.set()
    stalls = [st for _ in probes[:-1] for st in probe_out.get(timeout=30.0)
              if window_start <= st[0] <= window_end]
    tty_delays = tty_out.get(timeout=30.0)
    for probe in probes:
        probe.join(10.0)
    clear = [end - start for start, end in list(spans)  # (the recorder still appends)
             if window_start <= start and end <= window_end
             and not _overlaps(start, end, stalls)]
    stamps = [t for t, _ in list(sent)[sent_before:] if t <= window_end]
    pings = notify.arrivals("WATCHDOG=1")
    window_pings = [pings[pings_before - 1] if pings_before else window_start,
                    *pings[pings_before:], window_end]
    _end_flood(procs, stop_flood)
    junk.on = False
    status = ask(cmd="status")
    service.flags.stop = True
    thread.join(30.0)
    plant_stop.set()
    plant.join(30.0)
    notify.close()
    intervals = [b - a for a, b in itertools.pairwise(stamps)]
    jitter = sorted(abs(i - period) for i in intervals)
    return {
        "iter_max": max(iterations), "iter_p99": _pct(sorted(iterations), 0.99),
        "jitter_p99": _pct(jitter, 0.99),
        "wd_gap": max(b - a for a, b in itertools.pairwise(window_pings)),
        "stop_max": max(latencies, default=math.nan),
        "stop_p50": _pct(sorted(latencies), 0.5), "stops": len(latencies),
        "stop_max_clear": max((b - a for a, b in stop_spans if not _overlaps(a, b, stalls)),
                              default=math.nan),
        "iterations": len(iterations), "refused_starts": refusals,
        "faults": ",".join(faults) or "none", "overruns": status["loop"]["overruns"],
        "control_restarts": status["control"]["starts"] - 1,
        "worker_restarts": status["control"]["worker"]["starts"] - 1,
        "gnss_junk_bytes": junk.bytes,
        "fix_gap": max((b - a for a, b in itertools.pairwise(
            [t for t in fixes if window_start <= t <= window_end])), default=math.nan),
        "tty_delay_max": max(tty_delays, default=math.nan),
        "scheduling": _scheduling(status["loop"]["scheduling"]),
        "host_stall_max": max((length for _, length in stalls), default=0.0),
        "host_stalls": len(stalls), "iter_max_clear": max(clear, default=math.nan),
        "host_steal": steal,
    }


def _scheduling(s: dict[str, Any]) -> str:
    return f"{s['policy']} {s['priority']}" + (f" ({s['error']})" if s["error"] else "")


def _stop_latency(frames: list[tuple[float, bytes]], t_send: float, db: Any,
                  drop: float) -> float:
    """Time of the first TRACK_CMD after ``t_send`` that is the stop ramp or mode STOP."""
    prev = None
    for t, data in frames:
        sig = db.decode_message(TRACK_CMD, data, decode_choices=False)
        left, right, mode = sig["LeftSpeed"], sig["RightSpeed"], sig["DriveMode"]
        if t > t_send and prev is not None and (
                mode != prev[2] or (left < prev[0] - drop and right < prev[1] - drop)):
            return t
        prev = (left, right, mode)
    return math.nan


def _pct(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    return values[min(len(values) - 1, round(q * (len(values) - 1)))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=30.0, help="measured seconds per run")
    ap.add_argument("--cycle", type=float, default=4.0, help="seconds FOLLOWING per stop")
    ap.add_argument("--gnss-junk", choices=("random", "rtcm"), default="random",
                    help="junk mixed into the GNSS line during the flood (rtcm: \\xd3\\x03...)")
    ap.add_argument("--flood-nice", type=int, default=FLOOD_NICE,
                    help="niceness of the flooding clients (0: the same as mowerd)")
    ap.add_argument("--control-only", action="store_true",
                    help="the control process alone, this script playing the loop's end:"
                    " the stop latency to the loop's end of the link, a stop every 0.5 s")
    ap.add_argument("--realtime-priority", type=int, default=REALTIME_PRIORITY,
                    help="loop.realtime_priority of the service (0: normal scheduling; the "
                         "default is the field example's)")
    ap.add_argument("--gil-switch-interval", type=float, default=GIL_SWITCH_INTERVAL_S,
                    help="loop.gil_switch_interval_s of the service (default: the field "
                         "example's)")
    args = ap.parse_args(argv)
    os.environ["MOWERD_FLOOD_NICE"] = str(args.flood_nice)  # for the spawned clients
    from daemon.service.logs import configure_logging

    configure_logging("warning", True)
    if args.control_only:
        return control_main(args)
    junk = GnssJunk(args.gnss_junk)
    _as_observer(args.realtime_priority)
    quiet = one_run(False, args, junk)
    loud = one_run(True, args, junk)
    period_ms = 20.0
    print(f"mowerd fault-and-flood benchmark, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f}; {args.window:g} s window per run, a stop every "
          f"{args.cycle:g} s; GNSS junk: {args.gnss_junk} at {LINE_RATE_BPS} B/s; flooding "
          f"clients at nice {args.flood_nice}; loop scheduling {quiet['scheduling']}, GIL switch "
          f"interval {args.gil_switch_interval * 1e3:g} ms\n")
    print("| figure | no flood | flood | flood / no flood |")
    print("|---|---:|---:|---:|")
    rows = [("longest loop iteration ms", "iter_max", 1e3),
            ("loop iteration p99 ms", "iter_p99", 1e3),
            ("period jitter p99 ms (bus)", "jitter_p99", 1e3),
            ("largest watchdog gap s", "wd_gap", 1.0),
            ("stop latency max ms", "stop_max", 1e3),
            ("stop latency p50 ms", "stop_p50", 1e3),
            ("host stall max ms (a FIFO probe per CPU)", "host_stall_max", 1e3),
            ("host steal time in the window ms (/proc/stat, all CPUs)", "host_steal", 1e3),
            ("longest iteration clear of host stalls ms", "iter_max_clear", 1e3),
            ("stop latency max clear of host stalls ms", "stop_max_clear", 1e3),
            ("largest gap between GNSS fixes received ms", "fix_gap", 1e3),
            ("tty delivery delay max ms (pty probe process)", "tty_delay_max", 1e3)]
    for label, key, scale in rows:
        a, b = quiet[key] * scale, loud[key] * scale
        print(f"| {label} | {a:.2f} | {b:.2f} | {b / a if a else math.nan:.2f} |")
    for key in ("stops", "iterations", "overruns", "refused_starts", "control_restarts",
                "worker_restarts", "gnss_junk_bytes", "host_stalls", "faults"):
        print(f"| {key} | {quiet[key]} | {loud[key]} | |")
    def met(stop: str, iteration: str) -> str:
        ok = (loud[stop] <= 0.1 and loud[iteration] * 1e3 < period_ms
              and loud[iteration] <= 2 * quiet[iteration])
        return "met" if ok else "NOT met"

    print(f"\ntargets (stop <= 100 ms in the flood; longest iteration < the period and <= 2x "
          f"the no-flood run): {met('stop_max', 'iter_max')}")
    print(f"the same on the iterations that no host stall overlapped ({quiet['host_stalls']} / "
          f"{loud['host_stalls']} stalls of more than {HOST_STALL_S * 1e3:g} ms seen by the "
          f"probe): {met('stop_max_clear', 'iter_max_clear')}")
    return 0


def control_main(args: argparse.Namespace) -> int:
    quiet = control_run(False, args)
    loud = control_run(True, args)
    print(f"mowerd control plane under the flood, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f}; {args.window:g} s window per run, a stop every 0.5 s;"
          f" flooding clients at nice {args.flood_nice}\n")
    print("| figure | no flood | flood | flood / no flood |")
    print("|---|---:|---:|---:|")
    for label, key in (("stop to the loop's end max ms", "stop_max"),
                       ("stop to the loop's end p99 ms", "stop_p99"),
                       ("stop to the loop's end p50 ms", "stop_p50")):
        a, b = quiet[key] * 1e3, loud[key] * 1e3
        print(f"| {label} | {a:.2f} | {b:.2f} | {b / a if a else math.nan:.2f} |")
    for key in ("stops", "worker_jobs", "control_cpu_s"):
        print(f"| {key} | {quiet[key]} | {loud[key]} | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
