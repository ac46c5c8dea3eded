"""The vehicle as the mission executor sees it: its mode, its estimate, and the commands it flies.

The executor is a client of the mode machine, as the operator is: it flies a mission through the
machine's own commands (Takeoff, SetPosition, Hover, Land), each checked and answered as the operator's
are, so every mode check and failsafe applies to a mission exactly as to the panel's commands.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from onboard.estimation.estimate import StateEstimate
from onboard.modes.commands import Command, CommandResult
from onboard.modes.machine import ModeMachine, VehicleInputs
from protocol.flight_modes import FlightMode


class MissionVehicle(Protocol):
    """What the executor reads and commands."""

    @property
    def mode(self) -> FlightMode:
        """The active flight mode, as it is now (after any command given this step)."""
        ...

    @property
    def estimate(self) -> StateEstimate:
        """The main state estimate (the vision estimate in flight)."""
        ...

    def fly(self, command: Command) -> CommandResult:
        """Hand ``command`` to the mode machine; its answer."""
        ...


def estimate_flyable(estimate: StateEstimate) -> bool:
    """A mission can be flown on ``estimate``: healthy, with a velocity, a height and a horizontal
    position (the waypoints are positions)."""
    return estimate.healthy and estimate.has_velocity and estimate.has_height and estimate.has_position


class ModeMachineVehicle:
    """The onboard node's vehicle: its mode machine, at the inputs of this step.

    Args:
        modes: the mode machine.
        inputs: makes what the machine reads this step (its time, the estimate, the land detector, the
            link); called once, when first needed (a step without a mission being flown needs none).
    """

    def __init__(self, modes: ModeMachine, inputs: Callable[[], VehicleInputs]) -> None:
        self._modes = modes
        self._make_inputs = inputs
        self._inputs: VehicleInputs | None = None

    @property
    def mode(self) -> FlightMode:
        return self._modes.mode

    @property
    def estimate(self) -> StateEstimate:
        return self._step_inputs().estimate

    def fly(self, command: Command) -> CommandResult:
        return self._modes.handle(command, self._step_inputs())

    def _step_inputs(self) -> VehicleInputs:
        if self._inputs is None:
            self._inputs = self._make_inputs()
        return self._inputs
