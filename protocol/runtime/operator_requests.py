"""The operator's commands to the ground station, as typed requests, and the ground's reply.

An operator command is what a person at the ground station asks for: arm, take off to 1.5 m, fly at
0.5 m/s north, fly this circle. It reaches the ground's operator core (:mod:`ground.operator`) from
three places, in one form:

- the GCS panel builds the dataclass;
- a control client (``ofnav/<vehicle>/gcs/command``, the tests, scripts) sends it as a JSON object,
  ``{"do": "takeoff", "height_m": 1.5}`` (:meth:`OperatorCommand.to_json`);
- a scenario file writes the same keys in TOML, with the time it is sent (``at_s``).

:func:`parse_operator_command` turns the JSON or TOML table into the dataclass, checking every argument;
a bad one raises :class:`protocol.runtime.arguments.RequestError` naming it and the reason. The keys:

=================  ==========================================================================
``do``             arguments (default), units in the names
=================  ==========================================================================
arm
disarm             force (false): true kills the motors in flight
takeoff            height_m: above the take-off point, > 0
land, hover
velocity           velocity_ne_mps: [north, east]; climb_rate_mps (0), up positive;
                   yaw_rate_radps (0)
position           position_ne_m: [north, east] of the take-off point; height_m > 0; yaw_deg (none:
                   keep the heading)
manual_mode        the pilot takes over (MANUAL)
manual             the pilot's sticks: roll, pitch (forward +), yaw in [-1, 1] (0), thrust in
                   [0, 1] (0.5, the hover), streamed as MANUAL_CONTROL until another command
emergency_land
trajectory         name: one of the pre-programmed trajectories (square, circle, velocity_profile),
                   anchored where the vehicle is; or shape (circle | square), centre_ne_m, size_m
                   (radius or side), speed_mps, height_m, laps (1), rate_hz (10): a path in the
                   take-off frame
stop_trajectory    stop the trajectory being flown (the vehicle holds the last reference)
=================  ==========================================================================
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

from protocol.runtime import arguments as arg
from protocol.runtime.arguments import RequestError

#: The pre-programmed trajectories, anchored at the vehicle (see ground.operator.trajectories).
TRAJECTORY_NAMES = ("square", "circle", "velocity_profile")
#: The shapes of a path trajectory.
PATH_SHAPES = ("circle", "square")


@dataclass(frozen=True)
class _Command:
    """What every operator command has: its ``do`` word and its JSON form."""

    DO: ClassVar[str]

    def to_json(self) -> dict[str, Any]:
        """The JSON request (``{"do": ..., arguments...}``); None-valued optional arguments are left out."""
        body: dict[str, Any] = {"do": self.DO}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                body[f.name] = list(value) if isinstance(value, tuple) else value
        return body


@dataclass(frozen=True)
class Arm(_Command):
    DO: ClassVar[str] = "arm"


@dataclass(frozen=True)
class Disarm(_Command):
    """Disarm on the ground; with ``force``, kill the motors wherever the vehicle is."""

    DO: ClassVar[str] = "disarm"
    force: bool = False


@dataclass(frozen=True)
class Takeoff(_Command):
    DO: ClassVar[str] = "takeoff"
    height_m: float


@dataclass(frozen=True)
class Land(_Command):
    DO: ClassVar[str] = "land"


@dataclass(frozen=True)
class Hover(_Command):
    DO: ClassVar[str] = "hover"


@dataclass(frozen=True)
class Velocity(_Command):
    """A velocity reference, held until the next command. World NED; climb up positive."""

    DO: ClassVar[str] = "velocity"
    velocity_ne_mps: tuple[float, float]
    climb_rate_mps: float = 0.0
    yaw_rate_radps: float = 0.0


@dataclass(frozen=True)
class Position(_Command):
    """A position reference: north/east of the take-off point [m], height above it [m], and a heading
    [deg, from north towards east] (None: keep the heading)."""

    DO: ClassVar[str] = "position"
    position_ne_m: tuple[float, float]
    height_m: float
    yaw_deg: float | None = None

    @property
    def yaw_rad(self) -> float | None:
        return None if self.yaw_deg is None else math.radians(self.yaw_deg)


@dataclass(frozen=True)
class ManualMode(_Command):
    DO: ClassVar[str] = "manual_mode"


@dataclass(frozen=True)
class ManualSticks(_Command):
    """The pilot's sticks, normalised: roll, pitch (forward +) and yaw in [-1, 1], thrust in [0, 1]
    (0.5 is the hover thrust)."""

    DO: ClassVar[str] = "manual"
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    thrust: float = 0.5

    def as_tuple(self) -> tuple[float, float, float, float]:
        return self.roll, self.pitch, self.yaw, self.thrust


@dataclass(frozen=True)
class EmergencyLand(_Command):
    DO: ClassVar[str] = "emergency_land"


@dataclass(frozen=True)
class NamedTrajectory(_Command):
    """A pre-programmed trajectory (:data:`TRAJECTORY_NAMES`), anchored where the vehicle is and the
    way it heads when it starts."""

    DO: ClassVar[str] = "trajectory"
    name: str


@dataclass(frozen=True)
class PathTrajectory(_Command):
    """A path in the take-off frame, flown as position references streamed at ``rate_hz``: a circle
    of radius ``size_m`` from its north point, or a square of side ``size_m`` from its north-west
    corner, clockwise seen from above, ``laps`` times at ``speed_mps``, at ``height_m``. The vehicle
    should be at the path's start when it begins (a position command before it)."""

    DO: ClassVar[str] = "trajectory"
    shape: str
    centre_ne_m: tuple[float, float]
    size_m: float
    speed_mps: float
    height_m: float
    laps: float = 1.0
    rate_hz: float = 10.0

    @property
    def length_m(self) -> float:
        lap = 2.0 * math.pi * self.size_m if self.shape == "circle" else 4.0 * self.size_m
        return self.laps * lap

    @property
    def duration_s(self) -> float:
        return self.length_m / self.speed_mps


