"""Print the CPU seconds a fixed pure-Python workload takes (best of nine).

CPU time, not wall time: on a loaded host the wall time includes waiting for a
core, which would make the host look slow and the ratio too small.  Inside the
VM the guest's clock runs on while QEMU waits, so there the figure includes
that contention, which is exactly the slowness the tests meet.

The vcan0 runner measures it on the host and again inside the VM; the ratio is
exported as ``MOWERD_SLOWDOWN`` so time limits in ``tests/vcan`` scale with the
interpreter speed instead of assuming host speed (TCG runs Python 10-17x slower).
"""

import time


def workload() -> int:
    total = 0
    for i in range(500_000):
        total += (i * i) % 7
    return total


def best_of(repeats: int = 9) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        workload()
        best = min(best, time.process_time() - t0)
    return best


if __name__ == "__main__":
    print(f"{best_of():.6f}")
