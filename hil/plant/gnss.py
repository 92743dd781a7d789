"""RTK-GNSS receiver: NMEA 0183 bytes as a real receiver writes them to its serial port.

Each epoch (``rate_hz``, aligned to whole UTC tenths) the receiver measures the
antenna position (lever arm from the rotation centre), adds the error of its fix
class, converts ENU -> WGS-84 with pymap3d and renders GGA, RMC, VTG, HDT, GST with
pynmea2 (which appends the checksum).  The sentences of the epoch at time t leave
at t + ``latency_s`` and follow each other at the serial byte rate.

Fix classes: RTK fixed (4, ~1 cm white noise), RTK float (5, white noise plus a
slowly wandering bias of ~0.3 m), single (1, metres), none (0, empty fields).
The correction age follows a saw-tooth of the correction period while
corrections arrive; when they are lost it grows, and the fix degrades to float
after ``age_float_s`` and to single after ``age_single_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import pymap3d
import pynmea2

from hil.plant.noise import NormalStream

QUALITY_NONE, QUALITY_SINGLE, QUALITY_RTK_FIXED, QUALITY_RTK_FLOAT = 0, 1, 4, 5
_KNOTS_PER_MPS = 3600.0 / 1852.0
_FAA_MODE = {QUALITY_NONE: "N", QUALITY_SINGLE: "A", QUALITY_RTK_FIXED: "R",
             QUALITY_RTK_FLOAT: "F"}


@dataclass(frozen=True)
class GnssParams:
    rate_hz: float = 10.0
    latency_s: float = 0.05  # epoch time -> first byte on the wire
    baud: int = 115200  # serial pacing of the sentences of one epoch (10 bits per byte)
    talker: str = "GN"
    antenna_forward_m: float = 0.0  # antenna ahead of the rotation centre (daemon default)
    antenna_left_m: float = 0.0
    origin_lat_deg: float = 38.8376  # Shunping County, Baoding (the paper's field trial)
    origin_lon_deg: float = 115.1352
    origin_alt_m: float = 20.0  # ellipsoid height of the ENU origin
    geoid_sep_m: float = -10.0  # geoid above ellipsoid (GGA altitude is above the geoid)
    start_utc: datetime = datetime(2023, 8, 2, 1, 30, 0, tzinfo=UTC)  # sim t = 0
    rmc: bool = True
    vtg: bool = True
    hdt: bool = False  # dual-antenna heading
    gst: bool = True
    fixed_sigma_m: float = 0.012
    float_sigma_m: float = 0.05
    float_bias_m: float = 0.30  # stationary 1-sigma of the wandering float bias
    float_bias_tau_s: float = 60.0
    single_sigma_m: float = 0.5
    single_bias_m: float = 1.5
    single_bias_tau_s: float = 120.0
    heading_sigma_deg: float = 0.15  # HDT noise
    speed_sigma_mps: float = 0.02
    correction_period_s: float = 1.0
    correction_latency_s: float = 0.2
    age_float_s: float = 10.0
    age_single_s: float = 60.0
    sats: int = 22
    hdop: float = 0.7


class _Bias:
    """First-order Gauss-Markov bias per axis (east, north, up)."""

    def __init__(self, sigma: float, tau: float, normal: NormalStream):
        self.sigma, self.tau, self._normal = sigma, tau, normal
        self.v = [sigma * normal() for _ in range(3)]

    def step(self, dt: float) -> None:
        a = math.exp(-dt / self.tau)
        b = self.sigma * math.sqrt(1.0 - a * a)
        self.v = [a * x + b * self._normal() for x in self.v]


class GnssReceiver:
    def __init__(self, params: GnssParams, normal: NormalStream):
        self.p = params
        self._normal = normal
        self._float_bias = _Bias(params.float_bias_m, params.float_bias_tau_s, normal)
        self._single_bias = _Bias(params.single_bias_m, params.single_bias_tau_s, normal)
        self.forced_quality: int | None = None  # fault injection: rtk-float / single / no-fix
        self.corrections_lost_at: float | None = None
        self.freeze_position = False  # fault injection: gnss-position-frozen
        self._frozen: tuple[float, float, float] | None = None
        self.quality = QUALITY_RTK_FIXED
        self._last_t: float | None = None

    def correction_age(self, t: float) -> float:
        p = self.p
        if self.corrections_lost_at is not None:
            last = self.corrections_lost_at - (self.corrections_lost_at % p.correction_period_s)
            return t - last + p.correction_latency_s
        return t % p.correction_period_s + p.correction_latency_s

    def _quality(self, age: float) -> int:
        if self.forced_quality is not None:
            return self.forced_quality
        if age > self.p.age_single_s:
            return QUALITY_SINGLE
        if age > self.p.age_float_s:
            return QUALITY_RTK_FLOAT
        return QUALITY_RTK_FIXED

    def epoch(self, t: float, e: float, n: float, heading: float, ve: float, vn: float,
              omega: float) -> list[tuple[float, bytes]]:
        """Sentences for the epoch measured at ``t`` (truth at the rotation centre)."""
        fix = self._measure(t, e, n, heading, ve, vn, omega)
        return self._on_the_wire(t, self._sentences(t, fix, heading))

    def _measure(self, t: float, e: float, n: float, heading: float, ve: float, vn: float,
                 omega: float) -> _Fix:
        """The antenna's position and velocity as measured, with the error of the fix class."""
        p, normal = self.p, self._normal
        dt = 1.0 / p.rate_hz if self._last_t is None else t - self._last_t
        self._last_t = t
        self._float_bias.step(dt)
        self._single_bias.step(dt)
        age = self.correction_age(t)
        q = self.quality = self._quality(age)

        f, left = p.antenna_forward_m, p.antenna_left_m
        c, s = math.cos(heading), math.sin(heading)
        ae, an = e + f * c - left * s, n + f * s + left * c
        ave, avn = ve - omega * (f * s + left * c), vn + omega * (f * c - left * s)
        bias: tuple[float, ...]
        if q == QUALITY_RTK_FIXED:
            sigma, bias = p.fixed_sigma_m, (0.0, 0.0, 0.0)
        elif q == QUALITY_RTK_FLOAT:
            sigma, bias = p.float_sigma_m, tuple(self._float_bias.v)
        else:
            sigma, bias = p.single_sigma_m, tuple(self._single_bias.v)
        me = ae + bias[0] + sigma * normal()
        mn = an + bias[1] + sigma * normal()
        mu = bias[2] + 2.0 * sigma * normal()
        if self.freeze_position:  # a receiver stuck on one solution, its clock still running
            self._frozen = self._frozen or (me, mn, mu)
            me, mn, mu = self._frozen
        else:
            self._frozen = None
        lat, lon, h = pymap3d.enu2geodetic(me, mn, mu, p.origin_lat_deg, p.origin_lon_deg,
                                           p.origin_alt_m)
        sve = ave + p.speed_sigma_mps * normal()
        svn = avn + p.speed_sigma_mps * normal()
        return _Fix(q, age, sigma, float(lat), float(lon), float(h), sve, svn)

    def _sentences(self, t: float, fix: _Fix, heading: float) -> list[pynmea2.NMEASentence]:
        """GGA, and RMC, VTG, HDT, GST as configured, for ``fix``."""
        p, normal, q = self.p, self._normal, fix.quality
        utc = p.start_utc + timedelta(seconds=t)
        hhmmss = _nmea_time(utc)
        speed = math.hypot(fix.ve, fix.vn)
        course = (f"{math.degrees(math.atan2(fix.ve, fix.vn)) % 360.0:.2f}" if speed > 0.05
                  else "")
        has_fix = q != QUALITY_NONE
        lat_s, lat_d = _nmea_lat(fix.lat) if has_fix else ("", "")
        lon_s, lon_d = _nmea_lon(fix.lon) if has_fix else ("", "")
        faa = _FAA_MODE.get(q, "A")
        tk = p.talker
        knots = f"{speed * _KNOTS_PER_MPS:.3f}" if has_fix else ""

        sentences: list[pynmea2.NMEASentence] = [self._gga(hhmmss, fix, lat_s, lat_d, lon_s,
                                                           lon_d)]
        if p.rmc:
            sentences.append(pynmea2.RMC(tk, "RMC", (
                hhmmss, "A" if has_fix else "V", lat_s, lat_d, lon_s, lon_d, knots,
                course if has_fix else "", utc.strftime("%d%m%y"), "", "", faa, "V")))
        if p.vtg:
            sentences.append(pynmea2.VTG(tk, "VTG", (
                course if has_fix else "", "T", "", "M", knots, "N",
                f"{speed * 3.6:.3f}" if has_fix else "", "K", faa)))
        if p.hdt and q in (QUALITY_RTK_FIXED, QUALITY_RTK_FLOAT):
            hdg = (90.0 - math.degrees(heading) + p.heading_sigma_deg * normal()) % 360.0
            sentences.append(pynmea2.HDT(tk, "HDT", (f"{hdg:.2f}", "T")))
        if p.gst and has_fix:
            sigma = fix.sigma
            sentences.append(pynmea2.GST(tk, "GST", (
                hhmmss, f"{sigma * 1.4:.3f}", f"{sigma:.3f}", f"{sigma:.3f}", "0.0",
                f"{sigma:.3f}", f"{sigma:.3f}", f"{2.0 * sigma:.3f}")))
        return sentences

    def _gga(self, hhmmss: str, fix: _Fix, lat_s: str, lat_d: str, lon_s: str,
             lon_d: str) -> pynmea2.NMEASentence:
        p, q = self.p, fix.quality
        if q == QUALITY_NONE:
            return pynmea2.GGA(p.talker, "GGA", (
                hhmmss, "", "", "", "", "0", "00", "99.99", "", "", "", "", "", ""))
        rtk = q in (QUALITY_RTK_FIXED, QUALITY_RTK_FLOAT)
        sats = max(4, p.sats + round(1.5 * self._normal()))
        hdop = max(0.4, p.hdop + 0.05 * self._normal())
        return pynmea2.GGA(p.talker, "GGA", (
            hhmmss, lat_s, lat_d, lon_s, lon_d, str(q), f"{sats:02d}", f"{hdop:.2f}",
            f"{fix.h - p.geoid_sep_m:.3f}", "M", f"{p.geoid_sep_m:.1f}", "M",
            f"{fix.age_s:.1f}" if rtk else "", "0001" if rtk else ""))

    def _on_the_wire(self, t: float, sentences: list[pynmea2.NMEASentence]
                     ) -> list[tuple[float, bytes]]:
        """Each sentence's bytes, stamped when its last byte has left the serial port."""
        out: list[tuple[float, bytes]] = []
        t_wire = t + self.p.latency_s
        for sentence in sentences:
            raw = (str(sentence) + "\r\n").encode("ascii")
            t_wire += len(raw) * 10.0 / self.p.baud
            out.append((t_wire, raw))
        return out


