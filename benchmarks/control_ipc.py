"""The control worker's link: what handing request lines to a busy worker costs the
selectors thread, for the link mowerd uses and for a ``multiprocessing`` pipe.

Each round sends two lines back to back (``{"cmd": "paths", "pad": ...}`` of the given
size) to a worker process that parses each (``json.loads``) and then works ``--busy`` ms
on it, as the control worker does with an upload; the second line arrives while the worker
is busy with the first.

* **link** (:class:`daemon.service.control_worker.WorkerLink`, the real worker process): lines are
  queued and written without blocking whenever the socket takes more, as the selectors
  thread does;
* **mp pipe** (``multiprocessing.Pipe``, the obvious alternative): ``send_bytes`` blocks
  until the other process has read all but a socket buffer of the line.

Figures per transport: the longest single call into it (how long the selectors thread is
held at once; median over rounds of each round's longest), the sender's CPU time and the
round trip for the two lines (medians).  Reference, same run: one in-memory copy of the
line (``bytes(buffer)``), which the selectors thread spends anyway to split the line out of
its read buffer.

Usage: ``python benchmarks/control_ipc.py [--rounds 10] [--busy 50]``
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import selectors
import statistics
import sys
import time
from multiprocessing.connection import Connection
from typing import Any

from daemon.service.control_socket import PeerCred, encode_reply
from daemon.service.control_worker import WorkerLink

SIZES = (65_536, 1_000_000, 10_000_000)
PEER = PeerCred(os.getpid(), os.getuid(), os.getgid())


class _Quiet:
    def error(self, *_a: Any, **_k: Any) -> None:
        pass

    info = error


def busy(seconds: float) -> Any:
    """The worker's handler factory here: each request costs ``seconds``."""

    def handle(request: dict[str, Any], _ctx: Any) -> dict[str, Any]:
        time.sleep(seconds)
        return {"ok": True}

    return handle


def _timed(fn: Any, *args: Any, **kw: Any) -> tuple[Any, float, float]:
    """(result, wall s, thread CPU s) of one call."""
    w, c = time.perf_counter(), time.thread_time()
    result = fn(*args, **kw)
    return result, time.perf_counter() - w, time.thread_time() - c


def _summary(longest: list[float], cpu: list[float], trips: list[float]) -> dict[str, float]:
    return {"longest_call": statistics.median(longest), "cpu": statistics.median(cpu),
            "round_trip": statistics.median(trips)}


def bench_link(line: bytes, rounds: int, busy_s: float) -> dict[str, float]:
    os.environ["PYTHONPATH"] = os.pathsep.join(  # the worker imports this module's factory
        p for p in (os.path.dirname(os.path.abspath(__file__)), os.environ.get("PYTHONPATH"))
        if p)
    selector = selectors.DefaultSelector()
    link = WorkerLink("control_ipc:busy", busy_s, commands=frozenset({"paths"}), log=_Quiet(),
                      nice=0)
    link.attach(selector)
    longest, cpu, trips = [], [], []
    try:
        for n in range(rounds + 1):
            t0 = time.perf_counter()
            calls, spent, waiting = [], 0.0, {2 * n, 2 * n + 1}
            for key in sorted(waiting):
                _, wall, used = _timed(link.submit, key, peer=PEER, arrival=time.monotonic(),
                                       line=line)
                calls.append(wall)
                spent += used
            while waiting:
                for _key, events in selector.select(timeout=30.0):
                    results, wall, used = _timed(link.on_io, events)
                    calls.append(wall)
                    spent += used
                    waiting -= {key for key, _, _ in results}
            if n:  # the first round waits for the worker's start
                longest.append(max(calls))
                cpu.append(spent)
                trips.append(time.perf_counter() - t0)
    finally:
        link.close()
    return _summary(longest, cpu, trips)


def _pipe_peer(conn: Connection, busy_s: float) -> None:
    while True:
        try:
            json.loads(conn.recv_bytes())
        except EOFError:
            return
        time.sleep(busy_s)
        conn.send_bytes(encode_reply({"ok": True}))


def bench_pipe(line: bytes, rounds: int, busy_s: float) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    ours, theirs = ctx.Pipe()
    proc = ctx.Process(target=_pipe_peer, args=(theirs, busy_s), daemon=True)
    proc.start()
    longest, cpu, trips = [], [], []
    for n in range(rounds + 1):
        t0 = time.perf_counter()
        calls, spent = [], 0.0
        for _ in range(2):
            _, wall, used = _timed(ours.send_bytes, line)
            calls.append(wall)
            spent += used
        for _ in range(2):
            _, wall, used = _timed(ours.recv_bytes)
            spent += used
        if n:
            longest.append(max(calls))
            cpu.append(spent)
            trips.append(time.perf_counter() - t0)
    ours.close()
    proc.join(5.0)
    return _summary(longest, cpu, trips)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10, help="rounds (two lines) per size")
    ap.add_argument("--busy", type=float, default=50.0, help="the worker's ms per line")
    args = ap.parse_args(argv)
    busy_s = args.busy / 1e3
    print(f"control worker IPC, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f}; {args.rounds} rounds of two lines per size, the worker"
          f" busy {args.busy:g} ms per line; medians\n")
    print("| line bytes | transport | longest call ms | CPU per round ms | round trip ms |"
          " longest call / copy |")
    print("|---:|---|---:|---:|---:|---:|")
    for size in SIZES:
        line = json.dumps({"cmd": "paths", "pad": "x" * (size - 30)}).encode()
        buf = bytearray(line)
        copy = statistics.median(_timed(bytes, buf)[1] for _ in range(args.rounds))
        print(f"| {size:,} | (one copy: reference) | {copy * 1e3:.3f} | | | 1.00 |")
        for name, fn in (("link", bench_link), ("mp pipe", bench_pipe)):
            r = fn(line, args.rounds, busy_s)
            print(f"| {size:,} | {name} | {r['longest_call'] * 1e3:.3f} | {r['cpu'] * 1e3:.3f}"
                  f" | {r['round_trip'] * 1e3:.1f} | {r['longest_call'] / copy:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
