"""The flight-mode state machine, transition by transition, stepping time forward as the vehicle would.

Each test tells its story in comments. The harness steps the machine at the controller's 50 Hz and
feeds it an estimate the test moves by hand (the machine only reads it), the land detector's verdict
and the uplink age of a link monitor that hears the ground station on every step unless the link is
cut.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from onboard.control.controller import (
    AttitudeSetpoint,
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
from onboard.modes.events import ModeEvent
from onboard.modes.events import ModeEventKind as Kind
from onboard.modes.machine import ModeMachine, ModeOutput, ModeParams, ThrustStick, VehicleInputs
from protocol.flight_modes import FlightMode

PERIOD_US = 20_000
HOVER_THRUST_N = 0.65 * 9.80665


def said(events: list[ModeEvent]) -> list[tuple[Kind, FlightMode]]:
    """What the events say happened: each one's kind, and the mode it entered or left as it was."""
    return [(event.kind, event.mode) for event in events]


class Flight:
    """The machine with the world around it, stepped at 50 Hz."""

    def __init__(self, params: ModeParams | None = None, vehicle: ControllerParams | None = None) -> None:
        self.machine = ModeMachine(params, vehicle)
        self.now_us = 0
        self.estimate = StateEstimate(
            R_WB=np.eye(3),
            velocity_ned_mps=np.zeros(3),
            height_m=0.05,
            climb_rate_mps=0.0,
            position_ne_m=np.array([2.0, -1.0]),
            source="test",
            healthy=True,
        )
        self.landed = True
        self.link_up = True
        self.last_uplink_us: int | None = None
        self.events: list[ModeEvent] = []
        self.output: ModeOutput | None = None

    @property
    def mode(self) -> FlightMode:
        return self.machine.mode

    def inputs(self) -> VehicleInputs:
        age_s = math.inf if self.last_uplink_us is None else (self.now_us - self.last_uplink_us) / 1e6
        return VehicleInputs(
            now_us=self.now_us,
            estimate=self.estimate,
            baro_height_m=self.estimate.height_m,
            baro_climb_rate_mps=self.estimate.climb_rate_mps,
            landed=self.landed,
            uplink_age_s=age_s,
        )

    def send(self, command: Command) -> CommandResult:
        """A command arrives over the uplink."""
        self.last_uplink_us = self.now_us
        return self.machine.handle(command, self.inputs())

    def step(self) -> ModeOutput:
        self.now_us += PERIOD_US
        if self.link_up:
            self.last_uplink_us = self.now_us  # the heartbeat
        self.output = self.machine.step(self.inputs())
        self.events += self.output.events
        return self.output

    def run(self, seconds: float) -> ModeOutput:
        for _ in range(round(seconds * 1e6 / PERIOD_US)):
            self.step()
        assert self.output is not None, f"{seconds} s is shorter than one step and none was taken before"
        return self.output

    def set_height(self, height_m: float) -> None:
        self.estimate.height_m = height_m

    def take_off_to_hover(self, height_m: float = 1.5) -> None:
        assert self.send(Arm()).accepted
        self.step()
        assert self.send(Takeoff(height_m)).accepted
        self.step()
        self.landed = False  # the thrust rose above hover
        self.set_height(height_m)  # the climb, done by hand
        self.run(6.0)
        assert self.mode == FlightMode.HOVER
        self.events.clear()


def translation(output: ModeOutput) -> TranslationSetpoint:
    """The output's control, which the test's mode flies on a translation setpoint."""
    control = output.control
    assert isinstance(control, TranslationSetpoint), f"{output.mode.name} flies {control}"
    return control


def attitude(output: ModeOutput) -> AttitudeSetpoint:
    """The output's control, which the test's mode (manual, emergency landing, blind) flies on attitude."""
    control = output.control
    assert isinstance(control, AttitudeSetpoint), f"{output.mode.name} flies {control}"
    return control


def reference_height_m(output: ModeOutput) -> float:
    """The height reference of a translation setpoint that holds one (take-off, hover, position) [m]."""
    height_m = translation(output).height_m
    assert height_m is not None, f"{output.mode.name} flies no height reference"
    return height_m


def position_reference_ne_m(setpoint: TranslationSetpoint) -> np.ndarray:
    """The (2,) north/east position reference of a setpoint that holds one [m]."""
    assert setpoint.position_ne_m is not None, f"{setpoint} holds no position"
    return setpoint.position_ne_m


def flight_in(mode: FlightMode) -> Flight:
    """A flight brought into ``mode`` (airborne modes only) by the commands an operator would send."""
    flight = Flight()
    if mode == FlightMode.TAKEOFF:
        flight.send(Arm())
        flight.step()
        flight.send(Takeoff(3.0))
        flight.step()
        flight.landed = False
        flight.set_height(0.5)
    else:
        flight.take_off_to_hover()
        command = {
            FlightMode.HOVER: None,
            FlightMode.VELOCITY: SetVelocity(np.array([1.0, 0.0])),
            FlightMode.POSITION: SetPosition(np.array([10.0, 0.0]), 2.0),
            FlightMode.LAND: Land(),
            FlightMode.MANUAL: SetMode(FlightMode.MANUAL),
            FlightMode.EMERGENCY_LAND: EmergencyLand(),
        }[mode]
        if command is not None:
            assert flight.send(command).accepted
        flight.step()
    assert flight.mode == mode
    flight.events.clear()
    return flight


