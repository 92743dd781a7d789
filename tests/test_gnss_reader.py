"""GnssReader over pyserial loop:// and a real pty, including the far end vanishing."""

from __future__ import annotations

import os
import time
import tty

import pytest
from helpers import nmea

from daemon.config import GnssConfig
from drivers.gnss.reader import GnssReader
from drivers.values import GnssFix, GnssHeading

GGA = "GNGGA,101500.00,5200.0106,N,00500.0136,E,4,22,0.54,1.529,M,47.200,M,1.0,0402"


def make_pty() -> tuple[int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo / line discipline: bytes pass as on a USB-serial receiver
    path = os.ttyname(slave)
    os.close(slave)
    return master, path


def pushed(reader: GnssReader, at_least: int = 1) -> None:
    """Wait until the kernel has passed what the test wrote to the pty's line discipline
    (a kworker moves it from the flip buffer), where a poll reads it."""
    for _ in range(2000):
        if reader._serial.in_waiting >= at_least:
            return
        time.sleep(0.001)
    raise AssertionError(f"fewer than {at_least} bytes reached the tty")


def test_loop_url_round_trip():
    reader = GnssReader("loop://", 115200)
    assert reader.poll(0.0) == [] and reader.connected
    reader._serial.write(nmea(GGA) + nmea("GPHDT,12.5,T"))
    records = reader.poll(0.02)
    assert [type(r) for r in records] == [GnssFix, GnssHeading]
    assert all(r.t_rx == 0.02 for r in records)
    assert reader.counters["opens"] == 1 and reader.counters["bytes_read"] > 0
    reader.close()
    assert not reader.connected


def test_read_cap_bounds_one_poll():
    reader = GnssReader("loop://", 115200, read_cap=100)
    reader.poll(0.0)
    reader._serial.write(nmea(GGA) * 5)
    first = reader.poll(0.02)
    assert len(first) == 1 and reader.counters["capped_reads"] == 1
    rest = []
    for k in range(10):
        rest += reader.poll(0.04 + 0.02 * k)
    assert len(first) + len(rest) == 5
    reader.close()


def test_pty_with_far_end_closing_and_backoff(tmp_path):
    master, path = make_pty()
    link = tmp_path / "gnss"
    link.symlink_to(path)
    reader = GnssReader(str(link), 115200, backoff_s=0.5, backoff_max_s=2.0)
    assert reader.poll(0.0) == [] and reader.connected
    os.write(master, nmea(GGA)[:40])
    pushed(reader)
    assert reader.poll(0.02) == []
    os.write(master, nmea(GGA)[40:])
    pushed(reader)
    fixes = reader.poll(0.04)
    assert len(fixes) == 1 and fixes[0].quality == 4

    os.close(master)  # the receiver is unplugged
    assert reader.poll(1.0) == []
    assert not reader.connected and reader.counters["disconnects"] == 1
    assert reader.next_open_at == pytest.approx(1.5)
    # the device is gone: open attempts fail and back off 1 s, 2 s, 2 s (capped)
    link.unlink()
    assert reader.poll(1.4) == [] and reader.counters["open_failures"] == 0  # too early
    reader.poll(1.5)
    assert reader.counters["open_failures"] == 1 and reader.next_open_at == pytest.approx(2.5)
    reader.poll(2.5)
    assert reader.next_open_at == pytest.approx(4.5)
    reader.poll(4.5)
    assert reader.next_open_at == pytest.approx(6.5)
    assert reader.counters["open_failures"] == 3

    master2, path2 = make_pty()  # plugged in again
    link.symlink_to(path2)
    reader.poll(6.0)
    assert not reader.connected  # waits for its time
    reader.poll(6.5)
    assert reader.connected and reader.counters["opens"] == 2
    os.write(master2, nmea(GGA))
    pushed(reader)
    assert len(reader.poll(6.52)) == 1
    # data flowed again, so the next loss starts from the first delay
    os.close(master2)
    reader.poll(7.0)
    assert reader.next_open_at == pytest.approx(7.5)
    reader.close()


def test_sentence_pending_when_the_device_vanishes_is_kept():
    master, path = make_pty()
    reader = GnssReader(path, 115200)
    reader.poll(0.0)
    os.write(master, nmea(GGA).rstrip(b"\r\n"))
    pushed(reader)
    assert reader.poll(0.02) == []
    os.close(master)
    records = reader.poll(0.04)
    assert len(records) == 1 and not reader.connected
    reader.close()


def test_missing_device_never_raises():
    reader = GnssReader("/dev/does-not-exist-gnss", 115200, backoff_s=0.1, backoff_max_s=0.4)
    for k in range(20):
        assert reader.poll(k * 0.02) == []
    assert reader.counters["open_failures"] == 3  # at 0.0, 0.1, 0.3 (then 0.7 > 0.38)


def test_from_config():
    cfg = GnssConfig(port="loop://", baud=9600, reopen_backoff_s=0.2, reopen_backoff_max_s=1.0,
                     max_line_bytes=90, max_read_bytes=512, max_backlog_bytes=1000,
                     max_records_per_poll=8)
    reader = GnssReader.from_config(cfg)
    assert (reader.port, reader.baud, reader.backoff_s, reader.backoff_max_s) == (
        "loop://", 9600, 0.2, 1.0)
    assert reader.decoder.framer.max_line_bytes == 90
    assert (reader.read_cap, reader.max_backlog, reader.decoder.max_records) == (512, 1000, 8)


def test_missing_port_names_the_port_and_the_reason():
    reader = GnssReader("/dev/does-not-exist-gnss", 115200)
    reader.poll(0.0)
    assert reader.last_error is not None and reader.last_error.startswith("open failed")
    assert "/dev/does-not-exist-gnss" in reader.last_error
    reader = GnssReader("loop://", 115200)
    reader.poll(0.0)
    assert reader.connected and reader.last_error is None
    reader.close()


@pytest.mark.parametrize("junk", [b"\xd3\x03", b"$", b"\xb5\x62\x01\x07\xff\x0f",
                                  bytes(range(256))])
def test_one_poll_reads_and_frames_a_bounded_amount_whatever_the_stream(junk):
    """A flood of any content at the fastest rate the port takes (the kernel buffer is
    filled before every poll): each poll frames at most read_cap bytes, a backlog beyond
    max_backlog is discarded and counted, and the framer does not bridge the gap."""
    master, path = make_pty()
    os.set_blocking(master, False)
    reader = GnssReader(path, 115200, read_cap=512, max_backlog=1024)
    reader.poll(0.0)
    flood = junk * (4096 // len(junk) + 1)
    written = 0
    framed = []
    for k in range(1, 21):
        try:
            while True:
                written += os.write(master, flood)
        except BlockingIOError:  # the port's buffer is full
            pass
        pushed(reader, 1024 + 512)  # more than a poll takes and the backlog allows
        before = reader.counters["bytes_total"]
        reader.poll(0.02 * k)
        framed.append(reader.counters["bytes_total"] - before)
    c = reader.counters
    assert max(framed) <= 512 and c["bytes_read"] <= 20 * 512
    assert c["backlog_flushes"] >= 10 and c["bytes_dropped"] > 5 * 1024
    assert c["rtcm_bad_crc"] + c["ubx_bad_checksum"] <= 512 // 4
    assert reader.decoder.framer._buf == b""  # flushed at the last backlog drop
    os.set_blocking(master, True)
    os.write(master, nmea(GGA))
    pushed(reader)
    assert len(reader.poll(1.0)) == 1
    reader.close()
    os.close(master)


def test_backlog_within_the_bound_is_kept_for_the_next_poll():
    reader = GnssReader("loop://", 115200, read_cap=256, max_backlog=1024)
    reader.poll(0.0)
    reader._serial.write(nmea(GGA) * 12)  # ~1 kB: one period late, not more
    records = []
    for k in range(1, 8):
        records += reader.poll(0.02 * k)
    assert len(records) == 12 and reader.counters["bytes_dropped"] == 0
    reader.close()


def test_records_per_poll_are_capped_newest_kept():
    reader = GnssReader("loop://", 115200, read_cap=65536, max_records=8)
    reader.poll(0.0)
    ggas = [GGA.replace("101500.00", f"1015{k:02d}.00") for k in range(30)]
    gsv = nmea("GPGSV,3,1,09,02,20,000,30")  # not a record kind: not counted as dropped
    reader._serial.write(b"".join(nmea(g) + gsv for g in ggas))
    records = reader.poll(0.02)
    assert [r.utc for r in records] == [f"10:15:{k:02d}.000" for k in range(22, 30)]
    c = reader.counters
    assert c["sentences_dropped"] == 22 and c["sentences"] == 60 and c["ignored"] == 30
    reader.close()


def test_bad_backoff_is_refused():
    with pytest.raises(ValueError, match="backoff"):
        GnssReader("loop://", 115200, backoff_s=2.0, backoff_max_s=1.0)


def test_a_poll_builds_no_regex(monkeypatch):
    """No loop period pays for building one when the first UBX or RTCM3 byte arrives (the
    header regexes of an earlier framer took ~10 ms)."""
    import re

    reader = GnssReader("loop://")
    reader.poll(0.0)  # opens the port (pyserial's URL parsing compiles regexes of its own)
    monkeypatch.setattr(re, "compile", lambda *a, **k: pytest.fail("a regex built in a poll"))
    assert reader._serial is not None
    reader._serial.write(b"\xd3\x00\x13\x3e\xd0" + bytes(22) + b"\xb5\x62\x01\x07\x5c\x00"
                         + bytes(100) + nmea(GGA))  # two headers, checksums wrong
    assert [type(r) for r in reader.poll(0.1)] == [GnssFix]
    reader.close()


def test_a_tty_is_asked_only_for_what_it_holds():
    """n_tty's poll()/read() with no input first wait for the tty's flip-buffer kworker, a
    normal-priority kernel thread: under load that held the real-time loop for 20-250 ms
    (benchmarks/fault_flood.py).  On a tty a poll reads exactly what the line discipline
    holds (``in_waiting``), and nothing when it holds nothing."""
    master, path = make_pty()
    reader = GnssReader(path, 115200, read_cap=256)
    assert reader.poll(0.0) == [] and reader.connected
    port = reader._serial
    asked: list[tuple[int, int]] = []
    read = port.read

    def recording_read(size: int = 1) -> bytes:
        asked.append((size, port.in_waiting))
        return read(size)

    port.read = recording_read
    for k in range(1, 6):  # nothing sent: the tty is never read
        assert reader.poll(0.02 * k) == []
    assert asked == []
    os.write(master, nmea(GGA) * 6)  # ~500 bytes: two capped polls, then the rest
    pushed(reader, len(nmea(GGA)) * 6)
    records = []
    for k in range(6, 30):
        records += reader.poll(0.02 * k)
    assert len(records) == 6
    assert asked and all(0 < size <= min(waiting, 256) for size, waiting in asked)
    assert reader.counters["bytes_dropped"] == 0
    reader.close()
    os.close(master)


def test_a_settled_pty_write_is_read_by_the_next_poll(tmp_path):
    """The offline SIL steps the loop right after the plant writes: with ``settle`` every
    epoch is in the line discipline by then, so a run does not depend on the kworker."""
    from hil.plant.wires import NmeaPty

    pty = NmeaPty(tmp_path / "gnss.pty", settle=True)
    reader = GnssReader(str(pty.link), 115200)
    try:
        reader.poll(0.0)
        for k in range(1, 101):
            pty.write(nmea(GGA))
            assert len(reader.poll(0.1 * k)) == 1
        assert pty.unsettled_writes == 0
    finally:
        reader.close()
        pty.close()
