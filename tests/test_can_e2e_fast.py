"""The fast paths of drivers.e2e agree with cantools' own functions, value for value."""

from __future__ import annotations

from cantools.autosar import check_profile2_crc, compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import load_database
from drivers.e2e import E2ECodec, FrameError, profile2_crc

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
