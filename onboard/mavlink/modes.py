"""Flight modes over MAVLink: what a mode request asks for, and the standard flight-modes messages.

A client asks for a mode in three ways, each read here into a :data:`ModeIntent`:

- MAV_CMD_DO_SET_MODE (and the legacy SET_MODE message), param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
  param2 is either a custom mode as the vehicle writes it (the HEARTBEAT's or AVAILABLE_MODES'
  value, exact in a float32: :mod:`protocol.mavlink.custom_mode`) or a PX4 main mode with param3 its
  AUTO sub-mode, which is what MAVSDK sends to a generic autopilot:

  =======================  =================================================================
  PX4 mode                 ofnav
  =======================  =================================================================
  AUTO/LOITER, POSCTL      HOVER (MAVSDK's hold(), its offboard stop())
  AUTO/TAKEOFF             a take-off to TKO_HEIGHT
  AUTO/LAND                LAND
  AUTO/MISSION             start the mission (the mission service's)
  OFFBOARD                 offboard (MAVSDK's offboard start()): see :class:`StartOffboard`
  STABILIZED, MANUAL       MANUAL (the pilot's attitude and thrust sticks)
  8 (RATTITUDE in PX4)     EMERGENCY_LAND (ofnav's ground has always sent 8 for it; PX4's
                           RATTITUDE is not a mode ofnav has, and no stock client sets it)
  others                   refused: ofnav has no such mode
  =======================  =================================================================

- MAV_CMD_DO_SET_STANDARD_MODE (common.xml): POSITION_HOLD is HOVER, TAKEOFF a take-off to TKO_HEIGHT,
  LAND is LAND, MISSION starts the mission; the others are refused.

Every intent ends in the mode machine's own commands, so that its checks and refusals apply to a
mode request exactly as to the panel's buttons.

The standard flight-modes messages (development.xml): AVAILABLE_MODES lists ofnav's modes, each with
its custom mode and, where one fits, its standard mode (a standard mode's name is left to the ground
station, as the message asks); CURRENT_MODE reports the mode, and the mode the operator last asked for
(``intended_custom_mode``), which differs while a failsafe overrides it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.modes.commands import Command, EmergencyLand, Hover, Land, SetMode, Takeoff
from onboard.modes.events import ModeEvent, ModeEventKind
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.custom_mode import (
    Px4AutoMode,
    Px4MainMode,
    Px4Mode,
    custom_mode,
    px4_mode_of,
    written_flight_mode,
)


@dataclass(frozen=True)
class Fly:
    """Hand ``command`` to the mode machine."""

    command: Command


@dataclass(frozen=True)
class StartOffboard:
    """Offboard control: the vehicle flies the SET_POSITION_TARGET_* setpoints it is sent. ofnav flies
    every setpoint it accepts (VELOCITY, POSITION), so there is no separate offboard mode to enter:
    in VELOCITY or POSITION the request is acknowledged as it is; elsewhere it is a hover (accepted
    in the air, refused on the ground by the mode machine), held until the first setpoint."""


@dataclass(frozen=True)
class StartMission:
    """Start the uploaded mission (what the mission service does with MAV_CMD_MISSION_START)."""


@dataclass(frozen=True)
class Unavailable:
    """A mode ofnav does not have; the reason names it."""

    reason: str


ModeIntent = Fly | StartOffboard | StartMission | Unavailable


def intent_for(mode: FlightMode, takeoff_height_m: float) -> ModeIntent:
    """What asking for ofnav's ``mode`` means (module docstring)."""
    if mode is FlightMode.HOVER:
        return Fly(Hover())
    if mode is FlightMode.LAND:
        return Fly(Land())
    if mode is FlightMode.EMERGENCY_LAND:
        return Fly(EmergencyLand())
    if mode is FlightMode.TAKEOFF:
        return Fly(Takeoff(takeoff_height_m))
    if mode in (FlightMode.VELOCITY, FlightMode.POSITION):
        return StartOffboard()
    # MANUAL, and DISARMED and IDLE, which the mode machine refuses naming the command to send.
    return Fly(SetMode(mode))


_PX4_TO_OFNAV: dict[Px4Mode, FlightMode] = {
    Px4Mode(Px4MainMode.AUTO, Px4AutoMode.LOITER): FlightMode.HOVER,
    Px4Mode(Px4MainMode.POSCTL): FlightMode.HOVER,
    Px4Mode(Px4MainMode.AUTO, Px4AutoMode.TAKEOFF): FlightMode.TAKEOFF,
    Px4Mode(Px4MainMode.AUTO, Px4AutoMode.LAND): FlightMode.LAND,
    Px4Mode(Px4MainMode.OFFBOARD): FlightMode.VELOCITY,
    Px4Mode(Px4MainMode.STABILIZED): FlightMode.MANUAL,
    Px4Mode(Px4MainMode.MANUAL): FlightMode.MANUAL,
    Px4Mode(Px4MainMode.RATTITUDE): FlightMode.EMERGENCY_LAND,
}


def intent_of_px4_mode(px4: Px4Mode, takeoff_height_m: float) -> ModeIntent:
    """What a PX4 mode asks of ofnav (module docstring's table)."""
    if px4 == Px4Mode(Px4MainMode.AUTO, Px4AutoMode.MISSION):
        return StartMission()
    mode = _PX4_TO_OFNAV.get(px4)
    if mode is None:
        return Unavailable(f"mode {px4.name} is not one of this vehicle's")
    return intent_for(mode, takeoff_height_m)


