"""GNSS parse throughput and per-epoch cost.

    .venv/bin/python benchmarks/gnss_parse.py [--mbytes 10] [--reps 3]

Generates a mixed NMEA/UBX capture (benchmarks/make_capture.py) in a
temporary directory, times the whole process ``mowerctl gnss parse`` and, as
the reference, a whole process running a simple regex framer + pynmea2 on GGA
only (same JSON output), then the framing+parse cost of one GGA+RMC epoch
against the 0.1 ms budget, and the cost of one pymap3d conversion.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import make_capture
import pymap3d

from drivers.gnss.decoder import GnssDecoder

BUDGET_US = 100.0

# Reference: the simplest thing that works on clean input (no UBX/RTCM awareness,
# no counters beyond what pynmea2 raises).
REFERENCE = r"""
import json, re, sys, pynmea2
rx = re.compile(rb"\$([^\r\n$]*)\r?\n")
data = open(sys.argv[1], "rb").read()
out = []
for m in rx.finditer(data):
    if m.group(1)[2:6] != b"GGA,":
        continue
    try:
        s = pynmea2.parse(m.group(1).decode("ascii"), check=True)
        out.append(json.dumps({"time": str(s.timestamp), "lat": s.latitude, "lon": s.longitude,
                               "alt": s.altitude, "quality": s.gps_qual, "sats": s.num_sats,
                               "hdop": s.horizontal_dil, "age_s": s.age_gps_data}) + "\n")
    except (ValueError, UnicodeDecodeError):
        pass
sys.stdout.write("".join(out))
"""


# The same command as its own process without the dispatcher, which imports
# every sub-command module (and so matplotlib, numba, scipy) before it starts.
GNSS_ALONE = """
import argparse, sys
from daemon.cli import gnss
parser = argparse.ArgumentParser(prog="mowerctl")
gnss.add_parser(parser.add_subparsers(required=True))
args = parser.parse_args()
sys.exit(args.func(args))
"""


def time_process(argv: list[str], reps: int) -> float:
    best = []
    for _ in range(reps):
        t0 = time.perf_counter()
        subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        best.append(time.perf_counter() - t0)
    return min(best)


def epoch_cost_us(n: int = 5000) -> tuple[float, float]:
    epoch = make_capture._nmea("GN", "GGA", [
        "101500.00", "5200.0106209", "N", "00500.0136777", "E", "4", "22", "0.54", "1.529",
        "M", "47.200", "M", "1.0", "0402"]) + make_capture._nmea("GN", "RMC", [
        "101500.00", "A", "5200.0106209", "N", "00500.0136777", "E", "1.555", "0.00", "120526",
        "", "", "R", "S"])
    decoder = GnssDecoder()
    samples = []
    for k in range(n):
        t0 = time.perf_counter_ns()
        records = decoder.decode(epoch, k * 0.1)
        samples.append((time.perf_counter_ns() - t0) / 1000.0)
        assert len(records) == 2
    samples.sort()
    return statistics.median(samples), samples[int(0.99 * n)]


def pymap3d_cost_us(n: int = 2000) -> float:
    t0 = time.perf_counter()
    for k in range(n):
        pymap3d.geodetic2enu(52.0 + k * 1e-7, 5.0, 50.0, 52.0, 5.0, 0.0)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mbytes", type=float, default=10.0)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    mowerctl = str(Path(sys.executable).parent / "mowerctl")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "capture.nmea"
        data = make_capture.capture(0, 10.0, seed=11, target_bytes=int(args.mbytes * 1e6),
                                    rtcm=False)
        path.write_bytes(data)
        mb = len(data) / 1e6
        ref = Path(tmp) / "reference.py"
        ref.write_text(REFERENCE)
        empty = Path(tmp) / "empty.nmea"
        empty.write_bytes(b"")
        startup = time_process([mowerctl, "gnss", "parse", str(empty)], args.reps)
        alone = [sys.executable, "-c", GNSS_ALONE, "gnss", "parse"]
        rows = [
            ("reference: regex + pynmea2 GGA", time_process([sys.executable, str(ref), str(path)],
                                                             args.reps)),
            ("mowerctl gnss parse", time_process([mowerctl, "gnss", "parse", str(path)],
                                                 args.reps)),
            ("mowerctl gnss parse --origin", time_process(
                [mowerctl, "gnss", "parse", str(path), "--origin", "52.0,5.0"], args.reps)),
            ("gnss parse, its module alone", time_process([*alone, str(path)], args.reps)),
            ("gnss parse --origin, module alone", time_process(
                [*alone, str(path), "--origin", "52.0,5.0"], args.reps)),
        ]
    print(f"capture: {mb:.1f} MB mixed NMEA/UBX, best of {args.reps} whole-process runs")
    print(f"{'run':<34} {'s':>7} {'MB/s':>7} {'vs ref':>7}")
    ref_s = rows[0][1]
    for name, s in rows:
        print(f"{name:<34} {s:7.3f} {mb / s:7.1f} {ref_s / s:7.2f}")
    print(f"{'mowerctl start-up (empty file)':<34} {startup:7.3f}")
    p50, p99 = epoch_cost_us()
    print()
    print(f"{'one GGA+RMC epoch (framing + parse)':<38} {'p50 µs':>7} {'p99 µs':>7} {'budget':>7}")
    print(f"{'GnssDecoder.decode':<38} {p50:7.1f} {p99:7.1f} {BUDGET_US:7.1f}")
    print(f"{'pymap3d.geodetic2enu, one scalar call':<38} {pymap3d_cost_us():7.1f}")


if __name__ == "__main__":
    main()
