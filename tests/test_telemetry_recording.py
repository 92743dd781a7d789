"""CAN and raw GNSS recordings: rotation, reader API, cantools decodes the candump log."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import DBC_PATH, load_database
from drivers.recording import (
    MAGIC,
    CanRecorder,
    GnssRecorder,
    RecordingError,
    iter_can,
    iter_gnss_bytes,
)


def track_cmd(i: int) -> can.Message:
    msg = load_database().get_message_by_name("TRACK_CMD")
    data = msg.encode({"CRC": 0, "Counter": i % 16, "DriveMode": 1, "LeftSpeed": 0.5,
                       "RightSpeed": -0.25})
    return can.Message(timestamp=1.8e9 + i * 0.02, arbitration_id=msg.frame_id, data=data,
                       is_extended_id=False, channel="can0")


@pytest.mark.parametrize("fmt", ["blf", "log"])
def test_frames_round_trip_through_rotating_files(tmp_path: Path, fmt: str) -> None:
    rec = CanRecorder(tmp_path, "20261212T134000", fmt, max_bytes=10_000 if fmt == "log" else
                      200_000)
    sent = [track_cmd(i) for i in range(3000)]
    for m in sent:
        rec.record(m)
    rec.close()
    assert rec.healthy is False and rec.last_error is None and rec.frames == 3000
    if fmt == "log":
        assert len(list(tmp_path.glob("can-*.log"))) > 3  # rotated by size
    got = list(iter_can(tmp_path))
    assert [m.data for m in got] == [m.data for m in sent]
    assert [m.timestamp for m in got] == pytest.approx([m.timestamp for m in sent], abs=1e-5)
    assert {m.arbitration_id for m in got} == {0x100}


def test_candump_log_decodes_with_cantools(tmp_path: Path) -> None:
    rec = CanRecorder(tmp_path, "s1", "log")
    for i in range(5):
        rec.record(track_cmd(i))
    rec.close()
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                          str(DBC_PATH)], stdin=(tmp_path / "can-s1.log").open(),
                         capture_output=True, text=True, check=True).stdout
    lines = out.splitlines()
    assert len(lines) == 5
    assert all("TRACK_CMD(" in ln and "LeftSpeed: 0.5 m/s" in ln and
               "RightSpeed: -0.25 m/s" in ln for ln in lines)


def test_gnss_bytes_round_trip_rotate_and_tolerate_a_torn_tail(tmp_path: Path) -> None:
    rec = GnssRecorder(tmp_path, "s1", max_bytes=200)
    chunks = [(10.0 + i * 0.1, f"$GPGGA,{i:06d}*00\r\n".encode()) for i in range(30)]
    for t, data in chunks:
        rec.write(t, data)
    rec.close()
    files = sorted(tmp_path.glob("gnss-s1-*.bin"))
    assert len(files) > 3 and all(f.stat().st_size <= 200 for f in files)
    assert list(iter_gnss_bytes(tmp_path)) == chunks
    last = files[-1]
    last.write_bytes(last.read_bytes()[:-3])  # a crash mid-record
    assert list(iter_gnss_bytes(tmp_path)) == chunks[:-1]


def test_readers_name_bad_files(tmp_path: Path) -> None:
    bad = tmp_path / "gnss-x-0000.bin"
    bad.write_bytes(b"not a recording")
    with pytest.raises(RecordingError, match="bad magic"):
        list(iter_gnss_bytes(bad))
    with pytest.raises(RecordingError, match="no such recording"):
        list(iter_can(tmp_path / "missing.blf"))


def test_unwritable_directory_marks_the_recorder_unhealthy(tmp_path: Path) -> None:
    rec = GnssRecorder(tmp_path, "s1")
    rec.close()
    (tmp_path / "gnss-s2-0000.bin").mkdir()  # the file it wants is a directory
    broken = GnssRecorder(tmp_path, "s2")
    assert not broken.healthy and broken.last_error
    broken.write(1.0, b"$GP")  # never raises


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=200))
def test_gnss_reader_never_crashes_on_garbage(tmp_path_factory, body: bytes) -> None:
    f = tmp_path_factory.mktemp("g") / "gnss-g-0000.bin"
    f.write_bytes(MAGIC + body)
    for t, data in iter_gnss_bytes(f):
        assert isinstance(t, float) and isinstance(data, bytes)
