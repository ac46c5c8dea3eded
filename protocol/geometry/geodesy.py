"""Conversions between the local world frame (NED, metres) and geodetic coordinates (WGS-84).

A flight covers a few hundred metres, so the world frame is mapped to latitude, longitude and altitude
by a local linearisation at a fixed origin (the take-off point):

    lat = lat0 + north / (M0 + h0)
    lon = lon0 + east / ((N0 + h0) cos(lat0))
    alt = h0 - down

with M0 and N0 the WGS-84 meridian and prime-vertical radii of curvature at the origin's latitude and
h0 the origin's altitude (the difference between ellipsoidal and mean-sea-level height, the geoid
undulation, is constant over such an area and is ignored: altitudes are used as given). North and east
are distances along the meridian and the parallel, and down is minus the altitude change, so the
world's flat ground z = 0 is the surface of constant altitude h0.

Approximation error, against the exact tangent plane through the origin (ECEF rotated into NED), at
the origin used by the simulator (35.6 deg N):
- vertical: the tangent plane leaves the curved surface by d^2 / (2 R), 7.9 cm at d = 1 km (this is
  the difference between "flat ground" and "constant altitude", not a position error of the map);
- horizontal: about d^2 tan(lat0) / (2 R) from the convergence of the meridians, 6 cm at 1 km and
  under 1 mm at 100 m (measured against the exact ECEF tangent plane).
Both are two orders of magnitude below the metre-level GPS errors the map is used with. The map is
exactly invertible (it is linear), so NED -> geodetic -> NED round trips are exact to rounding.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

#: WGS-84 semi-major axis [m] and flattening.
WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
#: First eccentricity squared.
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

_DEG_PER_RAD = 180.0 / math.pi

#: The origin latitude must stay this far from the poles [deg] (the east scale is 1 / cos(lat)).
_MAX_ORIGIN_LAT_DEG = 89.0


def radii_of_curvature_m(lat_deg: float) -> tuple[float, float]:
    """WGS-84 meridian (north-south) and prime-vertical (east-west) radii of curvature [m] at a latitude."""
    _check_latitude(lat_deg, "lat_deg")
    s = np.sin(np.radians(lat_deg))
    w2 = 1.0 - WGS84_E2 * s * s
    meridian_m = WGS84_A_M * (1.0 - WGS84_E2) / w2**1.5
    prime_vertical_m = WGS84_A_M / np.sqrt(w2)
    return float(meridian_m), float(prime_vertical_m)


@dataclass(frozen=True)
class GeodeticOrigin:
    """The geodetic position of the world frame's origin (the take-off point on the ground).

    Attributes:
        lat_deg: latitude [deg], north positive, within +-89 deg (the local map degenerates at the poles).
        lon_deg: longitude [deg], east positive, in [-180, 180].
        alt_msl_m: altitude of the ground at the origin above mean sea level [m].
    """

    lat_deg: float
    lon_deg: float
    alt_msl_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_msl_m"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if abs(self.lat_deg) > _MAX_ORIGIN_LAT_DEG:
            raise ValueError(
                f"lat_deg must be within +-{_MAX_ORIGIN_LAT_DEG} deg for a local map, got {self.lat_deg}"
            )
        if abs(self.lon_deg) > 180.0:
            raise ValueError(f"lon_deg must be within [-180, 180], got {self.lon_deg}")

    def metres_per_radian(self) -> tuple[float, float]:
        """Metres per radian of latitude and of longitude at the origin: (M0 + h0, (N0 + h0) cos lat0)."""
        return self._metres_per_radian

    @functools.cached_property
    def _metres_per_radian(self) -> tuple[float, float]:
        # Worked out once: the simulated GPS converts every fix, and the radii cost more than the map.
        meridian_m, prime_vertical_m = radii_of_curvature_m(self.lat_deg)
        north_m = meridian_m + self.alt_msl_m
        east_m = (prime_vertical_m + self.alt_msl_m) * np.cos(np.radians(self.lat_deg))
        return north_m, float(east_m)


#: The simulator's site: a playing field near Chiba University, Japan (the paper's outdoor tests), its
#: ground 40 m above sea level. The vehicle's configured origin (``vehicle.origin_*``) defaults to it,
#: so that the simulated GPS and the vehicle's global position agree.
SIMULATED_SITE = GeodeticOrigin(lat_deg=35.6275, lon_deg=140.1040, alt_msl_m=40.0)


def geodetic_from_ned(origin: GeodeticOrigin, ned_m: npt.ArrayLike) -> tuple[Any, Any, Any]:
    """Latitude [deg], longitude [deg] and altitude above mean sea level [m] of world NED points.

    Args:
        origin: the world frame's origin.
        ned_m: (3,) or (N, 3) positions, world NED [m].

    Returns:
        ``(lat_deg, lon_deg, alt_msl_m)``: floats for a (3,) input, (N,) arrays for an (N, 3) input
        (which one is known from the shape at run time only, hence the ``Any``).
        Longitudes are wrapped into [-180, 180).
    """
    ned = np.asarray(ned_m, dtype=float)
    if ned.shape[-1:] != (3,) or ned.ndim not in (1, 2):
        raise ValueError(f"ned_m must have shape (3,) or (N, 3), got {ned.shape}")
    if ned.ndim == 1:
        north_m, east_m, down_m = ned.tolist()
        return geodetic_of_point(origin, north_m, east_m, down_m)
    if not np.all(np.isfinite(ned)):
        raise ValueError("ned_m must be finite")
    return _geodetic(origin, ned[:, 0], ned[:, 1], ned[:, 2])


def geodetic_of_point(
    origin: GeodeticOrigin, north_m: float, east_m: float, down_m: float
) -> tuple[float, float, float]:
    """:func:`geodetic_from_ned` of one point given as floats, without numpy's per-call costs (the
    simulated GPS converts each of its fixes): (lat_deg, lon_deg, alt_msl_m)."""
    if not (math.isfinite(north_m) and math.isfinite(east_m) and math.isfinite(down_m)):
        raise ValueError("ned_m must be finite")
    lat_deg, lon_deg, alt_msl_m = _geodetic(origin, float(north_m), float(east_m), float(down_m))
    return float(lat_deg), float(lon_deg), float(alt_msl_m)


def _geodetic(origin: GeodeticOrigin, north_m: Any, east_m: Any, down_m: Any) -> tuple[Any, Any, Any]:
    """The map of the module docstring, on floats or on (N,) arrays alike."""
    north_m_per_rad, east_m_per_rad = origin.metres_per_radian()
    # x * (180 / pi): numpy's degrees, written so that floats and arrays take the same arithmetic.
    lat_deg = origin.lat_deg + north_m / north_m_per_rad * _DEG_PER_RAD
    lon_deg = _wrap_longitude_deg(origin.lon_deg + east_m / east_m_per_rad * _DEG_PER_RAD)
    alt_msl_m = origin.alt_msl_m - down_m
    return lat_deg, lon_deg, alt_msl_m


def ned_from_geodetic(
    origin: GeodeticOrigin, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_msl_m: npt.ArrayLike
) -> np.ndarray:
    """World NED position [m] of geodetic points (the inverse of :func:`geodetic_from_ned`).

    Args:
        origin: the world frame's origin.
        lat_deg: latitude(s) [deg] in [-90, 90]; a scalar or an (N,) array.
        lon_deg: longitude(s) [deg]; any value (the difference to the origin is wrapped into [-180, 180)).
        alt_msl_m: altitude(s) above mean sea level [m].

    Returns:
        (3,) for scalar inputs, (N, 3) for (N,) inputs, world NED [m].
    """
    lat, lon, alt = np.broadcast_arrays(
        np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float), np.asarray(alt_msl_m, dtype=float)
    )
    if lat.ndim > 1:
        raise ValueError(f"lat_deg, lon_deg and alt_msl_m must be scalars or (N,) arrays, got {lat.shape}")
    for name, value in (("lat_deg", lat), ("lon_deg", lon), ("alt_msl_m", alt)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be finite")
    if np.any(np.abs(lat) > 90.0):
        raise ValueError("lat_deg must be within [-90, 90]")
    north_m_per_rad, east_m_per_rad = origin.metres_per_radian()
    north = np.radians(lat - origin.lat_deg) * north_m_per_rad
    east = np.radians(_wrap_longitude_deg(lon - origin.lon_deg)) * east_m_per_rad
    down = origin.alt_msl_m - alt
    return np.stack([north, east, down], axis=-1)


def _wrap_longitude_deg(lon_deg: Any) -> Any:
    """A float or an array of longitudes wrapped into [-180, 180) [deg]."""
    if isinstance(lon_deg, float):
        return lon_deg if -180.0 <= lon_deg < 180.0 else (lon_deg + 180.0) % 360.0 - 180.0
    lon = np.asarray(lon_deg, dtype=float)
    # Only values outside the range are wrapped, so that in-range longitudes keep every bit.
    return np.where((lon >= -180.0) & (lon < 180.0), lon, (lon + 180.0) % 360.0 - 180.0)


def _check_latitude(lat_deg: float, name: str) -> None:
    if not np.isfinite(lat_deg) or abs(lat_deg) > 90.0:
        raise ValueError(f"{name} must be a finite latitude within [-90, 90] deg, got {lat_deg}")
