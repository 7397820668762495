"""shared.geomag: the WMM2025 field against NOAA's published test values."""

import math
from datetime import datetime, timezone

import numpy as np
import pytest

from services.sim.truth import QUITO_FIELD_N_UT, QUITO_ORIGIN_DEG_M
from shared.geomag import decimal_year, earth_field, geoid_height_m

# NOAA NCEI's WMM2025 test values (WMM2025_TEST_VALUES, released with the
# coefficients), a dozen rows over every epoch and height of the table:
# decimal year, height above the WGS-84 ellipsoid km, lat deg, lon deg,
# D deg, I deg, H nT, X nT, Y nT, Z nT, F nT.
NOAA_WMM2025 = [
    (2025.0, 65, 43, 93, 0.50, 64.10, 24301, 24300, 211, 50038, 55627),
    (2025.0, 51, -33, 109, -5.49, -67.50, 21838, 21738, -2090, -52710, 57055),
    (2025.0, 18, 0, 21, 1.29, -26.06, 29282, 29275, 660, -14317, 32595),
    (2025.5, 69, 38, -144, 12.93, 56.97, 23096, 22511, 5168, 35526, 42374),
    (2025.5, 50, -70, -133, 57.21, -71.94, 16657, 9022, 14002, -51085, 53732),
    (2026.0, 33, -3, -147, 9.71, -2.12, 30958, 30514, 5222, -1147, 30979),
    (2026.0, 82, -64, 87, -81.74, -75.40, 13974, 2007, -13829, -53664, 55453),
    (2026.5, 12, -79, 115, -137.58, -77.37, 13023, -9614, -8786, -58104, 59546),
    (2027.0, 54, 54, 178, 0.63, 65.46, 20617, 20616, 225, 45150, 49634),
    (2027.5, 0, -13, -59, -17.49, -15.26, 22401, 21366, -6733, -6112, 23220),
    (2028.0, 75, 79, 125, -18.59, 87.42, 2582, 2448, -823, 57309, 57367),
    (2028.5, 11, 34, 0, 1.57, 46.77, 29089, 29078, 798, 30946, 42471),
    (2029.0, 57, 34, -13, -1.89, 45.74, 28257, 28242, -933, 28997, 40489),
    (2029.5, 93, -2, 158, 7.09, -17.84, 34067, 33807, 4207, -10965, 35788),
]


@pytest.mark.filterwarnings("ignore:.*blackout zone")
@pytest.mark.parametrize("row", NOAA_WMM2025, ids=lambda r: f"{r[0]}-{r[2]}-{r[3]}")
def test_earth_field_matches_noaa_test_values_given_wmm2025_table_rows(row):
    year, hae_km, lat, lon, d_deg, i_deg, h_nT, x_nT, y_nT, z_nT, f_nT = row
    alt_msl_m = hae_km * 1000.0 - geoid_height_m(lat, lon)  # the table's heights are ellipsoidal
    field = earth_field(lat, lon, alt_msl_m, year)
    # The table rounds to 1 nT and 0.01 deg.
    assert field.field_n_uT * 1000.0 == pytest.approx([x_nT, y_nT, z_nT], abs=0.6)
    assert field.total_uT * 1000.0 == pytest.approx(f_nT, abs=0.6)
    assert math.hypot(*field.field_n_uT[:2]) * 1000.0 == pytest.approx(h_nT, abs=0.6)
    assert math.degrees(field.declination_rad) == pytest.approx(d_deg, abs=0.006)
    assert math.degrees(field.inclination_rad) == pytest.approx(i_deg, abs=0.006)


def test_height_is_above_mean_sea_level_given_the_geoid_of_the_place():
    # Quito's geoid is about 26 m above the ellipsoid; at sea level the field
    # a kilometre up is weaker by about 3 F / R per metre.
    lat, lon = QUITO_ORIGIN_DEG_M[:2]
    assert 20.0 < geoid_height_m(lat, lon) < 32.0
    low = earth_field(lat, lon, 0.0, 2026.2)
    high = earth_field(lat, lon, 1000.0, 2026.2)
    expected_drop_uT = 3.0 * low.total_uT * 1000.0 / 6.371e6
    assert low.total_uT - high.total_uT == pytest.approx(expected_drop_uT, rel=0.1)


def test_sim_quito_field_agrees_with_wmm_given_its_origin_and_date():
    """The named scenarios' fixed Quito field is WMM2025 at their origin and date, rounded."""
    from services.sim.sensors import UTC_START
    field = earth_field(*QUITO_ORIGIN_DEG_M, decimal_year(UTC_START))
    assert np.abs(field.field_n_uT - QUITO_FIELD_N_UT).max() < 0.05  # uT


def test_decimal_year_counts_days_given_utc_times():
    assert decimal_year(datetime(2026, 1, 1, tzinfo=timezone.utc)) == 2026.0
    assert decimal_year(datetime(2028, 7, 2)) == pytest.approx(2028.5, abs=1e-9)  # leap year
    assert decimal_year(datetime(2026, 3, 20, 15, 0, 0, tzinfo=timezone.utc)) == pytest.approx(
        2026 + (31 + 28 + 19 + 15 / 24) / 365)


def test_earth_field_refuses_given_a_time_outside_the_model_or_bad_place():
    with pytest.raises(ValueError, match="year"):
        earth_field(10.0, 20.0, 0.0, 2031.0)
    with pytest.raises(ValueError, match="lat_deg"):
        earth_field(95.0, 20.0, 0.0, 2026.0)
    with pytest.raises(ValueError, match="alt_m"):
        earth_field(10.0, 20.0, math.nan, 2026.0)


def test_longitude_wraps_given_the_same_meridian_spelled_two_ways():
    a = earth_field(-33.0, -70.0, 500.0, 2026.0)
    b = earth_field(-33.0, 290.0, 500.0, 2026.0)
    assert np.array_equal(a.field_n_uT, b.field_n_uT)
