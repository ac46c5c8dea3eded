"""The flight-mode state machine with its failsafes (docs/architecture.md section 6, paper section 6.1).

One pure class, stepped with time: operator commands go in through :meth:`ModeMachine.handle`, which
answers each with a :class:`CommandResult`; :meth:`ModeMachine.step` runs the failsafes, the
automatic transitions and the references of the active mode, and says what the controller must fly.

::

    DISARMED --Arm (landed)--> IDLE --Takeoff(h)--> TAKEOFF --h reached--> HOVER
    HOVER <--SetVelocity / SetPosition / Hover--> VELOCITY, POSITION
    any airborne mode --Land--> LAND --touchdown--> DISARMED
    any airborne mode --SetMode(MANUAL)--> MANUAL --SetMode(HOVER) or an autonomous command--> ...
    any airborne mode --EmergencyLand, link lost 5 s, estimate lost 5 s, no IMU left--> EMERGENCY_LAND
    any airborne mode but the landings --an IMU failed--> LAND
    EMERGENCY_LAND --touchdown--> DISARMED
    IDLE --Disarm or 10 s without take-off--> DISARMED;   any mode --Disarm(force)--> DISARMED (kill)

The link-loss failsafe (paper 6.1: "if the communication link is lost for more than 5 seconds, then,
the emergency landing procedure is automatically activated") acts in every airborne mode, take-off and
manual flight included, and stays in force after the link returns until the operator sends a command.

Losing the state estimate (the vision estimator's flow stops: camera covered, ground without texture, or
the radio that carries the flow cut) does not land the vehicle at once. The autonomous modes fly blind:
level attitude, height held on the barometer-inertial filter (TAKEOFF keeps climbing to its height,
LAND keeps descending), the mode and its references kept, so that the mode resumes where it was when the
estimate returns. Only when the estimate stays unusable for ``estimator_loss_timeout_s`` (5 s, the same
grace as the link's: a radio outage the link-loss failsafe rides through does not land the vehicle
through the flow it carried) does EMERGENCY_LAND follow; LAND simply goes on down.

An IMU failure (:mod:`onboard.health`) lands the vehicle: while an IMU is left, the node flies on it
and the mode machine enters LAND (on the estimate, position held), as one more failure would leave
nothing to fly on; when none is left, EMERGENCY_LAND, which the node then flies without attitude
sensing. Each new failure acts once; the operator may take over again with a command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from onboard.control.controller import (
    AttitudeSetpoint,
    ControlCommand,
    ControllerParams,
    MotorsIdle,
    MotorsOff,
    TranslationSetpoint,
)
from onboard.estimation.estimate import StateEstimate
from onboard.modes.commands import (
    Arm,
    Command,
    CommandResult,
    Disarm,
    EmergencyLand,
    Hover,
    Land,
    ManualInput,
    Refusal,
    SetMode,
    SetPosition,
    SetVelocity,
    Takeoff,
)
from onboard.modes.events import ModeEvent, ModeEventKind
from protocol.conventions import us_to_seconds
from protocol.flight_modes import FlightMode
from protocol.geometry.rotations import euler_321_from_matrix, wrap_pi

FlightEstimate = Literal["main", "baro_inertial"]

#: Modes flown on the main (vision) estimate's translational state.
_AUTONOMOUS_AIRBORNE = (
    FlightMode.TAKEOFF,
    FlightMode.HOVER,
    FlightMode.VELOCITY,
    FlightMode.POSITION,
    FlightMode.LAND,
)
#: The kind of control each mode produces; the controller is reset when it changes.
_CONTROL_KIND = {
    FlightMode.DISARMED: "off",
    FlightMode.IDLE: "idle",
    FlightMode.TAKEOFF: "translation",
    FlightMode.HOVER: "translation",
    FlightMode.VELOCITY: "translation",
    FlightMode.POSITION: "translation",
    FlightMode.LAND: "translation",
    FlightMode.MANUAL: "attitude",
    FlightMode.EMERGENCY_LAND: "attitude",
}


@dataclass(frozen=True)
class ModeParams:
    """Rates, timeouts and limits of :class:`ModeMachine`.

    Attributes:
        takeoff_climb_rate_mps: rate at which the take-off reference rises [m/s] (0.5: gentle enough
            for the vision estimator to follow the height change).
        takeoff_reached_tolerance_m: height error under which the take-off is complete [m].
        takeoff_decel_mps2: the take-off reference speeds up and slows down at this rate (a
            trapezoidal profile, so the climb starts and ends without a jolt or overshoot) [m/s^2].
        takeoff_max_lead_m: how far the take-off reference may run ahead of the estimated height [m]
            (it waits while the vehicle is still spinning up on the ground instead of winding up).
        land_fast_descent_mps: descent rate of LAND above ``land_slow_below_m`` [m/s].
        land_slow_descent_mps: descent rate of LAND below it [m/s] (0.25: a soft touchdown).
        land_slow_below_m: height under which LAND slows down [m].
        emergency_descent_mps: descent rate of EMERGENCY_LAND [m/s] (0.4: the barometer-inertial
            climb rate is good to about 0.1 m/s, so the touchdown stays under 0.5 m/s).
        idle_disarm_timeout_s: armed on the ground for this long without a take-off -> disarm [s].
        link_loss_timeout_s: no valid uplink for this long in the air -> EMERGENCY_LAND [s]
            (5.0, paper 6.1).
        estimator_loss_timeout_s: an unusable state estimate for this long in TAKEOFF, HOVER, VELOCITY
            or POSITION -> EMERGENCY_LAND [s] (5.0, as the link's; meanwhile the mode flies blind: level,
            height held on the barometer).
        blind_height_gain_per_s: gain from height error to climb rate while flying blind [1/s].
        approach_speed_mps: speed at which the POSITION reference moves to the target [m/s].
        approach_yaw_rate_radps: rate at which the POSITION heading reference turns [rad/s].
        hover_uses_position: True: HOVER, TAKEOFF and LAND hold the horizontal position captured on
            entry when the estimate has one (the paper's position-based hover, 6.3); False: they hold
            zero velocity (the paper's velocity-based hover, 6.2).
        manual_max_tilt_rad: roll/pitch at full stick [rad].
        manual_max_yaw_rate_radps: yaw rate at full stick [rad/s].
        manual_max_thrust_per_hover: thrust at the top of the thrust stick, in hover thrusts (2: 2 m g,
            a brisk but controllable climb; the rest up to the rotors' full thrust is left to the
            controller). The bottom of the stick is the rotor idle and its centre the hover thrust, both
            the vehicle's (:class:`ThrustStick`).
    """

    takeoff_climb_rate_mps: float = 0.5
    takeoff_reached_tolerance_m: float = 0.1
    takeoff_decel_mps2: float = 0.4
    takeoff_max_lead_m: float = 0.15
    land_fast_descent_mps: float = 0.5
    land_slow_descent_mps: float = 0.25
    land_slow_below_m: float = 1.0
    emergency_descent_mps: float = 0.4
    idle_disarm_timeout_s: float = 10.0
    link_loss_timeout_s: float = 5.0
    estimator_loss_timeout_s: float = 5.0
    blind_height_gain_per_s: float = 1.0
    approach_speed_mps: float = 1.0
    approach_yaw_rate_radps: float = 0.8
    hover_uses_position: bool = True
    manual_max_tilt_rad: float = 0.35
    manual_max_yaw_rate_radps: float = 1.5
    manual_max_thrust_per_hover: float = 2.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if name == "hover_uses_position":
                continue
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if self.manual_max_tilt_rad >= math.pi / 2:
            raise ValueError(f"manual_max_tilt_rad must be below pi/2, got {self.manual_max_tilt_rad}")
        if not self.manual_max_thrust_per_hover > 1.0:
            raise ValueError(
                f"manual_max_thrust_per_hover must be above 1 (more than the hover thrust), "
                f"got {self.manual_max_thrust_per_hover}"
            )


@dataclass(frozen=True)
class ThrustStick:
    """The pilot's thrust stick in newtons: the rotor idle at the bottom, the hover thrust at the
    centre, ``max_n`` at the top.

    Attributes:
        min_n: thrust at the bottom of the stick [N].
        hover_n: thrust at its centre [N], m g.
        max_n: thrust at its top [N].
    """

    min_n: float
    hover_n: float
    max_n: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_n) and 0.0 <= self.min_n < self.hover_n < self.max_n):
            raise ValueError(
                f"the thrust stick needs 0 <= min_n < hover_n < max_n, got {self.min_n}, {self.hover_n}, "
                f"{self.max_n} N"
            )

    @classmethod
    def of(cls, vehicle: ControllerParams, modes: ModeParams) -> ThrustStick:
        """The stick of ``vehicle`` (its rotor idle and hover thrust, m g) with the top of ``modes``."""
        hover_n = vehicle.hover_thrust_n
        return cls(vehicle.min_thrust_n, hover_n, modes.manual_max_thrust_per_hover * hover_n)

    def thrust_n(self, stick: float) -> float:
        """Thrust for a thrust stick in [0, 1]: linear from min to hover on the lower half, from hover
        to max on the upper half, so that the centre is always the hover thrust [N]."""
        if stick <= 0.5:
            return self.min_n + (self.hover_n - self.min_n) * stick / 0.5
        return self.hover_n + (self.max_n - self.hover_n) * (stick - 0.5) / 0.5


@dataclass
class VehicleInputs:
    """What the mode machine reads each step.

    Attributes:
        now_us: the time [us]; never goes back.
        estimate: the main state estimate.
        baro_height_m: height from the barometer-inertial filter [m] (NaN when unknown).
        baro_climb_rate_mps: climb rate from the barometer-inertial filter, up positive [m/s].
        landed: the land detector's verdict.
        uplink_age_s: seconds since the last valid uplink message (the link monitor); inf before any.
        imu_failures: IMUs failed since the start (:class:`onboard.health.imu_selector.ImuSelector`).
        imu_left: an IMU is left to fly on.
    """

    now_us: int
    estimate: StateEstimate
    baro_height_m: float
    baro_climb_rate_mps: float
    landed: bool
    uplink_age_s: float
    imu_failures: int = 0
    imu_left: bool = True


@dataclass
class ModeOutput:
    """The result of one step.

    Attributes:
        mode: the active mode after the step.
        armed: True unless DISARMED.
        control: what the controller flies this period.
        flight_estimate: the estimate the controller must read: "main", or "baro_inertial" for
            EMERGENCY_LAND and blind flight, whose vertical channel flies on the barometer-inertial
            filter.
        events: what happened since the last step (mode changes, failsafes, blind flight), in order.
        reset_controller: True when the controller must forget its integrators and held heading
            (on arming, on take-off and when the kind of control changes).
    """

    mode: FlightMode
    armed: bool
    control: ControlCommand
    flight_estimate: FlightEstimate
    events: list[ModeEvent] = field(default_factory=list)
    reset_controller: bool = False


def _estimate_flyable(estimate: StateEstimate) -> bool:
    """The main estimate can be flown on: healthy, with a velocity and a height."""
    return estimate.healthy and estimate.has_velocity and estimate.has_height


def _move_toward(
    current: npt.NDArray[np.float64], target: npt.NDArray[np.float64], max_step: float
) -> npt.NDArray[np.float64]:
    """``current`` moved toward ``target`` by at most ``max_step`` (Euclidean)."""
    offset = target - current
    distance = float(np.linalg.norm(offset))
    if distance <= max_step:
        return target.copy()
    return current + offset * (max_step / distance)


class ModeMachine:
    """The flight modes, the operator commands and the failsafes.

    Args:
        params: rates, timeouts and limits.
        vehicle: the vehicle as the controller knows it (its mass, hence the hover thrust at the centre
            of the pilot's thrust stick, and its rotor idle at the bottom).

    Attributes:
        params: rates, timeouts and limits.
        thrust_stick: the pilot's thrust stick in newtons.
        mode: the active flight mode.
        armed: True unless DISARMED (derived from the mode).
    """

    def __init__(self, params: ModeParams | None = None, vehicle: ControllerParams | None = None) -> None:
        self.params = params or ModeParams()
        self.thrust_stick = ThrustStick.of(vehicle or ControllerParams(), self.params)
        self.mode = FlightMode.DISARMED
        self._latest_us: int | None = None
        self._last_step_us: int | None = None
        self._mode_entered_us = 0
        self._pending_events: list[ModeEvent] = []
        self._pending_reset = False
        self._unflyable_since_us: int | None = None
        self._blind = False
        self._blind_height_m = 0.0
        self._link_failsafe_active = False
        self._imu_failures_seen = 0
        # References of the active mode (which of them are used depends on the mode).
        self._hold_position_ne: np.ndarray | None = None
        # The latest setpoint of _translation, with what it was made from (the position by identity:
        # the hold position is replaced, never changed).
        self._held_setpoint: tuple[np.ndarray | None, float | None, float, TranslationSetpoint] | None = None
        self._height_ref_m = 0.0
        self._takeoff_height_m = 0.0
        self._takeoff_climb_mps = 0.0
        self._velocity_ne_mps = np.zeros(2)
        self._climb_rate_mps = 0.0
        self._yaw_rate_radps = 0.0
        self._position_ref = np.zeros(3)  # north, east, height [m]
        self._position_target = np.zeros(3)
        self._yaw_ref_rad: float | None = None
        self._yaw_target_rad: float | None = None
        self._sticks = ManualInput(0.0, 0.0, 0.0, 0.5)

    @property
    def armed(self) -> bool:
        return self.mode != FlightMode.DISARMED

    # --- commands ---------------------------------------------------------------------------------

    def handle(self, command: Command, inputs: VehicleInputs) -> CommandResult:
        """Carry out an operator command, or refuse it with the reason."""
        self._check_time(inputs.now_us)
        match command:
            case Arm():
                return self._arm(inputs)
            case Disarm(force=force):
                return self._disarm(force, inputs)
            case Takeoff():
                return self._takeoff(command, inputs)
            case Land():
                return self._land(inputs)
            case Hover():
                return self._hover(inputs)
            case SetVelocity():
                return self._set_velocity(command, inputs)
            case SetPosition():
                return self._set_position(command, inputs)
            case SetMode(mode=mode):
                return self._set_mode(mode, inputs)
            case ManualInput():
                if self.mode != FlightMode.MANUAL:
                    return CommandResult.refused("stick input", Refusal.NOT_IN_MANUAL)
                self._sticks = command
                return CommandResult(True, "stick input")
            case EmergencyLand():
                if not self.mode.airborne:
                    return CommandResult.refused("emergency landing", Refusal.ON_THE_GROUND)
                if self.mode != FlightMode.EMERGENCY_LAND:
                    self._enter(FlightMode.EMERGENCY_LAND, inputs, ModeEventKind.COMMANDED)
                return CommandResult(True, "emergency landing")
        raise TypeError(f"unknown command {command!r}")

    def _arm(self, inputs: VehicleInputs) -> CommandResult:
        if self.mode.airborne:
            return CommandResult.refused("arm", Refusal.AIRBORNE)
        if self.armed:
            return CommandResult(True, "already armed")
        if not inputs.landed:
            return CommandResult.refused("arm", Refusal.NOT_LANDED)
        self._enter(FlightMode.IDLE, inputs, ModeEventKind.ARMED)
        return CommandResult(True, "armed")

    def _disarm(self, force: bool, inputs: VehicleInputs) -> CommandResult:
        if not self.armed:
            return CommandResult(True, "already disarmed")
        if self.mode.airborne and not force:
            return CommandResult.refused("disarm", Refusal.LAND_FIRST)
        kind = ModeEventKind.MOTORS_KILLED if self.mode.airborne else ModeEventKind.DISARMED
        self._enter(FlightMode.DISARMED, inputs, kind)
        return CommandResult(True, kind.value)

    def _takeoff(self, command: Takeoff, inputs: VehicleInputs) -> CommandResult:
        if not self.armed:
            return CommandResult.refused("take-off", Refusal.ARM_FIRST)
        if self.mode.airborne:
            return CommandResult.refused("take-off", Refusal.ALREADY_AIRBORNE)
        if not _estimate_flyable(inputs.estimate):
            return CommandResult.refused("take-off", Refusal.NO_USABLE_ESTIMATE)
        estimate = inputs.estimate
        self._takeoff_height_m = command.height_m
        self._takeoff_climb_mps = 0.0
        self._height_ref_m = max(0.0, estimate.height_m)
        self._hold_position_ne = self._position_to_hold(estimate)
        self._enter(FlightMode.TAKEOFF, inputs, ModeEventKind.TAKEOFF_STARTED, height_m=command.height_m)
        return CommandResult(True, f"taking off to {command.height_m:.2f} m")

    def _land(self, inputs: VehicleInputs) -> CommandResult:
        if not self.mode.airborne:
            return CommandResult.refused("land", Refusal.ON_THE_GROUND)
        if self.mode == FlightMode.LAND:
            return CommandResult(True, "already landing")
        # Without a usable estimate LAND still works: it descends level on the barometer (blind flight).
        self._hold_position_ne = self._position_to_hold(inputs.estimate)
        self._enter(FlightMode.LAND, inputs, ModeEventKind.COMMANDED)
        return CommandResult(True, "landing")

    def _hover(self, inputs: VehicleInputs) -> CommandResult:
        refusal = self._autonomous_refusal("hover", inputs)
        if refusal:
            return refusal
        if self.mode == FlightMode.HOVER:
            return CommandResult(True, "already hovering")
        self._hold_position_ne = self._position_to_hold(inputs.estimate)
        self._height_ref_m = inputs.estimate.height_m
        self._enter(FlightMode.HOVER, inputs, ModeEventKind.COMMANDED)
        return CommandResult(True, "hovering")

    def _set_velocity(self, command: SetVelocity, inputs: VehicleInputs) -> CommandResult:
        refusal = self._autonomous_refusal("velocity command", inputs)
        if refusal:
            return refusal
        if self.mode != FlightMode.VELOCITY:
            self._height_ref_m = inputs.estimate.height_m
            self._enter(FlightMode.VELOCITY, inputs, ModeEventKind.VELOCITY_REFERENCE)
        self._velocity_ne_mps = np.array(command.velocity_ne_mps)
        self._climb_rate_mps = command.climb_rate_mps
        self._yaw_rate_radps = command.yaw_rate_radps
        return CommandResult(True, "velocity reference set")

    def _set_position(self, command: SetPosition, inputs: VehicleInputs) -> CommandResult:
        refusal = self._autonomous_refusal("position command", inputs)
        if refusal:
            return refusal
        estimate = inputs.estimate
        if not estimate.has_position:
            return CommandResult.refused("position command", Refusal.NO_HORIZONTAL_POSITION)
        if self.mode != FlightMode.POSITION:
            # The reference starts where the vehicle is, so that the approach speed limit holds.
            self._position_ref = np.array([*estimate.position_ne_m, estimate.height_m])
            self._yaw_ref_rad = euler_321_from_matrix(estimate.R_WB)[2]
            self._enter(FlightMode.POSITION, inputs, ModeEventKind.POSITION_REFERENCE)
        self._position_target = np.array([*command.position_ne_m, command.height_m])
        self._yaw_target_rad = command.yaw_rad
        return CommandResult(True, "position reference set")

    def _set_mode(self, mode: FlightMode, inputs: VehicleInputs) -> CommandResult:
        if mode == FlightMode.HOVER:
            return self._hover(inputs)
        if mode == FlightMode.LAND:
            return self._land(inputs)
        if mode == FlightMode.EMERGENCY_LAND:
            return self.handle(EmergencyLand(), inputs)
        if mode == FlightMode.MANUAL:
            if not self.mode.airborne:
                return CommandResult.refused("manual", Refusal.TAKE_OFF_FIRST)
            if self.mode != FlightMode.MANUAL:
                self._sticks = ManualInput(0.0, 0.0, 0.0, 0.5)  # neutral until the first stick input
                self._enter(FlightMode.MANUAL, inputs, ModeEventKind.PILOT_IN_CONTROL)
            return CommandResult(True, "manual control")
        instead = {
            FlightMode.DISARMED: "a disarm command",
            FlightMode.IDLE: "an arm command",
            FlightMode.TAKEOFF: "a take-off command",
            FlightMode.VELOCITY: "a velocity command",
            FlightMode.POSITION: "a position command",
        }[mode]
        return CommandResult.refused(f"mode {mode.name}", Refusal.NEEDS_ITS_OWN_COMMAND, instead)

    def _autonomous_refusal(self, what: str, inputs: VehicleInputs) -> CommandResult | None:
        if not self.mode.airborne:
            return CommandResult.refused(what, Refusal.TAKE_OFF_FIRST)
        if not _estimate_flyable(inputs.estimate):
            return CommandResult.refused(what, Refusal.NO_USABLE_ESTIMATE)
        return None

    def _position_to_hold(self, estimate: StateEstimate) -> np.ndarray | None:
        if self.params.hover_uses_position and estimate.has_position:
            return np.array(estimate.position_ne_m)
        return None

    # --- stepping ---------------------------------------------------------------------------------

    def step(self, inputs: VehicleInputs) -> ModeOutput:
        """Advance to ``inputs.now_us``: failsafes, automatic transitions, then the active mode's
        references."""
        self._check_time(inputs.now_us)
        dt_s = 0.0 if self._last_step_us is None else us_to_seconds(inputs.now_us - self._last_step_us)
        self._last_step_us = inputs.now_us
        p = self.params

        if _estimate_flyable(inputs.estimate):
            self._unflyable_since_us = None
        elif self._unflyable_since_us is None:
            self._unflyable_since_us = inputs.now_us

        # Touchdown comes first: a vehicle on the ground has nothing left to fail safe from. TAKEOFF
        # ignores it, as the land detector still says landed until the thrust rises above hover.
        if inputs.landed and self.mode in (FlightMode.LAND, FlightMode.EMERGENCY_LAND):
            self._enter(FlightMode.DISARMED, inputs, ModeEventKind.TOUCHDOWN)
        elif inputs.landed and self.mode.airborne and self.mode != FlightMode.TAKEOFF:
            self._enter(FlightMode.IDLE, inputs, ModeEventKind.TOUCHDOWN_MOTORS_IDLE)

        link_lost = inputs.uplink_age_s >= p.link_loss_timeout_s
        if self.mode.airborne and self.mode != FlightMode.EMERGENCY_LAND and link_lost:
            self._link_failsafe_active = True
            self._enter(
                FlightMode.EMERGENCY_LAND, inputs, ModeEventKind.LINK_LOST, timeout_s=p.link_loss_timeout_s
            )
        elif self.mode == FlightMode.EMERGENCY_LAND and self._link_failsafe_active and not link_lost:
            self._link_failsafe_active = False
            self._report(ModeEventKind.LINK_RESTORED, inputs)
        if (
            self.mode in _AUTONOMOUS_AIRBORNE
            and self.mode != FlightMode.LAND
            and self._unflyable_since_us is not None
            and us_to_seconds(inputs.now_us - self._unflyable_since_us) >= p.estimator_loss_timeout_s
        ):
            self._enter(
                FlightMode.EMERGENCY_LAND,
                inputs,
                ModeEventKind.ESTIMATE_LOST,
                timeout_s=p.estimator_loss_timeout_s,
            )

        self._imu_failsafe(inputs)

        if (
            self.mode == FlightMode.IDLE
            and us_to_seconds(inputs.now_us - self._mode_entered_us) >= p.idle_disarm_timeout_s
        ):
            self._enter(
                FlightMode.DISARMED, inputs, ModeEventKind.IDLE_TIMEOUT, timeout_s=p.idle_disarm_timeout_s
            )

        self._update_blind(inputs)
        control = self._control(inputs, dt_s)
        output = ModeOutput(
            mode=self.mode,
            armed=self.armed,
            control=control,
            flight_estimate="baro_inertial"
            if self.mode == FlightMode.EMERGENCY_LAND or self._blind
            else "main",
            events=self._pending_events,
            reset_controller=self._pending_reset,
        )
        self._pending_events = []
        self._pending_reset = False
        return output

    def _imu_failsafe(self, inputs: VehicleInputs) -> None:
        """Land on a new IMU failure in the air: LAND while an IMU is left, EMERGENCY_LAND when none is."""
        if inputs.imu_failures <= self._imu_failures_seen:
            return
        self._imu_failures_seen = inputs.imu_failures
        if not self.mode.airborne:
            return
        if not inputs.imu_left:
            if self.mode != FlightMode.EMERGENCY_LAND:
                self._enter(FlightMode.EMERGENCY_LAND, inputs, ModeEventKind.IMUS_LOST)
        elif self.mode not in (FlightMode.LAND, FlightMode.EMERGENCY_LAND):
            self._hold_position_ne = self._position_to_hold(inputs.estimate)
            self._enter(FlightMode.LAND, inputs, ModeEventKind.IMU_REDUNDANCY_LOST)

    def _update_blind(self, inputs: VehicleInputs) -> None:
        """Start or end blind flight on the estimate's loss and return, saying so."""
        blind = self.mode in _AUTONOMOUS_AIRBORNE and self._unflyable_since_us is not None
        if blind == self._blind:
            return
        self._blind = blind
        self._pending_reset = True
        if blind:
            self._blind_height_m = inputs.baro_height_m if math.isfinite(inputs.baro_height_m) else 0.0
            if self.mode == FlightMode.LAND:
                self._report(ModeEventKind.BLIND_LANDING, inputs)
            else:
                self._report(
                    ModeEventKind.BLIND_STARTED, inputs, timeout_s=self.params.estimator_loss_timeout_s
                )
        elif self._unflyable_since_us is None:  # not when the blind mode was left for another
            self._report(ModeEventKind.BLIND_ENDED, inputs)

    def _blind_control(self, inputs: VehicleInputs) -> AttitudeSetpoint:
        """Level attitude and a climb rate from the barometer-inertial height: TAKEOFF climbs on to its
        height, LAND descends at its rates, the others hold the height the estimate was lost at."""
        p = self.params
        height_m = inputs.baro_height_m
        if self.mode == FlightMode.LAND:
            fast = math.isfinite(height_m) and height_m > p.land_slow_below_m
            climb = -(p.land_fast_descent_mps if fast else p.land_slow_descent_mps)
            return AttitudeSetpoint(0.0, 0.0, 0.0, thrust_n=None, climb_rate_mps=climb)
        target_m = self._takeoff_height_m if self.mode == FlightMode.TAKEOFF else self._blind_height_m
        climb = 0.0
        if math.isfinite(height_m):
            climb = p.blind_height_gain_per_s * (target_m - height_m)
            climb = min(max(climb, -p.land_slow_descent_mps), p.takeoff_climb_rate_mps)
            if self.mode == FlightMode.TAKEOFF:
                # The take-off profile resumes from the height reached, not from where it was lost.
                self._height_ref_m = min(self._takeoff_height_m, max(self._height_ref_m, height_m))
                self._takeoff_climb_mps = 0.0
        return AttitudeSetpoint(0.0, 0.0, 0.0, thrust_n=None, climb_rate_mps=climb)

    def _control(self, inputs: VehicleInputs, dt_s: float) -> ControlCommand:
        """The active mode's setpoint, moving its references on by ``dt_s``."""
        p = self.params
        estimate = inputs.estimate
        if self._blind:
            return self._blind_control(inputs)
        if self.mode == FlightMode.TAKEOFF:
            setpoint = self._takeoff_control(inputs, dt_s)
            if setpoint is not None:
                return setpoint
            # The take-off height is reached: the mode is now HOVER.

        match self.mode:
            case FlightMode.DISARMED:
                return MotorsOff()
            case FlightMode.IDLE:
                return MotorsIdle()
            case FlightMode.HOVER:
                return self._translation(self._hold_position_ne, self._height_ref_m, 0.0)
            case FlightMode.VELOCITY:
                self._height_ref_m = max(0.0, self._height_ref_m + self._climb_rate_mps * dt_s)
                climb_ff = self._climb_rate_mps if self._height_ref_m > 0.0 else 0.0
                return TranslationSetpoint(
                    position_ne_m=None,
                    velocity_ne_mps=self._velocity_ne_mps,
                    height_m=self._height_ref_m,
                    climb_rate_mps=climb_ff,
                    yaw_rad=None,
                    yaw_rate_radps=self._yaw_rate_radps,
                )
            case FlightMode.POSITION:
                return self._position_control(dt_s)
            case FlightMode.LAND:
                height_m = estimate.height_m if estimate.has_height else inputs.baro_height_m
                fast = math.isfinite(height_m) and height_m > p.land_slow_below_m
                descent = p.land_fast_descent_mps if fast else p.land_slow_descent_mps
                return self._translation(self._hold_position_ne, None, -descent)
            case FlightMode.MANUAL:
                sticks = self._sticks
                return AttitudeSetpoint(
                    roll_rad=sticks.roll * p.manual_max_tilt_rad,
                    pitch_rad=-sticks.pitch * p.manual_max_tilt_rad,  # stick forward = nose down
                    yaw_rate_radps=sticks.yaw * p.manual_max_yaw_rate_radps,
                    thrust_n=self.thrust_stick.thrust_n(sticks.thrust),
                    climb_rate_mps=None,
                )
            case FlightMode.EMERGENCY_LAND:
                return AttitudeSetpoint(0.0, 0.0, 0.0, thrust_n=None, climb_rate_mps=-p.emergency_descent_mps)
        raise AssertionError(f"no control for {self.mode}")

    def _takeoff_control(self, inputs: VehicleInputs, dt_s: float) -> TranslationSetpoint | None:
        """Raise the height reference towards the target at the climb rate; switch to HOVER (and
        return None) once the reference is there and the vehicle within the tolerance of it."""
        p = self.params
        remaining_m = self._takeoff_height_m - self._height_ref_m
        # A trapezoidal climb: speed up at the take-off acceleration, climb at the climb rate, then a
        # constant deceleration onto the target (v = sqrt(2 a d)).
        rate = min(
            self._takeoff_climb_mps + p.takeoff_decel_mps2 * dt_s,
            p.takeoff_climb_rate_mps,
            math.sqrt(2.0 * p.takeoff_decel_mps2 * abs(remaining_m)),
        )
        max_step_m = rate * dt_s
        if abs(remaining_m) > max(max_step_m, 1e-3):
            step = math.copysign(max_step_m, remaining_m)
            height = inputs.estimate.height_m
            if math.isfinite(height) and step > 0:
                step = max(0.0, min(step, height + p.takeoff_max_lead_m - self._height_ref_m))
            self._height_ref_m += step
            climb = step / dt_s if dt_s > 0 else 0.0
            # The profile's own acceleration as feed-forward, so the climb loop does not lag the slow-down.
            accel_up = (climb - self._takeoff_climb_mps) / dt_s if dt_s > 0 else 0.0
            self._takeoff_climb_mps = climb
            return TranslationSetpoint(
                self._hold_position_ne,
                np.zeros(2),
                self._height_ref_m,
                climb,
                None,
                accel_ff_ned_mps2=np.array([0.0, 0.0, -accel_up]),
            )
        self._height_ref_m = self._takeoff_height_m
        if abs(inputs.estimate.height_m - self._takeoff_height_m) <= p.takeoff_reached_tolerance_m:
            self._enter(
                FlightMode.HOVER,
                inputs,
                ModeEventKind.TAKEOFF_HEIGHT_REACHED,
                height_m=self._takeoff_height_m,
            )
            return None
        return self._translation(self._hold_position_ne, self._height_ref_m, 0.0)

    def _translation(
        self, position_ne_m: np.ndarray | None, height_m: float | None, climb_ff_mps: float
    ) -> TranslationSetpoint:
        """A setpoint holding ``position_ne_m`` (or none) and ``height_m`` (or a climb rate), no
        horizontal velocity, the controller's heading: the same object as the previous step's while
        these stay (HOVER and LAND hold them for minutes). A setpoint is immutable, and making one,
        with the checks of its fields, costs more than the rest of a step."""
        held = self._held_setpoint
        if held is not None and held[0] is position_ne_m and held[1] == height_m and held[2] == climb_ff_mps:
            return held[3]
        setpoint = TranslationSetpoint(position_ne_m, np.zeros(2), height_m, climb_ff_mps, None)
        self._held_setpoint = (position_ne_m, height_m, climb_ff_mps, setpoint)
        return setpoint

    def _position_control(self, dt_s: float) -> TranslationSetpoint:
        """Move the reference straight to the target at the approach speed, with that velocity as the
        feed-forward, and turn the heading reference at the approach yaw rate."""
        p = self.params
        previous = self._position_ref
        self._position_ref = _move_toward(previous, self._position_target, p.approach_speed_mps * dt_s)
        velocity = (self._position_ref - previous) / dt_s if dt_s > 0 else np.zeros(3)
        yaw_rate = 0.0
        if self._yaw_target_rad is not None:
            assert self._yaw_ref_rad is not None, "the heading reference is set on entering POSITION"
            error = wrap_pi(self._yaw_target_rad - self._yaw_ref_rad)
            turn = float(np.clip(error, -p.approach_yaw_rate_radps * dt_s, p.approach_yaw_rate_radps * dt_s))
            self._yaw_ref_rad += turn
            yaw_rate = turn / dt_s if dt_s > 0 else 0.0
        return TranslationSetpoint(
            position_ne_m=self._position_ref[:2],
            velocity_ne_mps=velocity[:2],
            height_m=float(self._position_ref[2]),
            climb_rate_mps=float(velocity[2]),
            yaw_rad=None if self._yaw_target_rad is None else self._yaw_ref_rad,
            yaw_rate_radps=yaw_rate,
        )

    # --- helpers ----------------------------------------------------------------------------------

    def _enter(
        self,
        mode: FlightMode,
        inputs: VehicleInputs,
        why: ModeEventKind,
        height_m: float = math.nan,
        timeout_s: float = math.nan,
    ) -> None:
        """Switch to ``mode`` for the reason ``why`` (with its figures), record the event and flag a
        controller reset where one is due."""
        if mode != FlightMode.EMERGENCY_LAND:
            self._link_failsafe_active = False
        if _CONTROL_KIND[mode] != _CONTROL_KIND[self.mode] or mode == FlightMode.TAKEOFF:
            self._pending_reset = True
        self._pending_events.append(ModeEvent(why, inputs.now_us, mode, self.mode, height_m, timeout_s))
        self.mode = mode
        self._mode_entered_us = inputs.now_us

    def _report(self, kind: ModeEventKind, inputs: VehicleInputs, timeout_s: float = math.nan) -> None:
        """Record an event that leaves the mode as it is."""
        self._pending_events.append(ModeEvent(kind, inputs.now_us, self.mode, self.mode, timeout_s=timeout_s))

    def _check_time(self, now_us: int) -> None:
        if self._latest_us is not None and now_us < self._latest_us:
            raise ValueError(f"now_us went back from {self._latest_us} to {now_us}")
        self._latest_us = now_us
