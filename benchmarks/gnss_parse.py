"""GNSS parse throughput on ordinary and hostile streams, and the per-epoch cost.

    .venv/bin/python benchmarks/gnss_parse.py [--mbytes 10] [--reps 3]

For every mix (real-like captures mixing NMEA / UBX / RTCM3, GGA only, and
junk-heavy hostile streams: ``\\xd3\\x03`` repeated, random bytes, UBX sync
floods, near-valid UBX / RTCM3 headers with huge lengths, ``$`` floods,
over-long lines, a line without a newline) it times two whole processes on the
same file, best of ``--reps`` (the two alternate, so that both see the same load):
``mowerctl gnss parse`` and the reference, a regex framer + pynmea2 checking the
checksum of every NMEA sentence and parsing GGA, one JSON line per GGA.  It prints
MB/s of both, the ratio of mowerd's time to the reference's (target <= 1.5), by the
wall clock and by CPU time (user + system, which a loaded machine does not inflate: on
a quiet one the two agree), and whether both found the same GGA.  Then the
framing+parse cost of one GGA+RMC epoch against the 0.1 ms budget and the cost of one
pymap3d conversion.

Near-valid headers come in three kinds: of a type whose length the standard fixes or
bounds (NAV-PVT, RTCM3 1005, an MSM5 beyond its 822 bytes) claiming a length it does
not allow, which the header regex refuses; of a type without a structure rule (a NAV id
u-blox does not define, RTCM3 proprietary 4093), noise to the framer; and the hostile
mixes an attacker builds against the structure checks (MSM7 headers whose masks give the
length they claim, NAV-SAT headers whose numSvs does, every 33 / 12 bytes with varying
bytes so that no run repeats), which pass every check but the checksum, so each costs
one.

Both processes run with Python's bytecode cache, as an installed mowerctl does: an
environment with PYTHONDONTWRITEBYTECODE (some shells and CI set it) would
otherwise compile mowerd's modules at every start.
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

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


def _msm7_headers(rng: random.Random) -> bytes:
    """Headers an attacker builds against the structure checks: GPS MSM7 headers every 33
    bytes whose masks are consistent (8 satellites x 8 signals, all 64 cells: 706 bytes
    claimed), random station, epoch and mask bits, so no two alike and no run repeats."""
    out: list[bytes] = []
    while sum(map(len, out)) < 4096:
        bits = 1077 << 12 | rng.randrange(4096)
        bits = bits << 30 | rng.randrange(604_800_000)
        bits = bits << 19  # multiple message bit ... smoothing interval
        bits = bits << 64 | sum(1 << s for s in rng.sample(range(64), 8))
        bits = bits << 32 | sum(1 << s for s in rng.sample(range(32), 8))
        bits = bits << 64 | (1 << 64) - 1
        payload = (bits << 7).to_bytes(30, "big")  # 233 bits of header, padded
        out.append(b"\xd3\x02\xc2" + payload)  # length 706
    return b"".join(out)


def _nav_sat_headers(rng: random.Random) -> bytes:
    """NAV-SAT headers every 12 bytes whose numSvs gives their claimed length (200-255
    satellites: 2408-3068 bytes), each with its own iTOW."""
    out: list[bytes] = []
    for _ in range(342):
        n = rng.randrange(200, 256)
        out.append(struct.pack("<BBBBHIBB", 0xB5, 0x62, 0x01, 0x35, 8 + 12 * n,
                               rng.randrange(1 << 32), 1, n))
    return b"".join(out)


MIXES: list[tuple[str, Callable[[int], bytes]]] = [
    ("capture: NMEA + UBX + RTCM3", lambda n: make_capture.capture(
        0, 10.0, seed=11, target_bytes=n, rtcm=True)),
    ("capture: NMEA + UBX", lambda n: make_capture.capture(
        0, 10.0, seed=11, target_bytes=n, rtcm=False)),
    ("GGA only", _gga_only),
    ("d3 03 repeated (RTCM-like)", _hostile(lambda r: b"\xd3\x03" * 2048)),
    ("random bytes", _hostile(lambda r: r.randbytes(4096))),
    ("b5 62 flood (UBX sync)", _hostile(lambda r: b"\xb5\x62" * 2048)),
    ("UBX NAV-PVT headers, 4 KB", _hostile(lambda r: b"\xb5\x62\x01\x07\xff\x0f" * 683)),
    ("RTCM3 1005 headers, 1 KB", _hostile(lambda r: b"\xd3\x03\xff\x3e" * 1024)),
    ("UBX free-id headers, 4 KB", _hostile(lambda r: b"\xb5\x62\x01\x99\xff\x0f" * 683)),
    ("RTCM3 MSM headers, 1 KB", _hostile(lambda r: b"\xd3\x03\xff\x43" * 1024)),
    ("RTCM3 proprietary, 1 KB", _hostile(lambda r: b"\xd3\x03\xff\xff" * 1024)),
    ("hostile: MSM7 masks agree", _hostile(_msm7_headers)),
    ("hostile: NAV-SAT counts agree", _hostile(_nav_sat_headers)),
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


ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


class Timed(NamedTuple):
    wall_s: float  # best wall-clock time
    cpu_s: float  # best CPU time (user + system) of the process
    lines: int  # lines it printed


def time_processes(argvs: list[list[str]], reps: int) -> list[Timed]:
    """Best times of each command over ``reps`` rounds (one run of each per round, in turn)
    and the number of lines it printed."""
    best = [Timed(float("inf"), float("inf"), 0)] * len(argvs)
    for _ in range(reps):
        for i, argv in enumerate(argvs):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            out = subprocess.run(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                 env=ENV, check=True).stdout
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
            best[i] = Timed(min(best[i].wall_s, wall), min(best[i].cpu_s, cpu), out.count(b"\n"))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mbytes", type=float, default=10.0)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    mowerctl = str(Path(sys.executable).parent / "mowerctl")
    size = int(args.mbytes * 1e6)
    rows: list[tuple[str, float, Timed, Timed]] = []
    with tempfile.TemporaryDirectory() as tmp:
        ref = Path(tmp) / "reference.py"
        ref.write_text(REFERENCE)
        empty = Path(tmp) / "empty.nmea"
        empty.write_bytes(b"")
        startup = time_processes(
            [[sys.executable, str(ref), str(empty)], [mowerctl, "gnss", "parse", str(empty)]],
            args.reps + 1)  # the first round writes the bytecode caches
        for name, make in MIXES:
            path = Path(tmp) / "mix.bin"
            data = make(size)
            path.write_bytes(data)
            theirs, ours = time_processes(
                [[sys.executable, str(ref), str(path)], [mowerctl, "gnss", "parse", str(path)]],
                args.reps)
            rows.append((name, len(data) / 1e6, theirs, ours))
    print(f"whole processes, best of {args.reps}; ratio = mowerctl time / reference time "
          f"(target <= {TARGET_RATIO}), wall clock and CPU (user + system: what a loaded "
          "machine does not inflate)")
    print(f"{'mix':<30} {'MB':>5} {'ref MB/s':>9} {'mowerd MB/s':>12} {'ratio':>6} "
          f"{'CPU ratio':>9} {'GGA':>7} {'same':>5}")
    for name, mb, theirs, ours in rows:
        print(f"{name:<30} {mb:5.1f} {mb / theirs.wall_s:9.1f} {mb / ours.wall_s:12.1f} "
              f"{ours.wall_s / theirs.wall_s:6.2f} {ours.cpu_s / theirs.cpu_s:9.2f} "
              f"{ours.lines:7d} {'yes' if theirs.lines == ours.lines else 'NO':>5}")
    print(f"{'start-up (empty file), s':<30} {'':5} {startup[0].wall_s:9.3f} "
          f"{startup[1].wall_s:12.3f} {'':6} {startup[1].cpu_s / startup[0].cpu_s:9.2f}")
    for label, key in (("wall", "wall_s"), ("CPU", "cpu_s")):
        worst = max(getattr(ours, key) / getattr(theirs, key) for *_, theirs, ours in rows)
        print(f"worst {label} ratio {worst:.2f} "
              f"({'within' if worst <= TARGET_RATIO else 'OVER'} the {TARGET_RATIO}x target)")
    p50, p99 = epoch_cost_us()
    print()
    print(f"{'one GGA+RMC epoch (framing + parse)':<38} {'p50 µs':>7} {'p99 µs':>7} {'budget':>7}")
    print(f"{'GnssDecoder.decode':<38} {p50:7.1f} {p99:7.1f} {BUDGET_US:7.1f}")
    print(f"{'pymap3d.geodetic2enu, one scalar call':<38} {pymap3d_cost_us():7.1f}")


if __name__ == "__main__":
    main()
