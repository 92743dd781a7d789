"""Replay speed and recording size: the whole SIL ``straight`` run recorded as BLF and as
``.log``, then replayed; the recorded SIL run itself is the reference.

    .venv/bin/python benchmarks/replay.py
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
import time
from pathlib import Path

from daemon.config import load_config
from daemon.recording.replay import replay
from daemon.service.logs import configure_logging
from hil import scenarios
from hil.plant.gnss import GnssParams
from hil.plant.vehicle import PlantParams
from hil.sil import SilOptions, run_sil, sil_config

SIL_TOML = Path(__file__).resolve().parent.parent / "daemon" / "examples" / "sil.toml"


def main() -> None:
    configure_logging("warning")
    logging.getLogger().setLevel(logging.WARNING)
    cfg = load_config(SIL_TOML)
    scenario = scenarios.straight()
    print(f"{'what':<22} {'sim s':>7} {'wall s':>7} {'ticks':>6} {'us/tick':>8} {'x ref':>6} "
          f"{'MB':>6}")
    for fmt in ("blf", "log"):
        with tempfile.TemporaryDirectory() as tmp:
            opts = SilOptions(seed=1, record_dir=tmp, record_format=fmt)
            t0 = time.perf_counter()
            live = run_sil(cfg, scenario, PlantParams.g33(), opts)
            t_sil = time.perf_counter() - t0
            gnss = dataclasses.replace(GnssParams(), fixed_sigma_m=opts.gnss_sigma_m,
                                       latency_s=opts.gnss_latency_s, rate_hz=opts.gnss_rate_hz,
                                       hdt=opts.dual_antenna)
            t0 = time.perf_counter()
            rep = replay(sil_config(cfg, "replay", "replay", gnss), tmp, tmp, scenario.path)
            t_rep = time.perf_counter() - t0
            mb = sum(p.stat().st_size for p in Path(tmp).iterdir()) / 1e6
        ticks = rep.ticks
        print(f"{'SIL run, recording ' + fmt:<22} {live.duration_s:7.1f} {t_sil:7.2f} "
              f"{ticks:6d} {t_sil / ticks * 1e6:8.0f} {1.0:6.2f} {mb:6.2f}")
        print(f"{'replay ' + fmt:<22} {rep.duration_s:7.1f} {t_rep:7.2f} {ticks:6d} "
              f"{t_rep / ticks * 1e6:8.0f} {t_rep / t_sil:6.2f} {'':>6}")


if __name__ == "__main__":
    main()
