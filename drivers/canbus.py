"""CAN access through python-can only, with error counting and re-open back-off.

:class:`CanBus` never lets a bus error escape: python-can's ``CanError`` family
and ``OSError`` from ``recv``/``send``/open are caught, counted and latched in
``bus_fault`` (the supervisor's CAN_BUS fault), and the bus is shut down and
re-opened with exponential back-off timed from the ``now`` argument (no clock
is read here).  A full transmit queue (ENOBUFS) is counted and latched too, but
does not re-open the bus: the kernel queue belongs to the interface, so a new
socket would not drain it (it fills when no other node acknowledges frames).

Two ports are declared here, the python-can ``BusABC`` of this layer: :class:`BusPort`, what
one control period needs of a channel (the guidance core takes it; :class:`CanBus`,
``daemon.recording.tap.RecordingCanBus`` and ``daemon.recording.replay.ReplayBus`` satisfy it), and
:class:`ManagedBus`, that plus the opening and closing the daemon service does (CanBus and
RecordingCanBus).
"""

from __future__ import annotations

import contextlib
import copy
import errno
import itertools
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import can

# SocketCAN error-frame class bit for bus-off (linux/can/error.h CAN_ERR_BUSOFF)
CAN_ERR_BUSOFF = 0x00000040

BusFactory = Callable[[], can.BusABC]

_virtual_ids = itertools.count()


