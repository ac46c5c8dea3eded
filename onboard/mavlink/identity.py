"""AUTOPILOT_VERSION: what the flight software is and which MAVLink protocols it speaks.

The capability bits are the promises a client acts on: MAVSDK, for one, uploads missions with
MISSION_ITEM_INT only when MISSION_INT is set, and reads INT32 parameters bytewise (PX4's encoding) from
a generic autopilot, which PARAM_ENCODE_BYTEWISE states.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from protocol.mavlink import ofnav as mavlink

_C = mavlink
#: What the flight software itself speaks: MAVLink 2, the PARAM protocol with float values and
#: bytewise-encoded integers, COMMAND_INT, and the two setpoint messages.
CAPABILITIES = (
    _C.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _C.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | _C.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | _C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)
#: What a mission service adds, when the flight software has one.
MISSION_CAPABILITIES = _C.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _C.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT


def _version_word(version: str, release_type: int) -> int:
    """A ``major.minor.patch`` version as MAVLink's 32-bit software version (the type in the low byte)."""
    parts = [int(p) for p in version.split(".")[:3]]
    if len(parts) != 3 or not all(0 <= p <= 255 for p in parts):
        raise ValueError(f"version must be major.minor.patch with parts in [0, 255], got {version!r}")
    major, minor, patch = parts
    return (major << 24) | (minor << 16) | (patch << 8) | release_type


@dataclass(frozen=True)
class AutopilotIdentity:
    """The vehicle's AUTOPILOT_VERSION.

    Attributes:
        version: the flight software's version, ``major.minor.patch``.
        vehicle_id: the vehicle's name (``vehicle.id``): its 64-bit uid is derived from it, so that a
            client tells two vehicles apart and knows one again.
        capabilities: MAV_PROTOCOL_CAPABILITY bits.
    """

    version: str
    vehicle_id: str
    capabilities: int = CAPABILITIES

    def __post_init__(self) -> None:
        _version_word(self.version, 0)

    @property
    def uid(self) -> int:
        return int.from_bytes(
            hashlib.sha256(f"ofnav vehicle {self.vehicle_id}".encode()).digest()[:8], "little"
        )

    def message(self) -> mavlink.MAVLink_autopilot_version_message:
        software = _version_word(self.version, mavlink.FIRMWARE_VERSION_TYPE_DEV)
        none = [0] * 8
        return mavlink.MAVLink_autopilot_version_message(
            self.capabilities, software, 0, 0, 0, none, none, none, 0, 0, self.uid
        )
