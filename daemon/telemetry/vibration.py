"""Vibration from IMU acceleration: RMS per axis, dominant and mean frequency per window.

Liu et al. 2024 (section 6, Table 5) compare controllers by the *mean vibration
frequency* of the machine.  Per window we estimate the power spectral density
Welch-style (Hann window, 50 % overlapping segments, mean of the periodograms)
with numpy's FFT, summed over the three axes after removing each axis' mean
(gravity and slope).  The dominant frequency is the peak of that PSD, the mean
frequency its centroid sum(f P) / sum(P), both without the DC bin.  The run's
mean vibration frequency is the mean of its windows' mean frequencies.

Hand-written rather than ``scipy.signal.welch`` so the daemon's hot loop does
not import scipy; the tests check it against scipy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.values import ImuSample


@dataclass(frozen=True, eq=False)
class VibrationWindow:
    t_start: float
    t_end: float
    n: int  # acceleration samples in the window
    rms_mps2: tuple[float, float, float]  # x, y, z, mean removed
    dominant_hz: float
    mean_hz: float
    freqs_hz: np.ndarray
    psd: np.ndarray  # (m/s^2)^2 / Hz, summed over the axes


def welch_psd(x: np.ndarray, rate_hz: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD of the columns of ``x`` (N, k) summed over columns: (freqs, psd)."""
    data = np.asarray(x, dtype=float)
    if data.ndim == 1:
        data = data[:, None]
    n = data.shape[0]
    nperseg = min(nperseg, n)
    if nperseg < 2:
        raise ValueError("need at least two samples for a spectrum")
    step = nperseg // 2 or 1
    window = np.hanning(nperseg + 1)[:-1]  # periodic Hann, as scipy's default
    scale = 1.0 / (rate_hz * float(np.sum(window**2)))
    starts = range(0, n - nperseg + 1, step)
    acc = np.zeros(nperseg // 2 + 1)
    for s in starts:
        seg = data[s : s + nperseg]
        seg = (seg - seg.mean(axis=0)) * window[:, None]
        spec = np.abs(np.fft.rfft(seg, axis=0)) ** 2
        acc += spec.sum(axis=1)
    psd = acc * scale / len(starts)
    if nperseg % 2 == 0:
        psd[1:-1] *= 2.0
    else:
        psd[1:] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / rate_hz), psd


def analyse_window(
    t: Sequence[float] | np.ndarray, accel: np.ndarray, rate_hz: float, nperseg: int = 128,
) -> VibrationWindow:
    """Vibration figures for one window of (N, 3) accelerations sampled at ``rate_hz``."""
    a = np.asarray(accel, dtype=float).reshape(-1, 3)
    centred = a - a.mean(axis=0)
    rms = np.sqrt(np.mean(centred**2, axis=0))
    freqs, psd = welch_psd(centred, rate_hz, nperseg)
    f, p = freqs[1:], psd[1:]
    total = float(p.sum())
    if total > 0:
        dominant = float(f[int(np.argmax(p))])
        mean = float(np.sum(f * p) / total)
    else:
        dominant = mean = 0.0
    return VibrationWindow(float(t[0]), float(t[-1]), len(a),
                           (float(rms[0]), float(rms[1]), float(rms[2])), dominant, mean,
                           freqs, psd)


def mean_vibration_hz(windows_mean_hz: Sequence[float]) -> float | None:
    """The paper's per-run mean vibration frequency: mean of the windows' mean frequencies."""
    vals = [v for v in windows_mean_hz if v == v]
    return sum(vals) / len(vals) if vals else None


class VibrationWindower:
    """Collects ImuSample accelerations and yields a VibrationWindow every ``window_s``.

    The loop calls :meth:`feed` per IMU sample; it only copies three floats
    except once per window, when it runs :func:`analyse_window` (tens of µs).
    """

    def __init__(self, rate_hz: float, window_s: float, nperseg: int = 128):
        if rate_hz <= 0 or window_s <= 0:
            raise ValueError("rate_hz and window_s must be > 0")
        self.rate_hz = rate_hz
        self.nperseg = nperseg
        self._size = max(2, round(rate_hz * window_s))
        self._accel = np.empty((self._size, 3))
        self._t = np.empty(self._size)
        self._n = 0

    def feed(self, sample: ImuSample) -> VibrationWindow | None:
        i = self._n
        self._accel[i] = sample.accel
        self._t[i] = sample.t_rx
        self._n = i + 1
        if self._n < self._size:
            return None
        self._n = 0
        return analyse_window(self._t, self._accel, self.rate_hz, self.nperseg)

    def reset(self) -> None:
        """Forget a partial window (e.g. after an IMU gap or at a run's start)."""
        self._n = 0