class Frame(can.Message):
    """A ``can.Message`` that python-can's ``virtual`` bus copies cheaply.

    The virtual bus deep-copies every frame it delivers, and ``can.Message.__deepcopy__``
    copies the bytearray payload through ``copy.deepcopy``'s generic reduce path (~5 of
    its ~9 us; the in-process SIL moves ~340 frames per simulated second).  The copy
    made here is the same plain ``can.Message``, field for field, with the payload
    copied by ``bytearray()``.  Any other bus just reads a Frame as a Message.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> can.Message:
        return can.Message(
            timestamp=self.timestamp, arbitration_id=self.arbitration_id,
            is_extended_id=self.is_extended_id, is_remote_frame=self.is_remote_frame,
            is_error_frame=self.is_error_frame, channel=copy.deepcopy(self.channel, memo),
            dlc=self.dlc, data=bytearray(self.data), is_fd=self.is_fd, is_rx=self.is_rx,
            bitrate_switch=self.bitrate_switch, error_state_indicator=self.error_state_indicator)


def virtual_channel_name(prefix: str = "mowerd") -> str:
    """A channel name no other python-can ``virtual`` bus in this process uses."""
    return f"{prefix}-{os.getpid()}-{next(_virtual_ids)}"


def _is_enobufs(exc: BaseException) -> bool:
    code = getattr(exc, "error_code", None) if isinstance(exc, can.CanError) else None
    if isinstance(exc, OSError):
        code = exc.errno
    return code == errno.ENOBUFS or "No buffer space" in str(exc)


@dataclass
class BusCounters:
    """A channel's frame and error counts (the status reply's ``counters.bus``)."""

    frames_rx: int = 0
    frames_tx: int = 0
    rx_errors: int = 0
    tx_errors: int = 0
    tx_buffer_full: int = 0
    error_frames: int = 0
    bus_off: int = 0
    opens: int = 0
    open_failures: int = 0


class BusPort(Protocol):
    """A CAN channel as one control period uses it: non-blocking, never raising."""

    @property
    def bus_fault(self) -> bool:
        """Latched by any bus error until :meth:`clear_fault`."""

    @property
    def counters(self) -> BusCounters: ...

    def poll(self, now: float, max_frames: int = 256) -> list[can.Message]:
        """Every frame already received (at most ``max_frames``)."""

    def send(self, msg: can.Message, now: float) -> bool:
        """Queue one frame; False when it was not sent."""

    def clear_fault(self) -> None: ...


class ManagedBus(BusPort, Protocol):
    """A :class:`BusPort` whose owner opens and closes it (the daemon service)."""

    @property
    def healthy(self) -> bool: ...

    @property
    def last_error(self) -> str | None: ...

    def open(self, now: float) -> bool: ...

    def shutdown(self) -> None: ...


class CanBus:
    """One CAN channel.  ``poll(now)`` and ``send(msg, now)`` are non-blocking and never raise.

    ``healthy`` is True while the bus is open; ``bus_fault`` is latched by any bus
    error until :meth:`clear_fault`.  ``bus_factory`` replaces ``can.Bus(...)``
    (tests inject failing buses through it).
    """

    def __init__(self, interface: str, channel: str, bitrate: int | None = None, *,
                 backoff_s: float = 0.2, backoff_max_s: float = 5.0,
                 bus_factory: BusFactory | None = None, receive_own_messages: bool = False):
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.backoff_s = backoff_s
        self.backoff_max_s = backoff_max_s
        self._factory = bus_factory or self._open_python_can
        self._receive_own = receive_own_messages
        self._bus: can.BusABC | None = None
        self._delay = backoff_s
        self._retry_at = -float("inf")
        self.bus_fault = False
        self.last_error: str | None = None
        self.counters = BusCounters()

    def _open_python_can(self) -> can.BusABC:
        kwargs: dict[str, Any] = {"receive_own_messages": self._receive_own}
        if self.bitrate is not None and self.interface != "socketcan":
            kwargs["bitrate"] = self.bitrate  # socketcan: the bitrate is set with `ip link`
        return can.Bus(interface=self.interface, channel=self.channel, ignore_config=True,
                       **kwargs)

    @property
    def healthy(self) -> bool:
        return self._bus is not None

    def open(self, now: float) -> bool:
        """Open now if closed and the back-off has expired; True when the bus is open."""
        if self._bus is not None:
            return True
        if now < self._retry_at:
            return False
        try:
            self._bus = self._factory()
        except (can.CanError, OSError, ValueError) as exc:
            self.counters.open_failures += 1
            self._fail(exc, now)
            return False
        self.counters.opens += 1
        return True

    def _fail(self, exc: BaseException, now: float) -> None:
        """Latch the fault, close the bus and schedule the next attempt."""
        self.bus_fault = True
        self.last_error = f"{type(exc).__name__}: {exc}"
        self._close()
        self._retry_at = now + self._delay
        self._delay = min(self._delay * 2.0, self.backoff_max_s)

    def _close(self) -> None:
        if self._bus is not None:
            bus, self._bus = self._bus, None
            with contextlib.suppress(can.CanError, OSError, ValueError):
                bus.shutdown()  # a vanished interface: nothing left to release

    def poll(self, now: float, max_frames: int = 256) -> list[can.Message]:
        """Every frame already received (at most ``max_frames``), without blocking.

        Error frames are counted (and latch ``bus_fault``), not returned; a bus-off
        error frame also re-opens the bus.
        """
        if not self.open(now):
            return []
        assert self._bus is not None
        out: list[can.Message] = []
        try:
            while len(out) < max_frames:
                msg = self._bus.recv(timeout=0)
                if msg is None:
                    break
                if msg.is_error_frame:
                    self.counters.error_frames += 1
                    self.bus_fault = True
                    if msg.arbitration_id & CAN_ERR_BUSOFF:
                        self.counters.bus_off += 1
                        self._fail(can.CanOperationError("bus-off error frame"), now)
                        break
                    continue
                out.append(msg)
        except (can.CanError, OSError, ValueError) as exc:
            self.counters.rx_errors += 1
            self._fail(exc, now)
        else:
            if self._bus is not None:
                self._delay = self.backoff_s  # the bus works again: next failure retries fast
        self.counters.frames_rx += len(out)
        return out

    def send(self, msg: can.Message, now: float) -> bool:
        """Queue one frame for transmission; False (and counted) when it was not sent."""
        if not self.open(now):
            self.counters.tx_errors += 1
            return False
        assert self._bus is not None
        try:
            self._bus.send(msg, timeout=0)
        except (can.CanError, OSError, ValueError) as exc:
            self.counters.tx_errors += 1
            if _is_enobufs(exc) or isinstance(exc, can.CanTimeoutError):
                self.counters.tx_buffer_full += 1
                self.bus_fault = True
                self.last_error = f"{type(exc).__name__}: {exc}"
            else:
                self._fail(exc, now)
            return False
        self.counters.frames_tx += 1
        return True

    def clear_fault(self) -> None:
        """Acknowledge the latched ``bus_fault`` (the bus may still be re-opening)."""
        self.bus_fault = False

    def shutdown(self) -> None:
        self._close()
        self._retry_at = float("inf")

    def __enter__(self) -> CanBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


def open_virtual_pair(now: float = 0.0, prefix: str = "mowerd") -> tuple[CanBus, CanBus]:
    """Two connected python-can ``virtual`` buses on a channel of their own (tests, in-process
    SIL): what one sends, the other receives."""
    channel = virtual_channel_name(prefix)
    a, b = CanBus("virtual", channel), CanBus("virtual", channel)
    a.open(now)
    b.open(now)
    return a, b
