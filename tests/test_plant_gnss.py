"""RTK-GNSS NMEA output: parses with pynmea2, fix-class statistics, latency, lever arm, age."""

import dataclasses
import math
from datetime import datetime

import numpy as np
import pymap3d
import pynmea2
import pytest

from hil.plant import GnssParams, Plant, PlantParams, SensorsConfig
from hil.plant.gnss import GnssReceiver
from hil.plant.noise import NormalStream

P = GnssParams(hdt=True)


def _epochs(params: GnssParams, n: int, pose=(3.0, 4.0, 0.0), vel=(0.0, 0.0, 0.0),
            setup=None, seed=5):
    rx = GnssReceiver(params, NormalStream(np.random.default_rng(seed)))
    if setup:
        setup(rx)
    out = []
    for k in range(n):
        t = k / params.rate_hz
        out.append((t, rx.epoch(t, *pose, *vel)))
    return out


def _parse(raw: bytes) -> pynmea2.NMEASentence:
    # High-precision RTK receivers exceed NMEA's 82 characters (7-decimal minutes), as here.
    assert raw.endswith(b"\r\n") and len(raw) <= 90
    return pynmea2.parse(raw.decode("ascii").strip(), check=True)  # checksum required


def _enu(gga: pynmea2.GGA, params: GnssParams) -> tuple[float, float]:
    h = float(gga.altitude) + float(gga.geo_sep)
    e, n, _ = pymap3d.geodetic2enu(gga.latitude, gga.longitude, h, params.origin_lat_deg,
                                   params.origin_lon_deg, params.origin_alt_m)
    return float(e), float(n)


def test_every_sentence_parses_with_checksum_and_gn_talker():
    (_, sentences), = _epochs(P, 1)
    kinds = [_parse(raw) for _, raw in sentences]
    assert [s.sentence_type for s in kinds] == ["GGA", "RMC", "VTG", "HDT", "GST"]
    assert all(s.talker == "GN" for s in kinds)
    gga, rmc = kinds[0], kinds[1]
    assert gga.gps_qual == 4 and gga.ref_station_id == "0001" and float(gga.age_gps_data) < 2
    assert rmc.status == "A" and rmc.datestamp == P.start_utc.date()
    assert gga.timestamp == P.start_utc.time().replace(tzinfo=gga.timestamp.tzinfo)


@pytest.mark.parametrize(("setup", "quality", "lo", "hi"), [
    (None, 4, 0.006, 0.02),
    (lambda rx: setattr(rx, "forced_quality", 5), 5, 0.08, 1.0),
    (lambda rx: setattr(rx, "forced_quality", 1), 1, 0.5, 6.0),
])
def test_fix_class_error_statistics(setup, quality, lo, hi):
    errors = []
    for _, sentences in _epochs(P, 300, setup=setup):
        gga = _parse(sentences[0][1])
        assert gga.gps_qual == quality
        e, n = _enu(gga, P)
        errors.append((e - (3.0 + P.antenna_forward_m), n - 4.0))
    err = np.array(errors)
    rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1)) / 2))
    assert lo < rms < hi
    if quality == 4:
        assert np.all(np.abs(err.mean(axis=0)) < 0.005)  # fixed: no bias


def test_float_bias_wanders_slowly():
    gga = [_parse(s[0][1]) for _, s in _epochs(P, 600, setup=lambda rx: setattr(
        rx, "forced_quality", 5))]
    e = np.array([_enu(g, P)[0] for g in gga])
    step = np.std(np.diff(e))
    assert step < 0.1 and np.std(e) > step  # correlated error, not just white noise


def test_no_fix_has_empty_position_fields():
    (_, sentences), = _epochs(P, 1, setup=lambda rx: setattr(rx, "forced_quality", 0))
    gga = _parse(sentences[0][1])
    assert gga.gps_qual == 0 and gga.lat == "" and gga.latitude == 0.0
    assert [_parse(raw).sentence_type for _, raw in sentences] == ["GGA", "RMC", "VTG"]
    assert _parse(sentences[1][1]).status == "V"


def test_latency_and_serial_pacing():
    params = dataclasses.replace(P, latency_s=0.08)
    for t, sentences in _epochs(params, 5):
        first_t, first = sentences[0]
        assert first_t == pytest.approx(t + 0.08 + len(first) * 10 / params.baud)
        times = [ts for ts, _ in sentences]
        assert times == sorted(times) and times[-1] - t < 0.08 + 0.05


def test_lever_arm_moves_the_antenna_with_heading():
    params = dataclasses.replace(P, antenna_forward_m=0.5, antenna_left_m=0.2,
                                 fixed_sigma_m=0.0)
    (_, sentences), = _epochs(params, 1, pose=(10.0, 20.0, math.pi / 2))
    e, n = _enu(_parse(sentences[0][1]), params)
    assert (e, n) == pytest.approx((10.0 - 0.2, 20.0 + 0.5), abs=1e-3)
    hdt = _parse(sentences[3][1])
    assert float(hdt.heading) == pytest.approx(0.0, abs=1.0) or float(hdt.heading) > 359.0


def test_course_and_speed_of_the_antenna():
    (_, sentences), = _epochs(P, 1, pose=(0.0, 0.0, math.pi / 2), vel=(0.0, 1.0, 0.0))
    vtg = _parse(sentences[2][1])
    assert float(vtg.spd_over_grnd_kmph) == pytest.approx(3.6, abs=0.3)
    course = float(vtg.true_track)
    assert min(course, 360.0 - course) < 5.0  # driving north


def test_correction_loss_grows_age_and_degrades_fix():
    params = dataclasses.replace(P, age_float_s=3.0, age_single_s=6.0)
    epochs = _epochs(params, 100, setup=lambda rx: setattr(rx, "corrections_lost_at", 0.5))
    ggas = [_parse(s[0][1]) for _, s in epochs]
    ages = [float(g.age_gps_data) if g.age_gps_data else None for g in ggas]
    assert ages[10] < ages[20] and ages[25] == pytest.approx(2.5 + params.correction_latency_s)
    assert [g.gps_qual for g in ggas[::10]] == [4, 4, 4, 5, 5, 5, 1, 1, 1, 1]


def test_plant_emits_10hz_nmea_with_realistic_utc():
    plant = Plant(PlantParams.g33(), SensorsConfig(), seed=1)
    out = plant.advance(2.0)
    ggas = [(t, _parse(raw)) for t, raw in out.nmea if raw[3:6] == b"GGA"]
    assert len(ggas) == 19  # epochs 0.1 .. 1.9; the 2.0 epoch is still in the receiver
    start = P.start_utc
    t, gga = ggas[0]
    assert t > 0.1 + P.latency_s
    stamp = datetime.combine(start.date(), gga.timestamp)
    assert (stamp - start).total_seconds() == pytest.approx(0.1)
    plant.set_fault("gnss-dropout", True)
    assert [raw for _, raw in plant.advance(3.0).nmea if raw[3:6] == b"GGA"] \
        and not plant.advance(4.0).nmea  # in-flight sentences leave, then silence
