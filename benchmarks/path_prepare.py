"""Per-path work: validation + preparation of a path file, and the tracker's work per update.

Three tables:

1. ``prepare_path`` (vectorised curvature preview and speed profile) against the
   former per-point definition ``[abs_k[i:j].max() for i, j in ...]`` measured in
   the same run, on ordinary paths (0.1 m spacing) and on coincident points
   (the issue-10 file: every point inside every preview window, so the former
   definition is quadratic);
2. ``path_validator(config)(bytes)`` (parse, validate, recompute the geometry,
   prepare) on planner-style files up to the byte limit, and what the loop's
   ``set_path`` then costs;
3. segments examined per ``PathTracker.update`` while driving (counted), on a 1k
   and a 100k point path.

    .venv/bin/python benchmarks/path_prepare.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
import pickle
import statistics
import time
import timeit
from collections.abc import Callable

import numpy as np
import structlog

from daemon.config import Config
from daemon.core.guidance import PathTracker, PoseInput
from daemon.core.loop import GuidanceCore
from daemon.paths.codec import dump_path
from daemon.paths.model import ReferencePath, prepare_path
from daemon.paths.store import path_validator
from drivers.gnss.enu import GeoOrigin

CFG = Config()


def wavy(n: int, step: float = 0.1) -> ReferencePath:
    """A sine path, sampled every ``step`` metres (curvature within the 2 m radius)."""
    u = np.arange(n) * step
    x, y = u, 1.5 * np.sin(u / 3.0)
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    dy = 0.5 * np.cos(u / 3.0)
    heading = np.arctan2(dy, 1.0)
    kappa = (-(1.5 / 9.0) * np.sin(u / 3.0)) / (1 + dy ** 2) ** 1.5
    return ReferencePath(x - x[0], y, heading, kappa, s, np.full(n, 0.5), ("line",) * n,
                         GeoOrigin(52.0, 5.0, 0.0), path_id=f"wavy-{n}")


def coincident(n: int) -> ReferencePath:
    z = np.zeros(n)
    return ReferencePath(z, z, z, z, np.arange(n) * 1e-6, z, ("line",) * n)


def former_tables(path: ReferencePath) -> None:
    """The per-point preview and speed profile as computed before (reference)."""
    s, kappa = np.asarray(path.s), np.asarray(path.curvature)
    abs_k = np.abs(kappa)
    end = np.searchsorted(s, s + CFG.guidance.curvature_preview_m, side="right")
    preview = np.array([abs_k[i:max(j, i + 1)].max() for i, j in enumerate(end)])
    v = np.minimum(np.asarray(path.speed), CFG.control.speed_mps)
    np.maximum(np.minimum(v, np.sqrt(0.3 / np.maximum(preview, 1e-9))), 0.0).tolist()


def timed(fn: Callable[[], object], repeat: int) -> float:
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    g, v, speed = CFG.guidance, CFG.vehicle, CFG.control.speed_mps
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))

    print("1. per-path tables: prepare_path vs the former per-point definition (same run)")
    print(f"{'path':>24} {'points':>8} {'prepare ms':>11} {'former ms':>10} {'ratio':>7}")
    for label, path in [("0.1 m spacing", wavy(1_000)), ("0.1 m spacing", wavy(10_000)),
                        ("0.1 m spacing", wavy(100_000)), ("coincident (issue 10)",
                                                           coincident(5_000)),
                        ("coincident (issue 10)", coincident(20_000))]:
        new = timed(functools.partial(prepare_path, path, g, v, speed), args.repeat)
        old = timed(functools.partial(former_tables, path), args.repeat)
        print(f"{label:>24} {len(path):>8} {new * 1e3:>11.2f} {old * 1e3:>10.2f} "
              f"{new / old:>7.3f}")

    print("\n2. path_validator(config)(bytes): parse + validate + geometry + prepare; then the "
          "loop's set_path")
    print(f"{'points':>8} {'bytes':>10} {'validate ms':>12} {'pickle bytes':>13} "
          f"{'unpickle ms':>12} {'set_path us':>12}")
    validate = path_validator(CFG)
    for n in (1_000, 4_000, 9_000):  # 9,000 points at 0.1 m: within the 1 km working radius
        data = dump_path(wavy(n))
        if len(data) > CFG.files.max_upload_bytes:
            continue
        ms = timed(functools.partial(validate, data), args.repeat)
        prepared = validate(data)
        blob = pickle.dumps(prepared, protocol=pickle.HIGHEST_PROTOCOL)
        unpickle = timed(functools.partial(pickle.loads, blob), args.repeat)
        core = GuidanceCore(CFG, bus=None, gnss=None)  # type: ignore[arg-type]  # set_path uses no edge
        set_us = min(timeit.repeat(functools.partial(core.set_path, prepared), number=1000,
                                   repeat=args.repeat)) / 1000
        print(f"{n:>8} {len(data):>10} {ms * 1e3:>12.1f} {len(blob):>13} {unpickle * 1e3:>12.2f} "
              f"{set_us * 1e6:>12.1f}")

    print("\n3. segments examined per PathTracker.update while driving 50 m (counted)")
    print(f"{'points':>8} {'first update':>13} {'max after':>10} {'mean after':>11}")
    for n in (1_000, 100_000):
        tracker = PathTracker.for_prepared(prepare_path(wavy(n), g, v, speed))
        counts = []
        for k in range(2_500):
            x = k * 0.02
            tracker.update(PoseInput(x, 1.5 * math.sin(x / 3.0) + 0.05, 0.0, 0.5))
            counts.append(tracker.examined)
        print(f"{n:>8} {counts[0]:>13} {max(counts[1:]):>10} "
              f"{statistics.fmean(counts[1:]):>11.2f}")


if __name__ == "__main__":
    main()
