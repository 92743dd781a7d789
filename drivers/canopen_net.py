"""canopen's :class:`~canopen.Network` on the caller's bus and the caller's clock.

canopen normally owns a python-can bus and a notifier thread, and runs periodic frames
(heartbeat producer, cyclic PDOs) on the bus's own timer.  mowerd's loop owns its bus
(:class:`~drivers.canbus.BusPort`) and its time (simulated in SIL), so this network has
neither: what canopen sends is queued in :attr:`PortNetwork.outbox` for the caller to send,
what the caller received goes in through ``notify(can_id, data, now)`` (canopen's own
entry point for custom back-ends), and periodic tasks send when :meth:`PortNetwork.tick`
passes their time.  No thread, no wall clock.
"""

from __future__ import annotations

from collections.abc import Sequence

import can
import canopen


class TickedTask:
    """A periodic frame sent by :meth:`PortNetwork.tick` (canopen's ``send_periodic`` API:
    ``update(data)``, ``stop()``)."""

    def __init__(self, network: PortNetwork, can_id: int, data: bytes, period_s: float):
        self._network = network
        self.can_id, self.data, self.period_s = can_id, bytes(data), period_s
        self.next_t: float | None = None  # first tick sends at once
        self.stopped = False

    def update(self, data: Sequence[int] | bytes) -> None:
        self.data = bytes(data)

    def stop(self) -> None:
        self.stopped = True

    def due(self, now: float) -> bool:
        if self.stopped:
            return False
        if self.next_t is None or now >= self.next_t - 1e-9:
            base = now if self.next_t is None else self.next_t
            self.next_t = max(base + self.period_s, now)
            return True
        return False


class PortNetwork(canopen.Network):
    """A canopen network whose frames go to :attr:`outbox` and whose time is the caller's."""

    def __init__(self) -> None:
        super().__init__(None)
        self.outbox: list[can.Message] = []
        self.tasks: list[TickedTask] = []

    def send_message(self, can_id: int, data: bytes | Sequence[int],
                     remote: bool = False) -> None:
        self.outbox.append(can.Message(arbitration_id=can_id, data=bytes(data),
                                       is_extended_id=can_id > 0x7FF, is_remote_frame=remote))

    def send_periodic(self, can_id: int, data: bytes | Sequence[int], period: float,  # type: ignore[override]
                      remote: bool = False) -> TickedTask:
        task = TickedTask(self, can_id, bytes(data), period)
        self.tasks = [t for t in self.tasks if not t.stopped]
        self.tasks.append(task)
        return task

    def tick(self, now: float) -> None:
        """Queue every periodic frame that is due at ``now``."""
        for task in self.tasks:
            if task.due(now):
                self.send_message(task.can_id, task.data)

    def take(self) -> list[can.Message]:
        """The frames queued since the last call."""
        out, self.outbox = self.outbox, []
        return out
