"""Typed operator commands, as the onboard node decodes them from standard MAVLink.

The main mapping from the wire (the whole of it, with COMMAND_INT, the mode requests, DO_REPOSITION and
the setpoint frames, is in :mod:`onboard.mavlink.commands`, :mod:`onboard.mavlink.modes` and
:mod:`onboard.mavlink.setpoints`):

==========================================================  ======================================
MAVLink                                                     command
==========================================================  ======================================
COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM param1 = 1         :class:`Arm`
COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM param1 = 0         :class:`Disarm` (param2 = 21196: force)
COMMAND_LONG MAV_CMD_NAV_TAKEOFF                             :class:`Takeoff`
COMMAND_LONG MAV_CMD_NAV_LAND                                :class:`Land`
COMMAND_LONG MAV_CMD_NAV_LOITER_UNLIM                        :class:`Hover`
COMMAND_LONG MAV_CMD_DO_SET_MODE (MANUAL)                    :class:`SetMode`
SET_POSITION_TARGET_LOCAL_NED (velocity type mask)           :class:`SetVelocity`
SET_POSITION_TARGET_LOCAL_NED (position type mask)           :class:`SetPosition`
MANUAL_CONTROL                                               :class:`ManualInput`
==========================================================  ======================================

Every command validates its fields on construction and raises ``ValueError`` naming the field, so a
malformed message never reaches the mode machine. The mode machine answers every command with a
:class:`CommandResult` whose reason is written for the operator; a refusal also says why as a
:class:`Refusal`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.flight_modes import FlightMode


def finite_vector(value: npt.ArrayLike, name: str, length: int) -> np.ndarray:
    """``value`` as a read-only float array of shape (length,), all finite.

    Raises:
        ValueError: naming ``name`` when the shape is wrong or an element is NaN or infinite.
    """
    vector = np.array(value, dtype=float)
    if vector.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {vector.shape}")
    # math.isfinite per element: numpy.all(numpy.isfinite(v)) costs 4 us on a 2- or 3-vector, and the
    # mode machine makes a setpoint with two or three of them at every control step (50 Hz).
    if not all(map(math.isfinite, vector.tolist())):
        raise ValueError(f"{name} must be finite, got {vector}")
    vector.flags.writeable = False
    return vector


def finite_float(value: float, name: str) -> float:
    """``value`` as a finite float; ``ValueError`` naming ``name`` otherwise."""
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value}")
    return number


def _in_range(value: float, name: str, low: float, high: float) -> float:
    number = finite_float(value, name)
    if not low <= number <= high:
        raise ValueError(f"{name} must be in [{low}, {high}], got {value}")
    return number


def _positive(value: float, name: str) -> float:
    number = finite_float(value, name)
    if number <= 0.0:
        raise ValueError(f"{name} must be positive, got {value}")
    return number


@dataclass(frozen=True)
class Arm:
    """Arm the motors (accepted only on the ground, when the vehicle is landed)."""


@dataclass(frozen=True)
class Disarm:
    """Stop the motors.

    Attributes:
        force: kill switch: also accepted in the air, where the vehicle falls. Without it a disarm in
            the air is refused.
    """

    force: bool = False


@dataclass(frozen=True)
class Takeoff:
    """Climb to ``height_m`` above the ground and hover there (the GCS take-off button, paper 6.1).

    Attributes:
        height_m: target height above the ground [m], positive.
    """

    height_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "height_m", _positive(self.height_m, "height_m"))


@dataclass(frozen=True)
class Land:
    """Descend and disarm on touchdown (the GCS landing button, paper 6.1)."""


@dataclass(frozen=True)
class Hover:
    """Stop and hold the current place."""


@dataclass(frozen=True, eq=False)
class SetVelocity:
    """Fly at a velocity (a velocity reference from the GCS, paper 6.2).

    Compared by identity, as it holds an array.

    Attributes:
        velocity_ne_mps: (2,) horizontal velocity, world north/east [m/s].
        climb_rate_mps: rate of climb, up positive [m/s].
        yaw_rate_radps: yaw rate about world down, clockwise seen from above positive [rad/s].
    """

    velocity_ne_mps: np.ndarray
    climb_rate_mps: float = 0.0
    yaw_rate_radps: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity_ne_mps", finite_vector(self.velocity_ne_mps, "velocity_ne_mps", 2))
        object.__setattr__(self, "climb_rate_mps", finite_float(self.climb_rate_mps, "climb_rate_mps"))
        object.__setattr__(self, "yaw_rate_radps", finite_float(self.yaw_rate_radps, "yaw_rate_radps"))


@dataclass(frozen=True, eq=False)
class SetPosition:
    """Fly to a place and hold it (a position reference from the GCS, paper 6.3).

    Compared by identity, as it holds an array.

    Attributes:
        position_ne_m: (2,) horizontal position north/east of the take-off point [m].
        height_m: height above the ground [m], positive.
        yaw_rad: heading to turn to [rad] (0 = north, pi/2 = east); None keeps the current heading.
    """

    position_ne_m: np.ndarray
    height_m: float
    yaw_rad: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_ne_m", finite_vector(self.position_ne_m, "position_ne_m", 2))
        object.__setattr__(self, "height_m", _positive(self.height_m, "height_m"))
        if self.yaw_rad is not None:
            object.__setattr__(self, "yaw_rad", finite_float(self.yaw_rad, "yaw_rad"))


@dataclass(frozen=True)
class SetMode:
    """Switch to a flight mode directly (MANUAL for a pilot takeover, HOVER to hand control back).

    Which modes may be set this way is the mode machine's decision; it refuses the others with a
    reason naming the command to use instead.
    """

    mode: FlightMode

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "mode", FlightMode(self.mode))
        except ValueError:
            raise ValueError(f"mode must be a FlightMode, got {self.mode!r}") from None


@dataclass(frozen=True)
class ManualInput:
    """The pilot's normalised sticks (MANUAL_CONTROL scaled by 1/1000).

    Attributes:
        roll: [-1, 1], +1 = full right (right wing down).
        pitch: [-1, 1], +1 = full forward (nose down), as MANUAL_CONTROL x.
        yaw: [-1, 1], +1 = full clockwise seen from above.
        thrust: [0, 1], 0.5 = hover thrust.
    """

    roll: float
    pitch: float
    yaw: float
    thrust: float

    def __post_init__(self) -> None:
        for name in ("roll", "pitch", "yaw"):
            object.__setattr__(self, name, _in_range(getattr(self, name), name, -1.0, 1.0))
        object.__setattr__(self, "thrust", _in_range(self.thrust, "thrust", 0.0, 1.0))


@dataclass(frozen=True)
class EmergencyLand:
    """Level off and descend at a fixed rate on the barometer and IMU alone, then disarm."""


Command = (
    Arm | Disarm | Takeoff | Land | Hover | SetVelocity | SetPosition | SetMode | ManualInput | EmergencyLand
)


class Refusal(enum.Enum):
    """Why the mode machine refused a command. Each value is the operator's words, a format string over
    the command's name (``{command}``: "take-off", "hover", ...) and, for a mode that has its own
    command, that command (``{instead}``)."""

    #: Stick input outside MANUAL.
    NOT_IN_MANUAL = "{command} ignored: not in MANUAL"
    #: Land or emergency landing on the ground.
    ON_THE_GROUND = "{command} refused: on the ground"
    #: A flight command on the ground.
    TAKE_OFF_FIRST = "{command} refused: on the ground, take off first"
    #: Arm in the air.
    AIRBORNE = "{command} refused: airborne"
    #: Disarm in the air without the force flag.
    LAND_FIRST = "{command} refused: airborne, land first (or force to kill the motors)"
    #: Arm while the land detector does not say landed.
    NOT_LANDED = "{command} refused: not landed"
    #: Take-off while disarmed.
    ARM_FIRST = "{command} refused: disarmed, arm first"
    #: Take-off in the air.
    ALREADY_AIRBORNE = "{command} refused: already airborne"
    #: An autonomous command while the state estimate cannot be flown on.
    NO_USABLE_ESTIMATE = "{command} refused: no usable state estimate"
    #: A position command while the estimate has no horizontal position.
    NO_HORIZONTAL_POSITION = "{command} refused: the estimate has no horizontal position"
    #: A mode set directly that has its own command.
    NEEDS_ITS_OWN_COMMAND = "{command} refused: send {instead} instead"


@dataclass(frozen=True)
class CommandResult:
    """The answer to a command (sent back as COMMAND_ACK, a refusal's reason as STATUSTEXT).

    Attributes:
        accepted: True when the command was carried out.
        reason: what happened, in words for the operator (e.g. "take-off refused: disarmed, arm first").
        refusal: why the command was refused, None when it was accepted: what tests and tools match.
    """

    accepted: bool
    reason: str
    refusal: Refusal | None = None

    def __post_init__(self) -> None:
        if self.accepted == (self.refusal is not None):
            raise ValueError("a refused CommandResult needs its refusal, an accepted one has none")

    @classmethod
    def refused(cls, command: str, refusal: Refusal, instead: str = "") -> CommandResult:
        """The refusal of ``command`` (its name for the operator), in the words of ``refusal``."""
        return cls(False, refusal.value.format(command=command, instead=instead), refusal)
