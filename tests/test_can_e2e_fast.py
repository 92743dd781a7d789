"""The fast paths of drivers.e2e agree with cantools' own functions, value for value."""

from __future__ import annotations

from typing import Any

import numpy as np
from cantools.autosar import check_profile2_crc, compute_profile2_crc
from cantools.database.namedsignalvalue import NamedSignalValue
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dbc import load_database
from drivers.e2e import E2ECodec, FrameEncoder, FrameError, profile2_crc

DB = load_database()
CODEC = E2ECodec(DB)
PROTECTED = [m for m in DB.messages if CODEC.is_protected(m.name)]
payloads = st.binary(min_size=2, max_size=64)
data_ids = st.integers(0, 255)


@settings(max_examples=300)
@given(payloads, data_ids)
def test_profile2_crc_is_cantools_compute_profile2_crc(payload: bytes, data_id: int) -> None:
    assert profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)
    assert profile2_crc(bytearray(payload), data_id) == compute_profile2_crc(payload, data_id)


@settings(max_examples=300)
@given(payloads, data_ids, st.integers(0, 255))
def test_crc_check_agrees_with_cantools_check_profile2_crc(payload: bytes, data_id: int,
                                                           crc_byte: int) -> None:
    for frame in (payload, bytes((crc_byte,)) + payload[1:]):
        assert (profile2_crc(frame, data_id) == frame[0]) is check_profile2_crc(frame, data_id)


@settings(max_examples=200)
@given(st.sampled_from(PROTECTED), st.binary(min_size=8, max_size=8))
def test_codec_accepts_exactly_the_frames_cantools_check_accepts(msg, payload: bytes) -> None:
    data_id = int(msg.dbc.attributes["E2EDataID"].value)
    for frame in (payload, bytes((compute_profile2_crc(payload, data_id),)) + payload[1:]):
        try:
            CODEC.decode(msg.frame_id, frame)
        except FrameError as exc:
            crc_rejected = exc.reason == "crc"
        else:
            crc_rejected = False
        assert crc_rejected is not check_profile2_crc(frame, data_id)


def test_encoded_frames_carry_the_cantools_crc() -> None:
    for msg in PROTECTED:
        values = {s.name: 0 if s.minimum is None else s.minimum for s in msg.signals
                  if s.name not in ("CRC", "Counter")}
        for counter in range(16):
            data = CODEC.encode(msg.name, values, counter)
            data_id = int(msg.dbc.attributes["E2EDataID"].value)
            assert check_profile2_crc(data, data_id)


# ------------------------------------------------------------------ encode: fast range check


def strict_encode(name: str, signals: dict[str, Any], counter: int | None) -> bytes:
    """E2ECodec.encode as it was: cantools' strict encode on every frame, cantools' CRC."""
    msg = DB.get_message_by_name(name)
    data_id = int(msg.dbc.attributes["E2EDataID"].value) if CODEC.is_protected(name) else None
    values = dict(signals)
    if data_id is not None:
        if counter is None or not 0 <= counter <= 15:
            raise FrameError("bad_counter", f"{name}: counter {counter!r}")
        values["Counter"] = counter
        values["CRC"] = 0
    try:
        payload = bytearray(msg.encode(values, scaling=True, padding=False, strict=True))
    except Exception as exc:  # as E2ECodec.encode
        raise FrameError("encode", f"{name}: {type(exc).__name__}: {exc}") from exc
    if data_id is not None:
        payload[0] = compute_profile2_crc(bytes(payload), data_id)
    return bytes(payload)


def outcome(encode: Any, *args: Any) -> tuple[Any, ...]:
    try:
        return ("ok", encode(*args))
    except FrameError as exc:
        return ("FrameError", exc.reason, str(exc))
    except Exception as exc:  # whatever escapes must escape both ways alike
        return (type(exc).__name__, str(exc))


def signal_values(sig: Any) -> st.SearchStrategy[Any]:
    tol = abs(sig.conversion.scale) * 1e-6
    lo, hi = sig.minimum, sig.maximum
    edges = [lo, hi, lo - tol / 2, hi + tol / 2, lo - 2 * tol, hi + 2 * tol, lo - 1, hi + 1]
    choices = [str(c) for c in (sig.conversion.choices or {}).values()]
    named = [NamedSignalValue(int(k), str(v)) for k, v in (sig.conversion.choices or {}).items()]
    return st.one_of(
        st.floats(lo - 1, hi + 1), st.sampled_from(edges), st.integers(int(lo) - 2, int(hi) + 2),
        st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2 ** 70), 2 ** 70),
        st.booleans(), st.none(), st.text(max_size=4), st.sampled_from([*choices, "NoSuch"]),
        st.floats(lo - 1, hi + 1).map(np.float64), st.integers(int(lo), int(hi)).map(np.int64),
        st.sampled_from(named or [NamedSignalValue(0, "Off")]),
    )


@st.composite
def encode_inputs(draw: st.DrawFn) -> tuple[str, dict[str, Any], Any]:
    msg = draw(st.sampled_from(DB.messages))
    own = [s for s in msg.signals if not CODEC.is_protected(msg.name)
           or s.name not in ("CRC", "Counter")]
    values = {s.name: draw(signal_values(s)) for s in msg.signals}
    keep = draw(st.sets(st.sampled_from([s.name for s in own]))) if draw(st.booleans()) \
        else {s.name for s in own}
    signals = {k: v for k, v in values.items() if k in keep}
    if draw(st.integers(0, 9)) == 0:
        signals["Bogus"] = 1.0
    counter = draw(st.one_of(st.integers(-1, 16), st.none(), st.just(3.0)))
    return msg.name, signals, counter


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(encode_inputs())
def test_encode_rejects_and_accepts_exactly_like_strict_cantools(case: tuple[Any, ...]) -> None:
    name, signals, counter = case
    assert outcome(CODEC.encode, name, signals, counter) == \
        outcome(strict_encode, name, signals, counter)


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@example(("TRACK_CMD", {"LeftSpeed": float("inf"), "RightSpeed": 0.0, "DriveMode": 1}, 0))
@example(("REMOTE_CMD", {"EStop": 0.0, "Pause": 0.0, "Resume": np.int64(0)}, 0))
@given(encode_inputs())
def test_a_frame_encoder_never_raises_it_counts(case: tuple[Any, ...]) -> None:
    """FrameEncoder's contract: any values give a frame or None with the error counted."""
    name, signals, _ = case
    encoder = FrameEncoder(CODEC, name)
    msg = encoder.encode(signals)
    assert (msg is None) == (encoder.encode_errors == 1)
    assert msg is not None or encoder.last_error


@settings(max_examples=300)
@given(st.sampled_from(DB.messages), st.data())
def test_in_range_values_encode_like_strict_cantools(msg: Any, data: st.DataObject) -> None:
    """The fast path itself: plain floats and ints anywhere in (and just around) the range."""
    signals = {}
    for s in msg.signals:
        if CODEC.is_protected(msg.name) and s.name in ("CRC", "Counter"):
            continue
        tol = abs(s.conversion.scale) * 1e-6
        signals[s.name] = data.draw(st.one_of(
            st.floats(s.minimum - 2 * tol, s.maximum + 2 * tol),
            st.integers(int(s.minimum), int(s.maximum))))
    counter = data.draw(st.integers(0, 15))
    assert outcome(CODEC.encode, msg.name, signals, counter) == \
        outcome(strict_encode, msg.name, signals, counter)
