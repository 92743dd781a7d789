"""NMEA sentences as real receivers emit them -> records (drivers.gnss.parser)."""

from __future__ import annotations

import math

import pytest
from helpers import nmea

from drivers.gnss.framer import NmeaFramer
from drivers.gnss.parser import KNOT_MPS, NmeaParser, utc_text
from drivers.values import GnssAccuracy, GnssFix, GnssHeading, GnssVelocity


def parse_one(body: str, t_rx: float = 12.5):
    framer, parser = NmeaFramer(), NmeaParser()
    sentences = framer.feed(nmea(body))
    assert len(sentences) == 1, framer.counters
    return parser.parse(sentences[0], t_rx), parser.counters


# --------------------------------------------------------------------------- GGA dialects

GGA_CASES = [
    # u-blox F9P, single fix, no corrections
    ("GNGGA,092725.00,4717.11399,N,00833.91590,E,1,08,1.01,499.6,M,48.0,M,,",
     dict(utc="09:27:25.000", lat=47 + 17.11399 / 60, lon=8 + 33.91590 / 60, alt=499.6,
          quality=1, sats=8, hdop=1.01, age_s=None, geoid_sep_m=48.0, talker="GN")),
    # Septentrio mosaic, RTK fixed, GP talker
    ("GPGGA,151917.00,5004.6541321,N,01424.2466016,E,4,14,0.7,290.2713,M,45.1187,M,1.2,0123",
     dict(utc="15:19:17.000", lat=50 + 4.6541321 / 60, lon=14 + 24.2466016 / 60,
          alt=290.2713, quality=4, sats=14, hdop=0.7, age_s=1.2, geoid_sep_m=45.1187)),
    # Trimble, DGPS, west longitude, negative geoid separation, 8 decimals
    ("GPGGA,172814.0,3723.46587704,N,12202.26957864,W,2,6,1.2,18.893,M,-25.669,M,2.0,0031",
     dict(utc="17:28:14.000", lat=37 + 23.46587704 / 60, lon=-(122 + 2.26957864 / 60),
          alt=18.893, quality=2, sats=6, hdop=1.2, age_s=2.0, geoid_sep_m=-25.669)),
    # Novatel OEM7, RTK float, age as integer, alphanumeric station id
    ("GPGGA,134658.00,5106.9792,N,11402.3003,W,5,09,1.0,1048.47,M,-16.27,M,08,AAAA",
     dict(quality=5, sats=9, age_s=8.0, alt=1048.47, lat=51 + 6.9792 / 60)),
    # Unicore UM982, BeiDou talker, southern hemisphere
    ("BDGGA,023044.20,3352.1234567,S,15112.7654321,E,4,32,0.5,42.11,M,22.41,M,1.0,0001",
     dict(utc="02:30:44.200", lat=-(33 + 52.1234567 / 60), quality=4, talker="BD")),
    # u-blox, no fix yet, time known
    ("GNGGA,235943.00,,,,,0,00,99.99,,,,,,",
     dict(utc="23:59:43.000", lat=None, lon=None, alt=None, quality=0, sats=0, hdop=99.99)),
    # cold start: nothing at all but the quality
    ("GPGGA,,,,,,0,,,,,,,,", dict(utc=None, lat=None, lon=None, quality=0, sats=None,
                                  hdop=None, age_s=None)),
    # NMEA 4.11 extra talkers, dead reckoning / manual / simulator qualities
    ("GQGGA,120000.58,5200.0000,N,00500.0000,E,6,10,1.0,1.0,M,47.0,M,,", dict(quality=6,
                                                                             utc="12:00:00.580")),
    ("GIGGA,120000.00,5200.0000,N,00500.0000,E,8,10,1.0,1.0,M,47.0,M,,", dict(quality=8)),
    ("GAGGA,120000.00,5200.0000,N,00500.0000,E,7,10,1.0,1.0,M,47.0,M,,", dict(quality=7)),
]


@pytest.mark.parametrize(("body", "expected"), GGA_CASES)
def test_gga_dialects(body, expected):
    fix, counters = parse_one(body)
    assert isinstance(fix, GnssFix)
    assert fix.t_rx == 12.5
    for name, value in expected.items():
        got = getattr(fix, name)
        if isinstance(value, float):
            assert got == pytest.approx(value, abs=1e-12), name
        else:
            assert got == value, name
    assert counters.records == {"GGA": 1}


