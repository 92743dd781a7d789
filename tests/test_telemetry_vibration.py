"""Vibration: Welch PSD (checked against scipy), dominant/mean frequency, the windower."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from daemon.telemetry.vibration import (
    VibrationWindower,
    analyse_window,
    mean_vibration_hz,
    welch_psd,
)
from drivers.values import ImuSample

RATE = 200.0


def test_psd_matches_scipy_welch() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=1000)
    f, p = welch_psd(x, RATE, 128)
    fs, ps = signal.welch(x, RATE, window="hann", nperseg=128, detrend="constant")
    assert np.allclose(f, fs) and np.allclose(p, ps, rtol=1e-9)


@pytest.mark.parametrize("freq", [16.93, 36.76, 52.0])
def test_dominant_frequency_of_a_sinusoid(freq: float) -> None:
    t = np.arange(0, 4.0, 1 / RATE)
    accel = np.column_stack([0.2 * np.sin(2 * np.pi * freq * t), np.zeros_like(t),
                             9.81 + 0.5 * np.sin(2 * np.pi * freq * t + 1.0)])
    w = analyse_window(t, accel, RATE, nperseg=256)
    assert w.dominant_hz == pytest.approx(freq, abs=RATE / 256)
    assert w.mean_hz == pytest.approx(freq, abs=2.0)
    assert w.rms_mps2[0] == pytest.approx(0.2 / np.sqrt(2), rel=0.02)
    assert w.rms_mps2[1] == 0.0
    assert w.rms_mps2[2] == pytest.approx(0.5 / np.sqrt(2), rel=0.02)  # gravity removed


def test_mean_frequency_is_the_power_weighted_centroid() -> None:
    t = np.arange(0, 8.0, 1 / RATE)
    z = np.sin(2 * np.pi * 20 * t) + np.sqrt(3) * np.sin(2 * np.pi * 60 * t)  # power 1 : 3
    w = analyse_window(t, np.column_stack([0 * t, 0 * t, z]), RATE, nperseg=400)
    assert w.dominant_hz == pytest.approx(60.0, abs=0.5)
    assert w.mean_hz == pytest.approx(50.0, abs=1.0)


def test_windower_yields_one_result_per_window() -> None:
    windower = VibrationWindower(RATE, 1.0, nperseg=64)
    results = []
    for i in range(int(3.5 * RATE)):
        t = i / RATE
        r = windower.feed(ImuSample(t, (0.0, 0.0, 9.81 + np.sin(2 * np.pi * 25 * t)),
                                    (0.0, 0.0, 0.0)))
        if r is not None:
            results.append(r)
    assert len(results) == 3
    assert [r.n for r in results] == [200, 200, 200]
    assert results[1].t_start == pytest.approx(1.0)
    assert all(abs(r.dominant_hz - 25.0) <= RATE / 64 for r in results)
    assert mean_vibration_hz([r.mean_hz for r in results]) == pytest.approx(25.0, abs=1.5)
    assert mean_vibration_hz([]) is None
