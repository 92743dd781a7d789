"""NMEA sentence -> typed GNSS records, with pynmea2 doing the field parsing.

GGA -> GnssFix, RMC and VTG -> GnssVelocity, HDT and THS -> GnssHeading,
GST -> GnssAccuracy, from any talker.  Content that cannot be used (a field
that does not convert, NaN, out-of-range values) is counted as ``unparsed``
and yields no record; nothing here raises on bad content.
"""

from __future__ import annotations

import datetime
import math
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import pynmea2
from pynmea2.nmea_utils import dm_to_sd, timestamp

from drivers.gnss.framer import Sentence
from drivers.values import GnssAccuracy, GnssFix, GnssHeading, GnssRecord, GnssVelocity

KNOT_MPS = 1852.0 / 3600.0
# Errors pynmea2 or a field conversion raises on bad content (decimal errors are
# ArithmeticError subclasses).
_CONTENT_ERRORS = (ValueError, TypeError, AttributeError, IndexError, ArithmeticError)
# Mode indicators (RMC/VTG/THS, NMEA 2.3+) that are no measurement to steer by:
# N not valid, E estimated (dead reckoning), M manual input, S simulator, V invalid.
_NOT_MEASURED = frozenset("NEMSV")


class THS(pynmea2.TalkerSentence):
    """True heading and status (NMEA 0183 4.x, dual-antenna receivers).

    pynmea2 1.19 has no THS; declaring its field table here registers it with
    pynmea2's parser like the built-in types.
    """

    fields = (
        ("Heading", "heading", float),
        ("Mode indicator", "mode_indicator"),
    )


_PYNMEA2_TYPES = {k: pynmea2.TalkerSentence.sentence_types[k]
                  for k in ("GGA", "RMC", "VTG", "HDT", "THS", "GST")}


class BadFieldError(ValueError):
    """A field whose content cannot be used."""


class ParserCounters(SimpleNamespace):
    """What the parser made of the sentences (a SimpleNamespace, as ``FramerCounters``)."""

    def __init__(self) -> None:
        super().__init__()
        self.records: dict[str, int] = {}  # records produced per sentence kind
        self.unparsed = 0  # a sentence kind we decode whose content could not be used
        self.no_data = 0  # well-formed but empty (e.g. HDT with no heading)
        self.ignored = 0  # sentence kinds that carry nothing we use (GSA, GSV, proprietary...)

    def as_dict(self) -> dict[str, int]:
        out = {"unparsed": self.unparsed, "no_data": self.no_data, "ignored": self.ignored}
        out.update({f"records_{k}": v for k, v in sorted(self.records.items())})
        return out


def utc_text(t: datetime.time | None) -> str | None:
    """``hh:mm:ss.sss`` rounded to the millisecond (pynmea2 can give 579999 µs for .58)."""
    if t is None:
        return None
    ms = round(((t.hour * 60 + t.minute) * 60 + t.second) * 1000 + t.microsecond / 1000)
    ms %= 86_400_000
    s, ms = divmod(ms, 1000)
    m, s = divmod(s, 60)
    h, m = divmod(m, 60)
    return f"{h:02d}:{m:02d}:{s:02d}.{ms:03d}"


def _opt(value: Any, conv: Callable[[Any], Any]) -> Any:
    """A field as ``conv(value)``, None when empty; BadFieldError when it does not convert.

    pynmea2 returns the raw string when its own converter fails, so every field
    goes through here.
    """
    if value is None or value == "":
        return None
    if isinstance(value, str):
        value = value.strip()
        if value == "":
            return None
    try:
        out = conv(value)
    except _CONTENT_ERRORS as exc:
        raise BadFieldError(f"{value!r}") from exc
    if isinstance(out, float) and not math.isfinite(out):
        raise BadFieldError(f"{value!r}")
    return out


