"""GNSS receiver driver: NMEA framing amid UBX/RTCM3, pynmea2 parsing, serial reader.

``drivers.gnss.enu`` (WGS-84 <-> local ENU) is imported on its own so that
users of the framer do not pay for pymap3d.
"""

from drivers.gnss.decoder import GnssDecoder
from drivers.gnss.framer import FramerCounters, NmeaFramer, Sentence
from drivers.gnss.parser import NmeaParser, ParserCounters
from drivers.gnss.reader import GnssReader

__all__ = [
    "FramerCounters",
    "GnssDecoder",
    "GnssReader",
    "NmeaFramer",
    "NmeaParser",
    "ParserCounters",
    "Sentence",
]
