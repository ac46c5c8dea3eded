"""Trajectories, flown as timed standard references from the ground.

The flight software has no trajectory mode: the ground station plays a trajectory by sending, every
``period_s``, the reference of the moment as a SET_POSITION_TARGET_LOCAL_NED (a position reference, or
a velocity reference), exactly as an operator sending references in real time would (paper section
6.1: "reference velocity and position trajectories are sent in real-time from the GCS"). Each
trajectory is a pure function of the time since its start, so it can be tested without a vehicle.

Two kinds. The pre-programmed ones the panel offers are anchored where the vehicle was and the way it
was heading when it started:

- ``square``: a 2 m square in position, forward, right, back, left at 0.4 m/s (the vehicle's
  POSITION mode approaches a moving target at up to 1 m/s, so a slower target is tracked).
- ``circle``: a 1 m radius circle in position at 0.3 m/s, starting forward and turning right,
  back to the start point.
- ``velocity_profile``: the paper's velocity flight (section 6.2, Fig. 7): forward, backward,
  right and left at 0.5 m/s for 6 s each, with 4 s at zero velocity in between.

After its end one of these holds its last reference (zero velocity, or the end point); the player
then sends a hover command.

A path (:func:`path`, a scenario's or a script's ``trajectory`` with a ``shape``) is fixed in the
take-off frame: a circle from its north point or a square from its north-west corner, clockwise seen
from above. After its end the vehicle holds the end point (in POSITION: no hover is sent).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocol.runtime.operator_requests import TRAJECTORY_NAMES, PathTrajectory

ReferenceKind = Literal["position", "velocity"]
#: How often a pre-programmed trajectory's reference is sent [s] (the vehicle's telemetry rate).
PRE_PROGRAMMED_PERIOD_S = 0.1


@dataclass(frozen=True)
class Reference:
    """What the vehicle is to fly at one moment.

    Attributes:
        kind: a position reference or a velocity reference.
        position_ne_m: (north, east) of the take-off point [m] (position references).
        height_m: height above the take-off point [m] (position references).
        velocity_ne_mps: (north, east) velocity [m/s] (velocity references).
        climb_rate_mps: climb rate, up positive [m/s] (velocity references).
    """

    kind: ReferenceKind
    position_ne_m: tuple[float, float] = (math.nan, math.nan)
    height_m: float = math.nan
    velocity_ne_mps: tuple[float, float] = (0.0, 0.0)
    climb_rate_mps: float = 0.0


@dataclass(frozen=True)
class Anchor:
    """Where a trajectory starts: the vehicle's estimated position and heading then.

    Attributes:
        position_ne_m: (north, east) [m].
        height_m: height above the take-off point [m].
        heading_rad: yaw, from north towards east [rad]; "forward" is along it.
    """

    position_ne_m: tuple[float, float]
    height_m: float
    heading_rad: float

    def __post_init__(self) -> None:
        values = (*self.position_ne_m, self.height_m, self.heading_rad)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"a trajectory needs a finite position, height and heading, got {values}")
        if self.height_m <= 0:
            raise ValueError(f"a trajectory starts in the air, got a height of {self.height_m} m")

    def forward_right_ne(self) -> tuple[np.ndarray, np.ndarray]:
        """(forward, right): (2,) unit (north, east) vectors of the heading and 90 deg clockwise."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return np.array([c, s]), np.array([-s, c])


