"""COMMAND_LONG and COMMAND_INT: what each command asks of the vehicle.

Both messages are read into one :class:`CommandRequest` (COMMAND_INT's x and y are degrees times 1e7
in a global frame), then :func:`interpret` says what to do with it, as an :data:`Action`; the node
carries it out and answers with COMMAND_ACK to the sender (a refusal's reason in a STATUSTEXT). A
copy a client re-sent for a lost acknowledgement is answered as the first was, and not carried out
again (:mod:`onboard.mavlink.repeats`).

==================================================  ===============================================
command                                             action
==================================================  ===============================================
COMPONENT_ARM_DISARM                                arm (param1 1), disarm (0; param2 21196 forces)
NAV_TAKEOFF                                         take off to param7 m above the take-off point
                                                    (what ofnav's ground, MAVProxy and MAVSDK send
                                                    a generic autopilot); NaN: TKO_HEIGHT. COMMAND_INT
                                                    in a global frame: z in that frame
NAV_LAND, DO_LAND_START                             land where the vehicle is (DO_LAND_START is
                                                    MAVProxy's ``land``; there is no landing sequence)
NAV_LOITER_UNLIM                                    hover
DO_SET_MODE, DO_SET_STANDARD_MODE                   :mod:`onboard.mavlink.modes` (a standard mode
                                                    the vehicle lacks: FAILED, as the protocol asks)
DO_REPOSITION                                       go to a global position (x, y, z; COMMAND_LONG:
                                                    param5-7 in MAV_FRAME_GLOBAL), NaN keeps that
                                                    coordinate; param4 the heading (NaN: keep)
REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES,    send the message once (ACK first)
GET_HOME_POSITION
SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL          :mod:`onboard.mavlink.streams`
anything else                                       offered to the node's other services (the
                                                    mission's MISSION_START), else UNSUPPORTED
==================================================  ===============================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.mavlink.frames import GLOBAL_FRAMES, FrameError, height_in, local_from_global
from onboard.mavlink.modes import (
    Fly,
    ModeIntent,
    StartMission,
    StartOffboard,
    Unavailable,
    intent_of_set_mode_params,
    intent_of_standard_mode,
)
from onboard.modes.commands import Arm, Disarm, Hover, Land, SetPosition, Takeoff
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.commanding import FORCE_DISARM_MAGIC


def command_name(command: int) -> str:
    """MAV_CMD_... of a command number (its number when the dialect has none)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"


@dataclass(frozen=True)
class CommandRequest:
    """A COMMAND_LONG or a COMMAND_INT.

    Attributes:
        command: the MAV_CMD.
        params: param1 ... param7 (COMMAND_INT's x and y as degrees for a global frame, else as
            sent; z as param7).
        frame: COMMAND_INT's frame; None for COMMAND_LONG.
        source_system, source_component: the sender, whom the COMMAND_ACK goes to.
        confirmation: COMMAND_LONG's copy count (0 the first transmission, 1-255 the re-sent copies:
            :mod:`onboard.mavlink.repeats`); None for COMMAND_INT, which has none.
    """

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None
    source_system: int
    source_component: int
    confirmation: int | None = None

    @classmethod
    def from_long(cls, m: mavlink.MAVLink_command_long_message) -> CommandRequest:
        params = (
            float(m.param1),
            float(m.param2),
            float(m.param3),
            float(m.param4),
            float(m.param5),
            float(m.param6),
            float(m.param7),
        )
        return cls(m.command, params, None, m.get_srcSystem(), m.get_srcComponent(), int(m.confirmation))

    @classmethod
    def from_int(cls, m: mavlink.MAVLink_command_int_message) -> CommandRequest:
        scale = 1e-7 if m.frame in GLOBAL_FRAMES else 1.0
        params = (
            float(m.param1),
            float(m.param2),
            float(m.param3),
            float(m.param4),
            m.x * scale,
            m.y * scale,
            float(m.z),
        )
        return cls(m.command, params, m.frame, m.get_srcSystem(), m.get_srcComponent())

    def param(self, index: int) -> float:
        """param``index`` (1-7)."""
        return self.params[index - 1]


@dataclass(frozen=True)
class RequestMessage:
    """Send message ``message_id`` once (``param2``: REQUEST_MESSAGE's second parameter, which selects
    an instance, e.g. AVAILABLE_MODES' mode index, 0 for all)."""

    message_id: int
    param2: float = 0.0


@dataclass(frozen=True)
class SetInterval:
    """Set a stream's interval (param2 [us]: -1 off, 0 default)."""

    message_id: int
    interval_us: float


@dataclass(frozen=True)
class GetInterval:
    """Report a stream's interval in MESSAGE_INTERVAL."""

    message_id: int


@dataclass(frozen=True)
class Refuse:
    """Answer ``result`` (a MAV_RESULT) with ``reason``."""

    result: int
    reason: str


@dataclass(frozen=True)
class NotMine:
    """A command this module does not know: the node offers it to its other services."""


Action = ModeIntent | RequestMessage | SetInterval | GetInterval | Refuse | NotMine


@dataclass(frozen=True, eq=False)
class CommandContext:
    """What interpreting a command needs to know.

    Attributes:
        takeoff_height_m: TKO_HEIGHT, the take-off height when a command gives none [m].
        origin: the local frame's origin on the Earth.
        position_ne_m: (2,) the vehicle's estimated position [m] (NaN when not estimated).
        height_m: its estimated height [m] (NaN when not estimated).
    """

    takeoff_height_m: float
    origin: GeodeticOrigin
    position_ne_m: np.ndarray
    height_m: float