# --- arming, take-off, idle ---------------------------------------------------------------------------


def test_starts_disarmed_with_motors_off() -> None:
    flight = Flight()
    output = flight.step()
    assert output.mode == FlightMode.DISARMED and not output.armed
    assert isinstance(output.control, MotorsOff)


def test_arm_on_the_ground_goes_to_idle_with_motors_idle_and_a_controller_reset() -> None:
    flight = Flight()
    result = flight.send(Arm())
    assert result.accepted
    output = flight.step()
    assert output.mode == FlightMode.IDLE and output.armed
    assert isinstance(output.control, MotorsIdle)
    assert output.reset_controller
    assert said(output.events) == [(Kind.ARMED, FlightMode.IDLE)]
    assert not flight.step().reset_controller  # only once


def test_arm_refused_when_not_landed() -> None:
    flight = Flight()
    flight.landed = False
    result = flight.send(Arm())
    assert not result.accepted and result.refusal is Refusal.NOT_LANDED
    assert flight.mode == FlightMode.DISARMED


def test_arm_refused_while_airborne() -> None:
    flight = flight_in(FlightMode.HOVER)
    assert flight.send(Arm()).refusal is Refusal.AIRBORNE


def test_takeoff_refused_while_disarmed() -> None:
    flight = Flight()
    result = flight.send(Takeoff(1.5))
    assert not result.accepted and result.refusal is Refusal.ARM_FIRST


def test_takeoff_refused_while_airborne() -> None:
    flight = flight_in(FlightMode.HOVER)
    result = flight.send(Takeoff(3.0))
    assert not result.accepted and result.refusal is Refusal.ALREADY_AIRBORNE
    assert flight.mode == FlightMode.HOVER


def test_takeoff_refused_without_a_usable_estimate() -> None:
    flight = Flight()
    flight.send(Arm())
    flight.estimate.healthy = False
    result = flight.send(Takeoff(1.5))
    assert not result.accepted and result.refusal is Refusal.NO_USABLE_ESTIMATE


def test_takeoff_climbs_at_the_climb_rate_holding_the_takeoff_position_then_hovers() -> None:
    flight = Flight()
    flight.send(Arm())
    flight.step()
    result = flight.send(Takeoff(1.5))
    assert result.accepted and result.reason == "taking off to 1.50 m"
    output = flight.step()
    assert output.mode == FlightMode.TAKEOFF and output.reset_controller
    assert said(output.events) == [(Kind.TAKEOFF_STARTED, FlightMode.TAKEOFF)]
    assert output.events[0].height_m == 1.5 and output.events[0].previous == FlightMode.IDLE
    # While the rotors spin up the vehicle is still on the ground at 0.05 m: the reference waits
    # no more than the maximum lead above it instead of running away.
    output = flight.run(1.0)
    lead = ModeParams().takeoff_max_lead_m
    assert translation(output).height_m == pytest.approx(0.05 + lead)
    flight.landed = False
    # Once it climbs with the reference, the climb speeds up at the take-off acceleration...
    accel = ModeParams().takeoff_decel_mps2
    for _ in range(25):
        flight.set_height(reference_height_m(output))
        output = flight.step()
    setpoint = translation(output)
    assert setpoint.climb_rate_mps == pytest.approx(accel * 0.02 * 25)
    assert setpoint.accel_ff_ned_mps2[2] == pytest.approx(-accel)
    # ... to the climb rate, and holds it.
    for _ in range(50):
        flight.set_height(reference_height_m(output))
        output = flight.step()
    setpoint = translation(output)
    assert setpoint.climb_rate_mps == pytest.approx(0.5)
    assert setpoint.accel_ff_ned_mps2[2] == pytest.approx(0.0)
    np.testing.assert_array_equal(setpoint.position_ne_m, [2.0, -1.0])
    np.testing.assert_array_equal(setpoint.velocity_ne_mps, [0.0, 0.0])
    # Approaching the target the climb slows at the deceleration: v = sqrt(2 a d).
    flight.set_height(1.4)
    for _ in range(200):
        output = flight.step()
        if reference_height_m(output) > 1.5 - 0.05:
            break
    remaining = 1.5 - reference_height_m(output)
    expected_rate = np.sqrt(2 * ModeParams().takeoff_decel_mps2 * remaining)
    assert translation(output).climb_rate_mps == pytest.approx(expected_rate, abs=0.03)
    # The reference reaches 1.5 m; the vehicle lags behind (but within the lead), so the take-off
    # goes on.
    flight.set_height(1.4)
    output = flight.run(3.0)
    assert output.mode == FlightMode.TAKEOFF
    setpoint = translation(output)
    assert setpoint.height_m == 1.5 and setpoint.climb_rate_mps == 0.0
    # Within the tolerance of the target: hover there.
    flight.set_height(1.45)
    output = flight.step()
    assert output.mode == FlightMode.HOVER
    assert said(output.events) == [(Kind.TAKEOFF_HEIGHT_REACHED, FlightMode.HOVER)]
    assert output.events[0].height_m == 1.5
    assert not output.reset_controller  # the same kind of control: keep the integrators
    setpoint = translation(output)
    assert setpoint.height_m == 1.5
    np.testing.assert_array_equal(setpoint.position_ne_m, [2.0, -1.0])


