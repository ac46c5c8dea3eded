"""SET_POSITION_TARGET_LOCAL_NED and SET_POSITION_TARGET_GLOBAL_INT as the mode machine's commands.

What MAVSDK's offboard plugin and ofnav's own ground send, and how it is flown:

- A setpoint whose type mask keeps the position is a position reference (:class:`SetPosition`): the
  position, the height (-z, or the altitude in its frame) and, unless the mask ignores it, the yaw.
  A velocity beside it (MAVSDK's position-and-velocity setpoint) is not flown: POSITION moves to the
  target at its approach speed.
- Else, one that keeps the velocity is a velocity reference (:class:`SetVelocity`): north and east
  velocity, the climb rate (-vz) and, unless the mask ignores it, the yaw rate. A yaw beside a
  velocity (MAVSDK's velocity setpoints carry one) is not flown: VELOCITY holds its heading or turns
  at the yaw rate.
- One with neither (acceleration or force only) is refused.

Frames: LOCAL_NED (metres from the take-off point); LOCAL_OFFSET_NED (a position offset from where
the vehicle is); BODY_NED, BODY_OFFSET_NED and BODY_FRD (forward and right, turned by the vehicle's
heading: MAVSDK's body velocity); the global frames of :mod:`onboard.mavlink.frames` for
SET_POSITION_TARGET_GLOBAL_INT. Yaw is a heading (0 north) in every frame.

The panel's limits apply to every source alike (:class:`SetpointLimits`): a faster horizontal velocity
is scaled down to SP_MAX_SPEED, a faster climb or descent clipped to SP_MAX_CLIMB, and the result says
so. Everything else (on the ground, no usable estimate, no position) is the mode machine's to refuse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.mavlink.frames import (
    BODY_FRAMES,
    GLOBAL_FRAMES,
    OFFSET_FRAMES,
    FrameError,
    frame_name,
    heading_rotation,
    local_from_global,
)
from onboard.modes.commands import Command, SetPosition, SetVelocity
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.commanding import IGNORE_POSITION, IGNORE_VELOCITY, IGNORE_YAW, IGNORE_YAW_RATE


@dataclass(frozen=True)
class SetpointLimits:
    """The fastest velocity setpoint flown (the panel's jog speeds go to 1 m/s).

    Attributes:
        max_speed_mps: horizontal speed [m/s]; a faster velocity is scaled down to it.
        max_climb_rate_mps: climb and descent rate [m/s]; a faster one is clipped to it.
    """

    max_speed_mps: float = 1.0
    max_climb_rate_mps: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_climb_rate_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")


@dataclass(frozen=True, eq=False)
class Pose:
    """Where the vehicle is, for the frames relative to it.

    Attributes:
        position_ne_m: (2,) north/east of the take-off point [m] (NaN when not estimated).
        height_m: height above the take-off point [m] (NaN when not estimated).
        yaw_rad: heading [rad], 0 north.
    """

    position_ne_m: np.ndarray
    height_m: float
    yaw_rad: float


@dataclass(frozen=True)
class Setpoint:
    """A setpoint read: the command to fly, or the reason it cannot be.

    Attributes:
        command: the mode machine's command (None when refused).
        refusal: why it was refused, naming what is wrong ("" when it was read).
        limited: what the limits changed ("" when nothing).
    """

    command: Command | None
    refusal: str = ""
    limited: str = ""


def _limited_velocity(
    velocity_ne_mps: np.ndarray, climb_mps: float, limits: SetpointLimits
) -> tuple[np.ndarray, float, str]:
    notes: list[str] = []
    speed = float(np.hypot(*velocity_ne_mps))
    if speed > limits.max_speed_mps:
        velocity_ne_mps = velocity_ne_mps * (limits.max_speed_mps / speed)
        notes.append(f"speed {speed:.2f} m/s limited to {limits.max_speed_mps:.2f} m/s (SP_MAX_SPEED)")
    if abs(climb_mps) > limits.max_climb_rate_mps:
        clipped = math.copysign(limits.max_climb_rate_mps, climb_mps)
        notes.append(f"climb rate {climb_mps:.2f} m/s limited to {clipped:.2f} m/s (SP_MAX_CLIMB)")
        climb_mps = clipped
    return velocity_ne_mps, climb_mps, "; ".join(notes)


def _read(
    type_mask: int,
    position: tuple[np.ndarray, float] | None,
    velocity_ned_mps: np.ndarray,
    yaw: float,
    yaw_rate: float,
    limits: SetpointLimits,
) -> Setpoint:
    """The command of a setpoint whose position (north/east, height) and velocity are in the local
    frame already (``position`` None: the frame had none to give)."""
    try:
        if not type_mask & IGNORE_POSITION:
            if position is None:
                raise ValueError("no position in this frame")
            ne, height_m = position
            yaw_rad = None if type_mask & IGNORE_YAW else yaw
            return Setpoint(SetPosition(ne, height_m=height_m, yaw_rad=yaw_rad))
        if not type_mask & IGNORE_VELOCITY:
            rate = 0.0 if type_mask & IGNORE_YAW_RATE else yaw_rate
            ne_mps, climb, limited = _limited_velocity(
                np.asarray(velocity_ned_mps[:2], dtype=float), -float(velocity_ned_mps[2]), limits
            )
            return Setpoint(SetVelocity(ne_mps, climb_rate_mps=climb, yaw_rate_radps=rate), limited=limited)
    except ValueError as error:
        return Setpoint(None, f"setpoint refused: {error}")
    return Setpoint(None, "setpoint refused: neither position nor velocity given (type_mask ignores both)")


def local_setpoint(
    m: mavlink.MAVLink_set_position_target_local_ned_message, pose: Pose, limits: SetpointLimits
) -> Setpoint:
    """The command of a SET_POSITION_TARGET_LOCAL_NED (module docstring)."""
    frame = m.coordinate_frame
    xy = np.array([m.x, m.y], dtype=float)
    velocity = np.array([m.vx, m.vy, m.vz], dtype=float)
    if frame == mavlink.MAV_FRAME_LOCAL_NED:
        position = (xy, -float(m.z))
    elif frame in OFFSET_FRAMES | BODY_FRAMES:
        if frame in BODY_FRAMES:
            turn = heading_rotation(pose.yaw_rad)
            xy = turn @ xy
            velocity[:2] = turn @ velocity[:2]
        position = (pose.position_ne_m + xy, pose.height_m - float(m.z))
    else:
        return Setpoint(
            None, f"setpoint refused: {frame_name(frame)} is not a local frame this vehicle flies"
        )
    return _read(m.type_mask, position, velocity, m.yaw, m.yaw_rate, limits)


def global_setpoint(
    m: mavlink.MAVLink_set_position_target_global_int_message, origin: GeodeticOrigin, limits: SetpointLimits
) -> Setpoint:
    """The command of a SET_POSITION_TARGET_GLOBAL_INT: the position through the origin."""
    frame = m.coordinate_frame
    if frame not in GLOBAL_FRAMES:
        return Setpoint(None, f"setpoint refused: {frame_name(frame)} is not a global frame")
    position = None
    if not m.type_mask & IGNORE_POSITION:
        try:
            position = local_from_global(origin, frame, m.lat_int / 1e7, m.lon_int / 1e7, float(m.alt))
        except FrameError as error:
            return Setpoint(None, f"setpoint refused: {error}")
    velocity = np.array([m.vx, m.vy, m.vz], dtype=float)
    return _read(m.type_mask, position, velocity, m.yaw, m.yaw_rate, limits)