def _whole(value: float) -> bool:
    return math.isfinite(value) and float(value).is_integer()


def _takeoff(request: CommandRequest, context: CommandContext) -> Action:
    """NAV_TAKEOFF: param7 the height above the take-off point (COMMAND_INT: z in its global frame)."""
    height = request.param(7)
    if request.frame is not None:
        try:
            height = height_in(request.frame, height, context.origin)
        except FrameError as error:
            return Refuse(mavlink.MAV_RESULT_DENIED, f"take-off refused: {error}")
    if math.isnan(height):
        height = context.takeoff_height_m
    if not (math.isfinite(height) and height > 0):
        return Refuse(
            mavlink.MAV_RESULT_DENIED, f"take-off refused: height {height:g} m is not above the ground"
        )
    return Fly(Takeoff(height))


def _reposition(request: CommandRequest, context: CommandContext) -> Action:
    """DO_REPOSITION: the global target through the origin; NaN keeps the vehicle's position (latitude
    and longitude together) or height (altitude), and its heading (param4)."""
    frame = mavlink.MAV_FRAME_GLOBAL if request.frame is None else request.frame
    lat, lon, alt, yaw = request.param(5), request.param(6), request.param(7), request.param(4)
    try:
        if math.isnan(lat) != math.isnan(lon):
            raise FrameError("latitude and longitude must be given together (or both NaN)")
        height = context.height_m if math.isnan(alt) else height_in(frame, alt, context.origin)
        if math.isnan(lat):
            ne = np.array(context.position_ne_m, dtype=float)
        else:
            ne, _ = local_from_global(context.origin, frame, lat, lon, alt if math.isfinite(alt) else 0.0)
        return Fly(SetPosition(ne, height_m=height, yaw_rad=None if math.isnan(yaw) else yaw))
    except ValueError as error:
        return Refuse(mavlink.MAV_RESULT_DENIED, f"reposition refused: {error}")


def _mode_action(intent: ModeIntent, unavailable: int = mavlink.MAV_RESULT_DENIED) -> Action:
    """A mode request's action; a mode the vehicle lacks is answered ``unavailable``."""
    if isinstance(intent, Unavailable):
        return Refuse(unavailable, intent.reason)
    return intent


def interpret(request: CommandRequest, context: CommandContext) -> Action:
    """What ``request`` asks for (module docstring's table)."""
    c = mavlink
    cmd = request.command
    p = request.param
    if cmd == c.MAV_CMD_COMPONENT_ARM_DISARM:
        if p(1) == 1.0:
            return Fly(Arm())
        if p(1) == 0.0:
            return Fly(Disarm(force=_whole(p(2)) and int(p(2)) == FORCE_DISARM_MAGIC))
        return Refuse(c.MAV_RESULT_DENIED, f"arm/disarm refused: param1 must be 1 or 0, got {p(1):g}")
    if cmd == c.MAV_CMD_NAV_TAKEOFF:
        return _takeoff(request, context)
    if cmd in (c.MAV_CMD_NAV_LAND, c.MAV_CMD_DO_LAND_START):
        return Fly(Land())
    if cmd == c.MAV_CMD_NAV_LOITER_UNLIM:
        return Fly(Hover())
    if cmd == c.MAV_CMD_DO_SET_MODE:
        return _mode_action(intent_of_set_mode_params(p(1), p(2), p(3), context.takeoff_height_m))
    if cmd == c.MAV_CMD_DO_SET_STANDARD_MODE:
        # FAILED for a standard mode the vehicle lacks, as the standard modes protocol asks.
        return _mode_action(
            intent_of_standard_mode(p(1), context.takeoff_height_m), mavlink.MAV_RESULT_FAILED
        )
    if cmd == c.MAV_CMD_DO_REPOSITION:
        return _reposition(request, context)
    if cmd in (c.MAV_CMD_REQUEST_MESSAGE, c.MAV_CMD_SET_MESSAGE_INTERVAL, c.MAV_CMD_GET_MESSAGE_INTERVAL):
        if not (_whole(p(1)) and 0 <= p(1) <= 0xFFFFFF):
            return Refuse(c.MAV_RESULT_DENIED, f"{command_name(cmd)}: param1 {p(1):g} is not a message id")
        message_id = int(p(1))
        if cmd == c.MAV_CMD_REQUEST_MESSAGE:
            return RequestMessage(message_id, p(2))
        if cmd == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            return SetInterval(message_id, p(2))
        if message_id > 0xFFFF:
            # MESSAGE_INTERVAL's message_id is 16 bits: no answer could name it.
            return Refuse(
                c.MAV_RESULT_DENIED,
                f"{command_name(cmd)}: message {message_id} is beyond MESSAGE_INTERVAL's ids",
            )
        return GetInterval(message_id)
    if cmd == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return RequestMessage(c.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    if cmd == c.MAV_CMD_GET_HOME_POSITION:
        return RequestMessage(c.MAVLINK_MSG_ID_HOME_POSITION)
    return NotMine()


__all__ = [
    "Action",
    "CommandContext",
    "CommandRequest",
    "Fly",
    "GetInterval",
    "NotMine",
    "Refuse",
    "RequestMessage",
    "SetInterval",
    "StartMission",
    "StartOffboard",
    "command_name",
    "interpret",
]
