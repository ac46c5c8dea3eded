"""A fake vehicle for the mission tests: the real mode machine on a point mass that follows the machine's
references with a lag (a MissionVehicle, as the onboard node's is)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from onboard.control.controller import AttitudeSetpoint, ControllerParams, TranslationSetpoint
from onboard.estimation.estimate import StateEstimate
from onboard.modes.commands import Command, CommandResult, Refusal
from onboard.modes.machine import ModeMachine, ModeParams, VehicleInputs
from protocol.flight_modes import FlightMode

#: The control period [us] and the landing gear's height [m].
DT_US = 20_000
RESTING_M = 0.08


@dataclass
class FakeVehicle:
    """The real mode machine on a point mass: the horizontal position and the height follow the
    machine's translation references (position and velocity feed-forward) with a first-order lag; an
    attitude setpoint's climb rate moves the height; the ground is at the landing gear's height."""

    lag_s: float = 0.25
    now_us: int = 0
    position: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))
    height_m: float = RESTING_M
    velocity: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    healthy: bool = True
    uplink_age_s: float = 0.0
    #: Added to the velocity the estimate reports (a vehicle that will not settle).
    velocity_offset: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))
    #: Commands to refuse, by type, with the reason.
    refuse: dict[type, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.modes = ModeMachine(ModeParams(), ControllerParams())
        self.given: list[tuple[int, Command]] = []

    @property
    def landed(self) -> bool:
        return self.height_m <= RESTING_M + 1e-6 and self.velocity[2] <= 0.0

    def estimate_now(self) -> StateEstimate:
        velocity = np.array([*(self.velocity[:2] + self.velocity_offset), -self.velocity[2]])
        return StateEstimate(
            time_us=self.now_us,
            velocity_ned_mps=velocity,
            height_m=self.height_m,
            climb_rate_mps=float(self.velocity[2]),
            position_ne_m=self.position.copy(),
            healthy=self.healthy,
            source="fake",
        )

    def inputs(self) -> VehicleInputs:
        return VehicleInputs(
            self.now_us,
            self.estimate_now(),
            self.height_m,
            float(self.velocity[2]),
            self.landed,
            self.uplink_age_s,
        )

    # --- MissionVehicle ---

    @property
    def mode(self) -> FlightMode:
        return self.modes.mode

    @property
    def estimate(self) -> StateEstimate:
        return self.estimate_now()

    def fly(self, command: Command) -> CommandResult:
        self.given.append((self.now_us, command))
        if type(command) in self.refuse:
            return CommandResult.refused(self.refuse[type(command)], Refusal.NO_USABLE_ESTIMATE)
        return self.modes.handle(command, self.inputs())

    # --- the world ---

    def operator(self, command: Command) -> CommandResult:
        """A command from the operator (not the executor)."""
        return self.modes.handle(command, self.inputs())

    def physics(self) -> None:
        output = self.modes.step(self.inputs())
        dt = DT_US / 1e6
        control = output.control
        target_v = np.zeros(3)
        if isinstance(control, TranslationSetpoint):
            target_v[:2] = control.velocity_ne_mps
            if control.position_ne_m is not None:
                target_v[:2] += (control.position_ne_m - self.position) / self.lag_s
            target_v[2] = control.climb_rate_mps
            if control.height_m is not None:
                target_v[2] += (control.height_m - self.height_m) / self.lag_s
        elif isinstance(control, AttitudeSetpoint) and control.climb_rate_mps is not None:
            target_v[2] = control.climb_rate_mps
        self.velocity += (target_v - self.velocity) * min(1.0, dt / self.lag_s)
        self.position = self.position + self.velocity[:2] * dt
        self.height_m = max(RESTING_M, self.height_m + self.velocity[2] * dt)
        if self.height_m <= RESTING_M:
            self.velocity[2] = min(0.0, self.velocity[2])
        self.now_us += DT_US