@dataclass(frozen=True)
class StopTrajectory(_Command):
    DO: ClassVar[str] = "stop_trajectory"


OperatorCommand = (
    Arm
    | Disarm
    | Takeoff
    | Land
    | Hover
    | Velocity
    | Position
    | ManualMode
    | ManualSticks
    | EmergencyLand
    | NamedTrajectory
    | PathTrajectory
    | StopTrajectory
)

#: The ``do`` words, in the order they are listed to a user who misspells one.
COMMAND_WORDS = (
    "arm",
    "disarm",
    "takeoff",
    "land",
    "hover",
    "velocity",
    "position",
    "manual_mode",
    "manual",
    "emergency_land",
    "trajectory",
    "stop_trajectory",
)
_WITHOUT_ARGUMENTS: dict[str, OperatorCommand] = {
    "arm": Arm(),
    "land": Land(),
    "hover": Hover(),
    "manual_mode": ManualMode(),
    "emergency_land": EmergencyLand(),
    "stop_trajectory": StopTrajectory(),
}


def _path(table: dict[str, Any]) -> PathTrajectory:
    return PathTrajectory(
        shape=arg.choice(table, "shape", PATH_SHAPES),
        centre_ne_m=arg.pair(table, "centre_ne_m"),
        size_m=arg.number(table, "size_m", positive=True),
        speed_mps=arg.number(table, "speed_mps", positive=True),
        height_m=arg.number(table, "height_m", positive=True),
        laps=arg.number(table, "laps", 1.0, positive=True),
        rate_hz=arg.number(table, "rate_hz", 10.0, positive=True),
    )


def _arguments(do: str, table: dict[str, Any]) -> OperatorCommand:
    if do in _WITHOUT_ARGUMENTS:
        return _WITHOUT_ARGUMENTS[do]
    if do == "disarm":
        return Disarm(force=arg.boolean(table, "force", False))
    if do == "takeoff":
        return Takeoff(height_m=arg.number(table, "height_m", positive=True))
    if do == "velocity":
        return Velocity(
            velocity_ne_mps=arg.pair(table, "velocity_ne_mps"),
            climb_rate_mps=arg.number(table, "climb_rate_mps", 0.0),
            yaw_rate_radps=arg.number(table, "yaw_rate_radps", 0.0),
        )
    if do == "position":
        return Position(
            position_ne_m=arg.pair(table, "position_ne_m"),
            height_m=arg.number(table, "height_m", positive=True),
            yaw_deg=arg.optional_number(table, "yaw_deg"),
        )
    if do == "manual":
        return ManualSticks(
            roll=arg.in_range(table, "roll", 0.0, -1.0, 1.0),
            pitch=arg.in_range(table, "pitch", 0.0, -1.0, 1.0),
            yaw=arg.in_range(table, "yaw", 0.0, -1.0, 1.0),
            thrust=arg.in_range(table, "thrust", 0.5, 0.0, 1.0),
        )
    if do == "trajectory":
        if "name" in table:
            return NamedTrajectory(name=arg.choice(table, "name", TRAJECTORY_NAMES))
        return _path(table)
    raise AssertionError(do)


def _known_keys(command: OperatorCommand) -> set[str]:
    return {f.name for f in fields(command)} | {"do"}


def read_operator_command(table: dict[str, Any], extra_keys: tuple[str, ...] = ()) -> OperatorCommand:
    """The command in a table (``do``, its arguments and ``extra_keys``, nothing else); RequestError
    naming the argument (``height_m: must be a positive number, got -1``)."""
    do = table.get("do")
    if not isinstance(do, str) or do not in COMMAND_WORDS:
        raise RequestError("do", f"unknown command {do!r}; known: {', '.join(COMMAND_WORDS)}")
    command = _arguments(do, table)
    arg.refuse_unknown(table, _known_keys(command) | set(extra_keys))
    return command


def parse_operator_command(table: dict[str, Any]) -> OperatorCommand:
    """The command in a JSON request; RequestError naming the command and the argument
    (``takeoff.height_m: must be a positive number, got -1``)."""
    try:
        return read_operator_command(table)
    except RequestError as error:
        do = table.get("do")
        raise (error.within(do) if isinstance(do, str) and error.key != "do" else error) from None


@dataclass(frozen=True)
class CommandReply:
    """The ground's answer to an operator command: what it sent, in words (``take-off``,
    ``SET_POSITION_TARGET_LOCAL_NED``, ``trajectory square``), the number the command log gave it
    (None for what is not logged, a stick update), and a trajectory's length [s]."""

    sent: str
    number: int | None = None
    duration_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> CommandReply:
        return cls(
            sent=arg.text(body, "sent"),
            number=int(arg.number(body, "number")) if body.get("number") is not None else None,
            duration_s=arg.optional_number(body, "duration_s"),
        )