@dataclass(frozen=True, slots=True)
class _Fix:
    """One epoch's measurement of the antenna."""

    quality: int  # GGA fix quality
    age_s: float  # correction age
    sigma: float  # the fix class's position noise (m, 1-sigma)
    lat: float  # measured position: WGS-84 degrees, ellipsoid height
    lon: float
    h: float
    ve: float  # measured velocity, ENU (m/s)
    vn: float


def _nmea_time(utc: datetime) -> str:
    cs = round((utc.hour * 3600 + utc.minute * 60 + utc.second) * 100
               + utc.microsecond / 10000.0) % 8_640_000
    hh, rem = divmod(cs, 360_000)
    mm, rem = divmod(rem, 6000)
    return f"{hh:02d}{mm:02d}{rem // 100:02d}.{rem % 100:02d}"


def _ddmm(value: float, deg_width: int) -> str:
    """Degrees -> NMEA (d)ddmm.mmmmmmm with 7 decimals of minutes (~0.2 mm)."""
    units = round(abs(value) * 60.0 * 1e7)  # 1e-7 arc minutes
    deg, rem = divmod(units, 60 * 10**7)
    return f"{deg:0{deg_width}d}{rem // 10**7:02d}.{rem % 10**7:07d}"


def _nmea_lat(lat: float) -> tuple[str, str]:
    return _ddmm(lat, 2), "N" if lat >= 0.0 else "S"


def _nmea_lon(lon: float) -> tuple[str, str]:
    return _ddmm(lon, 3), "E" if lon >= 0.0 else "W"
