"""WGS-84 <-> local ENU (drivers.gnss.enu) against values computed by another route."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.gnss.enu import GeoOrigin, LocalFrame, ellipsoidal_height, origin_amid

A = 6378137.0  # WGS-84 semi-major axis
F = 1 / 298.257223563
E2 = F * (2 - F)


def ecef(lat_deg: float, lon_deg: float, h: float) -> np.ndarray:
    """Closed-form geodetic -> ECEF (textbook formula, not pymap3d)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return np.array([(n + h) * math.cos(lat) * math.cos(lon),
                     (n + h) * math.cos(lat) * math.sin(lon),
                     (n * (1 - E2) + h) * math.sin(lat)])


def enu_reference(lat, lon, h, lat0, lon0, h0) -> np.ndarray:
    d = ecef(lat, lon, h) - ecef(lat0, lon0, h0)
    p, q = math.radians(lat0), math.radians(lon0)
    rot = np.array([[-math.sin(q), math.cos(q), 0.0],
                    [-math.sin(p) * math.cos(q), -math.sin(p) * math.sin(q), math.cos(p)],
                    [math.cos(p) * math.cos(q), math.cos(p) * math.sin(q), math.sin(p)]])
    return rot @ d


ORIGINS = [GeoOrigin(52.0, 5.0, 0.0), GeoOrigin(-33.87, 151.21, 40.0),
           GeoOrigin(0.0, -179.99, 0.0), GeoOrigin(69.6, 18.9, 120.0)]


@pytest.mark.parametrize("origin", ORIGINS)
@pytest.mark.parametrize(("dlat", "dlon", "h"), [
    (0.0, 0.0, 0.0), (0.045, 0.0, 0.0), (0.0, 0.07, 10.0), (-0.03, 0.03, -5.0),
    (0.03, -0.045, 55.0),
])
def test_enu_matches_closed_form_within_a_millimetre_over_5_km(origin, dlat, dlon, h):
    frame = LocalFrame(origin)
    lat, lon, hh = origin.lat_deg + dlat, origin.lon_deg + dlon, origin.alt_m + h
    e, n, u = frame.to_enu(lat, lon, hh)
    ref = enu_reference(lat, lon, hh, origin.lat_deg, origin.lon_deg, origin.alt_m)
    assert math.hypot(e, n) < 8000.0
    np.testing.assert_allclose([e, n, u], ref, atol=1e-3)


def test_known_distances():
    frame = LocalFrame(GeoOrigin(52.0, 5.0, 0.0))
    e, n, u = frame.to_enu(52.0, 5.0, 100.0)
    assert (e, n, u) == pytest.approx((0.0, 0.0, 100.0), abs=1e-6)
    # One arc-minute of latitude at 52 N: meridian radius of curvature M times the angle
    # (1854.46 m); the tangent-plane north of that chord differs from the arc by < 1 mm.
    lat = math.radians(52.0 + 1 / 120)
    m = A * (1 - E2) / (1 - E2 * math.sin(lat) ** 2) ** 1.5
    _, n, _ = frame.to_enu(52.0 + 1 / 60, 5.0, 0.0)
    assert n == pytest.approx(m * math.radians(1 / 60), abs=2e-3)
    assert n == pytest.approx(1854.46, abs=0.01)


@pytest.mark.parametrize("origin", ORIGINS)
def test_round_trip_over_5_km(origin):
    frame = LocalFrame(origin)
    points = [(0.0, 0.0, 0.0), (5000.0, 0.0, 1.0), (-3535.5, 3535.5, -2.0), (12.3, -4999.0, 0)]
    for e, n, u in points:
        lat, lon, h = frame.to_geodetic(e, n, u)
        back = frame.to_enu(lat, lon, h)
        np.testing.assert_allclose(back, (e, n, u), atol=1e-6)


def test_arrays():
    frame = LocalFrame(GeoOrigin(52.0, 5.0))
    e, n, _ = frame.to_enu(np.array([52.0, 52.01]), np.array([5.0, 5.0]), np.zeros(2))
    assert e.shape == (2,) and n[1] == pytest.approx(enu_reference(52.01, 5, 0, 52, 5, 0)[1])


def test_ellipsoidal_height_adds_geoid_separation():
    assert ellipsoidal_height(1.8, 47.2) == pytest.approx(49.0)
    assert ellipsoidal_height(1.8, None) == 1.8


@pytest.mark.parametrize("origin", [GeoOrigin(91.0, 0.0), GeoOrigin(math.nan, 5.0),
                                    GeoOrigin(52.0, 181.0), GeoOrigin(52.0, 5.0, math.inf)])
def test_bad_origin_is_refused(origin):
    with pytest.raises(ValueError, match="origin"):
        LocalFrame(origin)


@given(st.floats(-180.0, 180.0), st.floats(-80.0, 80.0),
       st.lists(st.tuples(st.floats(-0.01, 0.01), st.floats(-0.01, 0.01)), min_size=1,
                max_size=20))
def test_the_origin_amid_points_lies_among_them_wherever_they_are(lon0: float, lat0: float,
                                                                   offsets: list) -> None:
    """Anywhere on the Earth, the antimeridian included: within the points' spread of
    their centre (a plain mean of 179.99 and -179.99 gives 0)."""
    lon = np.array([(lon0 + d + 180.0) % 360.0 - 180.0 for d, _ in offsets])
    lat = np.array([lat0 + d for _, d in offsets])
    o = origin_amid(lat, lon)
    centre = lon0 + float(np.mean([d for d, _ in offsets]))
    assert abs((o.lon_deg - centre + 180.0) % 360.0 - 180.0) < 1e-6
    assert o.lat_deg == pytest.approx(float(lat.mean()), abs=1e-8)
    LocalFrame(o)  # a valid origin: |lon| <= 180
