"""Cost per recorded CAN frame on the loop thread: python-can's logger called directly
(the reference) vs :class:`daemon.recording.tap.RecordingTap` (queue + writer thread).

Frames are fed at a paced ~500 frames/s burst pattern (10 frames per 20 ms tick, as a
G33 loop sees) so the writer thread runs concurrently, as in the daemon.

    .venv/bin/python benchmarks/recording_tap.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable

import can

from daemon.recording.tap import RecordingTap
from drivers.recording import CanRecorder

TICKS = 1500
FRAMES_PER_TICK = 10
TICK_S = 0.002  # paced 10x faster than the real loop: the run takes 3 s per row


def frames() -> list[can.Message]:
    return [can.Message(timestamp=1.8e9 + i * 1e-3, arbitration_id=0x110 + i % 3,
                        data=bytes((i * 7 + k) % 256 for k in range(8)), is_extended_id=False)
            for i in range(FRAMES_PER_TICK)]


def measure(record: Callable[[can.Message, float], None]) -> list[float]:
    batch = frames()
    costs: list[float] = []
    pc = time.perf_counter
    next_tick = pc()
    for k in range(TICKS):
        now = k * 0.02
        for msg in batch:
            t0 = pc()
            record(msg, now)
            costs.append(pc() - t0)
        next_tick += TICK_S
        time.sleep(max(0.0, next_tick - pc()))
    return costs


def row(name: str, costs: list[float], ref_mean: float | None) -> str:
    s = sorted(costs)
    mean = statistics.fmean(s)
    ratio = f"{mean / ref_mean:8.2f}" if ref_mean else f"{1.0:8.2f}"
    return (f"{name:<28} {mean * 1e6:8.2f} {s[len(s) // 2] * 1e6:8.2f} "
            f"{s[int(len(s) * 0.999)] * 1e6:9.1f} {s[-1] * 1e6:9.0f} {ratio}")


def measure_format(fmt: str) -> tuple[list[float], list[float]]:
    """Per-frame costs of python-can's logger called directly (the reference) and of the tap."""
    with tempfile.TemporaryDirectory() as d:
        rec = CanRecorder(d, "direct", fmt, max_bytes=1_000_000)
        ref = measure(lambda m, _now: rec.record(m))
        rec.close()
    with tempfile.TemporaryDirectory() as d:
        tap = RecordingTap(d, "tap", time_offset_s=1.8e9, fmt=fmt, max_bytes=1_000_000)
        tapped = measure(lambda m, now: tap.record_frame(m, now, True))
        tap.close()
        assert tap.counters.dropped == 0 and tap.counters.written == len(tapped)
    return ref, tapped


def main() -> None:
    print(f"{'what (per frame)':<28} {'mean us':>8} {'p50 us':>8} {'p99.9 us':>9} "
          f"{'max us':>9} {'x ref':>8}")
    for fmt in ("blf", "log"):
        ref, tapped = measure_format(fmt)
        ref_mean = statistics.fmean(ref)
        print(row(f"CanRecorder.record {fmt} (ref)", ref, None))
        print(row(f"RecordingTap.record_frame {fmt}", tapped, ref_mean))


if __name__ == "__main__":
    main()
