"""NMEA-in -> TRACK_CMD-out latency of the real mowerd process over SocketCAN vcan0.

    make bench-vcan                       # in the vcan0 VM (or directly where vcan0 exists)
    python benchmarks/latency_vcan.py --epochs 5000 --rates 50,100

For each loop rate a ``mowerd --config`` process runs with the SIL config (IDLE:
it sends TRACK_CMD every period whatever the input).  This script plays the
receiver side of the plant: the plant's GNSS model (hil.plant.gnss) renders a GGA
per epoch at ``--gnss-hz`` (50 Hz, so 5,000 epochs take 100 s) and writes it
into the pty mowerd reads, noting the wall time after each write.  A socketcan
listener on vcan0 notes every TRACK_CMD with its kernel receive timestamp (same
machine, same clock).  Latency of an epoch = first TRACK_CMD after its write.

mowerd's loop is periodic (absolute deadlines); it does not wake up on GNSS
input, so this latency is the wait for the next period plus the period's work
(read, parse, estimate, control, encode, send).  The daemon-internal read->send
bound is the loop's work time (from mowerd's status).  Reference: one vcan0
send -> receive hop, measured in the same run.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the SIL config writer shared with the tests

from vcan.silproc import BusListener, socket_capable_dir  # noqa: E402

from daemon.config_docs import sil_toml  # noqa: E402
from daemon.service.control_socket import ControlClientError, send_request  # noqa: E402
from dbc import load_database  # noqa: E402
from drivers.e2e import E2ECodec  # noqa: E402
from hil.live import sil_overrides  # noqa: E402
from hil.plant.gnss import GnssParams, GnssReceiver  # noqa: E402
from hil.plant.noise import NormalStream  # noqa: E402
from hil.plant.wires import NmeaPty  # noqa: E402

TRACK_CMD = E2ECodec(load_database()).frame_id("TRACK_CMD")


def hop_reference(channel: str, n: int = 500) -> float:
    """Median vcan0 send -> receive time of one frame (kernel stamps are not used here:
    this is what a Python sender and receiver see), seconds."""
    with can.Bus(interface="socketcan", channel=channel) as tx, \
            can.Bus(interface="socketcan", channel=channel,
                    can_filters=[{"can_id": 0x7F0, "can_mask": 0x7FF}]) as rx:
        hops = []
        for _ in range(n):
            t0 = time.time()
            tx.send(can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False))
            msg = rx.recv(timeout=1.0)
            if msg is not None:
                hops.append(time.time() - t0)
    return float(np.median(hops))


def _wait(cond: Callable[[], object], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise SystemExit(f"latency_vcan: timed out waiting for {what}")
        time.sleep(0.1)


def measure(rate_hz: float, args: argparse.Namespace, slowdown: float, tmp: Path) -> dict:
    """One mowerd at ``rate_hz``; returns latency and jitter statistics (seconds)."""
    run_dir = tmp / f"rate-{rate_hz:g}"
    run_dir.mkdir()
    pty = NmeaPty(run_dir / "gnss.pty")
    config = run_dir / "mowerd.toml"
    config.write_text(sil_toml(sil_overrides(
        run_dir, interface="socketcan", channel=args.channel, gnss_port=run_dir / "gnss.pty",
        loop={"rate_hz": rate_hz, "overrun_streak_limit": 1000},
        telemetry={"enabled": False})))
    log = (run_dir / "mowerd.log").open("wb")
    mowerd = subprocess.Popen([sys.executable, "-m", "daemon.service.main", "--config", str(config),
                               "--log-json"], stdout=log, stderr=subprocess.STDOUT)
    listener = BusListener(args.channel, (TRACK_CMD,))
    sock = run_dir / "control.sock"
    try:
        _wait(lambda: len(listener.frames) > 10, 120 * slowdown, "mowerd's first TRACK_CMD")
        gnss = GnssReceiver(GnssParams(rate_hz=args.gnss_hz, latency_s=0.0, baud=921600,
                                       rmc=False, vtg=False, gst=False),
                            NormalStream(np.random.default_rng(1)))
        period = 1.0 / args.gnss_hz
        writes: list[float] = []
        t0 = time.monotonic()
        for k in range(args.epochs + args.warmup):
            deadline = t0 + (k + 1) * period
            time.sleep(max(0.0, deadline - time.monotonic()))
            data = b"".join(raw for _t, raw in gnss.epoch(k * period, 0, 0, 0, 0, 0, 0))
            pty.write(data)
            if k >= args.warmup:
                writes.append(time.time())
        time.sleep(0.2)
        try:
            status = send_request(sock, {"cmd": "status"}, timeout_s=10 * slowdown)
        except ControlClientError as exc:
            raise SystemExit(f"latency_vcan: mowerd status failed: {exc}") from exc
    finally:
        listener.close()
        mowerd.send_signal(signal.SIGTERM)
        mowerd.wait(30 * slowdown)
        pty.close()
    stamps = np.array(listener.stamps(TRACK_CMD))
    w = np.array(writes)
    idx = np.searchsorted(stamps, w, side="right")
    ok = idx < len(stamps)
    latency = stamps[idx[ok]] - w[ok]
    window = stamps[(stamps >= w[0]) & (stamps <= w[-1])]
    jitter = np.abs(np.diff(window) - 1.0 / rate_hz)
    loop = status["loop"]
    return {"rate_hz": rate_hz, "epochs": int(ok.sum()),
            "unread": pty.dropped_bytes, "gnss_bytes": status["gnss"].get("bytes_read", 0),
            "lat_p50": float(np.percentile(latency, 50)),
            "lat_p99": float(np.percentile(latency, 99)),
            "lat_max": float(latency.max()),
            "jitter_p99": float(np.percentile(jitter, 99)),
            "rk_jitter_p99": loop["jitter_p99_s"], "work_p50": loop["work_p50_s"],
            "work_p99": loop["work_p99_s"], "overruns": loop["overruns"],
            "frames": loop["frames"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=5000)
    ap.add_argument("--warmup", type=int, default=100, help="epochs written before measuring")
    ap.add_argument("--gnss-hz", type=float, default=50.0)
    ap.add_argument("--rates", default="50", help="mowerd loop rates to measure, Hz")
    ap.add_argument("--channel", default=os.environ.get("MOWERD_VCAN_CHANNEL", "vcan0"))
    args = ap.parse_args(argv)
    slowdown = max(1.0, float(os.environ.get("MOWERD_SLOWDOWN", "1")))
    in_vm = os.environ.get("MOWERD_IN_VM") == "1"
    rates = [float(r) for r in args.rates.split(",")]
    tmp = socket_capable_dir("mowerd-latency-")  # the VM's TMPDIR (9p) cannot hold sockets
    try:
        hop = hop_reference(args.channel)
        results = [measure(rate, args, slowdown, tmp) for rate in rates]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    where = ("in the vcan0 VM (QEMU TCG, no KVM)" if in_vm
             else f"directly on {platform.node()}")
    print(f"mowerd NMEA-in -> TRACK_CMD-out over {args.channel}, {where}; "
          f"kernel {platform.release()}")
    print(f"MOWERD_SLOWDOWN = {slowdown:.2f} (Python runs this many times slower than on the "
          f"host; 1 = not measured / direct)")
    print(f"GNSS {args.gnss_hz:g} Hz GGA into the pty, {args.epochs} epochs per rate; "
          f"reference: one vcan0 send->recv hop in Python = {hop * 1e3:.3f} ms\n")
    ms = 1e3
    print("| loop Hz | epochs | latency p50 ms | p99 ms | max ms | p50 x hop | "
          "period jitter p99 ms (bus) | (RateKeeper) | work p50 ms | work p99 ms | overruns |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        print(f"| {r['rate_hz']:g} | {r['epochs']} | {r['lat_p50'] * ms:.2f} | "
              f"{r['lat_p99'] * ms:.2f} | {r['lat_max'] * ms:.2f} | {r['lat_p50'] / hop:.1f} | "
              f"{r['jitter_p99'] * ms:.2f} | {r['rk_jitter_p99'] * ms:.2f} | "
              f"{r['work_p50'] * ms:.2f} | {r['work_p99'] * ms:.2f} | "
              f"{r['overruns']}/{r['frames']} |")
    print("\nlatency = wait for the next loop period + that period's work (the loop is "
          "periodic, not woken by GNSS input); work = one iteration, an upper bound of the "
          "daemon-internal read->send time.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
