"""Local tangent plane conversions: round trips, scale against known figures, error of the approximation."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.geometry.geodesy import (
    WGS84_A_M,
    WGS84_E2,
    GeodeticOrigin,
    geodetic_from_ned,
    geodetic_of_point,
    ned_from_geodetic,
)

CHIBA = GeodeticOrigin(lat_deg=35.6275, lon_deg=140.1040, alt_msl_m=40.0)


def _ring(radius_m: float, n: int = 72, down_m: float = -20.0) -> np.ndarray:
    angles = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack([radius_m * np.cos(angles), radius_m * np.sin(angles), np.full(n, down_m)])


def _ecef_m(
    lat_deg: float | np.ndarray, lon_deg: float | np.ndarray, alt_m: float | np.ndarray
) -> np.ndarray:
    """Earth-centred, Earth-fixed coordinates [m] of geodetic points (the WGS-84 ellipsoid), (..., 3)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack(
        [
            (n + alt_m) * np.cos(lat) * np.cos(lon),
            (n + alt_m) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - WGS84_E2) + alt_m) * np.sin(lat),
        ],
        axis=-1,
    )


def _exact_tangent_plane_ned_m(
    origin: GeodeticOrigin,
    lat_deg: float | np.ndarray,
    lon_deg: float | np.ndarray,
    alt_m: float | np.ndarray,
) -> np.ndarray:
    """The exact NED coordinates (ECEF offset rotated into the origin's tangent plane), as a reference."""
    lat, lon = np.radians(origin.lat_deg), np.radians(origin.lon_deg)
    R_NE = np.array(
        [
            [-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)],
            [-np.sin(lon), np.cos(lon), 0.0],
            [-np.cos(lat) * np.cos(lon), -np.cos(lat) * np.sin(lon), -np.sin(lat)],
        ]
    )
    offset = _ecef_m(lat_deg, lon_deg, alt_m) - _ecef_m(origin.lat_deg, origin.lon_deg, origin.alt_msl_m)
    return offset @ R_NE.T


def test_round_trip_ned_geodetic_ned_within_a_millimetre_at_500_m() -> None:
    ned = np.vstack([_ring(500.0, down_m=-100.0), _ring(350.0, down_m=30.0)])
    lat, lon, alt = geodetic_from_ned(CHIBA, ned)
    back = ned_from_geodetic(CHIBA, lat, lon, alt)
    assert np.max(np.abs(back - ned)) < 1e-3


def test_round_trip_geodetic_ned_geodetic() -> None:
    lat, lon, alt = 35.6301, 140.0987, 71.5
    ned = ned_from_geodetic(CHIBA, lat, lon, alt)
    assert ned.shape == (3,)
    lat2, lon2, alt2 = geodetic_from_ned(CHIBA, ned)
    assert lat2 == pytest.approx(lat, abs=1e-10)
    assert lon2 == pytest.approx(lon, abs=1e-10)
    assert alt2 == pytest.approx(alt, abs=1e-9)


def test_one_degree_of_latitude_is_about_111_km() -> None:
    north_m = ned_from_geodetic(CHIBA, CHIBA.lat_deg + 1.0, CHIBA.lon_deg, CHIBA.alt_msl_m)[0]
    # Length of a degree of latitude at latitude phi (standard series for WGS-84), plus the
    # origin's 40 m altitude (40 m * pi / 180 = 0.7 m).
    phi = np.radians(CHIBA.lat_deg)
    series_m = 111_132.954 - 559.822 * np.cos(2 * phi) + 1.175 * np.cos(4 * phi)
    assert abs(north_m - 111_000.0) < 1_000.0
    assert north_m == pytest.approx(series_m, rel=1e-4)


def test_east_west_distance_shrinks_with_cos_latitude() -> None:
    def east_m_per_hundredth_degree(lat_deg: float) -> float:
        origin = GeodeticOrigin(lat_deg=lat_deg, lon_deg=10.0, alt_msl_m=0.0)
        return float(ned_from_geodetic(origin, lat_deg, 10.01, 0.0)[1])

    equator_m = east_m_per_hundredth_degree(0.0)
    assert equator_m == pytest.approx(1113.19, abs=0.01)  # a / 100 degrees of arc at the equator
    for lat_deg in (30.0, 35.6275, 60.0, 80.0):
        ratio = east_m_per_hundredth_degree(lat_deg) / equator_m
        # The prime-vertical radius grows towards the poles by at most 0.34 % (1 / sqrt(1 - e^2)).
        assert ratio / np.cos(np.radians(lat_deg)) == pytest.approx(1.0, abs=3.5e-3)
        assert ratio / np.cos(np.radians(lat_deg)) >= 1.0


