"""The earth's magnetic field: the one place the project asks for it.

The World Magnetic Model WMM2025 (NOAA NCEI / BGS; valid from 2024-11-13 to
2030-01-01) through NOAA's own ``wmm-calculator`` package (``wmm``), and the
EGM96 geoid it ships (through ``geomaglib``) to turn heights above mean sea
level (the project's ``alt``, as GGA gives it) into heights above the
WGS-84 ellipsoid (what the model takes).  Nothing else in the project sets
a declination, inclination or field strength by hand.

The model is the main field only: crustal anomalies (a few hundred nT,
locally more), magnetic storms and any field of the vehicle itself are not
in it.  Within 5 degrees or so of the magnetic poles (horizontal field under
6 uT) the library warns that compass headings degrade.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from typing import NamedTuple

import numpy as np
from geomaglib.util import alt_to_ellipsoid_height, calc_dec_year
from wmm import wmm_calc

NT_PER_UT = 1000.0


class EarthField(NamedTuple):
    """The main field at one place and time.

    field_n_uT : (3,) uT
        North, east, down components (X, Y, Z of the model).
    declination_rad : float
        Angle from true north to the horizontal field, east positive, (-pi, pi].
    inclination_rad : float
        Dip below the horizontal, down positive, [-pi/2, pi/2].
    total_uT : float
        Total intensity |field_n_uT|.
    """

    field_n_uT: np.ndarray
    declination_rad: float
    inclination_rad: float
    total_uT: float


def geoid_height_m(lat_deg: float, lon_deg: float) -> float:
    """EGM96 geoid height above the WGS-84 ellipsoid, m (the receiver's
    "geoid separation": ellipsoidal height = MSL height + this)."""
    return float(alt_to_ellipsoid_height(0.0, lat_deg, _lon_for_model(lon_deg))[0]) * 1000.0


def decimal_year(utc: datetime) -> float:
    """Decimal year of a UTC time (aware, or naive taken as UTC), as the model counts it."""
    if utc.tzinfo is not None:
        utc = utc.astimezone(timezone.utc)
    return float(calc_dec_year(utc.year, utc.month, utc.day, utc.hour, utc.minute, utc.second))


def _lon_for_model(lon_deg: float) -> float:
    lon = math.fmod(float(lon_deg), 360.0)
    return lon - 360.0 if lon >= 180.0 else lon + 360.0 if lon < -180.0 else lon


def earth_field(lat_deg: float, lon_deg: float, alt_m: float, decimal_year: float) -> EarthField:
    """WMM2025 main field at a geodetic place and time.

    Parameters
    ----------
    lat_deg, lon_deg : float
        WGS-84 latitude [-90, 90] and longitude (any, wrapped), degrees.
    alt_m : float
        Height above mean sea level, m (the project's ``alt``).
    decimal_year : float
        Time as a decimal year (``decimal_year(utc)``), within the model's
        validity (2024-11-13 to 2030-01-01): outside it ``ValueError``.

    Returns
    -------
    EarthField
        ``(field_n_uT (3,) uT NED, declination_rad, inclination_rad, total_uT)``.
    """
    if not -90.0 <= lat_deg <= 90.0:
        raise ValueError(f"lat_deg must be in [-90, 90], not {lat_deg}")
    for name, value in (("lon_deg", lon_deg), ("alt_m", alt_m), ("decimal_year", decimal_year)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, not {value}")
    lon = _lon_for_model(lon_deg)
    model = wmm_calc()
    model.setup_time(dyear=float(decimal_year))
    # The package's own msl=True option leaves the height unconverted (1.4.4):
    # convert with its geoid here and pass the ellipsoidal height in km.
    height_km = alt_to_ellipsoid_height(float(alt_m) / 1000.0, float(lat_deg), lon)
    model.setup_env(float(lat_deg), lon, height_km, unit="km")
    x_nT, y_nT, z_nT = (float(c[0]) for c in model.forward_base())
    field = np.array([x_nT, y_nT, z_nT]) / NT_PER_UT
    horizontal_uT = math.hypot(field[0], field[1])
    return EarthField(field_n_uT=field, declination_rad=math.atan2(field[1], field[0]),
                      inclination_rad=math.atan2(field[2], horizontal_uT),
                      total_uT=float(np.linalg.norm(field)))