@pytest.mark.parametrize("body", [
    "GPGGA,123519,48O7.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # letter O
    "GPGGA,123519,4807.038,X,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # hemisphere
    "GPGGA,123519,4807.038,N,01131.000,E,9,08,0.9,545.4,M,46.9,M,,",  # quality 9
    "GPGGA,123519,4807.038,N,01131.000,E,,08,0.9,545.4,M,46.9,M,,",  # no quality
    "GPGGA,123519,4807.038,N,01131.000,E,1,08,nan,545.4,M,46.9,M,,",  # NaN hdop
    "GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,inf,M,46.9,M,,",  # inf altitude
    "GPGGA,256199,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # hour 25
    "GPGGA,123519,9107.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # lat 91
    "GPGGA,123519,4807.038,N,01131.000,E,1,x8,0.9,545.4,M,46.9,M,,",  # sats
    "GPGGA",  # no fields at all
])
def test_gga_with_bad_content_is_counted_unparsed(body):
    fix, counters = parse_one(body)
    assert fix is None
    assert counters.unparsed == 1 and counters.records == {}


# --------------------------------------------------------------------------- velocity

@pytest.mark.parametrize(("body", "course", "speed_kn", "valid"), [
    # NMEA 2.0 (Trimble): no mode indicator
    ("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W", 84.4, 22.4, True),
    # NMEA 2.3 (Novatel): mode A
    ("GPRMC,144326.00,A,5107.0017737,N,11402.3291611,W,0.080,323.3,210307,0.0,E,A",
     323.3, 0.080, True),
    # NMEA 4.11 (u-blox F9P): mode + nav status V (not valid)
    ("GNRMC,083559.00,A,4717.11437,N,00833.91522,E,0.004,77.52,091202,,,A,V", 77.52, 0.004,
     False),
    # NMEA 4.11, RTK fixed, safe
    ("GNRMC,083559.00,A,4717.11437,N,00833.91522,E,1.500,12.00,091202,,,R,S", 12.0, 1.5, True),
    # estimated (dead reckoning) is not a measurement
    ("GNRMC,083559.00,A,4717.11437,N,00833.91522,E,1.500,12.00,091202,,,E,C", 12.0, 1.5, False),
    # void, empty course (standing still)
    ("GPRMC,083559.00,V,,,,,0.0,,091202,,,N", None, 0.0, False),
])
def test_rmc(body, course, speed_kn, valid):
    vel, _ = parse_one(body)
    assert isinstance(vel, GnssVelocity) and vel.source == "RMC"
    assert vel.course_deg == (None if course is None else pytest.approx(course))
    assert vel.speed_mps == pytest.approx(speed_kn * 1852.0 / 3600.0)
    assert vel.valid is valid


def test_rmc_without_any_fix_has_no_speed():
    vel, _ = parse_one("GNRMC,,V,,,,,,,,,,N,V")
    assert vel.speed_mps is None and vel.course_deg is None and not vel.valid


@pytest.mark.parametrize(("body", "course", "speed_mps", "valid"), [
    ("GNVTG,77.52,T,,M,0.004,N,0.008,K,A", 77.52, 0.008 / 3.6, True),  # u-blox 4.11
    ("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K", 54.7, 10.2 / 3.6, True),  # NMEA 2.0
    ("GPVTG,,T,,M,0.00,N,0.00,K,N", None, 0.0, False),  # Trimble, no fix
    ("GPVTG,054.7,T,034.4,M,005.5,N,,K,D", 54.7, 5.5 * 1852.0 / 3600.0, True),  # knots only
])
def test_vtg(body, course, speed_mps, valid):
    vel, _ = parse_one(body)
    assert isinstance(vel, GnssVelocity) and vel.source == "VTG"
    assert vel.course_deg == (None if course is None else pytest.approx(course))
    assert vel.speed_mps == pytest.approx(speed_mps)
    assert vel.valid is valid


