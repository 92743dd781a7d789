"""Live coverage: what the coverage process spends per sample over a multi-hour run, against
re-unioning the whole history (the report's way), and what handing a sample on costs the
control process.

The demo orchard's coverage mission is driven ``--passes`` times at 1 m/s, sampled at the
loop's status rate (10 Hz), with 1 cm RTK noise on the estimate.  Three tables:

1. per pass: CPU of the live figures (``LiveCoverage.add`` over every sample), the
   longest single sample (a piece's sweep and unions), the vertices its tiles hold;
2. one update of the figures at points of the run: the live one (the p99 of the samples
   that swept a piece) against :func:`daemon.planning.coverage.driven.driven_coverage`
   over the whole history so far, and their ratio;
3. the control process's side per status snapshot: ``CoverageLink.feed`` (the sample
   picked and sent without waiting) against unpickling the snapshot itself, which it does
   already.

    .venv/bin/python benchmarks/live_coverage.py [--passes 4]
"""

from __future__ import annotations

import argparse
import os
import pickle
import socket
import statistics
import threading
import time

import numpy as np

from daemon.config import Config
from daemon.paths.codec import load_path
from daemon.planning import demo_orchard_file
from daemon.planning.coverage.driven import driven_coverage, mission_field
from daemon.planning.coverage.mission import dump_mission
from daemon.planning.coverage.planner import CoverageOptions, plan_coverage
from daemon.planning.coverage.region import FieldModel
from daemon.planning.fields import load_field
from daemon.service.control_process import encode
from daemon.service.coverage_process import CoverageLink
from daemon.telemetry.live_coverage import LiveCoverage

RATE_HZ = 10.0
SPEED_MPS = 1.0


def track() -> tuple[FieldModel, float, np.ndarray, np.ndarray, np.ndarray]:
    vehicle = Config().vehicle
    plan = plan_coverage(load_field(demo_orchard_file()), vehicle,
                         CoverageOptions(width_m=vehicle.deck_width_m))
    r_min = 1 / vehicle.min_turn_radius_m
    path = load_path(dump_mission(plan.mission, r_min), max_curvature=r_min,
                     max_speed=vehicle.max_speed_mps)
    model = mission_field(path.planner)
    assert model is not None
    on = np.zeros(len(path), dtype=bool)
    for g in path.segments:
        if g.deck:
            on[g.start:g.end + 1] = True
    s = np.arange(0.0, float(path.s[-1]), SPEED_MPS / RATE_HZ)
    i = np.clip(np.searchsorted(path.s, s, side="right") - 1, 0, len(path) - 2)
    return (model, vehicle.deck_width_m, np.interp(s, path.s, path.x),
            np.interp(s, path.s, path.y), (on[:-1] & on[1:])[i])


