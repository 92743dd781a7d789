"""Frame encoding/decoding through the DBC, with AUTOSAR E2E Profile 2 protection.

Every message with ``CRC`` and ``Counter`` signals is protected: byte 0 is the
CRC-8H2F of ``cantools.autosar.compute_profile2_crc`` over bytes 1..7 and the
message's ``E2EDataID`` DBC attribute (computed by :func:`profile2_crc`); the
low nibble of byte 1 is a 4-bit rolling counter.  Both the daemon and the SIL
plant use this module, so the two ends of the bus share one implementation of
the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, cast

import can
import cantools
import fastcrc
from cantools.database.can import Database, Message

from drivers.canbus import Frame


class FrameError(Exception):
    """A frame that cannot be encoded or decoded; ``reason`` is a short machine name."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    name: str
    signals: dict[str, Any]
    counter: int | None  # None for unprotected messages


class CounterVerdict(Enum):
    FIRST = "first"
    OK = "ok"
    REPEAT = "repeat"
    JUMP = "jump"


class CounterCheck:
    """Rolling 4-bit counter continuity: each frame must be the previous + 1 (mod 16)."""

    def __init__(self) -> None:
        self._last: int | None = None

    def accept(self, counter: int) -> CounterVerdict:
        last, self._last = self._last, counter
        if last is None:
            return CounterVerdict.FIRST
        if counter == (last + 1) & 0xF:
            return CounterVerdict.OK
        return CounterVerdict.REPEAT if counter == last else CounterVerdict.JUMP

    def reset(self) -> None:
        self._last = None


def profile2_crc(payload: bytes | bytearray, data_id: int) -> int:
    """AUTOSAR E2E Profile 2 CRC of a frame: ``cantools.autosar.compute_profile2_crc(payload,
    data_id)`` for payloads of >= 2 bytes and data ids 0..255.

    The same CRC-8H2F (CRC-8/AUTOSAR: poly 0x2F, init 0xFF, xor-out 0xFF) over
    payload[1:] + data id, computed by fastcrc (Rust) instead of cantools' crccheck
    (pure Python, bit by bit): ~0.2 us instead of ~5.5 us, and the SIL checks ~650
    CRCs per simulated second.  tests/test_can_e2e_fast.py proves the two equal.
    """
    return fastcrc.crc8.autosar(payload[1:] + bytes((data_id,)))


def _data_id(msg: Message) -> int | None:
    attr = msg.dbc.attributes.get("E2EDataID") if msg.dbc is not None else None
    names = {s.name for s in msg.signals}
    if attr is None or not {"CRC", "Counter"} <= names:
        return None
    return int(attr.value)


def signal_range(msg: Message, signal: str) -> tuple[float, float]:
    """``(minimum, maximum)`` of one signal; ValueError when the DBC gives it no range."""
    sig = msg.get_signal_by_name(signal)
    if sig.minimum is None or sig.maximum is None:
        raise ValueError(f"{msg.name}.{signal} has no range in the DBC")
    return float(sig.minimum), float(sig.maximum)


Bounds = tuple[frozenset[str], tuple[tuple[str, float, float], ...]]


def _encode_bounds(msg: Message) -> Bounds | None:
    """Signal names and the closed ranges cantools' strict encode accepts (its tolerance of
    1e-6 scale steps included); None for multiplexed and container messages."""
    if msg.is_multiplexed() or msg.is_container:
        return None
    ranges = tuple(
        (s.name,
         -math.inf if s.minimum is None else s.minimum - abs(s.conversion.scale) * 1e-6,
         math.inf if s.maximum is None else s.maximum + abs(s.conversion.scale) * 1e-6)
        for s in msg.signals)
    return frozenset(s.name for s in msg.signals), ranges


def _plainly_encodable(values: dict[str, Any], names: frozenset[str],
                       ranges: tuple[tuple[str, float, float], ...]) -> bool:
    """True when cantools' strict check is sure to pass: exactly the message's signals, each a
    plain int or float inside its range.  Anything else (NaN, inf, bool, str, None, numpy,
    missing or extra signals) is left to the strict check itself, which then raises exactly
    as before.  The check costs ~1 us against strict's ~7 us per frame (the SIL encodes ~340
    frames per simulated second); tests/test_can_e2e_fast.py proves the outcomes equal."""
    if values.keys() != names:
        return False
    for name, lo, hi in ranges:
        v = values[name]
        if (type(v) is not float and type(v) is not int) or not lo <= v <= hi:
            return False
    return True


