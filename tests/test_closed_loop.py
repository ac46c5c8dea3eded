"""Closed-loop flights in lockstep on the truth estimator: the controller, the modes and the simulator
together. Each flight runs once per module (camera off: the truth estimator does not look at it) and
several tests read its metrics.

Stated figures (each met with margin by every seed tried):
- take-off to 1.5 m: within 10 cm of the height less than 6 s after the command, overshoot < 5 cm;
- hover holding position in light turbulence (200 s): maximum drift < 0.5 m, height RMSE < 5 cm;
- hover holding position in a 2 m/s wind with 3 m/s gusts (60 s): maximum drift < 0.8 m;
- landing: touchdown vertical speed < 0.5 m/s, then disarmed;
- velocity square at 0.5 m/s: velocity RMSE < 0.05 m/s on every leg once settled.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from ofnav.flight import Flight, FlightResult
from ofnav.report.metrics import HoverPhase, PositionPhase, VelocityPhase
from ofnav.scenarios.spec import load_scenario
from protocol.flight_modes import FlightMode


def fly(name: str, duration_s: float | None = None) -> tuple[Flight, FlightResult]:
    """A shipped scenario flown on the TEST ONLY truth estimator with the camera off: the controller,
    the flight modes and the simulator alone (tests/test_vision_flight.py flies the vision)."""
    scenario = replace(load_scenario(name), estimator="truth")
    if duration_s is not None:
        scenario = scenario.with_duration(duration_s)
    flight = Flight(scenario, out_dir=None, camera_enabled=False)
    return flight, flight.run()


@pytest.fixture(scope="module")
def hover() -> tuple[Flight, FlightResult]:
    return fly("hover")


@pytest.fixture(scope="module")
def gusts() -> tuple[Flight, FlightResult]:
    return fly("position_hold_gusts")


@pytest.fixture(scope="module")
def square() -> tuple[Flight, FlightResult]:
    return fly("velocity_square")


def modes(result: FlightResult) -> list[str]:
    return result.metrics.mode_names


def test_the_flight_records_which_estimator_it_flew_on(hover: tuple[Flight, FlightResult]) -> None:
    _, result = hover
    assert result.metrics.run.estimator == "truth (test only)"


def test_takeoff_reaches_the_height_quickly_without_overshoot(hover: tuple[Flight, FlightResult]) -> None:
    takeoff = hover[1].metrics.takeoff
    assert takeoff is not None
    assert takeoff.target_height_m == 1.5
    assert takeoff.time_to_within_10cm_s < 6.0
    assert takeoff.overshoot_m < 0.05


def test_200_s_hover_holds_position_and_height(hover: tuple[Flight, FlightResult]) -> None:
    phase = hover[1].metrics.phase("hover_200s", HoverPhase)
    assert phase.end_s - phase.start_s == 200.0
    assert phase.max_horizontal_drift_m < 0.5
    assert phase.height_rmse_m is not None and phase.height_rmse_m < 0.05


def test_landing_touches_down_softly_and_disarms(hover: tuple[Flight, FlightResult]) -> None:
    flight, result = hover
    landing = result.metrics.landing
    assert landing.touchdowns == 1
    assert landing.touchdown_vertical_speed_mps < 0.5
    assert modes(result)[-2:] == ["LAND", "DISARMED"]
    assert flight.onboard.modes.mode is FlightMode.DISARMED
    assert flight.sim.state.on_ground


def test_modes_follow_the_operator(hover: tuple[Flight, FlightResult]) -> None:
    assert modes(hover[1]) == ["DISARMED", "IDLE", "TAKEOFF", "HOVER", "LAND", "DISARMED"]


def test_every_command_was_acknowledged_and_accepted(hover: tuple[Flight, FlightResult]) -> None:
    flight, _ = hover
    acks = flight.ground.commander.acks
    assert [a.label for a in acks] == ["arm", "take-off", "land"]
    assert all(a.accepted for a in acks)
    assert not flight.ground.commander.pending


def test_tasks_ran_at_their_rates(hover: tuple[Flight, FlightResult]) -> None:
    _, result = hover
    duration = result.metrics.run.duration_s
    runs = result.metrics.run.tasks
    assert runs["sim.physics"] == pytest.approx(500 * duration, abs=1)
    assert runs["sim.imu"] == pytest.approx(50 * duration, abs=1)
    assert runs["sim.gps"] == pytest.approx(4 * duration, abs=1)
    assert runs["onboard.control"] == pytest.approx(50 * duration, abs=1)


def test_signed_radio_dropped_nothing(hover: tuple[Flight, FlightResult]) -> None:
    links = hover[1].metrics.run.links
    assert links.uplink_received_by_vehicle.dropped == 0
    assert links.downlink_received_by_ground.dropped == 0
    assert links.uplink_received_by_vehicle.received > 0


def test_position_hold_rejects_wind_and_gusts(gusts: tuple[Flight, FlightResult]) -> None:
    phase = gusts[1].metrics.phase("hold_in_gusts", HoverPhase)
    assert phase.max_horizontal_drift_m < 0.8
    assert phase.height_rmse_m is not None and phase.height_rmse_m < 0.05


def test_position_step_is_reached(gusts: tuple[Flight, FlightResult]) -> None:
    phase = gusts[1].metrics.phase("position_step", PositionPhase)
    assert phase.position_rmse_m < 0.2
    assert phase.height_rmse_m is not None and phase.height_rmse_m < 0.1


def test_velocity_square_is_tracked(square: tuple[Flight, FlightResult]) -> None:
    _, result = square
    for leg in ("north", "east", "south", "west"):
        phase = result.metrics.phase(leg, VelocityPhase)
        assert phase.velocity_rmse_mps < 0.05, leg
        assert phase.height_rmse_m is not None and phase.height_rmse_m < 0.05, leg
    assert "VELOCITY" in modes(result)


def test_link_loss_lands_the_vehicle_five_seconds_after_the_last_uplink() -> None:
    flight, result = fly("link_loss")
    assert modes(result)[-2:] == ["EMERGENCY_LAND", "DISARMED"]
    last_uplink_us = flight.onboard.link.last_uplink_us
    assert last_uplink_us is not None, "the vehicle never heard the ground"
    last_uplink_s = last_uplink_us / 1e6
    emergency_s = next(t for t, name in result.metrics.modes if name == "EMERGENCY_LAND")
    assert emergency_s - last_uplink_s == pytest.approx(5.0, abs=0.021)  # one 50 Hz control period
    assert result.metrics.landing.touchdown_vertical_speed_mps < 0.5
    assert flight.sim.state.on_ground


def test_lockstep_runs_are_deterministic(tmp_path: Path) -> None:
    scenario = replace(load_scenario("velocity_square"), estimator="truth").with_duration(20.0)
    Flight(scenario, tmp_path / "a", plots=False).run()
    Flight(scenario, tmp_path / "b", plots=False).run()
    first = (tmp_path / "a" / "flight.tlog").read_bytes()
    assert len(first) > 100_000
    assert first == (tmp_path / "b" / "flight.tlog").read_bytes()
    # And a different seed flies a different (noisy) flight.
    Flight(scenario.with_seed(99), tmp_path / "c", plots=False).run()
    assert first != (tmp_path / "c" / "flight.tlog").read_bytes()
