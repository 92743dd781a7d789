"""The correction client's test rig: a real caster process on localhost, a base station
feeding it RTCM3, a pty standing in for the receiver, mowerd-ntrip as a process.

::

    RtcmSource (this process)  <- the caster connects to it as its input, takes RTCM3 from
    |  TCP, localhost             it and (str2str -b 1) relays what clients send upstream
    caster process: pygnssutils' gnssserver (NTRIP 1 or 2) or RTKLIB's str2str (NTRIP 1)
    |  TCP, localhost
    mowerd-ntrip process  ->  pty (Receiver: what reaches it; GGA written into it)

Every wait is a generous deadline on a condition (no wall-clock assertions).
"""

from __future__ import annotations

import contextlib
import functools
import json
import operator
import os
import pty
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from hil.plant.rtcm import station_stream

ROOT = Path(__file__).resolve().parents[1]
GNSSSERVER = str(Path(sys.executable).parent / "gnssserver")
STR2STR = shutil.which("str2str")
DEADLINE_S = 30.0
USER, PASSWORD = "mower", "s3cret-pw"  # no colon: str2str splits its URL at them


def wait_for(what: str, condition: Callable[[], Any], timeout: float = DEADLINE_S,
             log: Callable[[], str] = lambda: "") -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout} s: {what}\n{log()}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def gga(lat_min: float = 0.0) -> bytes:
    body = (f"GNGGA,101500.00,5200.{int(lat_min * 1e5):05d},N,00500.00000,E,4,12,0.7,45.0,M,"
            "47.0,M,1.0,0000")
    return f"${body}*{functools.reduce(operator.xor, body.encode(), 0):02X}\r\n".encode()


class RtcmSource:
    """A base station's stream served on a localhost TCP port: every connection (the
    caster's input) gets each next chunk, one per ``period_s``; ``sent`` is the whole
    stream so far, ``upstream`` what came back over any connection (relayed GGA)."""

    def __init__(self, period_s: float = 0.1) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = int(self.listener.getsockname()[1])
        self.period_s = period_s
        self.sent = bytearray()
        self.frame_starts: set[int] = set()
        self.upstream = bytearray()
        self.conns: list[socket.socket] = []
        self.accepted = 0
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.paused = threading.Event()  # set: the base station sends nothing
        self.threads = [threading.Thread(target=f, daemon=True)
                        for f in (self._accept, self._feed)]
        for t in self.threads:
            t.start()

    def _accept(self) -> None:
        self.listener.settimeout(0.2)
        while not self.stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setblocking(False)
            with self.lock:
                self.conns.append(conn)
                self.accepted += 1

    def _feed(self) -> None:
        chunks = station_stream(100_000)
        while not self.stop.wait(self.period_s):
            if self.paused.is_set():
                continue
            chunk = next(chunks)
            with self.lock:
                offset = 0
                while offset < len(chunk):  # the frame starts, for byte-exact checks
                    self.frame_starts.add(len(self.sent) + offset)
                    offset += (((chunk[offset + 1] & 0x03) << 8) | chunk[offset + 2]) + 6
                self.sent += chunk
                for conn in list(self.conns):
                    try:
                        conn.sendall(chunk)
                        with contextlib.suppress(BlockingIOError):
                            self.upstream += conn.recv(65536)
                    except OSError:
                        self.conns.remove(conn)
                        conn.close()

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=5)
        self.listener.close()
        with self.lock:
            for conn in self.conns:
                conn.close()


class Caster:
    """A caster process on ``port`` fed by ``source``: ``kind`` "gnssserver" (pygnssutils,
    mount point ``pygnssutils``, NTRIP ``version`` 1.0 or 2.0) or "str2str" (RTKLIB,
    NTRIP 1, mount point ``MNT`` whose STR record asks for NMEA, client data relayed back
    to the source)."""

    def __init__(self, kind: str, source: RtcmSource, port: int, tmp: Path, *,
                 version: str = "2.0", user: str = USER, password: str = PASSWORD) -> None:
        self.kind, self.source, self.port, self.tmp = kind, source, port, tmp
        self.version, self.user, self.password = version, user, password
        self.mountpoint = "pygnssutils" if kind == "gnssserver" else "MNT"
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    def start(self) -> None:
        self.starts += 1
        log = open(self.tmp / f"caster-{self.starts}.log", "wb")  # noqa: SIM115
        if self.kind == "gnssserver":
            cmd = [GNSSSERVER, "--socket", f"127.0.0.1:{self.source.port}", "--ntripmode", "1",
                   "--hostip", "127.0.0.1", "--outport", str(self.port), "--ntripversion",
                   self.version, "--ntripuser", self.user, "--ntrippassword", self.password,
                   "--protfilter", "4", "--verbosity", "1"]
        else:
            assert STR2STR is not None
            table = "Test;RTCM 3.3;1005(5),1074(1),1094(1);2;GPS+GAL;TEST;NLD;52.00;5.00;1;0;" \
                    "sim;none;B;N;2400;none"  # the 10th field, 1: send NMEA
            cmd = [STR2STR, "-in", f"tcpcli://127.0.0.1:{self.source.port}", "-out",
                   f"ntripc://{self.user}:{self.password}@:{self.port}/{self.mountpoint}:{table}",
                   "-b", "1"]
        connections = self.source.accepted
        self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        wait_for("the caster connects to the source",
                 lambda: self.source.accepted > connections or self.proc is None
                 or self.proc.poll() is not None, log=self.log)
        assert self.proc.poll() is None, self.log()

        def listening() -> bool:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
            except OSError:
                return False
            return True

        wait_for("the caster listens", listening, log=self.log)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        self.proc = None

    def log(self) -> str:
        return "\n".join(p.read_text(errors="replace")[-2000:]
                         for p in sorted(self.tmp.glob("caster-*.log")))