def test_idle_disarms_after_10_s_without_takeoff() -> None:
    flight = Flight()
    flight.send(Arm())
    flight.run(10.0 - 0.02)
    assert flight.mode == FlightMode.IDLE
    output = flight.step()  # 10 s after arming
    assert output.mode == FlightMode.DISARMED
    assert said(output.events) == [(Kind.IDLE_TIMEOUT, FlightMode.DISARMED)]
    assert output.events[0].timeout_s == 10.0 and output.events[0].time_us == flight.now_us


def test_disarm_on_the_ground() -> None:
    flight = Flight()
    flight.send(Arm())
    flight.step()
    result = flight.send(Disarm())
    assert result.accepted and result.reason == "disarmed"
    assert isinstance(flight.step().control, MotorsOff)
    assert flight.send(Disarm()).reason == "already disarmed"


def test_disarm_in_the_air_refused_unless_forced_which_kills_the_motors_at_once() -> None:
    flight = flight_in(FlightMode.HOVER)
    result = flight.send(Disarm())
    assert not result.accepted
    assert result.refusal is Refusal.LAND_FIRST
    assert flight.mode == FlightMode.HOVER
    result = flight.send(Disarm(force=True))
    assert result.accepted and result.reason == "motors killed in the air"
    assert flight.machine.mode == FlightMode.DISARMED and not flight.machine.armed
    output = flight.step()
    assert isinstance(output.control, MotorsOff)
    assert said(output.events) == [(Kind.MOTORS_KILLED, FlightMode.DISARMED)]


# --- refusals on the ground ---------------------------------------------------------------------------


@pytest.mark.parametrize("armed", [False, True])
@pytest.mark.parametrize(
    "command, refusal",
    [
        (Land(), Refusal.ON_THE_GROUND),
        (Hover(), Refusal.TAKE_OFF_FIRST),
        (SetMode(FlightMode.HOVER), Refusal.TAKE_OFF_FIRST),
        (SetVelocity(np.array([1.0, 0.0])), Refusal.TAKE_OFF_FIRST),
        (SetPosition(np.array([1.0, 0.0]), 1.0), Refusal.TAKE_OFF_FIRST),
        (SetMode(FlightMode.MANUAL), Refusal.TAKE_OFF_FIRST),
        (EmergencyLand(), Refusal.ON_THE_GROUND),
        (ManualInput(0.0, 0.0, 0.0, 0.9), Refusal.NOT_IN_MANUAL),
    ],
)
def test_flight_commands_refused_on_the_ground(armed: bool, command: Command, refusal: Refusal) -> None:
    flight = Flight()
    if armed:
        flight.send(Arm())
    mode_before = flight.mode
    result = flight.send(command)
    assert not result.accepted
    assert result.refusal is refusal
    assert flight.mode == mode_before


@pytest.mark.parametrize(
    "mode, instead",
    [
        (FlightMode.TAKEOFF, "a take-off command"),
        (FlightMode.VELOCITY, "a velocity command"),
        (FlightMode.POSITION, "a position command"),
        (FlightMode.IDLE, "an arm command"),
        (FlightMode.DISARMED, "a disarm command"),
    ],
)
def test_modes_that_need_their_own_command_cannot_be_set(mode: FlightMode, instead: str) -> None:
    flight = flight_in(FlightMode.HOVER)
    result = flight.send(SetMode(mode))
    assert not result.accepted and result.refusal is Refusal.NEEDS_ITS_OWN_COMMAND
    # The operator reads which command to send.
    assert result.reason == f"mode {mode.name} refused: send {instead} instead"
    assert flight.mode == FlightMode.HOVER


# --- hover, velocity, position --------------------------------------------------------------------------


def test_velocity_mode_flies_the_reference_and_integrates_the_height_from_the_climb_rate() -> None:
    flight = flight_in(FlightMode.HOVER)
    result = flight.send(SetVelocity(np.array([1.0, -0.5]), climb_rate_mps=0.2, yaw_rate_radps=0.1))
    assert result.accepted
    output = flight.step()
    assert output.mode == FlightMode.VELOCITY
    assert said(output.events) == [(Kind.VELOCITY_REFERENCE, FlightMode.VELOCITY)]
    assert not output.reset_controller  # HOVER -> VELOCITY keeps the wind integrator
    output = flight.run(2.0)
    setpoint = translation(output)
    assert setpoint.position_ne_m is None
    np.testing.assert_array_equal(setpoint.velocity_ne_mps, [1.0, -0.5])
    assert setpoint.height_m == pytest.approx(1.5 + 0.2 * 2.02)
    assert setpoint.climb_rate_mps == 0.2
    assert setpoint.yaw_rate_radps == 0.1 and setpoint.yaw_rad is None
    # A new reference replaces the velocity but the height carries on from where it was.
    flight.send(SetVelocity(np.array([0.0, 0.0])))
    output = flight.step()
    assert translation(output).height_m == pytest.approx(1.5 + 0.2 * 2.02)
    assert output.events == []


