"""Generate a mixed NMEA / UBX / RTCM3 receiver capture (the bundled example, benchmark input).

    python benchmarks/make_capture.py                       # daemon/examples/capture-mixed.nmea
    python benchmarks/make_capture.py OUT --mbytes 10 --rate 10

An RTK rover driving orchard rows near 52.0 N 5.0 E (origin ``52.0,5.0``):
GGA/RMC/VTG/GST/HDT every epoch, THS and GSA/GSV once a second from GN/GP/GL/GA
talkers, a UBX NAV-PVT frame per epoch, RTCM3 1005/1077 frames, fix quality
going single -> float -> fixed and back, a few corrupted sentences, noise and
``#`` comments.  Sentences are rendered by pynmea2 (which computes checksums);
deterministic for a given seed.
"""

from __future__ import annotations

import argparse
import itertools
import math
import random
import struct
from pathlib import Path

import pynmea2
from crccheck.crc import Crc24LteA

from drivers.gnss.parser import THS  # pynmea2 has no THS; mowerd declares it

ORIGIN = (52.0, 5.0)
GEOID_SEP_M = 47.2
M_PER_DEG_LAT = 111_250.0
_TYPES = pynmea2.TalkerSentence.sentence_types | {"THS": THS}
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "daemon" / "examples" / "capture-mixed.nmea"


def _nmea(talker: str, kind: str, fields: list[str]) -> bytes:
    return (_TYPES[kind](talker, kind, fields)
            .render(newline=True).encode())


def _dm(value: float, deg_digits: int) -> str:
    deg = int(abs(value))
    minutes = (abs(value) - deg) * 60.0
    return f"{deg:0{deg_digits}d}{minutes:010.7f}"


def ubx_frame(cls: int, msg_id: int, payload: bytes) -> bytes:
    # 8-bit Fletcher over class..payload, written out: no installed library has it.
    covered = struct.pack("<BBH", cls, msg_id, len(payload)) + payload
    ck_a = sum(covered) & 0xFF
    ck_b = sum(itertools.accumulate(covered)) & 0xFF
    return b"\xb5\x62" + covered + bytes((ck_a, ck_b))


def rtcm_frame(message_number: int, body: bytes) -> bytes:
    payload = struct.pack(">H", message_number << 4) + body
    head = bytes((0xD3, len(payload) >> 8 & 0x03, len(payload) & 0xFF)) + payload
    return head + Crc24LteA.calc(head).to_bytes(3, "big")