class Receiver:
    """The pty the client writes RTCM3 into; ``got`` is what arrived.  ``send_gga``: the
    receiver's NMEA output on that port (written every ``gga_period_s``)."""

    def __init__(self, send_gga: bytes | None = None, gga_period_s: float = 0.2) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.link = os.ttyname(self.slave)
        self.got = bytearray()
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.gga, self.gga_period_s = send_gga, gga_period_s
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        import select

        next_gga = 0.0
        while not self.stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if ready:
                with contextlib.suppress(OSError), self.lock:
                    self.got += os.read(self.master, 65536)
            if self.gga is not None and time.monotonic() >= next_gga:
                next_gga = time.monotonic() + self.gga_period_s
                with contextlib.suppress(OSError):
                    os.write(self.master, self.gga)

    def snapshot(self) -> bytes:
        with self.lock:
            return bytes(self.got)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        os.close(self.master)
        os.close(self.slave)


class Client:
    """``python -m daemon.ntrip.main`` with a config and a credentials file in ``tmp``."""

    def __init__(self, tmp: Path, caster_port: int, mountpoint: str, receiver: str, *,
                 version: str = "2.0", gga: str = "auto", user: str = USER,
                 password: str = PASSWORD, credentials_mode: int = 0o600,
                 fixed: tuple[float, float] | None = None) -> None:
        self.tmp = tmp
        self.credentials = tmp / "ntrip-credentials"
        self.credentials.write_text(f"{user}:{password}\n")
        self.credentials.chmod(credentials_mode)
        self.state_file = tmp / "state.json"
        self.config = tmp / "ntrip.toml"
        fixed_lines = "" if fixed is None else \
            f"fixed_lat_deg = {fixed[0]}\nfixed_lon_deg = {fixed[1]}\n"
        self.config.write_text(f"""
[caster]
host = "127.0.0.1"
port = {caster_port}
mountpoint = "{mountpoint}"
version = "{version}"
credentials_file = "{self.credentials}"
connect_timeout_s = 5.0
data_timeout_s = 5.0
backoff_s = 0.2
backoff_max_s = 1.0

[gga]
send = "{gga}"
interval_s = 1.0
{fixed_lines}
[receiver]
port = "{receiver}"

[status]
state_file = "{self.state_file}"
publish_interval_s = 0.2
""")
        self.out = tmp / "client.out"
        self.err = tmp / "client.err"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "daemon.ntrip.main", "--config", str(self.config),
             "--log-json"], cwd=ROOT, stdout=open(self.out, "wb"),  # noqa: SIM115
            stderr=open(self.err, "wb"), start_new_session=True)  # noqa: SIM115

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        return self.proc.returncode

    def state(self) -> dict[str, Any]:
        try:
            return dict(json.loads(self.state_file.read_bytes()))
        except (OSError, ValueError):
            return {}

    def events(self) -> list[dict[str, Any]]:
        out = []
        for line in self.out.read_text(errors="replace").splitlines():
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
        return out

    def event(self, name: str) -> dict[str, Any] | None:
        return next((e for e in self.events() if e.get("event") == name), None)

    def log(self) -> str:
        return (f"--- client stdout\n{self.out.read_text(errors='replace')[-3000:]}\n"
                f"--- client stderr\n{self.err.read_text(errors='replace')[-2000:]}")


@contextlib.contextmanager
def rig(tmp: Path, kind: str, *, version: str = "2.0", client_version: str | None = None,
        caster_password: str = PASSWORD, send_gga: bytes | None = None,
        **client_options: Any) -> Iterator[tuple[RtcmSource, Caster, Receiver, Client]]:
    source = RtcmSource()
    caster = Caster(kind, source, free_port(), tmp, version=version, password=caster_password)
    receiver = Receiver(send_gga)
    client = Client(tmp, caster.port, caster.mountpoint, receiver.link,
                    version=client_version or version, **client_options)
    try:
        caster.start()
        client.start()
        yield source, caster, receiver, client
    finally:
        client.stop()
        caster.stop()
        receiver.close()
        source.close()


def delivered_exactly(source: RtcmSource, got: bytes) -> bool:
    """``got`` is a run of the source's stream, byte for byte, starting at a frame."""
    with source.lock:
        sent = bytes(source.sent)
        starts = set(source.frame_starts)
    at = sent.find(got)
    return bool(got) and at in starts
