"""HEARTBEAT.custom_mode as ofnav fills it: its own flight mode, and the mode a PX4-speaking client reads.

ofnav is a MAV_AUTOPILOT_GENERIC autopilot, and a generic autopilot's custom mode is its own affair. But
the stock clients a user starts with read it their own way: MAVSDK decodes the custom mode of any
autopilot that is not ArduPilot with PX4's layout (``px4_custom_mode``: a 16-bit reserved field, the
main mode in bits 16-23, the sub-mode of AUTO in bits 24-31), shows the flight mode it finds there, and
its offboard plugin stops streaming setpoints when, 3 s after it started, the HEARTBEAT still does not
say OFFBOARD. So ofnav's custom mode is laid out as PX4's, with the PX4 mode that comes closest to each
of its modes, and ofnav's own mode in bits 8-15 of PX4's reserved field::

    bits 24-31  PX4 sub-mode (AUTO's: READY, TAKEOFF, LOITER, MISSION, RTL, LAND)
    bits 16-23  PX4 main mode (MANUAL ... OFFBOARD, STABILIZED)
    bits  8-15  ofnav's FlightMode (OFNAV_FLIGHT_MODE)
    bits  0-7   zero

Bits 8-31 span 24 bits, so every value is exact in a float32: a client may send it back as
MAV_CMD_DO_SET_MODE's param2 (as ground stations that learned it from AVAILABLE_MODES do).

============== ================================ =================================
FlightMode     PX4 mode (MAVSDK's FlightMode)   why
============== ================================ =================================
DISARMED       AUTO / READY (Ready)             on the ground, waiting
IDLE           AUTO / READY (Ready)             armed on the ground, waiting
TAKEOFF        AUTO / TAKEOFF (Takeoff)
HOVER          AUTO / LOITER (Hold)             holds its place, no sticks
VELOCITY       OFFBOARD (Offboard)              flies the setpoints it is sent
POSITION       OFFBOARD (Offboard)              flies the setpoints it is sent
LAND           AUTO / LAND (Land)
MANUAL         STABILIZED (Stabilized)          the pilot's attitude and thrust sticks
EMERGENCY_LAND AUTO / LAND (Land)               the failsafe's landing
============== ================================ =================================
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from protocol.flight_modes import FlightMode


class Px4MainMode(enum.IntEnum):
    """PX4's main modes (``PX4_CUSTOM_MAIN_MODE``)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoMode(enum.IntEnum):
    """PX4's sub-modes of AUTO (``PX4_CUSTOM_SUB_MODE_AUTO``)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 mode: the main mode and, for AUTO, its sub-mode (0 otherwise)."""

    main: int
    sub: int = 0

    def __post_init__(self) -> None:
        if not (0 <= self.main <= 255 and 0 <= self.sub <= 255):
            raise ValueError(f"PX4 main and sub modes are bytes, got {self.main}, {self.sub}")

    @property
    def name(self) -> str:
        """``AUTO/LOITER``, ``OFFBOARD``, or the numbers of a mode PX4 does not have."""
        main = Px4MainMode(self.main).name if self.main in Px4MainMode._value2member_map_ else str(self.main)
        if self.main != Px4MainMode.AUTO:
            return main if self.sub == 0 else f"{main}/{self.sub}"
        sub = Px4AutoMode(self.sub).name if self.sub in Px4AutoMode._value2member_map_ else str(self.sub)
        return f"{main}/{sub}"


_AUTO = Px4MainMode.AUTO
#: The PX4 mode each flight mode is reported as (module docstring).
PX4_MODE_OF: dict[FlightMode, Px4Mode] = {
    FlightMode.DISARMED: Px4Mode(_AUTO, Px4AutoMode.READY),
    FlightMode.IDLE: Px4Mode(_AUTO, Px4AutoMode.READY),
    FlightMode.TAKEOFF: Px4Mode(_AUTO, Px4AutoMode.TAKEOFF),
    FlightMode.HOVER: Px4Mode(_AUTO, Px4AutoMode.LOITER),
    FlightMode.VELOCITY: Px4Mode(Px4MainMode.OFFBOARD),
    FlightMode.POSITION: Px4Mode(Px4MainMode.OFFBOARD),
    FlightMode.LAND: Px4Mode(_AUTO, Px4AutoMode.LAND),
    FlightMode.MANUAL: Px4Mode(Px4MainMode.STABILIZED),
    FlightMode.EMERGENCY_LAND: Px4Mode(_AUTO, Px4AutoMode.LAND),
}


#: How POSITION is reported while it flies a mission (MAVSDK's mission plugin reads Mission there).
MISSION_PX4_MODE = Px4Mode(_AUTO, Px4AutoMode.MISSION)


def custom_mode(mode: FlightMode, px4: Px4Mode | None = None) -> int:
    """HEARTBEAT.custom_mode of ``mode``, reported to PX4-speaking clients as ``px4`` (default: the
    table's; a mission in flight, for example, is POSITION reported as AUTO/MISSION)."""
    shown = PX4_MODE_OF[mode] if px4 is None else px4
    return (shown.sub << 24) | (shown.main << 16) | (int(mode) << 8)


def flight_mode_of(custom: int) -> FlightMode | None:
    """The ofnav flight mode in a HEARTBEAT.custom_mode this layout wrote, or None for a value it did
    not write (a low byte that is not zero, no flight mode in bits 8-15, or no PX4 main mode)."""
    value = int(custom)
    index = (value >> 8) & 0xFF
    if value & 0xFF or (value >> 16) & 0xFF == 0 or index not in FlightMode._value2member_map_:
        return None
    return FlightMode(index)


def px4_mode_of(custom: int) -> Px4Mode:
    """The PX4 mode in the upper half of a custom mode."""
    value = int(custom)
    return Px4Mode((value >> 16) & 0xFF, (value >> 24) & 0xFF)


def written_flight_mode(custom: int) -> FlightMode | None:
    """The flight mode of a custom mode exactly as this layout writes it (the PX4 half the table's, or
    AUTO/MISSION for POSITION), None for any other value: what a client sends back when it learned
    the value from HEARTBEAT or AVAILABLE_MODES, told apart from a PX4 mode of its own."""
    mode = flight_mode_of(custom)
    if mode is None:
        return None
    shown = px4_mode_of(custom)
    if shown == PX4_MODE_OF[mode] or (mode is FlightMode.POSITION and shown == MISSION_PX4_MODE):
        return mode
    return None
