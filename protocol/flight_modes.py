"""The flight modes as a Python enum, with the values HEARTBEAT.custom_mode carries
(dialect enum OFNAV_FLIGHT_MODE)."""

from __future__ import annotations

from enum import IntEnum

from protocol.mavlink import ofnav as mavlink


class FlightMode(IntEnum):
    """Flight modes (docs/architecture.md section 6). IDLE is armed on the ground, waiting for a take-off."""

    DISARMED = mavlink.OFNAV_FLIGHT_MODE_DISARMED
    IDLE = mavlink.OFNAV_FLIGHT_MODE_IDLE
    TAKEOFF = mavlink.OFNAV_FLIGHT_MODE_TAKEOFF
    HOVER = mavlink.OFNAV_FLIGHT_MODE_HOVER
    VELOCITY = mavlink.OFNAV_FLIGHT_MODE_VELOCITY
    POSITION = mavlink.OFNAV_FLIGHT_MODE_POSITION
    LAND = mavlink.OFNAV_FLIGHT_MODE_LAND
    MANUAL = mavlink.OFNAV_FLIGHT_MODE_MANUAL
    EMERGENCY_LAND = mavlink.OFNAV_FLIGHT_MODE_EMERGENCY_LAND

    @property
    def airborne(self) -> bool:
        """Modes in which the vehicle is (or is getting) off the ground."""
        return self not in (FlightMode.DISARMED, FlightMode.IDLE)