class Trajectory:
    """A reference as a function of the time since the start.

    Args:
        name: what it is called in the panel and the logs.
        duration_s: when it ends [s].
        reference_at: t [s] -> the reference then (held beyond ``duration_s``).
        period_s: how often the reference is sent [s].
        hover_at_end: send a hover command at the end (else the last reference stays in force).
    """

    def __init__(
        self,
        name: str,
        duration_s: float,
        reference_at: Callable[[float], Reference],
        *,
        period_s: float = PRE_PROGRAMMED_PERIOD_S,
        hover_at_end: bool = True,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.name = name
        self.duration_s = duration_s
        self._reference_at = reference_at
        self.period_s = period_s
        self.hover_at_end = hover_at_end

    def reference(self, t_s: float) -> Reference:
        """The reference ``t_s`` after the start (the first one before it, the last one after the end)."""
        return self._reference_at(min(max(t_s, 0.0), self.duration_s))

    def finished(self, t_s: float) -> bool:
        return t_s >= self.duration_s

    def schedule(self) -> list[tuple[float, Reference]]:
        """(time since the start [s], reference) of every reference the player sends: one every
        ``period_s``, and the last at the end."""
        steps = max(1, math.ceil(self.duration_s / self.period_s - 1e-9))
        times = [min(k * self.period_s, self.duration_s) for k in range(steps + 1)]
        return [(t, self.reference(t)) for t in times]


def square(anchor: Anchor, side_m: float = 2.0, speed_mps: float = 0.4) -> Trajectory:
    """A square flown in position: forward, right, back, left, ``side_m`` each at ``speed_mps``."""
    if not (side_m > 0 and speed_mps > 0):
        raise ValueError(f"side_m and speed_mps must be positive, got {side_m}, {speed_mps}")
    forward, right = anchor.forward_right_ne()
    start = np.asarray(anchor.position_ne_m, dtype=float)
    corners = [
        start,
        start + side_m * forward,
        start + side_m * (forward + right),
        start + side_m * right,
        start,
    ]
    leg_s = side_m / speed_mps

    def at(t_s: float) -> Reference:
        leg = min(int(t_s // leg_s), 3)
        u = min((t_s - leg * leg_s) / leg_s, 1.0)
        p = corners[leg] + u * (corners[leg + 1] - corners[leg])
        return Reference("position", (float(p[0]), float(p[1])), anchor.height_m)

    return Trajectory("square", 4 * leg_s, at)


def circle(anchor: Anchor, radius_m: float = 1.0, speed_mps: float = 0.3) -> Trajectory:
    """One circle flown in position, starting forward and turning right, back to the start."""
    if not (radius_m > 0 and speed_mps > 0):
        raise ValueError(f"radius_m and speed_mps must be positive, got {radius_m}, {speed_mps}")
    forward, right = anchor.forward_right_ne()
    centre = np.asarray(anchor.position_ne_m, dtype=float) + radius_m * right
    rate_radps = speed_mps / radius_m

    def at(t_s: float) -> Reference:
        angle = rate_radps * t_s
        p = centre + radius_m * (-math.cos(angle) * right + math.sin(angle) * forward)
        return Reference("position", (float(p[0]), float(p[1])), anchor.height_m)

    return Trajectory("circle", 2 * math.pi / rate_radps, at)


def velocity_profile(
    anchor: Anchor, speed_mps: float = 0.5, leg_s: float = 6.0, pause_s: float = 4.0
) -> Trajectory:
    """The paper's velocity flight: forward, backward, right, left, each followed by a pause."""
    if not (speed_mps > 0 and leg_s > 0 and pause_s >= 0):
        raise ValueError(
            f"speed_mps and leg_s must be positive and pause_s >= 0, got {speed_mps}, {leg_s}, {pause_s}"
        )
    forward, right = anchor.forward_right_ne()
    legs = [forward, -forward, right, -right]
    period_s = leg_s + pause_s

    def at(t_s: float) -> Reference:
        leg = int(t_s // period_s)
        if leg >= len(legs) or t_s - leg * period_s >= leg_s:
            return Reference("velocity")
        v = speed_mps * legs[leg]
        return Reference("velocity", velocity_ne_mps=(float(v[0]), float(v[1])))

    return Trajectory("velocity_profile", len(legs) * period_s, at)


def path(command: PathTrajectory) -> Trajectory:
    """The path a :class:`PathTrajectory` names (module docstring), sent every 1 / ``rate_hz``."""
    centre = np.asarray(command.centre_ne_m, dtype=float)
    size, speed = command.size_m, command.speed_mps
    half = size / 2.0
    corners = np.array([(half, -half), (half, half), (-half, half), (-half, -half), (half, -half)])

    def at(t_s: float) -> Reference:
        distance = t_s * speed
        if command.shape == "circle":
            angle = distance / size
            p = centre + size * np.array([math.cos(angle), math.sin(angle)])
        else:
            side, along = divmod(distance / size, 1.0)
            leg = int(side) % 4
            p = centre + corners[leg] + (corners[leg + 1] - corners[leg]) * along
        return Reference("position", (float(p[0]), float(p[1])), command.height_m)

    return Trajectory(
        f"{command.shape} path",
        command.duration_s,
        at,
        period_s=1.0 / command.rate_hz,
        hover_at_end=False,
    )


def make_trajectory(name: str, anchor: Anchor) -> Trajectory:
    """The trajectory called ``name`` (see :data:`TRAJECTORY_NAMES`) from ``anchor``."""
    makers: dict[str, Callable[[Anchor], Trajectory]] = {
        "square": square,
        "circle": circle,
        "velocity_profile": velocity_profile,
    }
    if name not in makers:
        raise ValueError(f"unknown trajectory {name!r}; known: {', '.join(TRAJECTORY_NAMES)}")
    return makers[name](anchor)
