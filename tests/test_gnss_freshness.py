"""drivers.gnss.freshness.UtcMonitor: frozen, repeated, backwards and undated GNSS time."""

from __future__ import annotations

import pytest
from helpers import nmea
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.gnss.decoder import GnssDecoder
from drivers.gnss.freshness import DAY_MS, UtcMonitor, utc_ms
from drivers.values import GnssFix

LIMIT = 0.25
GGA = nmea("GNGGA,101500.00,5200.0106,N,00500.0136,E,4,22,0.54,1.529,M,47.200,M,1.0,0402")


def text(ms: int) -> str:
    ms %= DAY_MS
    return f"{ms // 3_600_000:02d}:{ms // 60_000 % 60:02d}:{ms // 1000 % 60:02d}.{ms % 1000:03d}"


def feed(mon: UtcMonitor, epochs: list[tuple[float, str | None]]) -> list[bool]:
    return [mon.observe(utc, t) for t, utc in epochs]


def test_utc_text_round_trip() -> None:
    assert utc_ms("10:15:00.000") == 36_900_000
    assert utc_ms("23:59:59.999") == DAY_MS - 1
    assert utc_ms(None) is None and utc_ms("") is None and utc_ms("10:15") is None


def test_advancing_time_is_fresh_and_never_stale() -> None:
    mon = UtcMonitor(LIMIT)
    for k in range(100):
        assert mon.observe(text(36_900_000 + 100 * k), 0.1 * k)
        assert mon.stale(0.1 * k + 0.05) is None
    assert mon.counters.fresh == 100


def test_the_observed_receiver_identical_gga_bytes_every_epoch() -> None:
    """The exact stream: one cached GGA line, byte for byte, at 10 Hz, through the decoder."""
    decoder, mon = GnssDecoder(), UtcMonitor(LIMIT)
    verdicts = []
    for k in range(10):
        t = 0.1 * k
        (fix,) = decoder.decode(GGA, t)
        assert isinstance(fix, GnssFix) and fix.quality == 4
        mon.observe(fix.utc, t)
        verdicts.append(mon.stale(t))
    assert verdicts[:3] == [None, None, None]  # 0.2 s since the only fresh epoch: not yet
    assert all(v is not None and "frozen at 10:15:00.000" in v for v in verdicts[3:])
    assert mon.counters.fresh == 1 and mon.counters.repeated == 9


def test_stale_only_after_the_limit_and_recovers() -> None:
    mon = UtcMonitor(LIMIT)
    feed(mon, [(0.0, "10:15:00.000"), (0.1, "10:15:00.000"), (0.2, "10:15:00.000")])
    assert mon.stale(0.25) is None  # exactly the limit: not yet
    assert mon.stale(0.26) is not None
    assert mon.observe("10:15:00.300", 0.3) and mon.stale(0.3) is None


def test_several_sentences_of_one_epoch_share_a_time() -> None:
    """GN and GP GGA of one epoch (and RMC/VTG, never observed here) are not 'repeating'."""
    mon = UtcMonitor(LIMIT)
    for k in range(50):
        t = 0.1 * k
        assert mon.observe(text(100 * k), t)
        assert not mon.observe(text(100 * k), t + 0.01)  # the second talker's GGA
        assert mon.stale(t + 0.05) is None
    assert mon.counters.repeated == 50


def test_midnight_rollover_advances() -> None:
    mon = UtcMonitor(LIMIT)
    times = ["23:59:59.800", "23:59:59.900", "00:00:00.000", "00:00:00.100"]
    assert feed(mon, [(0.1 * k, u) for k, u in enumerate(times)]) == [True] * 4
    assert mon.stale(0.35) is None


def test_backwards_is_stale_at_once_then_the_new_time_line_counts() -> None:
    mon = UtcMonitor(LIMIT)
    feed(mon, [(0.0, "10:15:00.000"), (0.1, "10:15:00.100")])
    assert not mon.observe("10:14:59.000", 0.2)
    reason = mon.stale(0.2)
    assert reason is not None and "went back 1.100 s" in reason
    assert mon.observe("10:14:59.100", 0.3)  # advancing from the new time line
    assert mon.stale(0.3) is not None  # still within the limit of the step
    assert mon.stale(0.46) is None
    # just before midnight -> a time "after" it that is really half a day back
    mon2 = UtcMonitor(LIMIT)
    feed(mon2, [(0.0, "23:59:59.000"), (0.1, "11:59:59.000")])
    assert mon2.counters.backwards == 1 and mon2.stale(0.1) is not None


def test_a_looping_cached_sequence_is_caught_at_every_loop_point() -> None:
    mon = UtcMonitor(LIMIT)
    stale_at = []
    for k in range(60):
        t = 0.1 * k
        mon.observe(text(36_900_000 + 100 * (k % 20)), t)  # 2 s of epochs, replayed
        if mon.stale(t):
            stale_at.append(round(t, 1))
    assert stale_at[:1] == [2.0] and 4.0 in stale_at and mon.counters.backwards == 2


def test_fixes_without_time_are_stale() -> None:
    mon = UtcMonitor(LIMIT)
    assert not mon.observe(None, 0.0)
    reason = mon.stale(0.0)
    assert reason is not None and "without UTC time" in reason
    mon = UtcMonitor(LIMIT)
    feed(mon, [(0.0, "10:15:00.000"), (0.1, None), (0.2, None)])
    assert mon.stale(0.2) is None and mon.stale(0.3) is not None


def test_silence_is_not_stale() -> None:
    mon = UtcMonitor(LIMIT)
    mon.observe("10:15:00.000", 0.0)
    assert mon.stale(100.0) is None  # that is GNSS_TIMEOUT's business


def test_limit_must_be_positive() -> None:
    with pytest.raises(ValueError, match="limit_s"):
        UtcMonitor(0.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.5), st.one_of(st.none(), st.integers(0, DAY_MS - 1),
                                                          st.text(max_size=14))), max_size=60))
def test_any_sequence_never_raises_and_counts_every_epoch(epochs) -> None:
    mon = UtcMonitor(LIMIT)
    t = 0.0
    for dt, utc in epochs:
        t += dt
        mon.observe(text(utc) if isinstance(utc, int) else utc, t)
        reason = mon.stale(t)
        assert reason is None or reason.startswith("GNSS")
    c = mon.counters
    assert c.fresh + c.repeated + c.backwards + c.no_time == len(epochs)


@settings(max_examples=200, deadline=None)
@given(start=st.integers(0, DAY_MS - 1), steps=st.lists(st.integers(1, 1000), max_size=60))
def test_strictly_advancing_time_at_its_own_rate_is_never_stale(start, steps) -> None:
    mon = UtcMonitor(LIMIT)
    ms, t = start, 0.0
    mon.observe(text(ms), t)
    for step in steps:
        ms += step
        t += min(step / 1000.0, LIMIT)
        assert mon.observe(text(ms), t)
        assert mon.stale(t) is None
