"""Cost of the SIL plant per simulated second, by what it emits.

Drives the plant with TRACK_CMD at 50 Hz (a gentle S-curve) and times
``advance`` for each configuration; the reference row is the E2ECodec encode of
one 8-byte frame, measured in the same run (the plant sends ~251 frames per
simulated second, so frame encoding sets the floor).  CPU time of this process,
best of ``--repeat`` runs, so that other load on the machine inflates it less.

    .venv/bin/python benchmarks/plant_cost.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import math
import time

from dbc import load_database
from drivers.e2e import E2ECodec
from hil.plant import Plant, PlantParams, SensorsConfig

CONFIGS = {
    "full (FB+IMU+GNSS+FUEL)": (),
    "no IMU frames": ("imu-timeout",),
    "no IMU, no TRACK_FB": ("imu-timeout", "feedback-loss"),
    "physics + GNSS epochs only": ("imu-timeout", "feedback-loss", "gnss-dropout"),
}


def _cost(codec: E2ECodec, faults: tuple[str, ...], seconds: float) -> float:
    plant = Plant(PlantParams.g33(), SensorsConfig(), seed=1)
    for kind in faults:
        plant.set_fault(kind, True)
    frames = []
    for k in range(round(seconds / 0.02)):
        turn = 0.2 * math.sin(0.2 * k * 0.02)
        frames.append(codec.encode("TRACK_CMD", {"DriveMode": 0 if k < 3 else 1,
                                                 "LeftSpeed": round(0.6 - turn, 3),
                                                 "RightSpeed": round(0.6 + turn, 3)}, k & 0xF))
    cmd_id = codec.frame_id("TRACK_CMD")
    t0 = time.process_time()
    for k, data in enumerate(frames):
        plant.receive(cmd_id, data, k * 0.02)
        plant.advance((k + 1) * 0.02)
    return (time.process_time() - t0) / seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    codec = E2ECodec(load_database())
    n = 5000
    encode_s = math.inf
    for _ in range(args.repeat):
        t0 = time.process_time()
        for k in range(n):
            codec.encode("IMU_ACCEL", {"AccelX": 0.1, "AccelY": -0.2, "AccelZ": 9.81}, k & 0xF)
        encode_s = min(encode_s, (time.process_time() - t0) / n)
    print(f"reference: E2ECodec.encode of one frame = {encode_s * 1e6:.1f} us")
    print(f"simulated {args.seconds:.0f} s per configuration (best of {args.repeat}), "
          "G33 preset, 200 Hz physics, CPU time\n")
    print(f"| {'configuration':<28} | ms per sim s | s per 10 sim min | x encode |")
    print(f"|{'-' * 30}|-------------:|-----------------:|---------:|")
    for name, faults in CONFIGS.items():
        cost = min(_cost(codec, faults, args.seconds) for _ in range(args.repeat))
        print(f"| {name:<28} | {cost * 1e3:12.2f} | {cost * 600:16.2f} | "
              f"{cost / encode_s:8.0f} |")


if __name__ == "__main__":
    main()
