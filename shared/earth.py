"""WGS-84 earth model and geodetic <-> local NED conversion.

Geodetic positions are degrees (``lat_deg``, ``lon_deg``) and metres above
the ellipsoid or mean sea level as the caller states; the NED conversion is
exact (through ECEF), so it holds over the kilometres a small vehicle covers.
"""

from __future__ import annotations

import math

import numpy as np

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
EARTH_RATE_RAD_S = 7.292115e-5


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
    return np.array([
        (n + alt_m) * math.cos(lat) * math.cos(lon),
        (n + alt_m) * math.cos(lat) * math.sin(lon),
        (n * (1.0 - WGS84_E2) + alt_m) * math.sin(lat),
    ])


def ecef_to_geodetic(r_e_m) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m) from ECEF (3,) m, by fixed-point iteration.

    The height uses h = p cos(lat) + z sin(lat) - a^2 / N, valid at every
    latitude; six iterations converge to well below a millimetre.
    """
    x, y, z = (float(c) for c in r_e_m)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    alt = 0.0
    for _ in range(6):
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
        alt = p * math.cos(lat) + z * math.sin(lat) - WGS84_A_M ** 2 / n
        lat = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    return math.degrees(lat), math.degrees(lon), alt


def C_ne(lat_deg: float, lon_deg: float) -> np.ndarray:
    """Rotation (3, 3) taking ECEF vectors into NED at (lat, lon)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    return np.array([
        [-sl * co, -sl * so, cl],
        [-so, co, 0.0],
        [-cl * co, -cl * so, -sl],
    ])


class LocalFrame:
    """Local NED frame about a fixed geodetic origin.

    Parameters
    ----------
    lat0_deg, lon0_deg : float
        Origin, WGS-84 degrees.
    alt0_m : float
        Origin height, m (the same datum as the heights converted with it).
    """

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float):
        self.lat0_deg = float(lat0_deg)
        self.lon0_deg = float(lon0_deg)
        self.alt0_m = float(alt0_m)
        self._r0_e_m = geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m)
        self._C_ne = C_ne(lat0_deg, lon0_deg)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """NED position (3,) m of a geodetic point."""
        return self._C_ne @ (geodetic_to_ecef(lat_deg, lon_deg, alt_m) - self._r0_e_m)

    def to_geodetic(self, pos_n_m) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of an NED position (3,) m."""
        return ecef_to_geodetic(self._r0_e_m + self._C_ne.T @ np.asarray(pos_n_m, float))