@pytest.mark.parametrize("mode", [FlightMode.VELOCITY, FlightMode.POSITION])
def test_hover_brings_velocity_and_position_modes_back_holding_the_place_reached(mode: FlightMode) -> None:
    flight = flight_in(mode)
    flight.estimate.position_ne_m = np.array([5.0, 1.0])
    flight.set_height(1.7)
    result = flight.send(Hover())
    assert result.accepted and result.reason == "hovering"
    output = flight.step()
    assert output.mode == FlightMode.HOVER and said(output.events) == [(Kind.COMMANDED, FlightMode.HOVER)]
    assert output.events[0].previous == mode
    setpoint = translation(output)
    np.testing.assert_array_equal(setpoint.position_ne_m, [5.0, 1.0])
    assert setpoint.height_m == 1.7
    np.testing.assert_array_equal(setpoint.velocity_ne_mps, [0.0, 0.0])
    assert flight.send(Hover()).reason == "already hovering"


def test_velocity_based_hover_when_configured() -> None:
    # The paper's velocity-based hover (6.2): zero velocity, no position feedback.
    flight = Flight(ModeParams(hover_uses_position=False))
    flight.take_off_to_hover()
    setpoint = translation(flight.step())
    assert setpoint.position_ne_m is None
    np.testing.assert_array_equal(setpoint.velocity_ne_mps, [0.0, 0.0])
    assert setpoint.height_m == 1.5


def test_position_mode_approaches_at_the_speed_limit_then_holds_the_target() -> None:
    flight = flight_in(FlightMode.HOVER)  # at (2, -1), 1.5 m
    result = flight.send(SetPosition(np.array([2.0 + 3.0, -1.0 + 4.0]), 1.5, yaw_rad=1.0))
    assert result.accepted
    output = flight.step()
    assert said(output.events) == [(Kind.POSITION_REFERENCE, FlightMode.POSITION)]
    # 5 m away at 1 m/s: after 1 s the reference is 1 m along the line, moving at 1 m/s, and the
    # heading has turned at 0.8 rad/s towards 1 rad.
    setpoint = translation(flight.run(1.0 - 0.02))
    np.testing.assert_allclose(position_reference_ne_m(setpoint), [2.0 + 0.6, -1.0 + 0.8], atol=1e-9)
    np.testing.assert_allclose(setpoint.velocity_ne_mps, [0.6, 0.8], atol=1e-9)
    assert setpoint.height_m == pytest.approx(1.5) and setpoint.climb_rate_mps == pytest.approx(0.0)
    assert setpoint.yaw_rad == pytest.approx(0.8)
    assert setpoint.yaw_rate_radps == pytest.approx(0.8)
    # After 2 s: 2 m along, and the heading is there.
    setpoint = translation(flight.run(1.0))
    np.testing.assert_allclose(position_reference_ne_m(setpoint), [2.0 + 1.2, -1.0 + 1.6], atol=1e-9)
    assert setpoint.yaw_rad == pytest.approx(1.0) and setpoint.yaw_rate_radps == 0.0
    # After 5 s the reference sits on the target and stops.
    output = flight.run(3.5)
    setpoint = translation(output)
    np.testing.assert_allclose(position_reference_ne_m(setpoint), [5.0, 3.0])
    np.testing.assert_allclose(setpoint.velocity_ne_mps, [0.0, 0.0])
    assert setpoint.yaw_rad == pytest.approx(1.0)
    assert output.mode == FlightMode.POSITION


def test_position_reference_moves_in_height_at_the_same_speed_limit() -> None:
    flight = flight_in(FlightMode.HOVER)
    flight.send(SetPosition(np.array([2.0, -1.0]), 3.5))
    flight.step()
    setpoint = translation(flight.run(1.0))
    assert setpoint.height_m == pytest.approx(1.5 + 1.02)
    assert setpoint.climb_rate_mps == pytest.approx(1.0)
    np.testing.assert_allclose(position_reference_ne_m(setpoint), [2.0, -1.0])


def test_position_command_refused_without_a_position_estimate() -> None:
    flight = flight_in(FlightMode.HOVER)
    flight.estimate.position_ne_m = np.full(2, np.nan)
    result = flight.send(SetPosition(np.array([1.0, 0.0]), 1.0))
    assert not result.accepted and result.refusal is Refusal.NO_HORIZONTAL_POSITION


@pytest.mark.parametrize(
    "command, what",
    [
        (Hover(), "hover"),
        (SetVelocity(np.zeros(2)), "velocity command"),
        (SetPosition(np.zeros(2), 1.0), "position command"),
    ],
)
def test_autonomous_commands_refused_on_an_unusable_estimate(command: Command, what: str) -> None:
    flight = flight_in(FlightMode.MANUAL)
    flight.estimate.healthy = False
    result = flight.send(command)
    assert not result.accepted and result.refusal is Refusal.NO_USABLE_ESTIMATE
    assert result.reason.startswith(what)
    assert flight.mode == FlightMode.MANUAL


# --- landing --------------------------------------------------------------------------------------------