def _opt_range(value: Any, lo: float, hi: float) -> float | None:
    out = _opt(value, float)
    if out is not None and not lo <= out <= hi:
        raise BadFieldError(f"{out} outside [{lo}, {hi}]")
    return out


def _time(msg: Any) -> datetime.time | None:
    t = msg.timestamp
    if t is not None and not isinstance(t, datetime.time):
        raise BadFieldError(f"time {t!r}")
    return t


def _latlon(lat: str, lat_dir: str, lon: str, lon_dir: str) -> tuple[float | None, float | None]:
    """pynmea2's ddmm.mmmm conversion with the hemisphere; (None, None) when empty."""
    if not lat or not lon:
        return None, None
    if lat_dir not in ("N", "S") or lon_dir not in ("E", "W"):
        raise BadFieldError("hemisphere")
    lat_deg = dm_to_sd(lat) * (1.0 if lat_dir == "N" else -1.0)
    lon_deg = dm_to_sd(lon) * (1.0 if lon_dir == "E" else -1.0)
    if not (abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0):
        raise BadFieldError(f"position {lat_deg}, {lon_deg}")
    return lat_deg, lon_deg


def _num(text: str, lo: float, hi: float) -> float | None:
    """A numeric field, None when empty; NaN and out-of-range values are bad."""
    if not text:
        return None
    value = float(text)
    if not lo <= value <= hi:
        raise BadFieldError(f"{text!r} outside [{lo}, {hi}]")
    return value


# GGA is the hot path (every epoch, and all of `mowerctl gnss parse`): its fields
# are read by pynmea2's own field index from the list pynmea2 split, which is
# several times cheaper than one pynmea2 attribute lookup per field.
_GGA_FIELDS = len(pynmea2.GGA.fields)
(_I_TIME, _I_LAT, _I_LAT_DIR, _I_LON, _I_LON_DIR, _I_QUAL, _I_SATS, _I_HDOP, _I_ALT,
 _I_GEOID, _I_AGE) = (pynmea2.GGA.name_to_idx[n] for n in (
    "timestamp", "lat", "lat_dir", "lon", "lon_dir", "gps_qual", "num_sats", "horizontal_dil",
    "altitude", "geo_sep", "age_gps_data"))


def _measured(mode: str) -> bool:
    return mode.strip().upper() not in _NOT_MEASURED


