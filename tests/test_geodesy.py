import math

import numpy as np
import pytest

from stereo_rig.core.geodesy import (WGS84_A_M, WGS84_E2, GeodesyError, crs_doc, from_utm, geodetic_to_ned,
                                     ned_to_geodetic, ned_to_utm, to_utm, utm_crs, utm_to_ned, utm_zone)

ORIGIN = (43.69, 7.29)


def snyder_utm(lat_deg: float, lon_deg: float, zone: int) -> tuple[float, float]:
    """Transverse Mercator by the series of Snyder (USGS PP 1395, eqs 8-9, 8-10), northern hemisphere."""
    a, e2, k0 = WGS84_A_M, WGS84_E2, 0.9996
    ep2 = e2 / (1 - e2)
    phi, dlam = math.radians(lat_deg), math.radians(lon_deg - (6 * zone - 183))
    n = a / math.sqrt(1 - e2 * math.sin(phi) ** 2)
    t, c, A = math.tan(phi) ** 2, ep2 * math.cos(phi) ** 2, dlam * math.cos(phi)
    m = a * ((1 - e2 / 4 - 3 * e2 ** 2 / 64 - 5 * e2 ** 3 / 256) * phi
             - (3 * e2 / 8 + 3 * e2 ** 2 / 32 + 45 * e2 ** 3 / 1024) * math.sin(2 * phi)
             + (15 * e2 ** 2 / 256 + 45 * e2 ** 3 / 1024) * math.sin(4 * phi)
             - 35 * e2 ** 3 / 3072 * math.sin(6 * phi))
    x = k0 * n * (A + (1 - t + c) * A ** 3 / 6 + (5 - 18 * t + t * t + 72 * c - 58 * ep2) * A ** 5 / 120)
    y = k0 * (m + n * math.tan(phi) * (A * A / 2 + (5 - t + 9 * c + 4 * c * c) * A ** 4 / 24
                                       + (61 - 58 * t + t * t + 600 * c - 330 * ep2) * A ** 6 / 720))
    return 500000.0 + x, y


def test_ned_round_trip_is_exact_to_the_micrometre():
    rng = np.random.default_rng(1)
    north, east = rng.uniform(-3000, 3000, 200), rng.uniform(-3000, 3000, 200)
    lat, lon = ned_to_geodetic(north, east, ORIGIN)
    n2, e2 = geodetic_to_ned(lat, lon, ORIGIN)
    assert np.max(np.abs(n2 - north)) < 1e-6 and np.max(np.abs(e2 - east)) < 1e-6


def test_one_metre_north_and_east_match_the_radii_of_curvature():
    lat, lon = ned_to_geodetic(1.0, 1.0, (0.0, 0.0))
    assert float(lat) == pytest.approx(math.degrees(1 / (WGS84_A_M * (1 - WGS84_E2))), rel=1e-12)
    assert float(lon) == pytest.approx(math.degrees(1 / WGS84_A_M), rel=1e-12)


def test_longitude_wraps_across_the_antimeridian():
    n, e = geodetic_to_ned(-17.0, -179.9999, (-17.0, 179.9999))
    assert float(n) == 0.0 and float(e) == pytest.approx(0.0002 * math.radians(1) * 6378137 * math.cos(
        math.radians(17)), rel=1e-2)
    _, lon = ned_to_geodetic(0.0, 50.0, (-17.0, 179.9999))
    assert -180 <= float(lon) < -179.999


def test_utm_zones_including_the_norway_and_svalbard_exceptions():
    assert utm_zone(43.69, 7.29) == (32, True)
    assert utm_zone(-33.9, 18.4) == (34, False)
    assert utm_zone(60.4, 5.3) == (32, True)      # Bergen: zone 31 widened to 32
    assert utm_zone(78.2, 15.6) == (33, True)     # Longyearbyen
    assert utm_zone(10.0, 180.0) == (60, True)
    assert utm_crs(43.69, 7.29) == 32632 and utm_crs(-33.9, 18.4) == 32734


def test_to_utm_agrees_with_an_independent_series_and_inverts():
    e, n = to_utm(43.69, 7.29, 32632)
    e_ref, n_ref = snyder_utm(43.69, 7.29, 32)
    assert abs(float(e) - e_ref) < 0.01 and abs(float(n) - n_ref) < 0.01
    assert 362000 < float(e) < 362400 and 4838700 < float(n) < 4839000
    lat, lon = from_utm(e, n, 32632)
    assert float(lat) == pytest.approx(43.69, abs=1e-9) and float(lon) == pytest.approx(7.29, abs=1e-9)


def test_local_ned_to_utm_at_the_origin_is_snyders_and_inverts():
    e, n = ned_to_utm(0.0, 0.0, ORIGIN)                       # the origin's own zone, 32N
    e_ref, n_ref = snyder_utm(*ORIGIN, 32)
    assert abs(float(e) - e_ref) < 0.01 and abs(float(n) - n_ref) < 0.01
    rng = np.random.default_rng(2)
    north, east = rng.uniform(-2000, 2000, 100), rng.uniform(-2000, 2000, 100)
    e, n = ned_to_utm(north, east, ORIGIN)
    # 100 m north is mostly +y (times the scale factor, under 1 here), leaning east on the grid by the convergence:
    # west of the central meridian (9 E) the meridians lean towards it
    de, dn = (np.asarray(v) - float(w) for v, w in zip(ned_to_utm(100.0, 0.0, ORIGIN), ned_to_utm(0.0, 0.0, ORIGIN)))
    assert 99.9 < float(dn) < 100.0 and 1.0 < float(de) < 3.0
    n2, e2 = utm_to_ned(e, n, ORIGIN)
    assert np.max(np.abs(n2 - north)) < 1e-6 and np.max(np.abs(e2 - east)) < 1e-6


def test_crs_doc_names_the_zone_and_holds_its_wkt():
    doc = crs_doc(32734)
    assert doc["crs"] == "EPSG:32734" and doc["name"] == "WGS 84 / UTM zone 34S"
    assert 'AUTHORITY["EPSG","32734"]' in doc["wkt"] and '"false_northing",10000000' in doc["wkt"]


def test_to_utm_keeps_the_shape_of_arrays():
    e, n = to_utm(np.full((2, 3), 43.69), np.full((2, 3), 7.29), 32632)
    assert e.shape == n.shape == (2, 3)


@pytest.mark.parametrize("call, words", [
    (lambda: geodetic_to_ned(143.0, 7.0, ORIGIN), "latitude 143"),
    (lambda: geodetic_to_ned(43.0, 7.0, (43.0, 190.0)), "origin: longitude 190"),
    (lambda: ned_to_geodetic(np.nan, 0.0, ORIGIN), "finite"),
    (lambda: ned_to_geodetic(0.0, 0.0, (90.0, 0.0)), "pole"),
    (lambda: utm_zone(85.0, 0.0), "UTM covers"),
    (lambda: to_utm(43.0, 7.0, 4326), "EPSG 4326"),
])
def test_bad_input_names_what_is_wrong(call, words):
    with pytest.raises(GeodesyError, match=words):
        call()
