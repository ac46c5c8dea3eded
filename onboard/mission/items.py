"""Mission items as the MISSION protocol carries them, in one form whichever message brought them.

A client uploads items as MISSION_ITEM_INT (the current form: latitude and longitude in degrees * 1e7,
local positions in metres * 1e4) or as the legacy MISSION_ITEM (every field a float: degrees and
metres). :class:`MissionItem` holds either in natural units (degrees, metres), so that the plan reads
one form and a download answers in the form it is asked for (MISSION_REQUEST_INT or MISSION_REQUEST).

Which units ``x`` and ``y`` are in depends on the frame (MAVLink common.xml, MISSION_ITEM_INT):

================================================  ==================================================
frame                                             x, y
================================================  ==================================================
MAV_FRAME_GLOBAL, _RELATIVE_ALT (and their _INT)   latitude, longitude [deg] (MISSION_ITEM_INT: * 1e7)
MAV_FRAME_LOCAL_NED                                north, east of the take-off point [m] (* 1e4)
any other (MAV_FRAME_MISSION: no position)         param5, param6 as they are
================================================  ==================================================

``z`` is a float in both messages: an altitude [m] in the global frames (above mean sea level in
MAV_FRAME_GLOBAL, above the take-off point in the _RELATIVE_ALT frames), down [m] in MAV_FRAME_LOCAL_NED.
A position the client leaves unset is NaN here: NaN in MISSION_ITEM, and in MISSION_ITEM_INT's global
frames a latitude and longitude both 0 or either INT32_MAX (the integer fields cannot carry a NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.mavlink import ofnav as mavlink

#: The frames whose x, y are latitude and longitude.
GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
#: The global frames whose z is above the take-off point (the others': above mean sea level).
RELATIVE_ALT_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)

_DEG_E7 = 1e7
_LOCAL_E4 = 1e4
_INT32_MAX = 2**31 - 1

ItemMessage = mavlink.MAVLink_mission_item_int_message | mavlink.MAVLink_mission_item_message


def _int_scale(frame: int) -> float | None:
    """The factor MISSION_ITEM_INT multiplies x and y by in ``frame`` (None: x and y as they are)."""
    if frame in GLOBAL_FRAMES:
        return _DEG_E7
    if frame == mavlink.MAV_FRAME_LOCAL_NED:
        return _LOCAL_E4
    return None


@dataclass(frozen=True)
class MissionItem:
    """One item of a mission, in natural units (see the module's table).

    Attributes:
        seq: its index in the mission, from 0.
        frame: MAV_FRAME of its position.
        command: MAV_CMD.
        current: the client's "current item" flag (kept for the download; the vehicle keeps its own).
        autocontinue: go on to the next item when this one is done (kept; the vehicle always does).
        param1, param2, param3, param4: the command's parameters.
        x, y: latitude, longitude [deg] or north, east [m] or param5, param6; NaN when unset.
        z: altitude [m] (global frames), down [m] (MAV_FRAME_LOCAL_NED), or param7.
    """

    seq: int
    frame: int
    command: int
    current: bool
    autocontinue: bool
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float

    @classmethod
    def from_message(cls, message: ItemMessage) -> MissionItem:
        """The item a MISSION_ITEM_INT or a MISSION_ITEM carries."""
        x, y = float(message.x), float(message.y)
        if isinstance(message, mavlink.MAVLink_mission_item_int_message):
            x, y = _from_int(int(message.x), int(message.y), message.frame)
        return cls(
            seq=int(message.seq),
            frame=int(message.frame),
            command=int(message.command),
            current=bool(message.current),
            autocontinue=bool(message.autocontinue),
            param1=float(message.param1),
            param2=float(message.param2),
            param3=float(message.param3),
            param4=float(message.param4),
            x=x,
            y=y,
            z=float(message.z),
        )

    def to_item_int(
        self, target_system: int, target_component: int
    ) -> mavlink.MAVLink_mission_item_int_message:
        """This item as MISSION_ITEM_INT for ``target_system``/``target_component`` (an unset
        position goes as 0, 0 in the global frames, as 0 elsewhere)."""
        scale = _int_scale(self.frame) or 1.0
        x, y = _to_int(self.x, scale), _to_int(self.y, scale)
        head = self._head(target_system, target_component)
        return mavlink.MAVLink_mission_item_int_message(*head, x, y, self.z, mavlink.MAV_MISSION_TYPE_MISSION)

    def to_item(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_message:
        """This item as the legacy MISSION_ITEM (floats in natural units)."""
        head = self._head(target_system, target_component)
        return mavlink.MAVLink_mission_item_message(
            *head, self.x, self.y, self.z, mavlink.MAV_MISSION_TYPE_MISSION
        )

    def _head(
        self, target_system: int, target_component: int
    ) -> tuple[int, int, int, int, int, int, int, float, float, float, float]:
        """The fields both item messages begin with, in their order (up to param4)."""
        return (
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            int(self.current),
            int(self.autocontinue),
            self.param1,
            self.param2,
            self.param3,
            self.param4,
        )


def enum_name(enum: str, value: int) -> str:
    """The name of ``value`` in the dialect's enum ``enum`` (e.g. MAV_CMD), or the number when the
    dialect does not know it."""
    entry = mavlink.enums[enum].get(value)
    return entry.name if entry is not None else f"{enum} {value}"


def _from_int(x: int, y: int, frame: int) -> tuple[float, float]:
    scale = _int_scale(frame)
    if scale is None:
        return float(x), float(y)
    if frame in GLOBAL_FRAMES and ((x == 0 and y == 0) or _INT32_MAX in (x, y)):
        return math.nan, math.nan
    return x / scale, y / scale


def _to_int(value: float, scale: float) -> int:
    if not math.isfinite(value):
        return 0
    return max(-_INT32_MAX - 1, min(_INT32_MAX, round(value * scale)))
