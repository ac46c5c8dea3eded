"""The mission executor stepped in time against a fake vehicle: the real mode machine on a point mass
that follows the machine's references with a lag. Take-off, legs at the mission's speed, the settle
check, holds, delays, speed changes, landings; the starts it refuses; and every way a mission stops:
the operator taking over, a mode change it did not make, a failsafe, a refused command, the estimate
lost; and its resumption."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pytest

from onboard.mission.executor import MissionExecutor, MissionState
from onboard.mission.items import MissionItem
from onboard.mission.output import MissionOutput
from onboard.mission.params import MissionParams
from onboard.mission.plan import DelayStep, GoToStep, LandStep, MissionPlan, PlanStep, SpeedStep, TakeoffStep
from onboard.mission.vehicle import ModeMachineVehicle
from onboard.modes.commands import (
    Arm,
    Hover,
    Land,
    SetPosition,
    SetVelocity,
    Takeoff,
)
from onboard.modes.machine import ModeParams, VehicleInputs
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from tests.mission_fakes import DT_US, RESTING_M, FakeVehicle

PARAMS = MissionParams()
APPROACH_MPS = ModeParams().approach_speed_mps


def ne(north: float, east: float) -> npt.NDArray[np.float64]:
    return np.array([north, east])


def go(north: float, east: float, height: float = 1.5, hold_s: float = 0.0, radius: float = 0.3) -> GoToStep:
    return GoToStep(ne(north, east), height, hold_s, radius, None)


def plan(*steps: PlanStep) -> MissionPlan:
    """A plan of ``steps`` (its items are for the download: placeholders here)."""
    items = tuple(
        MissionItem(i, mavlink.MAV_FRAME_MISSION, 0, i == 0, True, 0, 0, 0, 0, 0, 0, 0)
        for i in range(len(steps))
    )
    return MissionPlan(items, tuple(steps))


@dataclass
class Run:
    """An executor flying a fake vehicle, with what it said."""

    vehicle: FakeVehicle
    executor: MissionExecutor
    out: MissionOutput = field(default_factory=MissionOutput)
    reached: list[tuple[int, int]] = field(default_factory=list)
    #: Where the vehicle was when each item was reached: (north, east), height.
    at_reach: dict[int, tuple[npt.NDArray[np.float64], float]] = field(default_factory=dict)

    def step(self) -> None:
        out = self.executor.step(self.vehicle.now_us, self.vehicle)
        for message in out.messages:
            if isinstance(message, mavlink.MAVLink_mission_item_reached_message):
                self.reached.append((self.vehicle.now_us, int(message.seq)))
                self.at_reach[int(message.seq)] = (self.vehicle.position.copy(), self.vehicle.height_m)
        self.out.extend(out)
        self.vehicle.physics()

    def until(self, done: object, timeout_s: float = 60.0) -> None:
        """Step until ``done()`` is true (``done`` a callable returning bool)."""
        assert callable(done)
        for _ in range(round(timeout_s * 1e6 / DT_US)):
            if done():
                return
            self.step()
        raise AssertionError(f"not done after {timeout_s} s; said {self.texts}")

    def seconds(self, duration_s: float) -> None:
        for _ in range(round(duration_s * 1e6 / DT_US)):
            self.step()

    def mode(self) -> FlightMode:
        """The vehicle's mode now (a call: each reads it afresh)."""
        return self.vehicle.mode

    def state(self) -> MissionState:
        return self.executor.state

    @property
    def texts(self) -> list[str]:
        return [t.text for t in self.out.texts]

    def references(self) -> list[tuple[int, SetPosition]]:
        return [(t, c) for t, c in self.vehicle.given if isinstance(c, SetPosition)]


def armed_run(steps: Sequence[PlanStep]) -> Run:
    """The fake vehicle armed on the ground, ``steps`` loaded."""
    fake = FakeVehicle()
    assert fake.operator(Arm()).accepted
    executor = MissionExecutor(PARAMS, APPROACH_MPS)
    executor.load(plan(*steps))
    return Run(fake, executor)