def test_land_descends_fast_then_slow_and_disarms_on_touchdown() -> None:
    flight = flight_in(FlightMode.HOVER)
    result = flight.send(Land())
    assert result.accepted and result.reason == "landing"
    output = flight.step()
    assert said(output.events) == [(Kind.COMMANDED, FlightMode.LAND)]
    # Above 1 m: 0.5 m/s down on climb-rate control, holding the place.
    setpoint = translation(output)
    assert setpoint.height_m is None and setpoint.climb_rate_mps == -0.5
    np.testing.assert_array_equal(setpoint.position_ne_m, [2.0, -1.0])
    assert flight.send(Land()).reason == "already landing"
    # Below 1 m: 0.25 m/s.
    flight.set_height(0.9)
    assert translation(flight.step()).climb_rate_mps == -0.25
    # The land detector confirms the touchdown: disarmed, motors off.
    flight.landed = True
    output = flight.step()
    assert output.mode == FlightMode.DISARMED and not output.armed
    assert isinstance(output.control, MotorsOff)
    assert said(output.events) == [(Kind.TOUCHDOWN, FlightMode.DISARMED)]


@pytest.mark.parametrize(
    "mode",
    [
        FlightMode.TAKEOFF,
        FlightMode.VELOCITY,
        FlightMode.POSITION,
        FlightMode.MANUAL,
        FlightMode.EMERGENCY_LAND,
    ],
)
def test_land_accepted_from_every_airborne_mode(mode: FlightMode) -> None:
    flight = flight_in(mode)
    assert flight.send(Land()).accepted
    assert flight.step().mode == FlightMode.LAND


def test_touchdown_in_velocity_mode_idles_the_motors_then_disarms_after_the_idle_timeout() -> None:
    # The operator flew the vehicle down onto the ground with a descent rate.
    flight = flight_in(FlightMode.VELOCITY)
    flight.landed = True
    output = flight.step()
    assert output.mode == FlightMode.IDLE and isinstance(output.control, MotorsIdle)
    assert said(output.events) == [(Kind.TOUCHDOWN_MOTORS_IDLE, FlightMode.IDLE)]
    assert output.events[0].previous == FlightMode.VELOCITY
    assert flight.run(10.0).mode == FlightMode.DISARMED


def test_takeoff_ignores_the_landed_verdict_until_airborne() -> None:
    # Right after the take-off command the detector still says landed: the take-off must go on.
    flight = Flight()
    flight.send(Arm())
    flight.step()
    flight.send(Takeoff(1.0))
    assert flight.run(0.5).mode == FlightMode.TAKEOFF


# --- manual ---------------------------------------------------------------------------------------------


def test_manual_takeover_and_back() -> None:
    flight = flight_in(FlightMode.HOVER)
    result = flight.send(SetMode(FlightMode.MANUAL))
    assert result.accepted and result.reason == "manual control"
    output = flight.step()
    assert output.mode == FlightMode.MANUAL and output.reset_controller
    assert said(output.events) == [(Kind.PILOT_IN_CONTROL, FlightMode.MANUAL)]
    assert output.flight_estimate == "main"
    # Until the first stick input: level, no yaw rate, hover thrust.
    setpoint = attitude(output)
    assert (setpoint.roll_rad, setpoint.pitch_rad, setpoint.yaw_rate_radps) == (0.0, 0.0, 0.0)
    assert setpoint.thrust_n == pytest.approx(HOVER_THRUST_N) and setpoint.climb_rate_mps is None
    # Full right, half forward, a quarter clockwise, top thrust.
    assert flight.send(ManualInput(roll=1.0, pitch=0.5, yaw=0.25, thrust=1.0)).accepted
    setpoint = attitude(flight.step())
    assert setpoint.roll_rad == pytest.approx(0.35)
    assert setpoint.pitch_rad == pytest.approx(-0.175)  # stick forward = nose down
    assert setpoint.yaw_rate_radps == pytest.approx(0.375)
    assert setpoint.thrust_n == pytest.approx(2 * HOVER_THRUST_N)
    flight.send(ManualInput(0.0, 0.0, 0.0, 0.0))
    assert attitude(flight.step()).thrust_n == pytest.approx(0.5)
    # The pilot hands back: hover where the vehicle is, with a fresh controller.
    assert flight.send(SetMode(FlightMode.HOVER)).accepted
    output = flight.step()
    assert output.mode == FlightMode.HOVER and output.reset_controller
    assert said(output.events) == [(Kind.COMMANDED, FlightMode.HOVER)]


def test_manual_sticks_are_neutral_again_on_the_next_takeover() -> None:
    flight = flight_in(FlightMode.MANUAL)
    flight.send(ManualInput(0.5, 0.5, 0.5, 0.8))
    flight.send(Hover())
    flight.step()
    flight.send(SetMode(FlightMode.MANUAL))
    setpoint = attitude(flight.step())
    assert (setpoint.roll_rad, setpoint.pitch_rad, setpoint.yaw_rate_radps) == (0.0, 0.0, 0.0)
    assert setpoint.thrust_n == pytest.approx(HOVER_THRUST_N)


def test_an_autonomous_command_takes_the_vehicle_out_of_manual() -> None:
    flight = flight_in(FlightMode.MANUAL)
    flight.send(SetVelocity(np.array([0.5, 0.0])))
    assert flight.step().mode == FlightMode.VELOCITY


# --- emergency landing and the failsafes ------------------------------------------------------------------