class E2ECodec:
    """Strict cantools encode/decode by message name, adding/checking counter and CRC.

    Values that are plainly in range skip cantools' own strict check (see
    :func:`_plainly_encodable`); every other value still goes through it.
    """

    def __init__(self, db: Database):
        self._by_name = {m.name: m for m in db.messages}
        self._by_id = {m.frame_id: m for m in db.messages}
        self._data_ids = {m.name: _data_id(m) for m in db.messages}
        self._bounds = {m.name: _encode_bounds(m) for m in db.messages}
        self._ranges = {m.name: tuple((s.name, s.minimum, s.maximum) for s in m.signals)
                        for m in db.messages}

    def message(self, name: str) -> Message:
        return self._by_name[name]

    def frame_id(self, name: str) -> int:
        return self._by_name[name].frame_id

    def is_protected(self, name: str) -> bool:
        return self._data_ids[name] is not None

    def encode(self, name: str, signals: dict[str, Any], counter: int | None = None) -> bytes:
        """Encode strictly (range-checked); protected messages need ``counter`` (0..15)."""
        msg = self._by_name.get(name)
        if msg is None:
            raise FrameError("unknown_message", name)
        data_id = self._data_ids[name]
        values = dict(signals)
        if data_id is not None:
            if counter is None or not 0 <= counter <= 15:
                raise FrameError("bad_counter", f"{name}: counter {counter!r}")
            values["Counter"] = counter
            values["CRC"] = 0
        bounds = self._bounds[name]
        strict = bounds is None or not _plainly_encodable(values, *bounds)
        try:
            payload = bytearray(msg.encode(values, scaling=True, padding=False, strict=strict))
        except Exception as exc:  # cantools raises EncodeError, KeyError, ValueError,
            # TypeError, OverflowError (inf), AttributeError (a numpy integer for a signal
            # with choices): whatever it raises, the values do not encode
            raise FrameError("encode", f"{name}: {type(exc).__name__}: {exc}") from exc
        if data_id is not None:
            payload[0] = profile2_crc(payload, data_id)
        return bytes(payload)

    def decode(self, frame_id: int, data: bytes) -> DecodedFrame:
        """Decode a received frame.

        Raises FrameError with reason 'unknown_id', 'length', 'crc', 'decode' or 'range'.
        """
        msg = self._by_id.get(frame_id)
        if msg is None:
            raise FrameError("unknown_id", hex(frame_id))
        if len(data) != msg.length:
            raise FrameError("length", f"{msg.name}: {len(data)} bytes, expected {msg.length}")
        data_id = self._data_ids[msg.name]
        if data_id is not None and profile2_crc(data, data_id) != data[0]:
            raise FrameError("crc", msg.name)
        try:
            decoded = msg.decode(bytes(data), decode_choices=False, scaling=True,
                                 allow_truncated=False)
        except (cantools.database.DecodeError, ValueError) as exc:
            raise FrameError("decode", f"{msg.name}: {exc}") from exc
        assert isinstance(decoded, dict)
        signals = cast(dict[str, float], decoded)  # decode_choices=False: numbers only
        # cantools checks ranges on encode only; a received value outside its DBC range
        # (e.g. DriveMode 3 in a 2-bit field) is as unusable as a corrupt frame
        for sig_name, minimum, maximum in self._ranges[msg.name]:
            value = signals[sig_name]
            if (minimum is not None and value < minimum) or \
                    (maximum is not None and value > maximum):
                raise FrameError("range", f"{msg.name}.{sig_name} = {value}")
        counter = int(signals["Counter"]) if data_id is not None else None
        return DecodedFrame(msg.name, signals, counter)


class FrameEncoder:
    """Encodes one transmitted message into python-can Messages, owning its rolling counter.

    The counter advances only when a frame was produced.  An encode error is
    counted (``encode_errors``, ``last_error``) and returns None: it never escapes.
    """

    def __init__(self, codec: E2ECodec, name: str):
        self._codec = codec
        self.name = name
        self._frame_id = codec.frame_id(name)
        self._protected = codec.is_protected(name)
        self._counter = 0
        self.encode_errors = 0
        self.last_error: str | None = None

    def encode(self, signals: dict[str, Any]) -> can.Message | None:
        try:
            data = self._codec.encode(self.name, signals,
                                      self._counter if self._protected else None)
        except FrameError as exc:
            self.encode_errors += 1
            self.last_error = str(exc)
            return None
        if self._protected:
            self._counter = (self._counter + 1) & 0xF
        return Frame(arbitration_id=self._frame_id, data=data, is_extended_id=False)