def msm7(rng: random.Random, n_sats: int = 8) -> bytes:
    """A GPS MSM7 (1077) payload after its message number's first byte and a half: station 7,
    ``n_sats`` satellites on L1 C/A and L2C (RTCM 10403.3 signal ids 2 and 16), every cell
    present, random satellite and cell data of the length the masks give (36 bits a
    satellite, 80 a cell)."""
    sats = rng.sample(range(1, 33), n_sats)
    value, size = 7, 8  # the low 8 bits of the station id
    fields = [(rng.randrange(604_800_000), 30), (0, 1 + 3 + 7 + 2 + 2 + 1 + 3),
              (sum(1 << 64 - s for s in sats), 64), ((1 << 30) | (1 << 16), 32),
              ((1 << 2 * n_sats) - 1, 2 * n_sats),
              (rng.getrandbits(36 * n_sats + 80 * 2 * n_sats), 36 * n_sats + 160 * n_sats)]
    for field, bits in fields:
        value, size = value << bits | field, size + bits
    return (value << -size % 8).to_bytes(-(-size // 8), "big")


def _nav_pvt(itow_ms: int, lat: float, lon: float, h: float, fix_ok: bool, carr: int) -> bytes:
    payload = bytearray(92)
    struct.pack_into("<I", payload, 0, itow_ms)
    payload[20] = 3  # 3D fix
    payload[21] = (1 if fix_ok else 0) | carr << 6
    payload[23] = 18  # satellites
    struct.pack_into("<iiii", payload, 24, round(lon * 1e7), round(lat * 1e7),
                     round(h * 1000), round((h - GEOID_SEP_M) * 1000))
    return ubx_frame(0x01, 0x07, bytes(payload))


def _quality(t: float) -> int:
    """Single at start-up, float while converging, fixed, a float/single dropout, fixed again."""
    phase = t % 60.0
    if phase < 3.0:
        return 1
    if phase < 8.0:
        return 5
    if 20.0 <= phase < 23.0:
        return 5
    if 23.0 <= phase < 24.5:
        return 1
    if 24.5 <= phase < 27.0:
        return 5
    return 4


def _pose(t: float, speed: float = 0.8, row_m: float = 60.0, spacing_m: float = 4.0
          ) -> tuple[float, float, float]:
    """Boustrophedon rows going north; returns (east, north, heading_deg)."""
    leg = row_m + spacing_m
    d = (t * speed) % (leg * 20)
    row, along = divmod(d, leg)
    east0 = row * spacing_m
    if along < row_m:
        north = along if row % 2 == 0 else row_m - along
        return east0, north, 0.0 if row % 2 == 0 else 180.0
    return east0 + (along - row_m), (row_m if row % 2 == 0 else 0.0), 90.0


def epoch(t: float, rng: random.Random) -> bytes:
    east, north, heading = _pose(t)
    lat = ORIGIN[0] + (20.0 + north) / M_PER_DEG_LAT
    lon = ORIGIN[1] + (15.0 + east) / (M_PER_DEG_LAT * math.cos(math.radians(ORIGIN[0])))
    q = _quality(t)
    noise = {4: 0.01, 5: 0.15, 1: 1.2}[q]
    lat += rng.gauss(0.0, noise) / M_PER_DEG_LAT
    lon += rng.gauss(0.0, noise) / (M_PER_DEG_LAT * 0.6157)
    alt = 1.8 + rng.gauss(0.0, noise)
    secs = 10 * 3600 + 15 * 60 + t
    hh, rem = divmod(secs, 3600)
    mm, ss = divmod(rem, 60)
    utc = f"{int(hh):02d}{int(mm):02d}{ss:05.2f}"
    lat_s, lon_s = _dm(lat, 2), _dm(lon, 3)
    age = "" if q == 1 else f"{rng.uniform(0.4, 1.6):.1f}"
    station = "" if q == 1 else "0402"
    mode = {4: "R", 5: "F", 1: "A"}[q]
    kn = 0.8 / (1852.0 / 3600.0)
    out = [
        _nmea("GN", "GGA", [utc, lat_s, "N", lon_s, "E", str(q), f"{rng.randint(14, 24):02d}",
                            f"{rng.uniform(0.5, 0.9):.2f}", f"{alt:.3f}", "M",
                            f"{GEOID_SEP_M:.3f}", "M", age, station]),
        _nmea("GN", "RMC", [utc, "A", lat_s, "N", lon_s, "E", f"{kn:.3f}", f"{heading:.2f}",
                            "120526", "", "", mode, "C" if q == 1 else "S"]),
        _nmea("GN", "VTG", [f"{heading:.2f}", "T", "", "M", f"{kn:.3f}", "N",
                            f"{0.8 * 3.6:.3f}", "K", mode]),
        _nmea("GN", "GST", [utc, f"{noise * 2:.3f}", f"{noise * 1.3:.3f}", f"{noise:.3f}",
                            "12.5", f"{noise:.3f}", f"{noise * 0.9:.3f}", f"{noise * 2:.3f}"]),
        _nmea("GP", "HDT", [f"{(heading + rng.gauss(0, 0.2)) % 360:.3f}", "T"]),
    ]
    if abs(t - round(t)) < 1e-6:  # once a second
        out.append(_nmea("GN", "THS", [f"{heading:.2f}", "A"]))
        out.append(_nmea("GN", "GSA", ["A", "3", "05", "12", "14", "19", "25", "29", "", "",
                                       "", "", "", "", "1.21", "0.66", "1.01", "1"]))
        for talker, n in (("GP", 9), ("GL", 6), ("GA", 5)):
            msgs = (n + 3) // 4
            for k in range(msgs):
                sats: list[str] = []
                for j in range(4 * k, min(n, 4 * k + 4)):
                    sats += [f"{j * 3 + 2:02d}", f"{20 + j * 7 % 60:02d}", f"{j * 41 % 360:03d}",
                             f"{30 + j % 20:02d}"]
                out.append(_nmea(talker, "GSV", [str(msgs), str(k + 1), f"{n:02d}", *sats]))
    itow = round(secs * 1000) % 604_800_000
    out.append(_nav_pvt(itow, lat, lon, alt + GEOID_SEP_M, q in (4, 5), {4: 2, 5: 1, 1: 0}[q]))
    return b"".join(out)


def _corrupt(kind: int, rng: random.Random) -> bytes:
    """Damaged item number ``kind`` (0..5) of the kinds a real link produces."""
    good = _nmea("GN", "GGA", ["101500.00", "5200.1234567", "N", "00500.1234567", "E", "4",
                               "18", "0.6", "1.80", "M", "47.2", "M", "1.0", "0402"])
    if kind == 0:  # one character changed: bad checksum
        i = rng.randrange(8, len(good) - 6)
        return good[:i] + bytes([good[i] ^ 0x01]) + good[i + 1:]
    if kind == 1:  # cut short, the next sentence follows
        return good[: rng.randrange(10, len(good) - 5)]
    if kind == 2:  # no checksum
        return good[: good.index(b"*")] + b"\r\n"
    if kind == 4:  # valid checksum, content a parser must refuse (letter O for zero)
        return _nmea("GN", "GGA", ["101500.00", "52OO.1234567", "N", "00500.1234567", "E", "4",
                                   "18", "0.6", "1.80", "M", "47.2", "M", "1.0", "0402"])
    if kind == 3:  # over-long line
        return b"$GNTXT,01,01,02," + b"X" * 150 + b"*00\r\n"
    return bytes(rng.randrange(256) for _ in range(rng.randrange(3, 40)))  # line noise


def capture(seconds: float, rate_hz: float, seed: int = 7, corrupt_every: int = 7,
            target_bytes: int | None = None, rtcm: bool = True) -> bytes:
    rng = random.Random(seed)
    parts = [b"# mowerd capture: RTK rover, orchard rows near 52.0 N 5.0 E (origin 52.0,5.0)\n",
             b"# receiver: dual-antenna RTK, NMEA 4.11 + UBX NAV-PVT, RTCM3 logged in-line\n",
             b"# generated by benchmarks/make_capture.py\n"]
    size = sum(map(len, parts))
    n = 0
    while (target_bytes is None and n < seconds * rate_hz) or (
            target_bytes is not None and size < target_bytes):
        t = n / rate_hz
        piece = epoch(t, rng)
        if n % corrupt_every == corrupt_every - 1:
            piece += _corrupt(n // corrupt_every % 6, rng)
        if rtcm and n % round(5 * rate_hz) == 0:
            piece += rtcm_frame(1005, rng.randbytes(17)) + rtcm_frame(1077, msm7(rng))
        if n % round(15 * rate_hz) == 14:
            piece += f"\n# t={t:.1f}s operator note: headland turn\n".encode()
        parts.append(piece)
        size += len(piece)
        n += 1
    return b"".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--mbytes", type=float, help="generate this many MB instead of 38 s")
    ap.add_argument("--rate", type=float, default=2.0, help="epochs per second (default 2)")
    ap.add_argument("--no-rtcm", action="store_true", help="leave out the RTCM3 frames")
    args = ap.parse_args()
    target = None if args.mbytes is None else int(args.mbytes * 1_000_000)
    data = capture(38.0, args.rate, target_bytes=target, rtcm=not args.no_rtcm)
    args.out.write_bytes(data)
    print(f"{args.out}: {len(data)} bytes")


if __name__ == "__main__":
    main()
