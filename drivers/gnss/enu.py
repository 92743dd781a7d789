"""WGS-84 geodetic <-> local East-North-Up around an origin (pymap3d, exact).

Heights are ellipsoidal.  GGA gives altitude above mean sea level; the
ellipsoidal height is ``alt + geoid separation`` (see :func:`ellipsoidal_height`).
pymap3d costs about 10 µs per scalar conversion here, so it is called directly
rather than replaced by a local approximation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import pymap3d

Coord = float | np.ndarray
C = TypeVar("C", float, np.ndarray)  # scalars in, scalars out; arrays in, arrays out


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic origin (WGS-84 degrees, metres) of a local ENU frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


def origin_amid(lat_deg: np.ndarray, lon_deg: np.ndarray) -> GeoOrigin:
    """An origin amid the points (height 0): their mean latitude and the circular mean of
    their longitudes, rounded to 1e-8 degrees (~1 mm).  A plain mean of longitudes either
    side of the antimeridian (179.9995 and -179.9995) lands on the far side of the Earth."""
    lam = np.radians(np.asarray(lon_deg, dtype=float))
    lon = math.degrees(math.atan2(float(np.sin(lam).mean()), float(np.cos(lam).mean())))
    return GeoOrigin(round(float(np.mean(lat_deg)), 8), round(lon, 8), 0.0)


def ellipsoidal_height(alt_msl: float, geoid_sep: float | None) -> float:
    """GGA altitude (MSL) + geoid separation; the MSL value when no separation is given."""
    return alt_msl + (geoid_sep or 0.0)


class LocalFrame:
    """A local tangent (ENU) frame at ``origin``: metres east, north, up."""

    def __init__(self, origin: GeoOrigin):
        if not (math.isfinite(origin.lat_deg) and abs(origin.lat_deg) <= 90.0
                and math.isfinite(origin.lon_deg) and abs(origin.lon_deg) <= 180.0
                and math.isfinite(origin.alt_m)):
            raise ValueError(f"origin {origin} is not a WGS-84 position")
        self.origin = origin

    def to_enu(self, lat_deg: C, lon_deg: C, h_m: Coord = 0.0) -> tuple[C, C, C]:
        """Geodetic (degrees, ellipsoidal metres) -> (e, n, u); scalars or numpy arrays."""
        o = self.origin
        return pymap3d.geodetic2enu(lat_deg, lon_deg, h_m, o.lat_deg, o.lon_deg, o.alt_m)

    def to_geodetic(self, e_m: C, n_m: C, u_m: Coord = 0.0) -> tuple[C, C, C]:
        """(e, n, u) metres -> (lat, lon, ellipsoidal height); scalars or numpy arrays."""
        o = self.origin
        return pymap3d.enu2geodetic(e_m, n_m, u_m, o.lat_deg, o.lon_deg, o.alt_m)