class NmeaParser:
    """Turns framed sentences into records; ``counters`` says what happened."""

    DECODED = frozenset(_PYNMEA2_TYPES)  # sentence kinds that can make a record

    def __init__(self) -> None:
        self.counters = ParserCounters()
        self._decoders: dict[str, Callable[[Any, float], GnssRecord | None]] = {
            "GGA": self._gga, "RMC": self._rmc, "VTG": self._vtg, "HDT": self._hdt,
            "THS": self._ths, "GST": self._gst,
        }

    def parse(self, sentence: Sentence, t_rx: float) -> GnssRecord | None:
        decode = self._decoders.get(sentence.kind)
        c = self.counters
        if decode is None:
            c.ignored += 1
            return None
        try:
            # The framer has checked the checksum and split off the address
            # ("$GNGGA,"), so the pynmea2 sentence class is built from the fields
            # directly, as pynmea2.parse does after its own (repeated) checks.
            msg = _PYNMEA2_TYPES[sentence.kind](sentence.talker, sentence.kind,
                                                sentence.text[7:].split(","))
            record = decode(msg, t_rx)
        except _CONTENT_ERRORS:  # BadFieldError, pynmea2.ParseError are ValueErrors
            c.unparsed += 1
            return None
        if record is None:
            c.no_data += 1
            return None
        c.records[sentence.kind] = c.records.get(sentence.kind, 0) + 1
        return record

    @staticmethod
    def _gga(msg: Any, t_rx: float) -> GnssFix:
        d = msg.data
        if len(d) < _GGA_FIELDS:
            d = d + [""] * (_GGA_FIELDS - len(d))
        quality = int(d[_I_QUAL])  # required: empty is bad
        if not 0 <= quality <= 8:
            raise BadFieldError(f"quality {quality}")
        sats = int(d[_I_SATS]) if d[_I_SATS] else None
        if sats is not None and not 0 <= sats <= 999:
            raise BadFieldError(f"sats {sats}")
        t = d[_I_TIME]
        lat, lon = _latlon(d[_I_LAT], d[_I_LAT_DIR], d[_I_LON], d[_I_LON_DIR])
        return GnssFix(
            t_rx=t_rx,
            utc=utc_text(timestamp(t)) if t else None,
            lat=lat,
            lon=lon,
            alt=_num(d[_I_ALT], -1000.0, 100_000.0),
            quality=quality,
            sats=sats,
            hdop=_num(d[_I_HDOP], 0.0, 100.0),
            age_s=_num(d[_I_AGE], 0.0, 1e6),
            geoid_sep_m=_num(d[_I_GEOID], -200.0, 200.0),
            talker=msg.talker,
        )

    @staticmethod
    def _rmc(msg: Any, t_rx: float) -> GnssVelocity:
        _time(msg)
        speed_kn = _opt_range(msg.spd_over_grnd, 0.0, 10_000.0)
        course = _opt_range(msg.true_course, 0.0, 360.0)
        # pynmea2's is_valid: status A, and when present mode in ADEFMPRS and nav
        # status in SCU (NMEA 4.1); additionally refuse estimated/manual/simulated.
        valid = bool(msg.is_valid) and _measured(msg.mode_indicator or "")
        return GnssVelocity(
            t_rx=t_rx,
            course_deg=course,
            speed_mps=None if speed_kn is None else speed_kn * KNOT_MPS,
            valid=valid and speed_kn is not None,
            source="RMC",
        )

    @staticmethod
    def _vtg(msg: Any, t_rx: float) -> GnssVelocity:
        if msg.true_track_sym not in ("T", "") or msg.spd_over_grnd_kts_sym not in ("N", ""):
            # pre-2.0 VTG without unit letters, or fields out of place
            raise BadFieldError("VTG layout")
        course = _opt_range(msg.true_track, 0.0, 360.0)
        kmh = _opt_range(msg.spd_over_grnd_kmph, 0.0, 20_000.0)
        kn = _opt_range(msg.spd_over_grnd_kts, 0.0, 10_000.0)
        speed = kmh / 3.6 if kmh is not None else (None if kn is None else kn * KNOT_MPS)
        return GnssVelocity(
            t_rx=t_rx,
            course_deg=course,
            speed_mps=speed,
            valid=speed is not None and _measured(msg.faa_mode or ""),
            source="VTG",
        )

    @staticmethod
    def _hdt(msg: Any, t_rx: float) -> GnssHeading | None:
        heading = _opt_range(msg.heading, 0.0, 360.0)
        if heading is None:
            return None
        return GnssHeading(t_rx=t_rx, heading_deg=heading, valid=True, source="HDT")

    @staticmethod
    def _ths(msg: Any, t_rx: float) -> GnssHeading | None:
        heading = _opt_range(msg.heading, 0.0, 360.0)
        if heading is None:
            return None
        mode = (msg.mode_indicator or "").strip().upper()
        return GnssHeading(t_rx=t_rx, heading_deg=heading, valid=mode == "A", source="THS")

    @staticmethod
    def _gst(msg: Any, t_rx: float) -> GnssAccuracy:
        _time(msg)
        return GnssAccuracy(
            t_rx=t_rx,
            std_lat_m=_opt_range(msg.std_dev_latitude, 0.0, 1e6),
            std_lon_m=_opt_range(msg.std_dev_longitude, 0.0, 1e6),
            std_alt_m=_opt_range(msg.std_dev_altitude, 0.0, 1e6),
        )