def test_emergency_land_command_levels_and_descends_on_the_baro_inertial_channel_then_disarms() -> None:
    flight = flight_in(FlightMode.POSITION)
    result = flight.send(EmergencyLand())
    assert result.accepted
    output = flight.step()
    assert output.mode == FlightMode.EMERGENCY_LAND
    assert said(output.events) == [(Kind.COMMANDED, FlightMode.EMERGENCY_LAND)]
    assert output.flight_estimate == "baro_inertial"
    assert output.reset_controller
    setpoint = attitude(output)
    assert (setpoint.roll_rad, setpoint.pitch_rad, setpoint.yaw_rate_radps) == (0.0, 0.0, 0.0)
    assert setpoint.thrust_n is None and setpoint.climb_rate_mps == -0.4
    flight.landed = True
    output = flight.step()
    assert said(output.events) == [(Kind.TOUCHDOWN, FlightMode.DISARMED)]


AIRBORNE_MODES = [
    FlightMode.TAKEOFF,
    FlightMode.HOVER,
    FlightMode.VELOCITY,
    FlightMode.POSITION,
    FlightMode.LAND,
    FlightMode.MANUAL,
]


@pytest.mark.parametrize("mode", AIRBORNE_MODES)
def test_link_loss_for_5_s_starts_an_emergency_landing_from_every_airborne_mode(mode: FlightMode) -> None:
    flight = flight_in(mode)
    # The radio goes silent. 4.9 s later nothing has happened yet...
    flight.link_up = False
    output = flight.run(4.9)
    assert output.mode == mode
    assert flight.events == []
    # ...and at 5.0 s the vehicle levels and lands on the barometer and the IMU.
    output = flight.run(0.1)
    assert output.mode == FlightMode.EMERGENCY_LAND
    assert output.flight_estimate == "baro_inertial"
    assert said(flight.events) == [(Kind.LINK_LOST, FlightMode.EMERGENCY_LAND)]
    assert flight.events[0].timeout_s == 5.0 and flight.events[0].previous == mode
    assert isinstance(output.control, AttitudeSetpoint) and output.control.climb_rate_mps == -0.4


def test_link_back_keeps_the_emergency_landing_until_the_operator_commands() -> None:
    flight = flight_in(FlightMode.VELOCITY)
    flight.link_up = False
    flight.run(6.0)
    assert flight.mode == FlightMode.EMERGENCY_LAND
    flight.events.clear()
    # The radio comes back: the vehicle keeps landing, and says so once.
    flight.link_up = True
    flight.run(3.0)
    assert flight.mode == FlightMode.EMERGENCY_LAND
    assert said(flight.events) == [(Kind.LINK_RESTORED, FlightMode.EMERGENCY_LAND)]
    # The operator takes over with a command: back to hovering.
    assert flight.send(Hover()).accepted
    assert flight.step().mode == FlightMode.HOVER


def test_link_back_then_manual_takes_the_vehicle_out_of_the_emergency_landing() -> None:
    flight = flight_in(FlightMode.HOVER)
    flight.link_up = False
    flight.run(5.0)
    flight.link_up = True
    flight.step()
    assert flight.send(SetMode(FlightMode.MANUAL)).accepted
    assert flight.step().mode == FlightMode.MANUAL


def test_a_second_link_loss_after_recovery_fails_safe_again() -> None:
    flight = flight_in(FlightMode.HOVER)
    flight.link_up = False
    flight.run(5.0)
    flight.link_up = True
    flight.step()
    flight.send(Hover())
    flight.step()
    flight.events.clear()
    flight.link_up = False
    flight.run(5.0)
    assert flight.mode == FlightMode.EMERGENCY_LAND
    assert said(flight.events) == [(Kind.LINK_LOST, FlightMode.EMERGENCY_LAND)]


@pytest.mark.parametrize("armed", [False, True])
def test_link_loss_on_the_ground_changes_nothing(armed: bool) -> None:
    flight = Flight()
    if armed:
        flight.send(Arm())
    flight.link_up = False
    output = flight.run(9.0)  # under the idle timeout
    assert output.mode == (FlightMode.IDLE if armed else FlightMode.DISARMED)
    assert not {Kind.LINK_LOST, Kind.LINK_RESTORED} & {event.kind for event in flight.events}


def test_link_never_heard_on_the_ground_changes_nothing() -> None:
    flight = Flight()
    flight.link_up = False
    assert flight.run(20.0).mode == FlightMode.DISARMED


def is_blind(output: ModeOutput) -> bool:
    """Level attitude on a climb rate, flown on the barometer-inertial filter."""
    control = output.control
    return (
        output.flight_estimate == "baro_inertial"
        and isinstance(control, AttitudeSetpoint)
        and (control.roll_rad, control.pitch_rad, control.yaw_rate_radps) == (0.0, 0.0, 0.0)
        and control.climb_rate_mps is not None
    )


@pytest.mark.parametrize(
    "mode", [FlightMode.TAKEOFF, FlightMode.HOVER, FlightMode.VELOCITY, FlightMode.POSITION]
)
def test_estimator_loss_flies_blind_then_lands_after_5_s(mode: FlightMode) -> None:
    flight = flight_in(mode)
    # The estimator flags its output unusable (say the ground lost its texture)...
    flight.estimate.healthy = False
    output = flight.step()
    # ...the vehicle levels at once and holds its height on the barometer, in the same mode...
    assert output.mode == mode and is_blind(output) and output.reset_controller
    assert said(flight.events[-1:]) == [(Kind.BLIND_STARTED, mode)] and flight.events[-1].timeout_s == 5.0
    output = flight.run(4.98)
    assert output.mode == mode and is_blind(output)
    # ...and after 5.0 s it lands on the barometer and the IMU.
    output = flight.step()
    assert output.mode == FlightMode.EMERGENCY_LAND
    assert said(flight.events[-1:]) == [(Kind.ESTIMATE_LOST, FlightMode.EMERGENCY_LAND)]
    assert flight.events[-1].timeout_s == 5.0 and flight.events[-1].previous == mode


