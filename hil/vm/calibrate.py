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

# best_of() on this project's 2-core CI machine kind when it is quiet (0.0236-0.0246 s
# measured); a loaded host reads higher (0.037-0.043 s seen), a faster one lower.
QUIET_HOST_S = 0.025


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
