"""Commands over MQTT: the payload parser and the gate that decides what reaches mowerd.

A command is a message on ``<base>/cmd/<name>`` (``start``, ``pause``, ``resume``, ``stop``,
``reset``) whose payload is a JSON object ``{"id": "<1-64 characters>", "ts": <Unix time,
seconds>}``.  The rules (docs/mqtt.md, "Commands"):

* a **retained** message is refused, and the bridge clears it from the broker; a message
  that was stored is not an operator's press now.  A retained ``stop`` is carried out
  when its ``ts`` is fresh (someone pressed stop with the wrong flag just now) and
  refused otherwise (a replay);
* a command whose ``ts`` is older than ``max_age_s`` (or later than now by more: the
  clocks disagree) is refused as **stale**; without ``id`` and ``ts`` it is refused;
* a ``stop`` is never refused for being late, nor for lacking ``id`` or ``ts`` or for an
  unreadable payload (Home Assistant's button sends a fixed payload): stopping is always
  safe.  Its result says ``late`` when it was;
* an ``id`` already carried out is refused as a duplicate (QoS 1 may deliver twice);
  ``stop`` excepted.

Pure: the payload, the retain flag and the wall time in, a :class:`Decision` out.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from daemon.commands import OperatorCommand
from daemon.mqtt.contract import COMMANDS

MAX_PAYLOAD_BYTES = 512
MAX_ID_CHARS = 64
REMEMBERED_IDS = 256  # ids carried out that a duplicate is checked against
STOP = OperatorCommand.STOP.value


class PayloadError(ValueError):
    """A command payload that cannot be used; the message says why."""


@dataclass(frozen=True)
class CommandPayload:
    id: str | None
    ts: float | None


def parse_payload(payload: bytes) -> CommandPayload:
    """``{"id": ..., "ts": ...}`` (other keys ignored); PayloadError for anything else."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"payload of {len(payload)} bytes, at most {MAX_PAYLOAD_BYTES}")
    try:
        doc = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise PayloadError('not a JSON object {"id": ..., "ts": ...}') from None
    if not isinstance(doc, dict):
        raise PayloadError('not a JSON object {"id": ..., "ts": ...}')
    return CommandPayload(_id(doc.get("id")), _ts(doc.get("ts")))


def _id(value: Any) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not 1 <= len(value) <= MAX_ID_CHARS \
            or not value.isprintable():
        raise PayloadError(f"id must be a string of 1-{MAX_ID_CHARS} printable characters")
    return value


def _ts(value: Any) -> float | None:
    if value is None:
        return None
    try:
        ts = float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
            else math.nan
    except OverflowError:  # an integer beyond the float range
        ts = math.inf
    if not math.isfinite(ts):
        raise PayloadError("ts must be a number: Unix time in seconds")
    return ts


@dataclass(frozen=True)
class Decision:
    cmd: str
    id: str | None
    execute: bool
    error: str | None = None  # why it is refused
    late: bool = False  # a stop carried out although older than max_age_s
    budget_s: float = math.inf  # mowerd must carry it out within this, or not at all
    clear_retained: bool = False  # the bridge deletes the retained message from the broker


class CommandGate:
    """Decides each command message (see the module's rules)."""

    def __init__(self, max_age_s: float) -> None:
        self.max_age_s = max_age_s
        self._done: OrderedDict[str, None] = OrderedDict()

    def decide(self, name: str, payload: bytes, retained: bool, now_wall: float) -> Decision:
        try:
            parsed: CommandPayload | None = parse_payload(payload)
        except PayloadError as exc:
            parsed, problem = None, str(exc)
        command_id = parsed.id if parsed is not None else None
        if name not in COMMANDS:
            return Decision(name[:40], command_id, False, f"unknown command {name[:40]!r}; "
                            f"expected one of {', '.join(COMMANDS)}", clear_retained=retained)
        age = None if parsed is None or parsed.ts is None else now_wall - parsed.ts
        fresh = age is not None and abs(age) <= self.max_age_s
        if name == STOP:
            if retained and not fresh:
                return Decision(name, command_id, False, "retained stop without a fresh ts: "
                                "a stored message, not a press (refused, cleared)",
                                clear_retained=True)
            return Decision(name, command_id, True, late=age is not None and not fresh,
                            clear_retained=retained)
        if parsed is None:
            return Decision(name, None, False, problem, clear_retained=retained)
        if retained:
            return Decision(name, command_id, False, "retained command refused (and cleared "
                            "from the broker): publish commands with retain false",
                            clear_retained=True)
        if command_id is None or age is None:
            return Decision(name, command_id, False, 'id and ts are required: {"id": "...", '
                            '"ts": <Unix time, s>}')
        if not fresh:
            what = "old" if age > 0 else "in the future"
            return Decision(name, command_id, False, f"stale: ts is {abs(age):.1f} s {what}, "
                            f"at most {self.max_age_s:g} s (commands.max_age_s; are the "
                            "clocks synchronised?)")
        if command_id in self._done:
            return Decision(name, command_id, False, f"duplicate id {command_id!r}: already "
                            "carried out")
        self._done[command_id] = None
        while len(self._done) > REMEMBERED_IDS:
            self._done.popitem(last=False)
        return Decision(name, command_id, True, budget_s=self.max_age_s - age)