def test_blind_hover_holds_the_height_it_was_lost_at() -> None:
    flight = flight_in(FlightMode.HOVER)
    flight.estimate.healthy = False
    flight.step()
    flight.set_height(1.3)  # sinking below the 1.5 m it was lost at
    assert attitude(flight.step()).climb_rate_mps == pytest.approx(0.2)
    flight.set_height(1.6)
    assert attitude(flight.step()).climb_rate_mps == pytest.approx(-0.1)


def test_blind_take_off_climbs_on_and_resumes_from_the_height_reached() -> None:
    flight = flight_in(FlightMode.TAKEOFF)  # to 3.0 m, at 0.5 m
    flight.estimate.healthy = False
    output = flight.step()
    assert is_blind(output) and attitude(output).climb_rate_mps == pytest.approx(0.5)
    flight.run(2.0)
    flight.set_height(1.5)  # climbed blind
    flight.step()
    flight.estimate.healthy = True
    output = flight.step()
    assert output.mode == FlightMode.TAKEOFF and output.flight_estimate == "main" and output.reset_controller
    assert said(flight.events[-1:]) == [(Kind.BLIND_ENDED, FlightMode.TAKEOFF)]
    # The take-off reference goes on from where the vehicle is, not from 0.5 m.
    assert translation(output).height_m == pytest.approx(1.5, abs=0.02)


def test_land_without_an_estimate_goes_on_down_level() -> None:
    flight = flight_in(FlightMode.LAND)
    flight.estimate.healthy = False
    output = flight.step()
    assert is_blind(output) and attitude(output).climb_rate_mps == pytest.approx(-0.5)
    assert said(flight.events[-1:]) == [(Kind.BLIND_LANDING, FlightMode.LAND)]
    flight.set_height(0.5)
    output = flight.run(10.0)
    assert output.mode == FlightMode.LAND and attitude(output).climb_rate_mps == pytest.approx(-0.25)
    flight.landed = True
    assert flight.step().mode == FlightMode.DISARMED


def test_a_short_estimator_dropout_is_ridden_through_and_the_mode_resumes() -> None:
    flight = flight_in(FlightMode.VELOCITY)
    flight.estimate.healthy = False
    flight.run(4.0)
    flight.estimate.healthy = True
    output = flight.step()
    assert output.mode == FlightMode.VELOCITY and output.flight_estimate == "main"
    np.testing.assert_allclose(translation(output).velocity_ne_mps, [1.0, 0.0])
    assert said(flight.events[-1:]) == [(Kind.BLIND_ENDED, FlightMode.VELOCITY)]
    flight.estimate.healthy = False
    assert flight.run(4.0).mode == FlightMode.VELOCITY


def test_manual_flight_does_not_need_the_estimate() -> None:
    flight = flight_in(FlightMode.MANUAL)
    flight.estimate.velocity_ned_mps = np.full(3, np.nan)
    flight.estimate.healthy = False
    output = flight.run(8.0)
    assert output.mode == FlightMode.MANUAL and output.flight_estimate == "main"
    blind_kinds = {Kind.BLIND_STARTED, Kind.BLIND_LANDING, Kind.BLIND_ENDED, Kind.ESTIMATE_LOST}
    assert not blind_kinds & {event.kind for event in flight.events}


def test_land_accepted_on_an_unusable_estimate_during_an_emergency_landing() -> None:
    flight = flight_in(FlightMode.HOVER)
    flight.estimate.healthy = False
    flight.run(5.02)
    assert flight.mode == FlightMode.EMERGENCY_LAND
    assert flight.send(Land()).accepted
    output = flight.step()
    assert is_blind(output) and output.mode == FlightMode.LAND
    # The autonomous modes that need the estimate stay refused.
    result = flight.send(Hover())
    assert not result.accepted and result.refusal is Refusal.NO_USABLE_ESTIMATE


# --- the vehicle's thrust ----------------------------------------------------------------------------------


def test_the_thrust_stick_follows_the_vehicle_the_controller_flies() -> None:
    # A heavier vehicle: the stick's centre is its own hover thrust, the bottom its rotor idle.
    vehicle = ControllerParams(mass_kg=0.8, min_thrust_n=0.7)
    flight = Flight(vehicle=vehicle)
    flight.take_off_to_hover()
    assert flight.send(SetMode(FlightMode.MANUAL)).accepted
    assert attitude(flight.step()).thrust_n == pytest.approx(0.8 * 9.80665)
    flight.send(ManualInput(0.0, 0.0, 0.0, 1.0))
    assert attitude(flight.step()).thrust_n == pytest.approx(2 * 0.8 * 9.80665)
    flight.send(ManualInput(0.0, 0.0, 0.0, 0.25))
    assert attitude(flight.step()).thrust_n == pytest.approx(0.7 + (0.8 * 9.80665 - 0.7) / 2)
    flight.send(ManualInput(0.0, 0.0, 0.0, 0.0))
    assert attitude(flight.step()).thrust_n == pytest.approx(0.7)


