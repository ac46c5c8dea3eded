"""Closed-loop flights on the vision estimator, in lockstep: short versions of the five vision
scenarios (ofnav/scenarios/velocity_hover, position_hover, indoor_low_texture, trajectories_gusts,
camera_covered), each flown once per module with its seed and read by several tests. No truth and no
GPS reach the flight software (tests/test_no_truth_onboard.py); they are read here only to judge.

The tolerances are the vision estimator's targets where a short flight can show them (velocity RMSE <= 0.05
m/s, height RMSE <= 0.10 m, touchdown <= 0.5 m/s, position hold <= 0.2 m) and otherwise about twice what
these seeds fly (bench/vision_scenarios.py measures the long versions over several seeds).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from ofnav.flight import Flight, FlightResult
from ofnav.report.metrics import (
    CoverMetrics,
    EstimateMetrics,
    FlowMetrics,
    FlownPhase,
    HoverPhase,
    TrajectoryPhase,
    VelocityPhase,
)
from ofnav.scenarios.spec import parse_scenario
from onboard.modes.events import ModeEventKind
from protocol.flight_modes import FlightMode

TAKEOFF = """
[[commands]]
at_s = 1.0
do = "arm"

[[commands]]
at_s = 2.0
do = "takeoff"
height_m = {height}
"""

VELOCITY_HOVER = (
    """
name = "velocity_hover_short"
seed = 3
duration_s = 62.0
[wind]
steady_ned_mps = [0.5, 0.3, 0.0]
turbulence_sigma_mps = 0.3
[flight]
hover_uses_position = false
"""
    + TAKEOFF.format(height=1.5)
    + """
[[commands]]
at_s = 40.0
do = "velocity"
velocity_ne_mps = [0.5, 0.0]
[[commands]]
at_s = 47.0
do = "velocity"
velocity_ne_mps = [0.0, -0.5]
[[commands]]
at_s = 54.0
do = "land"
[[phases]]
name = "hover"
kind = "hover"
start_s = 10.0
end_s = 40.0
[[phases]]
name = "forward"
kind = "velocity"
start_s = 40.0
end_s = 47.0
[[phases]]
name = "left"
kind = "velocity"
start_s = 47.0
end_s = 54.0
"""
)

POSITION_HOVER = (
    """
name = "position_hover_short"
seed = 3
duration_s = 45.0
[world]
ground = "outdoor_low_texture"
[wind]
steady_ned_mps = [0.5, 0.3, 0.0]
turbulence_sigma_mps = 0.3
"""
    + TAKEOFF.format(height=1.5)
    + """
[[commands]]
at_s = 38.0
do = "land"
[[phases]]
name = "hover"
kind = "hover"
start_s = 10.0
end_s = 38.0
"""
)

INDOOR = (
    """
name = "indoor_short"
seed = 4
duration_s = 42.0
[world]
ground = "indoor_floor"
"""
    + TAKEOFF.format(height=1.2)
    + """
[[commands]]
at_s = 14.0
do = "manual_mode"
[[commands]]
at_s = 14.5
do = "manual"
roll = 0.05
[[commands]]
at_s = 17.0
do = "hover"
[[commands]]
at_s = 32.0
do = "land"
[[phases]]
name = "hover_after_manual"
kind = "hover"
start_s = 22.0
end_s = 32.0
"""
)

CIRCLE = (
    """
name = "circle_gust_short"
seed = 3
duration_s = 42.0
[wind]
steady_ned_mps = [1.0, 0.0, 0.0]
turbulence_sigma_mps = 0.3
gusts = [{ start_s = 20.0, duration_s = 3.0, peak_ned_mps = [0.0, 2.0, 0.0] }]
"""
    + TAKEOFF.format(height=1.5)
    + """
