"""RecordingTap: frames and GNSS reads recorded off the loop thread, on the loop's time base."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import pytest

from daemon.config import Config, RecordingConfig
from daemon.recording.tap import RecordingGnssDecoder, RecordingTap, session_stamp
from drivers.canbus import open_virtual_pair
from drivers.gnss.decoder import GnssDecoder
from drivers.recording import iter_can, iter_gnss_bytes

GGA = b"$GNGGA,120000.00,3850.2560,N,11508.1120,E,4,12,0.8,20.0,M,-5.0,M,1.0,0000*7A\r\n"
OFFSET = 1_765_000_000.0


def frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x101, data=bytes([i, 1, 2, 3, 4, 5, 6, 7]),
                       is_extended_id=False)


@pytest.mark.parametrize("fmt", ["blf", "log"])
def test_received_and_sent_frames_carry_loop_time_plus_offset(tmp_path: Path, fmt: str) -> None:
    daemon_bus, other = open_virtual_pair(prefix="tap-test")
    tap = RecordingTap(tmp_path, "s1", time_offset_s=OFFSET, fmt=fmt)
    bus = tap.wrap_bus(daemon_bus)
    try:
        for i in range(3):
            other.send(frame(i), 0.0)
        got = bus.poll(2.5)
        assert [m.data[0] for m in got] == [0, 1, 2]
        assert bus.send(frame(9), 2.52)
        assert bus.counters is daemon_bus.counters  # the wrapped bus's
        assert bus.counters.frames_rx == 3 and bus.counters.frames_tx == 1
    finally:
        tap.close()
        daemon_bus.shutdown()
        other.shutdown()
    assert tap.counters.can_frames == 4 and tap.counters.dropped == 0
    rec = list(iter_can(tmp_path))
    assert [m.data[0] for m in rec] == [0, 1, 2, 9]
    assert [m.is_rx for m in rec] == [True, True, True, False]
    assert [m.timestamp for m in rec] == pytest.approx([OFFSET + 2.5] * 3 + [OFFSET + 2.52],
                                                       abs=2e-6)


def test_gnss_reads_are_recorded_before_framing_with_receive_time(tmp_path: Path) -> None:
    tap = RecordingTap(tmp_path, "s2", time_offset_s=OFFSET, fmt="log")
    tapped = RecordingGnssDecoder(GnssDecoder(), tap)
    plain = GnssDecoder()
    halves = (GGA[:30], GGA[30:] + b"\x00garbage")
    out = [tapped.decode(h, 1.0 + i * 0.02) for i, h in enumerate(halves)]
    ref = [plain.decode(h, 1.0 + i * 0.02) for i, h in enumerate(halves)]
    tap.close()
    assert out == ref and len(out[1]) == 1  # decoding is unchanged
    assert tapped.counters == plain.counters
    assert list(iter_gnss_bytes(tmp_path)) == [(OFFSET + 1.0, halves[0]),
                                               (OFFSET + 1.02, halves[1])]


def test_nothing_is_queued_after_close_and_drops_are_counted(tmp_path: Path) -> None:
    tap = RecordingTap(tmp_path, "s3", time_offset_s=0.0, fmt="log", queue_size=0)
    tap.record_frame(frame(0), 0.0, True)  # queue full at once
    tap.close()
    tap.record_gnss(0.1, b"x")
    assert tap.counters.dropped == 2 and tap.counters.can_frames == 0
    assert list(iter_can(tmp_path)) == []


def test_unwritable_directory_never_raises_into_the_loop(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    tap = RecordingTap(blocker / "rec", "s4", time_offset_s=0.0)
    assert not tap.healthy and tap.last_error and "Error" in tap.last_error
    tap.record_frame(frame(0), 0.0, True)
    tap.record_gnss(0.0, b"$")
    tap.close()
    assert tap.counters.dropped == 2


def test_for_config(tmp_path: Path) -> None:
    cfg = Config()
    assert RecordingTap.for_config(cfg, 0.0) is None
    cfg = dataclasses.replace(
        cfg, files=dataclasses.replace(cfg.files, state_dir=str(tmp_path)),
        recording=RecordingConfig(enabled=True, directory="rec", format="log", max_bytes=20_000))
    tap = RecordingTap.for_config(cfg, 100.0, wall_clock=lambda: 1_765_548_000.0)
    assert tap is not None
    tap.close()
    assert tap.time_offset_s == 1_765_548_000.0 - 100.0
    assert tap.directory == tmp_path / "rec" and tap.healthy is False  # closed
    assert (tmp_path / "rec" / f"can-{session_stamp(1_765_548_000.0)}.log").exists()
    assert session_stamp(1_765_548_000.0) == "20251212T140000"