def intent_of_custom_mode(custom: int, custom_sub: int, takeoff_height_m: float) -> ModeIntent:
    """What DO_SET_MODE's param2 (``custom``) and param3 (``custom_sub``) ask for, or SET_MODE's
    custom_mode (with ``custom_sub`` 0)."""
    mode = written_flight_mode(custom)
    if mode is not None:
        return intent_for(mode, takeoff_height_m)
    if 0 <= custom <= 0xFF and 0 <= custom_sub <= 0xFF:
        return intent_of_px4_mode(Px4Mode(custom, custom_sub), takeoff_height_m)
    if custom & 0xFFFF == 0:
        return intent_of_px4_mode(px4_mode_of(custom), takeoff_height_m)
    return Unavailable(f"custom mode {custom:#010x} is not one of this vehicle's")


def intent_of_set_mode_params(
    param1: float, param2: float, param3: float, takeoff_height_m: float
) -> ModeIntent:
    """MAV_CMD_DO_SET_MODE's intent (param1 the base mode, param2 and param3 the custom mode)."""
    if not all(math.isfinite(p) and p >= 0 and float(p).is_integer() for p in (param1, param2, param3)):
        return Unavailable(f"set mode: param1-3 must be whole numbers, got {param1}, {param2}, {param3}")
    if not int(param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return Unavailable("set mode: only custom modes (param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)")
    return intent_of_custom_mode(int(param2), int(param3), takeoff_height_m)


@dataclass(frozen=True)
class AvailableMode:
    """One entry of AVAILABLE_MODES.

    Attributes:
        mode: ofnav's flight mode.
        standard_mode: the MAV_STANDARD_MODE it is, or NON_STANDARD.
        selectable: whether an operator sets it as a mode (VELOCITY and POSITION are flown with
            setpoints, DISARMED and IDLE with the arm commands).
    """

    mode: FlightMode
    standard_mode: int
    selectable: bool


_STD = mavlink
#: ofnav's modes, in AVAILABLE_MODES' order (mode_index is the position, from 1).
AVAILABLE_MODES: tuple[AvailableMode, ...] = (
    AvailableMode(FlightMode.HOVER, _STD.MAV_STANDARD_MODE_POSITION_HOLD, True),
    AvailableMode(FlightMode.TAKEOFF, _STD.MAV_STANDARD_MODE_TAKEOFF, True),
    AvailableMode(FlightMode.LAND, _STD.MAV_STANDARD_MODE_LAND, True),
    AvailableMode(FlightMode.MANUAL, _STD.MAV_STANDARD_MODE_NON_STANDARD, True),
    AvailableMode(FlightMode.EMERGENCY_LAND, _STD.MAV_STANDARD_MODE_NON_STANDARD, True),
    AvailableMode(FlightMode.VELOCITY, _STD.MAV_STANDARD_MODE_NON_STANDARD, False),
    AvailableMode(FlightMode.POSITION, _STD.MAV_STANDARD_MODE_NON_STANDARD, False),
    AvailableMode(FlightMode.IDLE, _STD.MAV_STANDARD_MODE_NON_STANDARD, False),
    AvailableMode(FlightMode.DISARMED, _STD.MAV_STANDARD_MODE_NON_STANDARD, False),
)
_STANDARD_OF = {entry.mode: entry.standard_mode for entry in AVAILABLE_MODES}


def intent_of_standard_mode(standard_mode: float, takeoff_height_m: float) -> ModeIntent:
    """MAV_CMD_DO_SET_STANDARD_MODE's intent (param1, a MAV_STANDARD_MODE)."""
    if standard_mode == mavlink.MAV_STANDARD_MODE_MISSION:
        return StartMission()
    for entry in AVAILABLE_MODES:
        if (
            entry.standard_mode != mavlink.MAV_STANDARD_MODE_NON_STANDARD
            and entry.standard_mode == standard_mode
        ):
            return intent_for(entry.mode, takeoff_height_m)
    names = mavlink.enums["MAV_STANDARD_MODE"]
    name = (
        names[int(standard_mode)].name
        if float(standard_mode).is_integer() and int(standard_mode) in names
        else standard_mode
    )
    return Unavailable(f"standard mode {name} is not one of this vehicle's")


def standard_mode_of(mode: FlightMode) -> int:
    return _STANDARD_OF[mode]


def available_modes_message(index: int) -> mavlink.MAVLink_available_modes_message:
    """AVAILABLE_MODES for the mode at ``index`` (from 1)."""
    entry = AVAILABLE_MODES[index - 1]
    properties = 0 if entry.selectable else mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    standard = entry.standard_mode != mavlink.MAV_STANDARD_MODE_NON_STANDARD
    return mavlink.MAVLink_available_modes_message(
        len(AVAILABLE_MODES),
        index,
        entry.standard_mode,
        custom_mode(entry.mode),
        properties,
        b"" if standard else entry.mode.name.encode(),
    )


class ModeReport:
    """The mode the operator last asked for (CURRENT_MODE's ``intended_custom_mode``), from the commands
    carried out and the mode machine's events: a failsafe's mode change keeps the intended mode where
    it was, the others (a take-off reaching its height, a touchdown) move it on."""

    def __init__(self) -> None:
        self.intended: FlightMode | None = None

    def on_commanded(self, mode: FlightMode) -> None:
        """An operator's command was carried out; the vehicle is in ``mode`` now."""
        self.intended = mode

    def on_event(self, event: ModeEvent) -> None:
        if not event.kind.enters_mode:
            return
        if event.kind in (ModeEventKind.LINK_LOST, ModeEventKind.ESTIMATE_LOST):
            if self.intended is None:
                self.intended = event.previous
            return
        self.intended = event.mode

    def message(self, mode: FlightMode, current_custom_mode: int) -> mavlink.MAVLink_current_mode_message:
        intended = custom_mode(self.intended) if self.intended is not None else 0
        return mavlink.MAVLink_current_mode_message(standard_mode_of(mode), current_custom_mode, intended)
