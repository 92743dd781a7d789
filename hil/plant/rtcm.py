"""A reference station's RTCM3 stream, encoded from pyrtcm's own message definitions.

pyrtcm parses RTCM 10403.x but does not generate messages, so this module walks pyrtcm's
payload definitions (``RTCM_PAYLOADS_GET`` / ``RTCM_PAYLOADS_GET_MSM``: field order,
repeated groups, MSM satellite / signal / cell masks) with pyrtcm's field table
(``RTCM_DATA_FIELDS``: type and width of every data field) the way pyrtcm's parser does,
and packs raw field values into the payload; the frame (0xD3, 10-bit length, CRC-24Q) is
pyrtcm's ``len2bytes`` / ``crc2bytes``.  Tests parse every frame back with pyrtcm, so a
misread definition shows up as a failing test, not as a silently wrong stream.

``station_stream`` renders what a base station sends each second: 1005 (antenna reference
point), 1033 (antenna and receiver descriptors, every 10 s), 1230 (GLONASS biases) and
MSM4 observations for GPS (1074) and Galileo (1094) for a fixed sky.  The values are
plausible, not a solution a receiver could use: the stream is for transport tests
(byte-exact delivery), not for positioning.
"""

from __future__ import annotations

import random
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import pymap3d
from pyrtcm import RTCMReader
from pyrtcm.rtcmhelpers import crc2bytes, len2bytes
from pyrtcm.rtcmtypes_core import (
    ALT,
    BITX,
    CELPRN,
    CELSIG,
    CHA,
    GROUP,
    INT,
    INTS,
    NCELL,
    NSAT,
    NSIG,
    PRN,
    RTCM_DATA_FIELDS,
    STR,
)
from pyrtcm.rtcmtypes_get import RTCM_PAYLOADS_GET
from pyrtcm.rtcmtypes_get_msm import RTCM_PAYLOADS_GET_MSM

Values = Mapping[str, int | str]


def _definition(number: int) -> dict[str, object]:
    key = str(number)
    found = RTCM_PAYLOADS_GET_MSM.get(key) if 1070 <= number <= 1229 else \
        RTCM_PAYLOADS_GET.get(key)
    if not found:
        raise ValueError(f"pyrtcm has no definition of RTCM message {number}")
    return found


class _Packer:
    """Raw field values -> payload bits, in the order pyrtcm's parser reads them."""

    def __init__(self, values: Values) -> None:
        self.values = values
        self.bits = 0
        self.length = 0
        self.index: list[int] = []
        self.counts: dict[str, int] = {}
        self.strings: dict[str, int] = {}  # characters of each STR field used so far

    def value(self, name: str) -> int | str:
        indexed = name + "".join(f"_{i:02d}" for i in self.index if i > 0)
        return self.values.get(indexed, self.values.get(name, 0))

    def walk(self, definition: Mapping[str, object]) -> None:
        for name, spec in definition.items():
            if name.endswith(GROUP):
                self.group(typing.cast(tuple[str | int, Mapping[str, object]], spec))
            elif name.endswith(ALT):  # ((field, value), group): the group if field == value
                condition, sub = typing.cast(tuple[tuple[str, int], Mapping[str, object]], spec)
                if self.value(condition[0]) == condition[1]:
                    self.walk(sub)
            else:
                self.field(name)

    def group(self, spec: tuple[str | int, Mapping[str, object]]) -> None:
        size, sub = spec
        if isinstance(size, str):
            size = self.counts[size] if size in (NSAT, NSIG, NCELL) else int(self.value(size))
        self.index.append(0)
        for i in range(int(size)):
            self.index[-1] = i + 1
            self.walk(sub)
        self.index.pop()

    def field(self, name: str) -> None:
        kind, width, _, _ = RTCM_DATA_FIELDS[name]
        if kind in (PRN, CELPRN, CELSIG):  # derived from the masks: no bits
            return
        if kind == BITX:  # DF396, the cell mask: NSAT x NSIG bits
            width = self.counts[NSAT] * self.counts[NSIG]
        raw = self.value(name)
        if isinstance(raw, str) and kind in (STR, CHA):  # a text: one character per repetition
            used = self.strings.get(name, 0)
            raw = ord(raw[used]) if used < len(raw) else 0
            self.strings[name] = used + 1
        number = int(raw)
        if kind == INT:
            number &= (1 << width) - 1
        elif kind == INTS and number < 0:
            number = (1 << (width - 1)) | -number
        if not 0 <= number < (1 << width):
            raise ValueError(f"{name} = {raw} does not fit {width} bits")
        self.bits = (self.bits << width) | number
        self.length += width
        if name == "DF394":
            self.counts[NSAT] = bin(number).count("1")
        elif name == "DF395":
            self.counts[NSIG] = bin(number).count("1")
        elif name == "DF396":
            self.counts[NCELL] = bin(number).count("1")