def test_pre_nmea2_vtg_without_unit_letters_is_unparsed():
    vel, counters = parse_one("GPVTG,054.7,034.4,005.5,010.2")
    assert vel is None and counters.unparsed == 1


def test_knot_constant():
    assert abs(KNOT_MPS - 0.514444) < 1e-6


# --------------------------------------------------------------------------- heading, GST

@pytest.mark.parametrize(("body", "heading", "valid", "source"), [
    ("GPHDT,123.456,T", 123.456, True, "HDT"),  # Trimble / Septentrio
    ("GNHDT,271.5,T", 271.5, True, "HDT"),  # Unicore
    ("GNTHS,77.52,A", 77.52, True, "THS"),  # u-blox F9H
    ("GNTHS,77.52,E", 77.52, False, "THS"),  # estimated
    ("GNTHS,0.00,V", 0.0, False, "THS"),
])
def test_heading(body, heading, valid, source):
    rec, _ = parse_one(body)
    assert isinstance(rec, GnssHeading)
    assert (rec.heading_deg, rec.valid, rec.source) == (pytest.approx(heading), valid, source)


@pytest.mark.parametrize("body", ["GPHDT,,T", "GNTHS,,V"])
def test_empty_heading_is_no_data(body):
    rec, counters = parse_one(body)
    assert rec is None and counters.no_data == 1 and counters.unparsed == 0


def test_heading_out_of_range_is_unparsed():
    rec, counters = parse_one("GPHDT,361.0,T")
    assert rec is None and counters.unparsed == 1


@pytest.mark.parametrize(("body", "expected"), [
    ("GPGST,141451.00,1.18,0.00,0.00,0.0000,0.00,0.00,0.00", (0.0, 0.0, 0.0)),  # Novatel
    ("GNGST,082356.00,1.0,,,,1.7,1.3,2.2", (1.7, 1.3, 2.2)),  # u-blox: empty ellipse
    ("GPGST,024603.00,3.2,6.6,4.7,47.3,5.8,5.6,22.0", (5.8, 5.6, 22.0)),
    ("GNGST,,,,,,,,", (None, None, None)),  # no fix
])
def test_gst(body, expected):
    rec, _ = parse_one(body)
    assert isinstance(rec, GnssAccuracy)
    assert (rec.std_lat_m, rec.std_lon_m, rec.std_alt_m) == expected


@pytest.mark.parametrize("body", [
    "GNGSA,A,3,05,12,14,19,25,29,,,,,,,1.21,0.66,1.01,1",
    "GPGSV,3,1,09,02,20,000,30,05,27,041,31,08,34,082,32,11,41,123,33",
    "PUBX,00,081350.00,4717.113210,N,00833.915187,E,546.589,G3,2.1,2.0,0.007,77.52,0.007,,0.92,"
    "1.19,0.77,9,0,0",
    "GPZDA,201530.00,04,07,2002,00,00",
])
def test_kinds_without_a_record_are_ignored(body):
    rec, counters = parse_one(body)
    assert rec is None and counters.ignored == 1 and counters.unparsed == 0


# --------------------------------------------------------------------------- utc text

@pytest.mark.parametrize(("body", "text"), [
    ("GPGGA,101500.58,,,,,0,,,,,,,,", "10:15:00.580"),  # 0.58 s is 579999 µs in pynmea2
    ("GPGGA,101500.9996,,,,,0,,,,,,,,", "10:15:01.000"),
    ("GPGGA,235959.9999,,,,,0,,,,,,,,", "00:00:00.000"),
    ("GPGGA,101500,,,,,0,,,,,,,,", "10:15:00.000"),
])
def test_utc_text_rounds_to_the_millisecond(body, text):
    fix, _ = parse_one(body)
    assert fix.utc == text


def test_utc_text_none():
    assert utc_text(None) is None


def test_all_talkers():
    for talker in ("GP", "GN", "GL", "GA", "GB", "BD", "GQ", "GI"):
        fix, _ = parse_one(f"{talker}GGA,101500.00,5200.0000,N,00500.0000,E,4,10,1.0,1.0,M,"
                           "47.0,M,1.0,0001")
        assert fix.talker == talker and fix.lat == 52.0 and math.isclose(fix.lon, 5.0)
