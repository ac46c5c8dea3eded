"""MAVLink's coordinate frames as the flight software's local frame: metres north and east of the
take-off point and the height above it.

Global positions go through the configured origin (:mod:`protocol.geometry.geodesy`). Altitudes:
MAV_FRAME_GLOBAL(_INT) is above mean sea level (the height is the altitude less the origin's);
GLOBAL_RELATIVE_ALT(_INT) is above the take-off point; GLOBAL_TERRAIN_ALT(_INT), above the ground, is
the same over the flat ground the flight software assumes (paper section 4).
"""

from __future__ import annotations

import math

import numpy as np

from protocol.geometry.geodesy import GeodeticOrigin, ned_from_geodetic
from protocol.mavlink import ofnav as mavlink

_F = mavlink
AMSL_FRAMES = frozenset({_F.MAV_FRAME_GLOBAL, _F.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset(
    {
        _F.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        _F.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        _F.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        _F.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
GLOBAL_FRAMES = AMSL_FRAMES | RELATIVE_FRAMES
#: Frames whose positions are offsets from the vehicle (the body ones turned by its heading).
OFFSET_FRAMES = frozenset({_F.MAV_FRAME_LOCAL_OFFSET_NED})
BODY_FRAMES = frozenset({_F.MAV_FRAME_BODY_NED, _F.MAV_FRAME_BODY_OFFSET_NED, _F.MAV_FRAME_BODY_FRD})


class FrameError(ValueError):
    """A frame or a coordinate the flight software cannot fly; the message says which."""


def frame_name(frame: int) -> str:
    entry = mavlink.enums["MAV_FRAME"].get(frame)
    return entry.name if entry is not None else f"frame {frame}"


def height_in(frame: int, altitude_m: float, origin: GeodeticOrigin) -> float:
    """The height above the take-off point [m] of an altitude given in a global ``frame``."""
    if frame in AMSL_FRAMES:
        return altitude_m - origin.alt_msl_m
    if frame in RELATIVE_FRAMES:
        return altitude_m
    raise FrameError(f"{frame_name(frame)} is not a global frame")


def local_from_global(
    origin: GeodeticOrigin, frame: int, lat_deg: float, lon_deg: float, altitude_m: float
) -> tuple[np.ndarray, float]:
    """(north, east) of the take-off point [m] and the height above it [m] of a global position.

    Raises:
        FrameError: the frame is not global, or the latitude or longitude is not a finite position.
    """
    height_m = height_in(frame, altitude_m, origin)
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and abs(lat_deg) <= 90.0):
        raise FrameError(f"latitude {lat_deg} and longitude {lon_deg} are not a position")
    ned = ned_from_geodetic(origin, lat_deg, lon_deg, origin.alt_msl_m)
    return np.array(ned[:2], dtype=float), height_m


def heading_rotation(yaw_rad: float) -> np.ndarray:
    """(2, 2) rotation of a heading frame's forward/right into north/east."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])