def test_approximation_error_against_exact_tangent_plane_is_as_documented() -> None:
    for radius_m, horizontal_bound_m, vertical_bound_m in ((100.0, 1e-3, 1e-3), (1000.0, 0.07, 0.085)):
        ned = _ring(radius_m)
        lat, lon, alt = geodetic_from_ned(CHIBA, ned)
        error = _exact_tangent_plane_ned_m(CHIBA, lat, lon, alt) - ned
        assert np.max(np.hypot(error[:, 0], error[:, 1])) < horizontal_bound_m
        assert np.max(np.abs(error[:, 2])) < vertical_bound_m
    # The vertical part is the curvature term d^2 / (2 R): the tangent plane rises above the surface.
    far_north = np.array([1000.0, 0.0, 0.0])
    error_down = _exact_tangent_plane_ned_m(CHIBA, *geodetic_from_ned(CHIBA, far_north))[2]
    assert error_down == pytest.approx(1000.0**2 / (2 * 6.36e6), rel=0.02)


def test_down_is_minus_altitude_and_shapes_follow_the_input() -> None:
    lat, lon, alt = geodetic_from_ned(CHIBA, [0.0, 0.0, -12.5])
    assert (lat, lon) == (CHIBA.lat_deg, CHIBA.lon_deg)
    assert alt == pytest.approx(52.5)
    assert isinstance(lat, float)
    lats, lons, alts = geodetic_from_ned(CHIBA, np.zeros((4, 3)))
    assert lats.shape == lons.shape == alts.shape == (4,)
    assert ned_from_geodetic(CHIBA, lats, lons, alts).shape == (4, 3)


def test_longitude_wraps_across_the_antimeridian() -> None:
    origin = GeodeticOrigin(lat_deg=-17.0, lon_deg=179.999, alt_msl_m=5.0)
    ned = np.array([10.0, 500.0, -3.0])
    lat, lon, alt = geodetic_from_ned(origin, ned)
    assert -180.0 <= lon < -179.99
    np.testing.assert_allclose(ned_from_geodetic(origin, lat, lon, alt), ned, atol=1e-6)


@pytest.mark.parametrize(
    ("lat_deg", "lon_deg", "alt_m"),
    [(90.0, 0.0, 0.0), (-95.0, 0.0, 0.0), (float("nan"), 0.0, 0.0), (10.0, 181.0, 0.0), (10.0, 0.0, np.inf)],
)
def test_bad_origin_is_rejected(lat_deg: float, lon_deg: float, alt_m: float) -> None:
    with pytest.raises(ValueError, match=r"(lat_deg|lon_deg|alt_msl_m)"):
        GeodeticOrigin(lat_deg=lat_deg, lon_deg=lon_deg, alt_msl_m=alt_m)


def test_bad_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="lat_deg"):
        ned_from_geodetic(CHIBA, 91.0, 140.0, 0.0)
    with pytest.raises(ValueError, match="lon_deg"):
        ned_from_geodetic(CHIBA, 35.0, np.nan, 0.0)
    with pytest.raises(ValueError, match="ned_m"):
        geodetic_from_ned(CHIBA, [1.0, 2.0])
    with pytest.raises(ValueError, match="ned_m"):
        geodetic_from_ned(CHIBA, [1.0, np.nan, 0.0])


def test_one_point_as_floats_maps_as_the_vector_path_to_the_bit() -> None:
    points = np.random.default_rng(8).normal(0.0, 5000.0, (500, 3))
    lat, lon, alt = geodetic_from_ned(CHIBA, points)
    for k, (north, east, down) in enumerate(points.tolist()):
        assert geodetic_of_point(CHIBA, north, east, down) == (lat[k], lon[k], alt[k])
        assert geodetic_from_ned(CHIBA, points[k]) == (lat[k], lon[k], alt[k])
    with pytest.raises(ValueError, match="finite"):
        geodetic_of_point(CHIBA, 0.0, float("nan"), 0.0)
