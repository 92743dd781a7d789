"""What reading mowerd-ntrip's state costs mowerd's loop (once a second), against references
measured in the same run.

mowerd reads ``/run/mowerd-ntrip/state.json`` (a tmpfs) with
``drivers.gnss.corrections.read_state`` once per ``CORRECTIONS_READ_S`` on the loop thread.
Rows: that read of a file the client really wrote (``CorrectionState.to_json``, atomic
replace), while another process replaces it as fast as it can (the worst case: the reader
always meets a fresh rename) and while nobody writes; references: ``os.stat`` of the file
(one syscall) and ``GnssDecoder.decode`` of one GGA+RMC epoch (what every period does).

    .venv/bin/python benchmarks/corrections_read.py [--calls 20000] [--dir /dev/shm]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from daemon.atomicfile import atomic_write
from drivers.gnss.corrections import CorrectionState, read_state
from drivers.gnss.decoder import GnssDecoder
from drivers.gnss.ntrip import nmea_line

EPOCH = (nmea_line("$GNGGA,101500.00,5200.00000,N,00500.00000,E,4,12,0.7,45.0,M,47.0,M,1.0,0000")
         + nmea_line("$GNRMC,101500.00,A,5200.00000,N,00500.00000,E,0.50,10.0,011226,,,R,V"))
# the writer: another process, as mowerd-ntrip is (a thread would measure GIL waits)
WRITER = """
import sys
from pathlib import Path
from daemon.atomicfile import atomic_write
path, data = Path(sys.argv[1]), open(sys.argv[1], "rb").read()
while True:
    atomic_write(path, data)
"""


def timings_us(fn: Callable[[], object], calls: int) -> list[float]:
    out = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e6)
    return sorted(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--dir", default="/dev/shm" if os.path.isdir("/dev/shm") else None,
                        help="where the state file lives (a tmpfs, like /run)")
    args = parser.parse_args()
    directory = Path(tempfile.mkdtemp(dir=args.dir))
    path = directory / "state.json"
    now = time.monotonic()
    state = CorrectionState("streaming", None, None, "caster.example:2101/MOUNT", "2.0", now,
                            now, now, 1234, 345678, 0, 1, 12, "receiver", "/dev/ttyUSB1", True,
                            0, None, 4242)
    atomic_write(path, state.to_json())
    decoder = GnssDecoder()
    rows: list[tuple[str, list[float]]] = [
        ("os.stat of the file (reference)", timings_us(lambda: os.stat(path), args.calls)),
        ("GGA+RMC epoch decode (reference: every period)",
         timings_us(lambda: decoder.decode(EPOCH, 0.0), args.calls)),
        ("read_state, no writer", timings_us(lambda: read_state(str(path), now), args.calls)),
    ]
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(path)],
                              cwd=Path(__file__).resolve().parents[1])
    time.sleep(0.5)  # its imports
    rows.append(("read_state, another process replacing it nonstop",
                 timings_us(lambda: read_state(str(path), now), args.calls)))
    writer.kill()
    writer.wait()
    ref = rows[1][1][len(rows[1][1]) // 2]
    print(f"state file {len(state.to_json())} bytes in {directory}; {args.calls} calls each; "
          f"load average {os.getloadavg()[0]:.1f}")
    print("| what | p50 us | p99 us | max us | p50 / epoch decode |")
    print("|---|---:|---:|---:|---:|")
    for name, us in rows:
        p50, p99 = us[len(us) // 2], us[int(len(us) * 0.99)]
        print(f"| {name} | {p50:.1f} | {p99:.1f} | {us[-1]:.1f} | {p50 / ref:.2f} |")
    for p in directory.iterdir():
        p.unlink()
    directory.rmdir()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
