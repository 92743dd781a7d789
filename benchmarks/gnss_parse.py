"""GNSS parse throughput on ordinary and hostile streams, and the per-epoch cost.

    .venv/bin/python benchmarks/gnss_parse.py [--mbytes 10] [--reps 3]

For every mix (real-like captures mixing NMEA / UBX / RTCM3, GGA only, and
junk-heavy hostile streams: ``\\xd3\\x03`` repeated, random bytes, UBX sync
floods, near-valid UBX / RTCM3 headers with huge lengths, ``$`` floods,
over-long lines, a line without a newline) it times two whole processes on the
same file, best of ``--reps``: ``mowerctl gnss parse`` and the reference, a
regex framer + pynmea2 checking the checksum of every NMEA sentence and parsing
GGA, one JSON line per GGA.  It prints MB/s of both, the ratio of mowerd's
time to the reference's (target <= 1.5) and whether both found the same GGA.
Then the framing+parse cost of one GGA+RMC epoch against the 0.1 ms budget and
the cost of one pymap3d conversion.
"""

from __future__ import annotations

import argparse
import random
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import make_capture
import pymap3d

from drivers.gnss.decoder import GnssDecoder

BUDGET_US = 100.0
TARGET_RATIO = 1.5

# Reference: the simplest fair thing -- a regex framer (no UBX/RTCM awareness, no
# counters), pynmea2's checksum on every sentence, pynmea2 parsing each GGA.
REFERENCE = r"""
import json, re, sys, pynmea2
rx = re.compile(rb"\$([^\r\n$]*)\r?\n")
checksum = pynmea2.NMEASentence.checksum
data = open(sys.argv[1], "rb").read()
out = []
for m in rx.finditer(data):
    body, star, hh = m.group(1).rpartition(b"*")
    if not star or len(hh) != 2:
        continue
    try:
        text = body.decode("ascii")
        if int(hh, 16) != checksum(text) or body[2:6] != b"GGA,":
            continue
        s = pynmea2.parse(text)
        out.append(json.dumps({"time": str(s.timestamp), "lat": s.latitude, "lon": s.longitude,
                               "alt": s.altitude, "quality": s.gps_qual, "sats": s.num_sats,
                               "hdop": s.horizontal_dil, "age_s": s.age_gps_data}) + "\n")
    except (ValueError, UnicodeDecodeError):
        pass
sys.stdout.write("".join(out))
"""

GGA = make_capture._nmea("GN", "GGA", [
    "101500.00", "5200.0106209", "N", "00500.0136777", "E", "4", "22", "0.54", "1.529",
    "M", "47.200", "M", "1.0", "0402"])


def _hostile(junk: Callable[[random.Random], bytes]) -> Callable[[int], bytes]:
    """Blocks of junk, each followed by one valid GGA (so both must still find them)."""
    def make(size: int) -> bytes:
        rng = random.Random(5)
        parts, n = [], 0
        while n < size:
            block = junk(rng) + GGA
            parts.append(block)
            n += len(block)
        return b"".join(parts)
    return make


def _gga_only(size: int) -> bytes:
    rng = random.Random(3)
    lines = [make_capture.epoch(k / 10.0, rng).split(b"\r\n", 1)[0] + b"\r\n"
             for k in range(600)]
    out = b"".join(lines)
    return out * (size // len(out) + 1)


MIXES: list[tuple[str, Callable[[int], bytes]]] = [
    ("capture: NMEA + UBX + RTCM3", lambda n: make_capture.capture(
        0, 10.0, seed=11, target_bytes=n, rtcm=True)),
    ("capture: NMEA + UBX", lambda n: make_capture.capture(
        0, 10.0, seed=11, target_bytes=n, rtcm=False)),
    ("GGA only", _gga_only),
    ("d3 03 repeated (RTCM-like)", _hostile(lambda r: b"\xd3\x03" * 2048)),
    ("random bytes", _hostile(lambda r: r.randbytes(4096))),
    ("b5 62 flood (UBX sync)", _hostile(lambda r: b"\xb5\x62" * 2048)),
    ("UBX headers, 4 KB length", _hostile(lambda r: b"\xb5\x62\x01\x07\xff\x0f" * 683)),
    ("RTCM3 headers, 1 KB length", _hostile(lambda r: b"\xd3\x03\xff\x3e" * 1024)),
    ("$ flood", _hostile(lambda r: b"$" * 4096)),
    ("over-long lines (4 KB)", _hostile(lambda r: b"$GPTXT,01,01,02," + b"X" * 4080 + b"\r\n")),
    ("no newline (64 KB lines)", _hostile(lambda r: b"A" * 65536)),
]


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


def time_process(argv: list[str], reps: int) -> tuple[float, int]:
    """Best wall-clock time of ``reps`` runs and the number of stdout lines."""
    best, lines = float("inf"), 0
    for _ in range(reps):
        t0 = time.perf_counter()
        out = subprocess.run(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             check=True).stdout
        best = min(best, time.perf_counter() - t0)
        lines = out.count(b"\n")
    return best, lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mbytes", type=float, default=10.0)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    mowerctl = str(Path(sys.executable).parent / "mowerctl")
    size = int(args.mbytes * 1e6)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ref = Path(tmp) / "reference.py"
        ref.write_text(REFERENCE)
        empty = Path(tmp) / "empty.nmea"
        empty.write_bytes(b"")
        startup_ref, _ = time_process([sys.executable, str(ref), str(empty)], args.reps)
        startup, _ = time_process([mowerctl, "gnss", "parse", str(empty)], args.reps)
        for name, make in MIXES:
            path = Path(tmp) / "mix.bin"
            data = make(size)
            path.write_bytes(data)
            ref_s, ref_n = time_process([sys.executable, str(ref), str(path)], args.reps)
            our_s, our_n = time_process([mowerctl, "gnss", "parse", str(path)], args.reps)
            rows.append((name, len(data) / 1e6, ref_s, our_s, ref_n, our_n))
    print(f"whole processes, best of {args.reps}; ratio = mowerctl time / reference time "
          f"(target <= {TARGET_RATIO})")
    print(f"{'mix':<30} {'MB':>5} {'ref MB/s':>9} {'mowerd MB/s':>12} {'ratio':>6} "
          f"{'GGA':>7} {'same':>5}")
    for name, mb, ref_s, our_s, ref_n, our_n in rows:
        print(f"{name:<30} {mb:5.1f} {mb / ref_s:9.1f} {mb / our_s:12.1f} "
              f"{our_s / ref_s:6.2f} {our_n:7d} {'yes' if ref_n == our_n else 'NO':>5}")
    print(f"{'start-up (empty file), s':<30} {'':5} {startup_ref:9.3f} {startup:12.3f}")
    worst = max(r[3] / r[2] for r in rows)
    print(f"worst ratio {worst:.2f} ({'within' if worst <= TARGET_RATIO else 'OVER'} "
          f"the {TARGET_RATIO}x target)")
    p50, p99 = epoch_cost_us()
    print()
    print(f"{'one GGA+RMC epoch (framing + parse)':<38} {'p50 µs':>7} {'p99 µs':>7} {'budget':>7}")
    print(f"{'GnssDecoder.decode':<38} {p50:7.1f} {p99:7.1f} {BUDGET_US:7.1f}")
    print(f"{'pymap3d.geodetic2enu, one scalar call':<38} {pymap3d_cost_us():7.1f}")


if __name__ == "__main__":
    main()
