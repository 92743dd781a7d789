"""drivers.canbus.Frame: its deep copy (what the virtual bus delivers) is can.Message's own."""

from __future__ import annotations

import copy
from typing import Any

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.canbus import Frame, open_virtual_pair

SLOTS = [s for s in can.Message.__slots__ if s != "__weakref__"]


@st.composite
def message_fields(draw: st.DrawFn) -> dict[str, Any]:
    fd = draw(st.booleans())
    data = draw(st.binary(max_size=64 if fd else 8))
    return {
        "timestamp": draw(st.floats(0.0, 1e9)),
        "arbitration_id": draw(st.integers(0, 0x1FFFFFFF)),
        "is_extended_id": draw(st.booleans()),
        "is_remote_frame": draw(st.booleans()),
        "is_error_frame": draw(st.booleans()),
        "channel": draw(st.one_of(st.none(), st.text(max_size=8), st.integers(0, 3))),
        "dlc": draw(st.one_of(st.none(), st.integers(0, 15))),
        "data": draw(st.sampled_from([data, bytearray(data), list(data)])),
        "is_fd": fd,
        "is_rx": draw(st.booleans()),
        "bitrate_switch": draw(st.booleans()),
        "error_state_indicator": draw(st.booleans()),
    }


@settings(max_examples=200)
@given(message_fields())
def test_deepcopy_is_field_for_field_can_message_deepcopy(fields: dict[str, Any]) -> None:
    frame = Frame(**fields)
    mine, theirs = copy.deepcopy(frame), copy.deepcopy(can.Message(**fields))
    assert type(mine) is can.Message
    assert {s: getattr(mine, s) for s in SLOTS} == {s: getattr(theirs, s) for s in SLOTS}
    assert type(mine.data) is bytearray and mine.data is not frame.data
    frame.data[:] = b""  # the copy does not share the payload
    assert mine.data == theirs.data


def test_a_frame_crosses_the_virtual_bus_as_a_message() -> None:
    a, b = open_virtual_pair(prefix="test-frame")
    try:
        sent = Frame(arbitration_id=0x101, data=bytes(range(8)), is_extended_id=False)
        assert a.send(sent, 0.0)
        (got,) = b.poll(0.0)
        assert type(got) is can.Message and got is not sent
        assert got.arbitration_id == 0x101 and bytes(got.data) == bytes(range(8))
        assert not got.is_extended_id and got.is_rx
    finally:
        a.shutdown()
        b.shutdown()