def airborne_run(steps: Sequence[PlanStep], height_m: float = 1.5) -> Run:
    """The fake vehicle taken off by the operator and hovering at ``height_m``."""
    run = armed_run(steps)
    assert run.vehicle.operator(Takeoff(height_m)).accepted
    for _ in range(1000):
        run.vehicle.physics()
        if run.mode() is FlightMode.HOVER:
            break
    run.vehicle.given.clear()
    return run


SQUARE = (TakeoffStep(1.5), go(2.0, 0.0), go(2.0, 2.0), go(0.0, 2.0), LandStep(None))


# --- flying -------------------------------------------------------------------------------------------


def test_a_mission_takes_off_flies_each_leg_and_lands() -> None:
    run = armed_run(SQUARE)
    result = run.executor.start(0, run.vehicle)
    assert result.accepted and result.reason == "mission started at item 0"
    run.step()
    assert run.vehicle.given[0][1] == Takeoff(1.5) and run.mode() is FlightMode.TAKEOFF
    run.until(lambda: run.state() is MissionState.COMPLETE)
    assert [seq for _, seq in run.reached] == [0, 1, 2, 3, 4]
    assert run.mode() is FlightMode.DISARMED and run.executor.current == 5
    assert run.texts == ["mission complete: landed"]
    # Each waypoint was reached within its radius and height (the fake flies exactly on its estimate).
    for seq in (1, 2, 3):
        step = SQUARE[seq]
        assert isinstance(step, GoToStep)
        north_east, height = run.at_reach[seq]
        assert np.linalg.norm(north_east - step.position_ne_m) <= step.acceptance_radius_m
        assert abs(height - step.height_m) <= PARAMS.altitude_acceptance_m
    np.testing.assert_allclose(run.vehicle.position, [0.0, 2.0], atol=0.3)  # landed where it was


def test_legs_move_the_reference_at_the_mission_speed_with_its_ramps() -> None:
    run = airborne_run([go(3.0, 0.0)])
    run.executor.start(0, run.vehicle)
    run.until(lambda: run.state() is MissionState.COMPLETE)
    refs = run.references()
    positions = np.array([[*c.position_ne_m, c.height_m] for _, c in refs])
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=1) / (DT_US / 1e6)
    assert speeds.max() == pytest.approx(PARAMS.speed_mps, abs=1e-6)  # cruising at 0.5 m/s
    accel = np.diff(speeds) / (DT_US / 1e6)
    assert np.abs(accel).max() <= PARAMS.leg_acceleration_mps2 * 1.05 + 0.5  # no jump to full speed
    assert speeds[0] <= PARAMS.leg_acceleration_mps2 * DT_US / 1e6 + 1e-9
    # The last reference is the waypoint itself, and none after it.
    np.testing.assert_allclose(positions[-1], [3.0, 0.0, 1.5])
    # Slowing down: the last second of the leg is flown below half the cruise.
    assert speeds[-10:].max() < PARAMS.speed_mps / 2


def test_a_speed_change_sets_the_speed_of_the_legs_after_it() -> None:
    run = airborne_run([SpeedStep(0.8), go(4.0, 0.0), SpeedStep(None), go(0.0, 0.0)])
    run.executor.start(0, run.vehicle)
    run.until(lambda: run.state() is MissionState.COMPLETE)
    refs = np.array([[*c.position_ne_m, c.height_m] for _, c in run.references()])
    speeds = np.linalg.norm(np.diff(refs, axis=0), axis=1) / (DT_US / 1e6)
    assert speeds.max() == pytest.approx(0.8, abs=1e-6)
    assert [seq for _, seq in run.reached] == [0, 1, 2, 3]


def test_a_waypoint_is_reached_only_once_the_vehicle_has_settled_there() -> None:
    run = airborne_run([go(1.0, 0.0)])
    run.vehicle.velocity_offset = np.array([0.3, 0.0])  # the estimate says it is still moving
    run.executor.start(0, run.vehicle)
    run.seconds(15.0)
    assert run.reached == [] and run.executor.active
    run.vehicle.velocity_offset = np.zeros(2)
    settled_from = run.vehicle.now_us
    run.until(lambda: bool(run.reached))
    assert run.reached[0][0] - settled_from >= PARAMS.settle_time_s * 1e6