def encode(number: int, values: Values) -> bytes:
    """One RTCM3 frame: message ``number`` with raw (unscaled) field values; a field of a
    repeated group is named with its index (``DF397_03``), a missing field is 0."""
    packer = _Packer({**values, "DF002": number})
    packer.walk(_definition(number))
    pad = -packer.length % 8
    payload = (packer.bits << pad).to_bytes((packer.length + pad) // 8, "big")
    frame = b"\xd3" + len2bytes(payload) + payload
    return frame + crc2bytes(frame)


@dataclass(frozen=True)
class Station:
    station_id: int = 2101
    lat_deg: float = 52.0
    lon_deg: float = 5.0
    height_m: float = 45.0
    antenna: str = "TRM59800.00     NONE"
    receiver: str = "SEPT POLARX5"
    firmware: str = "5.5.0"


def _sky(rng: random.Random, mask_bits: int, satellites: int) -> list[int]:
    return sorted(rng.sample(range(1, mask_bits + 1), satellites))


def _msm4(number: int, station: Station, tow_ms: int, sats: list[int], signals: list[int],
          rng: random.Random, *, last: bool) -> bytes:
    values: dict[str, int | str] = {
        "DF003": station.station_id, "DF004": tow_ms, "DF248": tow_ms, "DF393": 0 if last else 1,
        "DF394": sum(1 << (64 - s) for s in sats),
        "DF395": sum(1 << (32 - s) for s in signals),
        "DF396": (1 << (len(sats) * len(signals))) - 1,
    }
    for i in range(1, len(sats) + 1):
        values[f"DF397_{i:02d}"] = rng.randint(66, 86)  # whole ms of ~20,000-26,000 km
        values[f"DF398_{i:02d}"] = rng.randint(0, 1023)
    for c in range(1, len(sats) * len(signals) + 1):
        values[f"DF400_{c:02d}"] = rng.randint(-16000, 16000)
        values[f"DF401_{c:02d}"] = rng.randint(-2_000_000, 2_000_000)
        values[f"DF402_{c:02d}"] = 15
        values[f"DF420_{c:02d}"] = 0
        values[f"DF403_{c:02d}"] = rng.randint(35, 50)
    return encode(number, values)


def station_stream(seconds: int, station: Station = Station(), *, seed: int = 1,
                   start_tow_s: int = 345_600) -> Iterator[bytes]:
    """One chunk of frames per second: what a reference station sends for ``seconds``."""
    rng = random.Random(seed)
    x, y, z = pymap3d.geodetic2ecef(station.lat_deg, station.lon_deg, station.height_m)
    arp = encode(1005, {"DF003": station.station_id, "DF021": 0, "DF022": 1, "DF023": 1,
                        "DF024": 1, "DF141": 0, "DF025": round(x * 1e4), "DF142": 1,
                        "DF026": round(y * 1e4), "DF364": 0, "DF027": round(z * 1e4)})
    descriptors = encode(1033, {
        "DF003": station.station_id, "DF029": len(station.antenna), "DF030": station.antenna,
        "DF031": 0, "DF032": 0, "DF227": len(station.receiver), "DF228": station.receiver,
        "DF229": len(station.firmware), "DF230": station.firmware, "DF231": 0})
    biases = encode(1230, {"DF003": station.station_id, "DF421": 1})  # no FDMA biases
    gps = _sky(rng, 32, 9)
    galileo = _sky(rng, 36, 7)
    for second in range(seconds):
        tow_ms = (start_tow_s + second) * 1000
        chunk = _msm4(1074, station, tow_ms, gps, [2, 16], rng, last=False)
        chunk += _msm4(1094, station, tow_ms, galileo, [2, 15], rng, last=True)
        if second % 5 == 0:
            chunk = arp + biases + chunk
        if second % 10 == 0:
            chunk = descriptors + chunk
        yield chunk


def parse_all(data: bytes) -> list[int]:
    """The message numbers of every frame pyrtcm reads from ``data`` (raises on a bad one)."""
    import io

    reader = RTCMReader(io.BytesIO(data), quitonerror=2)
    return [int(parsed.identity) for _, parsed in reader]
