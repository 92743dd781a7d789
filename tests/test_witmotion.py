"""The WitMotion serial IMU: framing amid garbage (property tests), decoding, the verdicts
the IMU monitors turn into the named faults, and a real pty with real bytes."""

from __future__ import annotations

import math
import os
import time
import tty

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.freshness import LinkStatus
from drivers.imu_serial import SerialImuReader
from drivers.values import ImuAttitude, ImuSample
from drivers.witmotion import (
    ACCEL,
    ACCEL_LSB,
    ANGLE,
    GYRO,
    GYRO_LSB,
    PACKET_BYTES,
    WitDecoder,
    WitFramer,
    encode,
)

EXAMPLES = settings(max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def epoch(k: int, gz: int = 100) -> bytes:
    """One output cycle: acceleration, angular velocity, angle (k varies the readings)."""
    return (encode(ACCEL, (k % 7, -3, 2048 + k % 5, 2500))
            + encode(GYRO, (1, -1, gz + k % 3, 330))
            + encode(ANGLE, (100, -200, -8192, 0)))


def samples(events: list) -> list[ImuSample]:
    return [e.record for e in events if e.verdict == "sample"]


def test_packet_values_and_units() -> None:
    events = WitDecoder().decode(epoch(0), 1.5)
    assert [e.verdict for e in events] == ["sample", "attitude"]
    s, att = events[0].record, events[1].record
    assert isinstance(s, ImuSample) and isinstance(att, ImuAttitude)
    assert s.t_rx == 1.5
    assert s.accel[2] == pytest.approx(2048 * 16 * 9.80665 / 32768)  # 1/16 of 16 g = 1 g
    assert s.accel[1] == pytest.approx(-3 * ACCEL_LSB)
    assert s.gyro[2] == pytest.approx(math.radians(100 * 2000 / 32768))
    assert att.roll_deg == pytest.approx(100 * 180 / 32768)
    assert att.pitch_deg == pytest.approx(-200 * 180 / 32768)
    assert att.heading_deg == pytest.approx(45.0)  # yaw -45 deg (CCW+) is heading 45 (CW+)


def test_checksum_is_the_low_byte_of_the_sum() -> None:
    packet = encode(ACCEL, (1, 2, 3, 4))
    assert len(packet) == PACKET_BYTES and packet[:2] == b"\x55\x51"
    assert packet[10] == sum(packet[:10]) & 0xFF


def test_a_damaged_packet_after_a_good_one_is_corrupt() -> None:
    good = epoch(0)
    bad = bytearray(epoch(1))
    bad[5] ^= 0x10
    d = WitDecoder()
    events = d.decode(good + bytes(bad) + epoch(2), 0.0)
    assert [e.verdict for e in events].count("corrupt") == 1
    assert len(samples(events)) == 2  # the damaged acceleration packet spoils one sample
    assert d.counters["unpaired"] == 1


def test_noise_before_the_first_packet_is_not_corrupt() -> None:
    d = WitDecoder()
    events = d.decode(b"\x55\x51\x00\x01" + b"\x55\x52" + bytes(20) + epoch(0), 0.0)
    assert "corrupt" not in [e.verdict for e in events]
    assert len(samples(events)) == 1
    assert d.counters["bad_sum"] >= 1


def test_frozen_readings_are_reported_and_refused() -> None:
    d = WitDecoder(frozen_samples=5)
    same = encode(ACCEL, (1, 2, 2048, 2500)) + encode(GYRO, (0, 0, 5, 330))
    events = d.decode(same * 6, 0.0)
    assert [e.verdict for e in events] == ["sample"] * 4 + ["frozen"] * 2
    assert samples(d.decode(epoch(1), 0.0))  # a changing reading is a sample again


def test_values_outside_the_dbc_ranges_are_refused() -> None:
    d = WitDecoder()
    fast = encode(ACCEL, (0, 0, 2048, 0)) + encode(GYRO, (0, 0, 6000, 0))  # 6.4 rad/s
    assert [e.verdict for e in d.decode(fast, 0.0)] == ["range"]
    hard = encode(ACCEL, (0, 0, 7000, 0)) + encode(GYRO, (0, 0, 1, 0))  # 33.5 m/s^2
    assert [e.verdict for e in d.decode(hard, 0.0)] == ["range"]
    assert 3.2 / GYRO_LSB < 6000 and 32.0 / ACCEL_LSB < 7000
    tilted = encode(ANGLE, (0, 17000, 0, 0))  # pitch 93 deg
    assert [e.verdict for e in d.decode(tilted, 0.0)] == ["attitude_range"]


def test_a_sync_flood_costs_one_step_per_byte_and_keeps_no_backlog() -> None:
    f = WitFramer()
    packets, corrupt = f.feed(b"\x55" * 100_000 + epoch(0))
    assert [p.kind for p in packets] == [ACCEL, GYRO, ANGLE] and corrupt == 0
    c = f.counters
    assert c.bad_sum == 100_000 - PACKET_BYTES + 1 + (PACKET_BYTES - 1)  # each 0x55 once
    assert c.bytes_skipped == 100_000
    assert len(f._buf) == 0


# ------------------------------------------------------------------ properties

garbage = st.binary(max_size=300)
chunks = st.lists(st.integers(min_value=1, max_value=40), min_size=1, max_size=30)


def _feed(data: bytes, sizes: list[int]) -> tuple[list, WitFramer]:
    f = WitFramer()
    out: list = []
    pos, k = 0, 0
    while pos < len(data):
        n = sizes[k % len(sizes)]
        out += f.feed(data[pos:pos + n])[0]
        pos, k = pos + n, k + 1
    return out, f


@EXAMPLES
@given(st.lists(st.one_of(garbage, st.integers(0, 1000).map(epoch)), max_size=12), chunks)
def test_garbage_never_raises_and_bytes_add_up(parts: list[bytes], sizes: list[int]) -> None:
    data = b"".join(parts)
    packets, f = _feed(data, sizes)
    c = f.counters
    assert c.bytes_total == len(data)
    assert c.bytes_packet + c.bytes_skipped + len(f._buf) == len(data)
    assert len(f._buf) < PACKET_BYTES
    assert c.packets == len(packets) and c.bytes_packet == PACKET_BYTES * len(packets)


@EXAMPLES
@given(st.lists(st.one_of(garbage, st.integers(0, 1000).map(epoch)), max_size=12), chunks)
def test_chunking_changes_nothing(parts: list[bytes], sizes: list[int]) -> None:
    data = b"".join(parts)
    whole, f1 = _feed(data, [len(data) or 1])
    split, f2 = _feed(data, sizes)
    assert whole == split
    assert vars(f1.counters) == vars(f2.counters)


@EXAMPLES
@given(st.lists(st.tuples(st.binary(max_size=60).map(lambda b: b.replace(b"\x55", b"")),
                          st.integers(0, 1000)), max_size=10), chunks)
def test_every_packet_amid_garbage_without_sync_bytes_is_found(
        parts: list[tuple[bytes, int]], sizes: list[int]) -> None:
    data = b"".join(g + epoch(k) for g, k in parts)
    packets, _ = _feed(data, sizes)
    assert len(packets) == 3 * len(parts)


@EXAMPLES
@given(st.binary(max_size=400), st.integers(0, 9))
def test_decoder_on_garbage_gives_only_valid_records(data: bytes, frozen: int) -> None:
    d = WitDecoder(frozen_samples=frozen + 2)
    for e in d.decode(data, 0.0) + d.flush(0.0):
        assert e.verdict in ("sample", "attitude", "corrupt", "range", "frozen", "attitude_range")
        if isinstance(e.record, ImuSample):
            assert max(map(abs, e.record.accel)) <= 32.0 and max(map(abs, e.record.gyro)) <= 3.2
        if isinstance(e.record, ImuAttitude):
            assert 0.0 <= e.record.heading_deg < 360.0 and abs(e.record.pitch_deg) <= 90.0


# ------------------------------------------------------------------ into the IMU monitors


def inputs() -> CanInputs:
    return CanInputs(InputTimeouts(imu_s=0.05, track_fb_s=0.05, remote_s=0.0), imu_on_can=False)


def test_serial_samples_feed_the_imu_monitors_and_staleness() -> None:
    i = inputs()
    assert i.imu_status(0.0) is LinkStatus.NEVER
    i.feed_serial_imu(WitDecoder().decode(epoch(0), 1.0), 1.0)
    assert i.imu_status(1.01) is LinkStatus.OK
    assert i.latest_imu is not None and i.attitude is not None
    assert len(i.drain_imu()) == 1
    assert i.imu_status(1.06) is LinkStatus.STALE  # IMU_TIMEOUT


def test_corrupt_range_and_frozen_latch_like_their_can_counterparts() -> None:
    for verdict_bytes, status in (
            (epoch(0) + b"\x55\x51" + bytes(9), LinkStatus.CRC),  # IMU_CRC
            (encode(ACCEL, (0, 0, 9000, 0)) + encode(GYRO, (0, 0, 0, 0)), LinkStatus.CRC),
            ((encode(ACCEL, (1, 1, 1, 1)) + encode(GYRO, (1, 1, 1, 1))) * 10,
             LinkStatus.COUNTER)):  # IMU_COUNTER
        i = inputs()
        i.feed_serial_imu(WitDecoder().decode(verdict_bytes, 1.0), 1.0)
        assert i.imu_status(1.0) is status
        i.acknowledge()
        i.feed_serial_imu(WitDecoder().decode(epoch(3), 1.01), 1.01)
        assert i.imu_status(1.02) is LinkStatus.OK


def test_imu_frames_on_the_bus_are_ignored_with_a_serial_imu() -> None:
    import can

    from dbc import load_database
    from drivers.e2e import E2ECodec

    codec = E2ECodec(load_database())
    i = inputs()
    data = codec.encode("IMU_ACCEL", {"AccelX": 0.0, "AccelY": 0.0, "AccelZ": 9.8}, 0)
    i.feed(can.Message(arbitration_id=codec.frame_id("IMU_ACCEL"), data=data,
                       is_extended_id=False), 1.0)
    assert i.ignored == 1 and i.imu_status(1.0) is LinkStatus.NEVER


# ------------------------------------------------------------------ a real pty


def test_reader_through_a_pty() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo / line discipline: bytes pass as on a USB-serial adapter
    try:
        reader = SerialImuReader(os.ttyname(slave), 115200, read_cap=1024)
        assert reader.poll(0.0) == [] and reader.connected
        os.write(master, b"\x00\x55\x13" + b"".join(epoch(k) for k in range(5)))
        got: list = []
        for k in range(200):  # the pty delivers within a few ms; give it up to 2 s
            got += reader.poll(k * 0.01)
            if len(samples(got)) == 5:
                break
            time.sleep(0.01)
        assert reader.connected and reader.counters["opens"] == 1
        assert len(samples(got)) == 5
        assert [e.verdict for e in got].count("attitude") == 5
        assert reader.counters["bytes_skipped"] == 3
        reader.close()
    finally:
        os.close(master)
        os.close(slave)


@EXAMPLES
@given(st.lists(st.one_of(garbage, st.integers(0, 1000).map(epoch)), max_size=12),
       st.integers(1, 64), st.integers(0, 64))
def test_garbage_through_the_serial_reader_into_the_imu_monitors(
        parts: list[bytes], read_cap: int, backlog: int) -> None:
    """A loopback port (pyserial ``loop://``) written between polls: SerialImuReader's
    bounded reads and backlog flushes, then the monitors; every byte is read or dropped."""
    reader = SerialImuReader("loop://", 115200, read_cap=read_cap)
    reader.max_backlog = backlog
    i = inputs()
    assert reader.poll(0.0) == [] and reader.connected
    port = reader._serial  # the loopback's own end: what is written here is read back
    assert port is not None
    now = 0.0
    for part in parts:
        port.write(part)
        now += 0.01
        i.feed_serial_imu(reader.poll(now), now)
        assert isinstance(i.imu_status(now), LinkStatus)
    while port.in_waiting:
        now += 0.01
        i.feed_serial_imu(reader.poll(now), now)
    c = reader.counters
    assert c["bytes_read"] + c["bytes_dropped"] == sum(map(len, parts))
    reader.close()
