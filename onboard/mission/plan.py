"""The plan: mission items checked and converted into the steps the vehicle flies.

Every item is checked as it arrives (an upload is refused at the first item the vehicle cannot fly,
with the standard MAV_MISSION_RESULT and the reason in words), and the whole mission once complete.
The vehicle flies:

====================  ===========================================================================
item                  step
====================  ===========================================================================
MAV_CMD_NAV_TAKEOFF   :class:`TakeoffStep`: climb to the height (z) where the vehicle stands; its
                      latitude and longitude are not used (a vertical take-off)
MAV_CMD_NAV_WAYPOINT  :class:`GoToStep`: fly to the position; param1 hold time [s], param2
                      acceptance radius [m] (0 or NaN: the vehicle's), param4 heading [deg] (NaN:
                      keep the heading); param3 (pass radius) is not used
MAV_CMD_NAV_LOITER_TIME  :class:`GoToStep`: fly to the position and hold it for param1 [s] (a
                      multirotor holds the point: heading, radius and exit parameters are not used)
MAV_CMD_NAV_LAND      :class:`LandStep`: fly to the position if one is given, then land there
MAV_CMD_NAV_DELAY     :class:`DelayStep`: hold where the vehicle is for param1 [s]
MAV_CMD_DO_CHANGE_SPEED  :class:`SpeedStep`: param2 the horizontal speed [m/s] of the legs that
                      follow (-1: no change, -2: the default ``speed_mps``), at most the vehicle's
                      approach speed (the mode machine's, which moves its own reference no faster)
====================  ===========================================================================

Positions are in MAV_FRAME_LOCAL_NED (x north, y east of the take-off point [m], z down) or in a global
frame converted through the vehicle's geodetic origin, the take-off point (protocol/geometry/geodesy.py):
MAV_FRAME_GLOBAL_RELATIVE_ALT (z above the take-off point) or MAV_FRAME_GLOBAL (z above mean sea level),
and their deprecated _INT synonyms. The vehicle flies on its vision estimate in that local frame,
never on GPS.

Refused, with the result a client reads (MAVLink common.xml, MAV_MISSION_RESULT):

- another command: MAV_MISSION_UNSUPPORTED;
- another frame, or a global frame without an origin: MAV_MISSION_UNSUPPORTED_FRAME;
- a bad parameter (a negative or huge hold time, a speed the vehicle cannot fly): MAV_MISSION_INVALID_PARAM1
  to 4, by the parameter;
- a position farther than ``max_distance_m`` from the take-off point, or not given where it is needed:
  MAV_MISSION_INVALID_PARAM5_X or 6_Y; a height outside [``min_height_m``, ``max_height_m``] (0 and
  below included): MAV_MISSION_INVALID_PARAM7;
- a take-off that is not the first item, or an item after the landing (the vehicle disarms on
  touchdown): MAV_MISSION_INVALID_SEQUENCE.

That a mission flown from the ground must begin with a take-off is checked when it is started (it may
also be started in the air).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from onboard.mission.items import GLOBAL_FRAMES, RELATIVE_ALT_FRAMES, MissionItem, enum_name
from onboard.mission.params import MissionParams
from protocol.geometry.geodesy import GeodeticOrigin, ned_from_geodetic
from protocol.geometry.rotations import wrap_pi
from protocol.mavlink import ofnav as mavlink

#: DO_CHANGE_SPEED param2: keep the speed; go back to the default.
SPEED_NO_CHANGE = -1.0
SPEED_DEFAULT = -2.0
#: DO_CHANGE_SPEED param1 speed types the vehicle takes as its horizontal speed (it cannot tell air from
#: ground speed: it has no airspeed sensor, and over the ground its vision flies ground speed).
_HORIZONTAL_SPEED_TYPES = (0, 1)


class PlanError(ValueError):
    """An item or a mission the vehicle cannot fly.

    Attributes:
        result: the MAV_MISSION_RESULT to answer with.
        seq: the item at fault.
        reason: what is wrong, in words for the operator.
    """

    def __init__(self, result: int, seq: int, reason: str) -> None:
        super().__init__(f"mission item {seq} refused: {reason}")
        self.result = result
        self.seq = seq
        self.reason = reason


@dataclass(frozen=True)
class TakeoffStep:
    """Take off to ``height_m`` above the take-off point [m]."""

    height_m: float


@dataclass(frozen=True, eq=False)
class GoToStep:
    """Fly to a position and hold it.

    Attributes:
        position_ne_m: (2,) north, east of the take-off point [m].
        height_m: height above the take-off point [m].
        hold_s: how long to hold once there [s].
        acceptance_radius_m: how close (horizontally) counts as there [m].
        yaw_rad: the heading to turn to [rad] (0 north, pi/2 east); None keeps it.
    """

    position_ne_m: np.ndarray
    height_m: float
    hold_s: float
    acceptance_radius_m: float
    yaw_rad: float | None


@dataclass(frozen=True, eq=False)
class LandStep:
    """Land, at ``position_ne_m`` [m] (north, east; flown to first at the current height) or, when None,
    where the vehicle is."""

    position_ne_m: np.ndarray | None


@dataclass(frozen=True)
class DelayStep:
    """Hold where the vehicle is for ``duration_s`` [s]."""

    duration_s: float


@dataclass(frozen=True)
class SpeedStep:
    """Fly the legs that follow at ``speed_mps`` (horizontal, [m/s]); None: as before."""

    speed_mps: float | None


PlanStep = TakeoffStep | GoToStep | LandStep | DelayStep | SpeedStep


@dataclass(frozen=True)
class MissionPlan:
    """A checked mission: the items as uploaded (for the download) and one step per item."""

    items: tuple[MissionItem, ...] = ()
    steps: tuple[PlanStep, ...] = ()

    def __post_init__(self) -> None:
        if len(self.items) != len(self.steps):
            raise ValueError(f"a plan needs one step per item, got {len(self.items)} and {len(self.steps)}")

    def __len__(self) -> int:
        return len(self.steps)


class Planner:
    """Checks items and converts them into steps.

    Args:
        params: the limits.
        origin: the geodetic position of the take-off point (None: the global frames are refused).
        max_speed_mps: the fastest the vehicle flies a leg (the mode machine's approach speed) [m/s].
    """

    def __init__(self, params: MissionParams, origin: GeodeticOrigin | None, max_speed_mps: float) -> None:
        if not (math.isfinite(max_speed_mps) and max_speed_mps > 0):
            raise ValueError(f"max_speed_mps must be positive and finite, got {max_speed_mps}")
        self.params = params
        self.origin = origin
        self.max_speed_mps = max_speed_mps

    def plan(self, items: Sequence[MissionItem]) -> MissionPlan:
        """The plan of a whole mission (items in order, seq 0, 1, ...).

        Raises:
            PlanError: at the first item the vehicle cannot fly, or that is out of sequence.
        """
        steps: list[PlanStep] = []
        for index, item in enumerate(items):
            if item.seq != index:
                raise PlanError(mavlink.MAV_MISSION_INVALID_SEQUENCE, item.seq, f"expected item {index}")
            step = self.step(item)
            if isinstance(step, TakeoffStep) and index != 0:
                raise PlanError(
                    mavlink.MAV_MISSION_INVALID_SEQUENCE, index, "a take-off can only be the first item"
                )
            if steps and isinstance(steps[-1], LandStep):
                raise PlanError(
                    mavlink.MAV_MISSION_INVALID_SEQUENCE,
                    index,
                    f"it follows the landing (item {index - 1}), after which the vehicle disarms",
                )
            steps.append(step)
        return MissionPlan(tuple(items), tuple(steps))

    def step(self, item: MissionItem) -> PlanStep:
        """The step of one item.

        Raises:
            PlanError: when the vehicle cannot fly it.
        """
        command = item.command
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return TakeoffStep(self._height(item))
        if command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME):
            return self._go_to(item)
        if command == mavlink.MAV_CMD_NAV_LAND:
            position = self._position(item, required=False)
            return LandStep(position)
        if command == mavlink.MAV_CMD_NAV_DELAY:
            if item.param1 < 0:
                raise PlanError(
                    mavlink.MAV_MISSION_INVALID_PARAM1,
                    item.seq,
                    "NAV_DELAY needs a delay in seconds (param1); a delay until a time of day is not "
                    "supported",
                )
            return DelayStep(self._duration(item, "delay"))
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return self._speed(item)
        raise PlanError(
            mavlink.MAV_MISSION_UNSUPPORTED,
            item.seq,
            f"{enum_name('MAV_CMD', command)} is not supported (the vehicle flies NAV_TAKEOFF, NAV_WAYPOINT, "
            "NAV_LOITER_TIME, NAV_LAND, NAV_DELAY and DO_CHANGE_SPEED)",
        )

    # --- items ------------------------------------------------------------------------------------

    def _go_to(self, item: MissionItem) -> GoToStep:
        position = self._position(item, required=True)
        assert position is not None, "a required position is there or refused"
        radius = item.param2 if item.command == mavlink.MAV_CMD_NAV_WAYPOINT else math.nan
        if math.isinf(radius):
            raise PlanError(mavlink.MAV_MISSION_INVALID_PARAM2, item.seq, f"acceptance radius {radius} m")
        yaw: float | None = None
        if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and not math.isnan(item.param4):
            if not math.isfinite(item.param4):
                raise PlanError(mavlink.MAV_MISSION_INVALID_PARAM4, item.seq, f"heading {item.param4} deg")
            yaw = wrap_pi(math.radians(item.param4))
        return GoToStep(
            position_ne_m=position,
            height_m=self._height(item),
            hold_s=self._duration(
                item, "hold time" if item.command == mavlink.MAV_CMD_NAV_WAYPOINT else "loiter time"
            ),
            acceptance_radius_m=radius if radius > 0 else self.params.acceptance_radius_m,
            yaw_rad=yaw,
        )

    def _speed(self, item: MissionItem) -> SpeedStep:
        if item.param1 not in _HORIZONTAL_SPEED_TYPES:
            raise PlanError(
                mavlink.MAV_MISSION_INVALID_PARAM1,
                item.seq,
                f"speed type {item.param1}: only air or ground speed (0, 1), flown as the horizontal speed",
            )
        speed = item.param2
        if speed == SPEED_NO_CHANGE:
            return SpeedStep(None)
        if speed == SPEED_DEFAULT:
            return SpeedStep(min(self.params.speed_mps, self.max_speed_mps))
        if not (math.isfinite(speed) and 0 < speed <= self.max_speed_mps):
            raise PlanError(
                mavlink.MAV_MISSION_INVALID_PARAM2,
                item.seq,
                f"speed {speed} m/s: the vehicle flies its legs at up to {self.max_speed_mps:.1f} m/s",
            )
        return SpeedStep(speed)

    # --- fields -----------------------------------------------------------------------------------

    def _duration(self, item: MissionItem, what: str) -> float:
        """param1 as a time [s]: NaN is none, else in [0, max_hold_s]."""
        value = 0.0 if math.isnan(item.param1) else item.param1
        if not 0.0 <= value <= self.params.max_hold_s:
            raise PlanError(
                mavlink.MAV_MISSION_INVALID_PARAM1,
                item.seq,
                f"{what} {item.param1} s is outside [0, {self.params.max_hold_s:.0f}] s",
            )
        return value

    def _check_frame(self, item: MissionItem) -> None:
        if item.frame in GLOBAL_FRAMES:
            if self.origin is None:
                raise PlanError(
                    mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                    item.seq,
                    f"{enum_name('MAV_FRAME', item.frame)} needs the vehicle's geodetic origin, which is not "
                    "configured: use MAV_FRAME_LOCAL_NED",
                )
            return
        if item.frame != mavlink.MAV_FRAME_LOCAL_NED:
            frame, command = enum_name("MAV_FRAME", item.frame), enum_name("MAV_CMD", item.command)
            raise PlanError(
                mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                item.seq,
                f"{frame} is not supported for {command}: use MAV_FRAME_LOCAL_NED or "
                "MAV_FRAME_GLOBAL_RELATIVE_ALT",
            )

    def _height(self, item: MissionItem) -> float:
        """The item's height above the take-off point [m], checked against the limits."""
        self._check_frame(item)
        if item.frame == mavlink.MAV_FRAME_LOCAL_NED:
            height = 0.0 - item.z  # not -z: a z of 0 is a height of 0 m, not -0 m
        elif item.frame in RELATIVE_ALT_FRAMES:
            height = item.z
        else:
            assert self.origin is not None, "checked with the frame"
            height = item.z - self.origin.alt_msl_m
        p = self.params
        if not (math.isfinite(height) and p.min_height_m <= height <= p.max_height_m):
            raise PlanError(
                mavlink.MAV_MISSION_INVALID_PARAM7,
                item.seq,
                f"height {height:.2f} m above the take-off point is outside [{p.min_height_m}, "
                f"{p.max_height_m}] m",
            )
        return height

    def _position(self, item: MissionItem, required: bool) -> np.ndarray | None:
        """The item's (north, east) [m] from the take-off point; None when unset and not required."""
        self._check_frame(item)
        if math.isnan(item.x) or math.isnan(item.y):
            if not required:
                return None
            raise PlanError(
                mavlink.MAV_MISSION_INVALID_PARAM5_X,
                item.seq,
                f"{enum_name('MAV_CMD', item.command)} needs a position",
            )
        if item.frame == mavlink.MAV_FRAME_LOCAL_NED:
            ne = np.array([item.x, item.y])
        else:
            assert self.origin is not None, "checked with the frame"
            if not (math.isfinite(item.x) and abs(item.x) <= 90.0):
                raise PlanError(mavlink.MAV_MISSION_INVALID_PARAM5_X, item.seq, f"latitude {item.x} deg")
            if not (math.isfinite(item.y) and abs(item.y) <= 180.0):
                raise PlanError(mavlink.MAV_MISSION_INVALID_PARAM6_Y, item.seq, f"longitude {item.y} deg")
            ned = ned_from_geodetic(self.origin, item.x, item.y, self.origin.alt_msl_m)
            ne = np.array(ned[:2], dtype=float)
        distance = float(np.hypot(ne[0], ne[1]))
        if not distance <= self.params.max_distance_m:
            axis_x = not abs(ne[1]) > abs(ne[0])
            raise PlanError(
                mavlink.MAV_MISSION_INVALID_PARAM5_X if axis_x else mavlink.MAV_MISSION_INVALID_PARAM6_Y,
                item.seq,
                f"position {ne[0]:.1f} m north, {ne[1]:.1f} m east is {distance:.1f} m from the take-off "
                f"point (at most {self.params.max_distance_m:.0f} m)",
            )
        ne.setflags(write=False)
        return ne
