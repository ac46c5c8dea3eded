"""Missions flown in lockstep through the whole system: a MAVLink client on the radio (signed with the
run's key, as the ground's endpoint re-signs a stock client's messages) uploads a take-off, the four
corners of a 2 m square and a landing, the ground arms the vehicle, the client starts the mission with
MAV_CMD_MISSION_START, and the vehicle flies it on the vision estimate; once in the local frame, once in
the global frame through the vehicle's origin. The truth judges the tracking (bench/missions.py measures
it over several seeds). Then, on the TEST ONLY truth estimator: the operator taking over, the mission
resumed, and the link-loss failsafe stopping it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.mission_flight import (
    SQUARE_NE_M,
    MissionFlight,
    RadioClient,
    fly_mission,
    local_item,
    reached_times_us,
    tracking_of,
)
from ofnav.flight import Flight
from ofnav.scenarios.spec import parse_scenario
from onboard.mission.executor import MissionState
from onboard.mission.plan import GoToStep
from protocol.mavlink import ofnav as mavlink


@pytest.fixture(scope="module")
def local() -> MissionFlight:
    return fly_mission(seed=1, global_frame=False)


@pytest.fixture(scope="module")
def global_() -> MissionFlight:
    return fly_mission(seed=1, global_frame=True)


def _flown_in_order(mission: MissionFlight) -> None:
    client = mission.client
    acks = [m for m in client.of_type(mavlink.MAVLink_mission_ack_message) if client.mine(m)]
    assert [a.type for a in acks] == [mavlink.MAV_MISSION_ACCEPTED]
    started = [m for m in client.of_type(mavlink.MAVLink_command_ack_message) if client.mine(m)]
    assert [(a.command, a.result) for a in started] == [
        (mavlink.MAV_CMD_MISSION_START, mavlink.MAV_RESULT_ACCEPTED)
    ]
    reached = [m.seq for m in client.of_type(mavlink.MAVLink_mission_item_reached_message)]
    assert reached == [0, 1, 2, 3, 4, 5]
    current = client.of_type(mavlink.MAVLink_mission_current_message)
    seqs = [m.seq for m in current if m.mission_state == mavlink.MISSION_STATE_ACTIVE]
    assert sorted(set(seqs)) == [0, 1, 2, 3, 4, 5] and seqs == sorted(seqs)
    assert current[-1].mission_state == mavlink.MISSION_STATE_COMPLETE and current[-1].seq == 6
    assert "mission complete: landed" in client.texts()
    # The vehicle reports the modes it flies the mission in: a mission is not a mode of its own.
    names = mission.result.metrics.mode_names
    assert names == ["DISARMED", "IDLE", "TAKEOFF", "HOVER", "POSITION", "LAND", "DISARMED"]
    landings = [t for t in mission.flight.sim.vehicle.touchdowns if t.time_us > 3_000_000]
    assert landings and abs(landings[0].vertical_speed_mps) <= 0.5


@pytest.mark.parametrize("frame", ["local", "global"])
def test_a_four_waypoint_mission_is_uploaded_and_flown_on_vision_and_lands(
    frame: str, local: MissionFlight, global_: MissionFlight
) -> None:
    _flown_in_order(local if frame == "local" else global_)


@pytest.mark.parametrize("frame", ["local", "global"])
def test_the_mission_tracks_its_legs_against_truth(
    frame: str, local: MissionFlight, global_: MissionFlight
) -> None:
    tracking = tracking_of(local if frame == "local" else global_)
    # About twice what the seeds of bench/missions.py fly (0.12-0.2 m RMS, 0.3 m at most across the
    # legs, 0.2-0.33 m from the waypoints, most of it the odometer's drift over the 8 m flown).
    assert tracking.rms_cross_track_m <= 0.35
    assert tracking.max_cross_track_m <= 0.7
    assert tracking.rms_height_error_m <= 0.15
    assert tracking.max_arrival_error_m <= 0.6
    assert tracking.max_estimate_error_m <= 0.5


def test_the_global_mission_is_the_local_one_through_the_origin(
    local: MissionFlight, global_: MissionFlight
) -> None:
    converted = global_.flight.onboard.missions.executor.plan.steps
    assert len(converted) == len(local.flight.onboard.missions.executor.plan.steps) == 6
    corners = [s for s in converted if isinstance(s, GoToStep)]
    # 1e-7 deg is 1.1 cm of latitude: MISSION_ITEM_INT's resolution.
    np.testing.assert_allclose([c.position_ne_m for c in corners], SQUARE_NE_M, atol=0.012)
    assert [c.height_m for c in corners] == [pytest.approx(1.5)] * 4


def test_the_mission_downloads_as_it_was_uploaded(local: MissionFlight) -> None:
    client = local.client
    assert [(m.seq, m.frame, m.command, m.x, m.y, m.z) for m in client.downloaded] == [
        (m.seq, m.frame, m.command, m.x, m.y, m.z) for m in client.upload
    ]


# --- stops and resumption, on the TEST ONLY truth estimator (the mission's logic, not the vision) -------

STOPS = """
name = "mission_stops"
seed = 4
duration_s = 40.0
estimator = "truth"
[[commands]]
at_s = 1.0
do = "arm"
[[commands]]
at_s = 9.0
do = "hover"
[[faults]]
at_s = 20.0
kind = "radio_cut"
"""


@pytest.fixture(scope="module")
def stops() -> tuple[Flight, RadioClient, list[str]]:
    flight = Flight(parse_scenario(STOPS, "mission_stops"), camera_enabled=False)
    said: list[str] = []
    flight.onboard.status_text_listeners.append(lambda text, severity: said.append(text))
    client = RadioClient(flight)
    takeoff, waypoint, land = (
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LAND,
    )
    items = [
        local_item(0, takeoff, 0.0, 0.0, 1.5),
        local_item(1, waypoint, 4.0, 0.0, 1.5),
        local_item(2, waypoint, 4.0, 4.0, 1.5),
        local_item(3, land, 4.0, 4.0, 0.0),
    ]
    client.upload_at(0.5, items)
    client.command_at(1.5, mavlink.MAV_CMD_MISSION_START, 1.0)  # armed on the ground, not at the take-off
    client.command_at(2.0, mavlink.MAV_CMD_MISSION_START, 0.0)
    client.command_at(12.0, mavlink.MAV_CMD_MISSION_START, math.nan)  # resume at the current item
    flight.run()
    return flight, client, said


def test_a_mission_started_on_the_ground_must_start_at_its_take_off(
    stops: tuple[Flight, RadioClient, list[str]],
) -> None:
    _, client, said = stops
    results = [m.result for m in client.of_type(mavlink.MAVLink_command_ack_message) if client.mine(m)]
    assert results[0] == mavlink.MAV_RESULT_DENIED
    # What the vehicle said, whole (longer texts reach the ground in 50-byte STATUSTEXT chunks).
    assert "mission start refused: on the ground, and item 1 is not a take-off" in said


def test_the_operator_s_command_pauses_the_mission_and_a_start_resumes_it(
    stops: tuple[Flight, RadioClient, list[str]],
) -> None:
    _, client, _ = stops
    results = [m.result for m in client.of_type(mavlink.MAVLink_command_ack_message) if client.mine(m)]
    assert results == [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_ACCEPTED]
    texts = client.texts()
    assert "mission paused at item 1: the operator took over" in texts
    assert "mission resumed at item 1" in texts
    paused = texts.index("mission paused at item 1: the operator took over")
    assert texts[paused + 1] == "HOVER: commanded"  # the ground's hover (its event told at the next step)
    reached = reached_times_us(client)
    assert reached[1] > 12_000_000  # item 1 reached after the resumption


def test_the_link_loss_failsafe_stops_the_mission(stops: tuple[Flight, RadioClient, list[str]]) -> None:
    flight, _, said = stops
    # The radio is cut: the vehicle says it to no one, so it is read where it is said.
    assert "mission paused at item 2: failsafe, EMERGENCY_LAND" in said
    assert said.index("EMERGENCY_LAND: link lost for 5.0 s") < said.index(
        "mission paused at item 2: failsafe, EMERGENCY_LAND"
    )
    assert flight.onboard.missions.executor.state is MissionState.PAUSED
    assert flight.onboard.modes.mode.name == "DISARMED"
