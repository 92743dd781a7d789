"""Tracking metrics: one definition, used by the SIL, replay, the benchmarks and the tests.

Pure functions over sample arrays (DESIGN, "Metrics"): statistics of the
cross-track error, the settling (recovery) time after a turn or a disturbance,
and chattering.  Coverage (swept deck area) is not measured yet.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

SETTLE_HEADING_RAD = math.radians(2.0)  # |heading error| band of the settling time
SETTLE_XTE_M = 0.05  # |xte| band of the settling time


def xte_stats(xte: np.ndarray | list[float]) -> dict[str, Any]:
    """RMS, max and 95th percentile of |xte| (m, rounded to 10 µm) over non-empty samples."""
    a = np.abs(np.asarray(xte, dtype=float))
    return {"samples": len(a), "rms_m": round(float(np.sqrt(np.mean(a ** 2))), 5),
            "max_m": round(float(a.max()), 5),
            "p95_m": round(float(np.percentile(a, 95)), 5)}


def settled_after(t: np.ndarray, xte: np.ndarray, heading_error: np.ndarray, t0: float, *,
                  heading_rad: float = SETTLE_HEADING_RAD,
                  xte_m: float = SETTLE_XTE_M) -> float | None:
    """Seconds from ``t0`` until |heading error| < ``heading_rad`` and |xte| < ``xte_m``
    hold for the rest of the samples: 0.0 when they hold from ``t0`` on, None when they
    do not hold at the last sample."""
    ok = (np.abs(heading_error) < heading_rad) & (np.abs(xte) < xte_m)
    bad = (t >= t0) & ~ok
    if not bad.any():
        return 0.0
    last_bad = int(np.nonzero(bad)[0][-1])
    if last_bad + 1 >= len(t):
        return None
    return float(t[last_bad + 1] - t0)


def chattering(t: np.ndarray, omega: np.ndarray) -> float:
    """Total variation of the commanded yaw rate per second (rad/s per s, rounded to 1e-5)
    over the samples' time span; non-finite commands are left out; 0.0 without a span."""
    omega = omega[np.isfinite(omega)]
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if span > 0 and len(omega) > 1:
        return round(float(np.sum(np.abs(np.diff(omega)))) / span, 5)
    return 0.0
