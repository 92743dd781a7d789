"""Fixtures for the SocketCAN tier (``make test-vcan``; see hil/vm/test-vcan.sh).

``MOWERD_SLOWDOWN`` (set by the runner from a calibration loop; 1 on a host
with vcan0) scales every time limit: inside the TCG VM Python runs ~17x slower.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator

import can
import pytest

VCAN_CHANNEL = os.environ.get("MOWERD_VCAN_CHANNEL", "vcan0")


@pytest.fixture(scope="session")
def slowdown() -> float:
    return max(1.0, float(os.environ.get("MOWERD_SLOWDOWN", "1")))


@pytest.fixture(scope="session")
def scaled(slowdown: float) -> Callable[[float], float]:
    """``scaled(t)``: a host-speed time limit stretched for this machine."""
    return lambda seconds: seconds * slowdown


@pytest.fixture
def vcan_bus_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two independent socketcan sockets on vcan0 (each sees the other's frames)."""
    try:
        a = can.Bus(interface="socketcan", channel=VCAN_CHANNEL)
    except (OSError, can.CanError) as exc:
        pytest.fail(f"{VCAN_CHANNEL} unusable ({exc}); run the vcan tier with make test-vcan")
    b = can.Bus(interface="socketcan", channel=VCAN_CHANNEL)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()
