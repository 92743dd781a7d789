"""Print the seconds a fixed pure-Python workload takes (best of five).

The vcan0 runner measures it on the host and again inside the VM; the ratio is
exported as ``MOWERD_SLOWDOWN`` so time limits in ``tests/vcan`` scale with the
interpreter speed instead of assuming host speed (TCG runs Python ~17x slower).
"""

import time


def workload() -> int:
    total = 0
    for i in range(1_000_000):
        total += (i * i) % 7
    return total


def best_of(repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        workload()
        best = min(best, time.perf_counter() - t0)
    return best


if __name__ == "__main__":
    print(f"{best_of():.6f}")