def test_a_thrust_stick_whose_top_is_not_above_hover_is_refused() -> None:
    with pytest.raises(ValueError, match="manual_max_thrust_per_hover"):
        ModeParams(manual_max_thrust_per_hover=1.0)
    with pytest.raises(ValueError, match="thrust stick"):
        ThrustStick(min_n=7.0, hover_n=6.4, max_n=12.8)


# --- the words on the wire ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "event, words",
    [
        (
            ModeEvent(Kind.LINK_LOST, 0, FlightMode.EMERGENCY_LAND, FlightMode.HOVER, timeout_s=5.0),
            "EMERGENCY_LAND: link lost for 5.0 s",
        ),
        (
            ModeEvent(Kind.ESTIMATE_LOST, 0, FlightMode.EMERGENCY_LAND, FlightMode.HOVER, timeout_s=5.0),
            "EMERGENCY_LAND: state estimate unusable for 5.0 s",
        ),
        (
            ModeEvent(Kind.TAKEOFF_STARTED, 0, FlightMode.TAKEOFF, FlightMode.IDLE, height_m=1.5),
            "TAKEOFF: climbing to 1.50 m",
        ),
        (
            ModeEvent(Kind.TOUCHDOWN_MOTORS_IDLE, 0, FlightMode.IDLE, FlightMode.VELOCITY),
            "IDLE: touchdown in VELOCITY, motors idle",
        ),
        (
            ModeEvent(Kind.IDLE_TIMEOUT, 0, FlightMode.DISARMED, FlightMode.IDLE, timeout_s=10.0),
            "DISARMED: no take-off within 10 s",
        ),
        (
            ModeEvent(Kind.BLIND_STARTED, 0, FlightMode.HOVER, FlightMode.HOVER, timeout_s=5.0),
            "estimate lost: level on baro, lands in 5.0 s",
        ),
        (ModeEvent(Kind.BLIND_ENDED, 0, FlightMode.HOVER, FlightMode.HOVER), "estimate back: HOVER resumed"),
        (
            ModeEvent(Kind.LINK_RESTORED, 0, FlightMode.EMERGENCY_LAND, FlightMode.EMERGENCY_LAND),
            "link restored: continuing emergency landing until commanded",
        ),
    ],
)
def test_events_keep_the_statustext_words_stock_ground_stations_show(event: ModeEvent, words: str) -> None:
    assert event.text == words


def test_refusals_read_as_the_operator_expects() -> None:
    assert (
        CommandResult.refused("take-off", Refusal.ARM_FIRST).reason == "take-off refused: disarmed, arm first"
    )
    assert (
        CommandResult.refused("stick input", Refusal.NOT_IN_MANUAL).reason
        == "stick input ignored: not in MANUAL"
    )
    with pytest.raises(ValueError, match="refusal"):
        CommandResult(True, "hovering", Refusal.NO_USABLE_ESTIMATE)
    with pytest.raises(ValueError, match="refusal"):
        CommandResult(False, "no")


# --- time --------------------------------------------------------------------------------------------------


def test_time_going_back_raises() -> None:
    flight = Flight()
    flight.run(1.0)
    inputs = flight.inputs()
    inputs.now_us -= 1
    with pytest.raises(ValueError, match="back"):
        flight.machine.step(inputs)
    with pytest.raises(ValueError, match="back"):
        flight.machine.handle(Arm(), inputs)


@pytest.mark.parametrize("field", ["link_loss_timeout_s", "takeoff_climb_rate_mps", "emergency_descent_mps"])
def test_bad_params_raise(field: str) -> None:
    zeroed: dict[str, Any] = {field: 0.0}
    with pytest.raises(ValueError, match=field):
        ModeParams(**zeroed)


# --- commands ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Takeoff(-1.0), "height_m"),
        (lambda: Takeoff(math.nan), "height_m"),
        (lambda: SetVelocity(np.array([math.nan, 0.0])), "velocity_ne_mps"),
        (lambda: SetVelocity(np.zeros(3)), "velocity_ne_mps"),
        (lambda: SetVelocity(np.zeros(2), climb_rate_mps=math.inf), "climb_rate_mps"),
        (lambda: SetPosition(np.zeros(2), 0.0), "height_m"),
        (lambda: SetPosition(np.zeros(2), 1.0, yaw_rad=math.nan), "yaw_rad"),
        (lambda: ManualInput(1.5, 0.0, 0.0, 0.5), "roll"),
        (lambda: ManualInput(0.0, 0.0, 0.0, -0.1), "thrust"),
        (lambda: SetMode(99), "mode"),  # type: ignore[arg-type]  # not a FlightMode: the error under test
    ],
)
def test_malformed_commands_raise_naming_the_field(make: Callable[[], Command], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make()


def test_command_arrays_cannot_be_changed_afterwards() -> None:
    command = SetVelocity(np.array([1.0, 2.0]))
    with pytest.raises(ValueError):
        command.velocity_ne_mps[0] = 5.0