def test_a_hold_keeps_the_vehicle_at_the_waypoint_for_its_time() -> None:
    run = airborne_run([go(1.0, 0.0, hold_s=3.0), go(1.0, 1.0)])
    run.executor.start(0, run.vehicle)
    run.until(lambda: len(run.reached) == 2)
    (reached_us, _), _ = run.reached
    leaving = next(t for t, c in run.references() if t > reached_us and c.position_ne_m[1] > 0.0)
    assert leaving - reached_us == pytest.approx(3.0e6, abs=DT_US)


def test_a_delay_holds_where_the_vehicle_is() -> None:
    run = airborne_run([DelayStep(2.0), go(1.0, 0.0)])
    start = run.vehicle.now_us
    run.executor.start(0, run.vehicle)
    run.until(lambda: bool(run.reached))
    (reached_us, seq), *_ = run.reached
    assert seq == 0 and reached_us == pytest.approx(start + 2.0e6, abs=DT_US)
    assert run.references() == [] or run.references()[0][0] >= run.reached[0][0]


def test_a_landing_at_a_position_flies_there_first() -> None:
    run = airborne_run([LandStep(ne(-2.0, 1.0))])
    run.executor.start(0, run.vehicle)
    run.until(lambda: run.mode() is FlightMode.LAND)
    np.testing.assert_allclose(run.vehicle.position, [-2.0, 1.0], atol=PARAMS.acceptance_radius_m)
    assert run.references()[-1][1].height_m == pytest.approx(1.5, abs=0.05)  # at the height it was at
    run.until(lambda: run.state() is MissionState.COMPLETE)
    assert run.mode() is FlightMode.DISARMED


def test_a_mission_that_ends_in_the_air_ends_in_hover() -> None:
    run = airborne_run([go(1.0, 0.0)])
    run.executor.start(0, run.vehicle)
    run.until(lambda: run.state() is MissionState.COMPLETE)
    assert run.mode() is FlightMode.HOVER and run.texts == ["mission complete: hovering"]
    assert isinstance(run.vehicle.given[-1][1], Hover)


def test_a_take_off_item_in_the_air_climbs_to_its_height_where_the_vehicle_is() -> None:
    run = airborne_run([TakeoffStep(2.5), go(1.0, 0.0, height=2.5)], height_m=1.5)
    here = run.vehicle.position.copy()
    run.executor.start(0, run.vehicle)
    run.until(lambda: bool(run.reached))
    assert run.vehicle.height_m == pytest.approx(2.5, abs=PARAMS.altitude_acceptance_m)
    np.testing.assert_allclose(run.vehicle.position, here, atol=0.05)
    assert not any(isinstance(c, Takeoff) for _, c in run.vehicle.given)


# --- starts -------------------------------------------------------------------------------------------


def test_starts_the_vehicle_cannot_fly_are_refused_with_the_reason() -> None:
    fake = FakeVehicle()
    executor = MissionExecutor(PARAMS, APPROACH_MPS)
    assert executor.start(0, fake).reason == "mission start refused: no mission on the vehicle"
    executor.load(plan(*SQUARE))
    assert executor.start(0, fake).reason == "mission start refused: disarmed, arm first"
    assert fake.operator(Arm()).accepted
    assert executor.start(7, fake).reason == "mission start refused: no item 7 (the mission has 5)"
    assert (
        executor.start(1, fake).reason == "mission start refused: on the ground, and item 1 is not a take-off"
    )
    fake.healthy = False
    assert "no usable state estimate" in executor.start(0, fake).reason
    assert executor.state is MissionState.NOT_STARTED


def test_a_start_is_refused_while_landing() -> None:
    run = airborne_run([go(1.0, 0.0)])
    assert run.vehicle.operator(Land()).accepted
    assert run.executor.start(0, run.vehicle).reason == "mission start refused: landing (LAND)"


# --- stops --------------------------------------------------------------------------------------------