[[commands]]
at_s = 10.0
do = "position"
position_ne_m = [1.0, 0.0]
height_m = 1.5
[[commands]]
at_s = 15.0
do = "trajectory"
shape = "circle"
centre_ne_m = [0.0, 0.0]
size_m = 1.0
speed_mps = 0.5
height_m = 1.5
[[commands]]
at_s = 34.0
do = "land"
[[phases]]
name = "circle"
kind = "trajectory"
start_s = 15.0
end_s = 27.5
"""
)


def fly(text: str, duration_s: float | None = None, **flight_spec: Any) -> FlightResult:
    """The scenario ``text`` flown (for ``duration_s`` [s] if given), ``flight_spec`` set in its flight."""
    scenario = parse_scenario(text, "test")
    if duration_s is not None:
        scenario = scenario.with_duration(duration_s)
    if flight_spec:
        scenario = replace(scenario, flight=replace(scenario.flight, **flight_spec))
    return Flight(scenario).run()


@pytest.fixture(scope="module")
def velocity_hover() -> FlightResult:
    return fly(VELOCITY_HOVER)


@pytest.fixture(scope="module")
def position_hover() -> FlightResult:
    return fly(POSITION_HOVER)


@pytest.fixture(scope="module")
def indoor() -> FlightResult:
    return fly(INDOOR)


@pytest.fixture(scope="module")
def circle() -> FlightResult:
    return fly(CIRCLE)


@pytest.fixture(scope="module")
def covered() -> FlightResult:
    from ofnav.scenarios.spec import load_scenario

    return Flight(load_scenario("camera_covered")).run()


def modes(result: FlightResult) -> list[str]:
    return result.metrics.mode_names


def estimate(phase: FlownPhase) -> EstimateMetrics:
    assert phase.estimate is not None, "no estimate over the phase"
    return phase.estimate


def flow(result: FlightResult) -> FlowMetrics:
    assert result.metrics.flow is not None, "no flow field"
    return result.metrics.flow


def covers(result: FlightResult) -> tuple[CoverMetrics, ...]:
    assert result.metrics.camera_cover is not None, "no camera cover"
    return result.metrics.camera_cover.covers


def landed_softly(result: FlightResult, last_mode_before: str = "LAND") -> None:
    assert result.metrics.landing.max_touchdown_vertical_speed_mps <= 0.5
    assert modes(result)[-2:] == [last_mode_before, "DISARMED"]


# --- 1. the paper's 6.2: velocity-based hover, velocity references -----------------------------------


def test_velocity_hover_flies_on_vision_and_holds_without_position_feedback(
    velocity_hover: FlightResult,
) -> None:
    m = velocity_hover.metrics
    assert m.run.estimator == "vision"
    hover = m.phase("hover", HoverPhase)
    assert hover.max_horizontal_drift_m < 0.4
    # The GPS the paper judged its drift by sees metres (its error), the truth tenths.
    assert hover.gps_max_horizontal_drift_m is not None
    assert hover.gps_max_horizontal_drift_m > hover.max_horizontal_drift_m
    assert estimate(hover).horizontal_velocity_rmse_mps <= 0.05
    assert estimate(hover).height_rmse_m <= 0.10
    assert hover.height_rmse_m is not None and hover.height_rmse_m <= 0.10


def test_velocity_references_are_tracked_on_vision(velocity_hover: FlightResult) -> None:
    m = velocity_hover.metrics
    assert modes(velocity_hover)[:5] == ["DISARMED", "IDLE", "TAKEOFF", "HOVER", "VELOCITY"]
    for leg in ("forward", "left"):
        phase = m.phase(leg, VelocityPhase)
        assert estimate(phase).horizontal_velocity_rmse_mps <= 0.05, leg
        assert phase.velocity_rmse_mps < 0.12, leg
    airborne = m.estimate_vs_truth
    assert airborne is not None
    assert airborne.velocity_rmse_mps <= 0.05 and airborne.height_rmse_m <= 0.10
    landed_softly(velocity_hover)


def test_the_flow_prediction_closes_the_loop(velocity_hover: FlightResult) -> None:
    m = velocity_hover.metrics
    fields = flow(velocity_hover).fields
    assert m.run.flow_predictions_sent >= fields - 2
    # Nearly every flow field after the first was searched around the vehicle's prediction.
    assert flow(velocity_hover).prediction_modes["FULL"] >= fields - 3
    assert m.run.vision is not None
    assert m.run.vision.flow_too_late == 0 and m.run.vision.flow_bad == 0


def test_without_the_prediction_the_search_is_larger() -> None:
    closed = fly(VELOCITY_HOVER, duration_s=25.0)
    opened = fly(VELOCITY_HOVER, duration_s=25.0, flow_prediction=False)
    assert opened.metrics.run.flow_predictions_sent == 0
    assert "FULL" not in flow(opened).prediction_modes
    assert flow(closed).mean_search_area_px2 < 0.6 * flow(opened).mean_search_area_px2


# --- 2. the paper's 6.3: position hold on the odometer over a poorly textured ground -----------------


def test_position_hover_over_low_texture_holds_within_0_2_m(position_hover: FlightResult) -> None:
    hover = position_hover.metrics.phase("hover", HoverPhase)
    assert hover.max_horizontal_drift_m <= 0.2
    assert estimate(hover).horizontal_position_max_error_m <= 0.2
    assert estimate(hover).horizontal_velocity_rmse_mps <= 0.05
    assert estimate(hover).height_rmse_m <= 0.10
    landed_softly(position_hover)


def test_both_odometers_are_measured(position_hover: FlightResult) -> None:
    odometers = position_hover.metrics.odometers
    assert set(odometers) == {"flow", "ekf"}
    assert all(o.rmse_m < 0.2 for o in odometers.values())
    assert position_hover.metrics.run.vision is not None
    assert position_hover.metrics.run.vision.position_source == "ekf"


# --- 3. the paper's 6.4: indoor floor, a few seconds of manual flight --------------------------------


def test_indoor_manual_interlude_and_back_to_hover(indoor: FlightResult) -> None:
    m = indoor.metrics
    assert modes(indoor)[:6] == ["DISARMED", "IDLE", "TAKEOFF", "HOVER", "MANUAL", "HOVER"]
    hover = m.phase("hover_after_manual", HoverPhase)
    assert hover.max_horizontal_drift_m < 0.3
    assert estimate(hover).height_rmse_m <= 0.10
    assert m.landing.max_touchdown_vertical_speed_mps <= 0.5
    assert modes(indoor)[-1] == "DISARMED"


# --- 4. a pre-programmed trajectory in a gust ----------------------------------------------------------


def test_a_circle_streamed_as_position_references_is_tracked_in_a_gust(circle: FlightResult) -> None:
    phase = circle.metrics.phase("circle", TrajectoryPhase)
    assert phase.tracking_rmse_m is not None and phase.tracking_rmse_m < 0.3
    assert estimate(phase).horizontal_velocity_rmse_mps <= 0.05
    assert estimate(phase).height_rmse_m <= 0.10
    assert "POSITION" in modes(circle)
    landed_softly(circle)


# --- 5. vision loss: the camera covered -----------------------------------------------------------------


def test_a_short_cover_is_flown_blind_and_the_hover_resumes(covered: FlightResult) -> None:
    first = covers(covered)[0]
    assert first.emergency_land_s is None
    assert first.unhealthy_s is not None and first.last_valid_flow_field_mid_s is not None
    assert first.healthy_again_s is not None and first.uncover_s is not None
    # 0.7 s of coasting from the last good flow field (onboard/estimation/sfm_ekf.py), then level flight on
    # the barometer; the flow is back within a flow period or two of the uncover.
    assert first.unhealthy_s - first.last_valid_flow_field_mid_s == pytest.approx(0.7, abs=0.12)
    assert 0.0 < first.healthy_again_s - first.uncover_s < 0.6
    # Level in the 0.6 m/s wind for under 3 s: the vehicle drifts, then flies back to its position.
    assert first.blind_drift_m is not None and first.blind_drift_m < 2.0
    after = covered.metrics.phase("hover_after_uncover", HoverPhase)
    assert estimate(after).horizontal_position_max_error_m < 0.3
    assert after.max_horizontal_drift_m < 0.3
    blind = [e for e in covered.mode_events if e.kind is ModeEventKind.BLIND_STARTED]
    back = [e for e in covered.mode_events if e.kind is ModeEventKind.BLIND_ENDED]
    assert blind[0].mode is FlightMode.HOVER and blind[0].timeout_s == 5.0
    assert back[0].mode is FlightMode.HOVER and back[0].time_us > blind[0].time_us
    # The ground was told, in the words of each.
    texts = [text for _, text in covered.metrics.status_texts]
    assert blind[0].text in texts and back[0].text in texts


def test_a_lasting_cover_lands_the_vehicle_on_barometer_and_imu(covered: FlightResult) -> None:
    m = covered.metrics
    second = covers(covered)[1]
    # 0.7 s without an accepted vector, then 5.0 s of blind flight (onboard/modes/machine.py).
    assert second.emergency_after_last_valid_field_s == pytest.approx(5.7, abs=0.12)
    assert modes(covered)[-2:] == ["EMERGENCY_LAND", "DISARMED"]
    assert m.landing.max_touchdown_vertical_speed_mps <= 0.5
    failsafe, touchdown = covered.mode_events[-2:]
    assert failsafe.kind is ModeEventKind.ESTIMATE_LOST and failsafe.timeout_s == 5.0
    assert failsafe.previous is FlightMode.HOVER and touchdown.kind is ModeEventKind.TOUCHDOWN
    assert m.status_texts[-2].text == failsafe.text