def run(passes: int) -> None:
    model, width, x, y, on = track()
    n = len(x)
    hours = passes * n / RATE_HZ / 3600
    print(f"demo orchard mission: {n / RATE_HZ / 60:.0f} min a pass at {SPEED_MPS:g} m/s, "
          f"{passes} passes ({hours:.1f} h, {passes * n} samples at {RATE_HZ:g} Hz); "
          f"load {os.getloadavg()[0]:.1f}\n")
    rng = np.random.default_rng(1)
    live = LiveCoverage(model, width)
    hx: list[np.ndarray] = []
    hy: list[np.ndarray] = []
    ho: list[np.ndarray] = []
    print("| pass | live CPU for the pass, s | CPU per hour driven, s | longest sample (CPU), ms | "
          "tile vertices | coverage % |")
    print("|---|---|---|---|---|---|")
    checkpoints: list[tuple[str, float, float]] = []
    for rep in range(passes):
        nx, ny = x + rng.normal(0, 0.01, n), y + rng.normal(0, 0.01, n)
        sweeps: list[float] = []
        longest = 0.0
        cpu0 = time.process_time()
        for k in range(n):
            pieces = live.pieces
            t0 = time.thread_time()  # CPU, not wall: a loaded machine preempts at will
            live.add((rep * n + k) / RATE_HZ, float(nx[k]), float(ny[k]), bool(on[k]))
            dt = time.thread_time() - t0
            longest = max(longest, dt)
            if live.pieces != pieces:
                sweeps.append(dt)
        cpu = time.process_time() - cpu0
        hx.append(nx)
        hy.append(ny)
        ho.append(on)
        print(f"| {rep + 1} | {cpu:.2f} | {cpu / (n / RATE_HZ / 3600):.2f} | "
              f"{1000 * longest:.2f} | {live.vertices()} | "
              f"{live.figures()['coverage_pct']:.2f} |")
        p99 = float(np.percentile(sweeps, 99))
        for frac in ((0.5, 1.0) if rep == 0 else (1.0,)):
            k = int(frac * n)
            ax, ay = np.concatenate([*hx[:-1], hx[-1][:k]]), np.concatenate([*hy[:-1],
                                                                            hy[-1][:k]])
            ao = np.concatenate([*ho[:-1], ho[-1][:k]])
            t0 = time.process_time()
            driven_coverage(ax, ay, ao, model, width)
            checkpoints.append((f"pass {rep + 1}, {100 * frac:.0f} %", p99,
                                time.process_time() - t0))
    print("\n| at | live: one update (p99 of piece sweeps, CPU), ms | whole history "
          "re-unioned (the report's way, CPU), ms | ratio |")
    print("|---|---|---|---|")
    for at, p99, full in checkpoints:
        print(f"| {at} | {1000 * p99:.2f} | {1000 * full:.0f} | {full / p99:.0f}x |")
    feed_cost()


class _Log:
    def error(self, *_args: object, **_kw: object) -> None:
        pass


def feed_cost(rounds: int = 20000) -> None:
    """The control process per snapshot: feed() into a reading peer, against unpickling the
    snapshot it already does."""
    status = {"ok": True, "state": "FOLLOWING", "active_path_id": "0123456789abcdef",
              "deck_on": True, "pose": {"e_m": 12.345, "n_m": 6.789, "heading_deg": 90.0,
                                        "speed_mps": 1.0, "std_pos_m": 0.01},
              "counters": {"core": {f"c{i}": i for i in range(40)}},
              "loop": {f"l{i}": 0.001 * i for i in range(20)}}
    snapshot = encode(("snapshot", status, 1.0))
    link = CoverageLink("/nonexistent", log=_Log())
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    link._sock = ours
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            theirs.recv(1 << 16)

    threading.Thread(target=drain, daemon=True).start()
    feeds, loads = [], []
    for k in range(rounds):
        t0 = time.thread_time()  # CPU: the reading thread takes the GIL now and then
        message = pickle.loads(snapshot)
        t1 = time.thread_time()
        link.feed(message[1], float(k))
        t2 = time.thread_time()
        loads.append(t1 - t0)
        feeds.append(t2 - t1)
    stop.set()
    ours.close()
    print(f"\n| per status snapshot ({len(snapshot)} B), control process, CPU | p50, µs | "
          "p99, µs |")
    print("|---|---|---|")
    for name, xs in (("unpickle the snapshot (already done)", loads),
                     ("CoverageLink.feed: pick the sample, send it", feeds)):
        xs.sort()
        print(f"| {name} | {1e6 * statistics.median(xs):.1f} | "
              f"{1e6 * xs[int(0.99 * len(xs))]:.1f} |")
    print(f"\nfeed / unpickle at p50: {statistics.median(feeds) / statistics.median(loads):.2f}x;"
          f" samples dropped: {link.counters['dropped']} of {rounds} (fed in a tight loop; a"
          " full link drops the sample and costs feed() nothing)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=4)
    run(ap.parse_args().passes)


if __name__ == "__main__":
    main()