def test_the_operator_taking_over_pauses_the_mission_and_a_start_resumes_it() -> None:
    run = airborne_run([go(3.0, 0.0), go(3.0, 3.0)])
    run.executor.start(0, run.vehicle)
    run.seconds(2.0)
    out = run.executor.interrupt("the operator took over")
    assert [t.text for t in out.texts] == ["mission paused at item 0: the operator took over"]
    assert run.state() is MissionState.PAUSED
    given = len(run.vehicle.given)
    run.seconds(2.0)
    assert len(run.vehicle.given) == given  # nothing more is commanded
    result = run.executor.start(run.executor.resume_item(), run.vehicle)
    assert result.accepted and result.reason == "mission resumed at item 0"
    run.until(lambda: run.state() is MissionState.COMPLETE)
    assert [seq for _, seq in run.reached] == [0, 1]


def test_a_mode_change_the_executor_did_not_make_pauses_it() -> None:
    run = airborne_run([go(3.0, 0.0)])
    run.executor.start(0, run.vehicle)
    run.seconds(1.0)
    assert run.vehicle.operator(SetVelocity(ne(0.0, 0.5))).accepted
    run.step()
    assert run.texts == ["mission paused at item 0: the vehicle went from POSITION to VELOCITY"]
    assert run.mode() is FlightMode.VELOCITY


def test_the_link_loss_failsafe_stops_the_mission() -> None:
    run = airborne_run([go(3.0, 0.0)])
    run.executor.start(0, run.vehicle)
    run.seconds(1.0)
    run.vehicle.uplink_age_s = ModeParams().link_loss_timeout_s
    run.seconds(0.1)
    assert run.mode() is FlightMode.EMERGENCY_LAND
    assert run.texts == ["mission paused at item 0: failsafe, EMERGENCY_LAND"]
    assert run.state() is MissionState.PAUSED


def test_the_mission_waits_while_the_estimate_cannot_be_flown_on_and_goes_on_when_it_is_back() -> None:
    run = airborne_run([go(3.0, 0.0)])
    run.executor.start(0, run.vehicle)
    run.seconds(1.0)
    run.vehicle.healthy = False
    run.step()
    given = len(run.vehicle.given)
    run.seconds(1.0)
    assert run.texts == ["mission waiting at item 0: the state estimate cannot be flown on"]
    assert run.state() is MissionState.ACTIVE
    assert len(run.vehicle.given) == given  # the reference held where it was, not moved on
    run.vehicle.healthy = True
    run.step()
    assert run.texts[-1] == "mission going on at item 0: the state estimate is back"
    run.until(lambda: run.state() is MissionState.COMPLETE)
    assert run.reached


def test_a_lasting_estimate_loss_ends_in_the_machine_s_failsafe_which_pauses_the_mission() -> None:
    run = airborne_run([go(3.0, 0.0)])
    run.executor.start(0, run.vehicle)
    run.seconds(1.0)
    run.vehicle.healthy = False
    run.seconds(ModeParams().estimator_loss_timeout_s + 0.5)
    assert run.mode() is FlightMode.EMERGENCY_LAND
    assert run.texts[-1] == "mission paused at item 0: failsafe, EMERGENCY_LAND"
    assert run.state() is MissionState.PAUSED


def test_a_command_the_machine_refuses_stops_the_mission_with_its_reason() -> None:
    run = airborne_run([go(3.0, 0.0)])
    run.vehicle.refuse[SetPosition] = "position command"
    run.executor.start(0, run.vehicle)
    run.step()
    assert run.texts == ["mission paused at item 0: position command refused: no usable state estimate"]


def test_the_node_s_vehicle_reads_the_machine_and_its_inputs_once() -> None:
    fake = FakeVehicle()
    made: list[int] = []

    def inputs() -> VehicleInputs:
        made.append(1)
        return fake.inputs()

    vehicle = ModeMachineVehicle(fake.modes, inputs)
    assert vehicle.mode is FlightMode.DISARMED and made == []
    assert vehicle.fly(Arm()).accepted and fake.modes.mode.name == "IDLE"
    assert math.isclose(vehicle.estimate.height_m, RESTING_M) and made == [1]
