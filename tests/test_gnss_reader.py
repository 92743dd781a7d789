"""GnssReader over pyserial loop:// and a real pty, including the far end vanishing."""

from __future__ import annotations

import functools
import operator
import os
import tty

import pytest

from daemon.config import GnssConfig
from drivers.gnss.reader import GnssReader
from drivers.records import GnssFix, GnssHeading

GGA = "GNGGA,101500.00,5200.0106,N,00500.0136,E,4,22,0.54,1.529,M,47.200,M,1.0,0402"


def nmea(body: str) -> bytes:
    return f"${body}*{functools.reduce(operator.xor, body.encode(), 0):02X}\r\n".encode()


def make_pty() -> tuple[int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo / line discipline: bytes pass as on a USB-serial receiver
    path = os.ttyname(slave)
    os.close(slave)
    return master, path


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
    assert reader.poll(0.02) == []
    os.write(master, nmea(GGA)[40:])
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
                     max_line_bytes=90)
    reader = GnssReader.from_config(cfg)
    assert (reader.port, reader.baud, reader.backoff_s, reader.backoff_max_s) == (
        "loop://", 9600, 0.2, 1.0)
    assert reader.decoder.framer.max_line_bytes == 90


def test_bad_backoff_is_refused():
    with pytest.raises(ValueError, match="backoff"):
        GnssReader("loop://", 115200, backoff_s=2.0, backoff_max_s=1.0)
