"""CanBus over python-can's virtual interface, including an injected failing bus."""

from __future__ import annotations

import errno

import can
import pytest

from drivers.canbus import CAN_ERR_BUSOFF, CanBus, open_virtual_pair, virtual_channel_name


@pytest.fixture
def pair():
    a, b = open_virtual_pair()
    yield a, b
    a.shutdown()
    b.shutdown()


def _msg(i: int) -> can.Message:
    return can.Message(arbitration_id=0x100 + i, data=bytes([i] * 8), is_extended_id=False)


def test_pair_round_trip_and_counters(pair) -> None:
    a, b = pair
    assert a.healthy and b.healthy and a.channel == b.channel
    for i in range(5):
        assert a.send(_msg(i), now=0.0)
    got = b.poll(now=0.0)
    assert [m.arbitration_id for m in got] == [0x100 + i for i in range(5)]
    assert a.counters.frames_tx == 5 and b.counters.frames_rx == 5
    assert a.poll(now=0.0) == []  # no own messages
    assert not a.bus_fault and not b.bus_fault


def test_poll_respects_max_frames(pair) -> None:
    a, b = pair
    for i in range(10):
        a.send(_msg(i), 0.0)
    assert len(b.poll(0.0, max_frames=4)) == 4
    assert len(b.poll(0.0)) == 6


def test_unique_channels_do_not_talk() -> None:
    assert virtual_channel_name() != virtual_channel_name()
    a, _ = first = open_virtual_pair()
    c, d = second = open_virtual_pair()
    a.send(_msg(1), 0.0)
    assert d.poll(0.0) == [] and c.poll(0.0) == []
    for bus in (*first, *second):
        bus.shutdown()


class FailingBus(can.BusABC):
    """A python-can bus whose every operation fails the way a vanished can0 does."""

    def __init__(self, send_exc: Exception | None = None, recv_exc: Exception | None = None,
                 frames: list[can.Message] | None = None):
        super().__init__(channel="failing")
        self.send_exc, self.recv_exc = send_exc, recv_exc
        self.frames = list(frames or [])
        self.closed = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.send_exc is not None:
            raise self.send_exc

    def _recv_internal(self, timeout: float | None):
        if self.frames:
            return self.frames.pop(0), False
        if self.recv_exc is not None:
            raise self.recv_exc
        return None, False

    def shutdown(self) -> None:
        self.closed = True
        super().shutdown()


def test_recv_error_is_counted_latched_and_reopened_with_backoff() -> None:
    made: list[FailingBus] = []

    def factory() -> FailingBus:
        made.append(FailingBus(recv_exc=can.CanOperationError("Network is down", errno.ENETDOWN)))
        return made[-1]

    bus = CanBus("virtual", "x", backoff_s=0.1, backoff_max_s=0.4, bus_factory=factory)
    assert bus.poll(0.0) == []
    assert bus.counters.rx_errors == 1 and bus.bus_fault and not bus.healthy and made[0].closed
    assert "Network is down" in (bus.last_error or "")
    assert bus.poll(0.05) == [] and len(made) == 1  # still backing off
    bus.poll(0.1)  # re-opened, fails again: next delay 0.2
    assert len(made) == 2
    bus.poll(0.29)
    assert len(made) == 2
    bus.poll(0.31)
    assert len(made) == 3  # next delay 0.4 (max)
    bus.poll(0.72)
    bus.poll(1.13)
    assert len(made) == 5  # the delay stays at backoff_max_s
    bus.clear_fault()
    assert not bus.bus_fault


def test_open_failure_is_counted_and_retried() -> None:
    attempts = []

    def factory() -> can.BusABC:
        attempts.append(1)
        if len(attempts) < 3:
            raise can.CanInitializationError("no such device")
        return FailingBus()

    bus = CanBus("socketcan", "can9", backoff_s=1.0, bus_factory=factory)
    assert not bus.send(_msg(0), 0.0)
    assert bus.counters.open_failures == 1 and bus.counters.tx_errors == 1 and bus.bus_fault
    assert bus.poll(0.5) == []
    bus.poll(1.0)
    assert bus.counters.open_failures == 2
    bus.poll(3.0)
    assert bus.healthy and bus.counters.opens == 1
    assert bus.send(_msg(0), 3.0)


def test_full_tx_buffer_is_a_fault_without_reopen() -> None:
    inner = FailingBus(send_exc=can.CanOperationError(
        "Failed to transmit: [Errno 105] No buffer space available", errno.ENOBUFS))
    bus = CanBus("socketcan", "can0", bus_factory=lambda: inner)
    assert not bus.send(_msg(0), 0.0)
    assert bus.counters.tx_buffer_full == 1 and bus.bus_fault and bus.healthy and not inner.closed
    inner.send_exc = OSError(errno.ENOBUFS, "No buffer space available")
    assert not bus.send(_msg(0), 0.0)
    assert bus.counters.tx_buffer_full == 2 and bus.healthy


def test_send_error_reopens() -> None:
    made: list[FailingBus] = []

    def factory() -> FailingBus:
        made.append(FailingBus(send_exc=OSError(errno.ENODEV, "No such device")))
        return made[-1]

    bus = CanBus("socketcan", "can0", backoff_s=0.5, bus_factory=factory)
    assert not bus.send(_msg(0), 0.0)
    assert bus.counters.tx_errors == 1 and not bus.healthy and made[0].closed
    assert not bus.send(_msg(0), 0.2) and len(made) == 1
    bus.send(_msg(0), 0.5)
    assert len(made) == 2


def test_error_frames_are_counted_not_returned_and_bus_off_reopens() -> None:
    err = can.Message(arbitration_id=0x4, is_error_frame=True, data=bytes(8))
    busoff = can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8))
    made: list[FailingBus] = []

    def factory() -> FailingBus:
        made.append(FailingBus(frames=[_msg(1), err, _msg(2), busoff, _msg(3)]))
        return made[-1]

    bus = CanBus("socketcan", "can0", backoff_s=0.2, bus_factory=factory)
    got = bus.poll(0.0)
    assert [m.arbitration_id for m in got] == [0x101, 0x102]
    assert bus.counters.error_frames == 2 and bus.counters.bus_off == 1
    assert bus.bus_fault and not bus.healthy
    bus.poll(0.2)
    assert len(made) == 2


def test_real_python_can_open_failure_is_caught() -> None:
    bus = CanBus("socketcan", "mowerd-no-such-if", backoff_s=0.1)
    assert bus.poll(0.0) == []
    assert bus.counters.open_failures == 1 and bus.bus_fault
