"""Batched standard-normal draws: one numpy call per few thousand samples, plain floats out."""

from __future__ import annotations

import numpy as np

_BATCH = 4096


class NormalStream:
    """Standard normal numbers from a seeded Generator, drawn in batches (cheap per sample)."""

    def __init__(self, rng: np.random.Generator):
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(_BATCH).tolist()
            self._i = 0
        self._i += 1
        return self._buf[self._i - 1]
