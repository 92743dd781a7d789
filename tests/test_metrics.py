"""daemon.core.metrics: the one definition of the tracking metrics."""

from __future__ import annotations

import math

import numpy as np

from daemon.core.metrics import chattering, settled_after, xte_stats


def test_xte_stats_of_known_samples() -> None:
    stats = xte_stats([0.03, -0.04, 0.0, 0.0])
    assert stats == {"samples": 4, "rms_m": 0.025, "max_m": 0.04,
                     "p95_m": round(float(np.percentile([0.03, 0.04, 0.0, 0.0], 95)), 5)}


def test_settled_after_holds_to_the_end() -> None:
    t = np.arange(10) * 0.1
    xte = np.array([0.2, 0.1, 0.06, 0.04, 0.03, 0.02, 0.01, 0.0, 0.0, 0.0])
    heading = np.zeros(10)
    assert math.isclose(settled_after(t, xte, heading, 0.0) or -1, 0.3)
    assert settled_after(t, xte, heading, 0.5) == 0.0  # inside the band from t0 on
    xte[-1] = 0.1  # leaves the band at the last sample: never settled
    assert settled_after(t, xte, heading, 0.0) is None
    assert settled_after(t, np.zeros(10), np.full(10, math.radians(3.0)), 0.0) is None


def test_chattering_is_total_variation_per_second() -> None:
    t = np.array([0.0, 1.0, 2.0])
    assert chattering(t, np.array([0.0, 1.0, 0.0])) == 1.0
    assert chattering(t, np.array([0.0, math.nan, 0.5])) == 0.25  # NaN commands left out
    assert chattering(t[:1], np.array([1.0])) == 0.0
