"""Mission items and the plan: the two item messages read into one form and written back, each item's
conversion into what the vehicle flies (local and global frames, through the geodetic origin), and
every refusal with its standard MAV_MISSION_RESULT."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.mission.items import MissionItem
from onboard.mission.params import MissionParams
from onboard.mission.plan import (
    DelayStep,
    GoToStep,
    LandStep,
    PlanError,
    Planner,
    SpeedStep,
    TakeoffStep,
)
from protocol.geometry.geodesy import GeodeticOrigin, geodetic_from_ned
from protocol.mavlink import ofnav as mavlink

ORIGIN = GeodeticOrigin(lat_deg=35.6275, lon_deg=140.1040, alt_msl_m=40.0)
NAN = math.nan
WAYPOINT, TAKEOFF, LAND = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND
LOCAL, RELATIVE_INT = mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def item(
    command: int,
    x: float = 0.0,
    y: float = 0.0,
    z: float = -1.5,
    frame: int = LOCAL,
    seq: int = 0,
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, NAN),
) -> MissionItem:
    """An item in natural units (local: metres, z down)."""
    return MissionItem(seq, frame, command, seq == 0, True, *params, x, y, z)


def int_message(
    command: int,
    x: int,
    y: int,
    z: float,
    frame: int,
    seq: int = 0,
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, NAN),
) -> mavlink.MAVLink_mission_item_int_message:
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, 0, 1, *params, x, y, z, mavlink.MAV_MISSION_TYPE_MISSION
    )


@pytest.fixture
def planner() -> Planner:
    return Planner(MissionParams(), ORIGIN, max_speed_mps=1.0)


def refusal(planner: Planner, bad: MissionItem) -> PlanError:
    with pytest.raises(PlanError) as raised:
        planner.step(bad)
    return raised.value


# --- the item messages --------------------------------------------------------------------------------


def test_an_item_int_in_a_global_frame_reads_degrees_and_writes_back_the_same_integers() -> None:
    message = int_message(
        WAYPOINT, 356_275_123, 1_401_040_987, 2.5, RELATIVE_INT, params=(1.0, 0.5, 0.0, 90.0)
    )
    read = MissionItem.from_message(message)
    assert (read.x, read.y) == (35.6275123, 140.1040987) and read.z == pytest.approx(2.5)
    back = read.to_item_int(255, 190)
    assert (back.x, back.y, back.seq, back.frame, back.command) == (
        356_275_123,
        1_401_040_987,
        0,
        RELATIVE_INT,
        WAYPOINT,
    )
    assert (back.param1, back.param2, back.param4) == (1.0, 0.5, 90.0)
    assert (back.target_system, back.target_component) == (255, 190)


def test_an_item_int_in_the_local_frame_carries_metres_times_1e4() -> None:
    read = MissionItem.from_message(int_message(WAYPOINT, 21_234, -5_000, -1.5, LOCAL))
    assert read.x == pytest.approx(2.1234) and read.y == pytest.approx(-0.5)
    assert (read.to_item_int(1, 1).x, read.to_item_int(1, 1).y) == (21_234, -5_000)


def test_a_legacy_item_is_floats_in_natural_units_both_ways() -> None:
    legacy = mavlink.MAVLink_mission_item_message(
        1, 1, 3, RELATIVE_INT, WAYPOINT, 0, 1, 0.0, 0.0, 0.0, NAN, 35.6275, 140.104, 2.0, 0
    )
    read = MissionItem.from_message(legacy)
    assert (read.seq, read.x, read.y, read.z) == (3, 35.6275, 140.104, 2.0)
    assert read.to_item_int(1, 1).x == 356_275_000
    written = read.to_item(1, 1)
    assert isinstance(written, mavlink.MAVLink_mission_item_message) and written.x == 35.6275


@pytest.mark.parametrize(("x", "y"), [(0, 0), (2**31 - 1, 1_401_040_000)])
def test_an_unset_global_position_in_an_item_int_is_nan(x: int, y: int) -> None:
    read = MissionItem.from_message(int_message(LAND, x, y, 0.0, RELATIVE_INT))
    assert math.isnan(read.x) and math.isnan(read.y)


# --- conversions --------------------------------------------------------------------------------------


def test_a_local_waypoint_is_north_east_and_height_with_its_hold_radius_and_heading(planner: Planner) -> None:
    step = planner.step(item(WAYPOINT, 2.0, -1.0, -1.8, params=(3.0, 0.6, 0.0, 90.0)))
    assert isinstance(step, GoToStep)
    assert step.position_ne_m.tolist() == [2.0, -1.0] and step.height_m == pytest.approx(1.8)
    assert (step.hold_s, step.acceptance_radius_m) == (3.0, 0.6)
    assert step.yaw_rad == pytest.approx(math.pi / 2)


def test_a_waypoint_without_radius_or_heading_takes_the_vehicle_s_and_keeps_its_heading(
    planner: Planner,
) -> None:
    step = planner.step(item(WAYPOINT, 1.0, 1.0, params=(NAN, 0.0, 0.0, NAN)))
    assert isinstance(step, GoToStep)
    assert (step.hold_s, step.acceptance_radius_m, step.yaw_rad) == (
        0.0,
        MissionParams().acceptance_radius_m,
        None,
    )


def test_a_global_waypoint_is_converted_through_the_origin(planner: Planner) -> None:
    lat, lon, _ = geodetic_from_ned(ORIGIN, [12.0, -7.5, 0.0])
    message = int_message(WAYPOINT, round(lat * 1e7), round(lon * 1e7), 2.0, RELATIVE_INT)
    step = planner.step(MissionItem.from_message(message))
    assert isinstance(step, GoToStep)
    # 1e-7 deg of latitude is 1.1 cm: the integer form's resolution.
    np.testing.assert_allclose(step.position_ne_m, [12.0, -7.5], atol=0.011)
    assert step.height_m == pytest.approx(2.0)


def test_mav_frame_global_altitudes_are_above_sea_level(planner: Planner) -> None:
    step = planner.step(
        item(WAYPOINT, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_msl_m + 3.0, mavlink.MAV_FRAME_GLOBAL)
    )
    assert isinstance(step, GoToStep) and step.height_m == pytest.approx(3.0)
    np.testing.assert_allclose(step.position_ne_m, [0.0, 0.0], atol=1e-6)


def test_a_take_off_is_its_height_wherever_it_says_it_is(planner: Planner) -> None:
    assert planner.step(item(TAKEOFF, 5.0, 5.0, -2.0)) == TakeoffStep(2.0)
    takeoff = item(
        TAKEOFF, ORIGIN.lat_deg + 0.001, ORIGIN.lon_deg, 1.5, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    )
    assert planner.step(takeoff) == TakeoffStep(1.5)


def test_a_landing_with_and_without_a_position(planner: Planner) -> None:
    there = planner.step(item(LAND, 1.0, 2.0, 0.0))
    assert isinstance(there, LandStep) and there.position_ne_m is not None
    assert there.position_ne_m.tolist() == [1.0, 2.0]
    here = planner.step(MissionItem.from_message(int_message(LAND, 0, 0, 0.0, RELATIVE_INT)))
    assert isinstance(here, LandStep) and here.position_ne_m is None


def test_loiter_time_delay_and_speed_change(planner: Planner) -> None:
    loiter = planner.step(item(mavlink.MAV_CMD_NAV_LOITER_TIME, 1.0, 0.0, params=(8.0, 0.0, 2.0, 0.0)))
    assert isinstance(loiter, GoToStep) and loiter.hold_s == 8.0
    # MAVSDK's loiter: NAV_DELAY in MAV_FRAME_MISSION, params 2-4 -1.
    delay = item(mavlink.MAV_CMD_NAV_DELAY, frame=mavlink.MAV_FRAME_MISSION, params=(4.0, -1.0, -1.0, -1.0))
    assert planner.step(delay) == DelayStep(4.0)
    speed = mavlink.MAV_CMD_DO_CHANGE_SPEED
    assert planner.step(item(speed, params=(1.0, 0.5, -1.0, 0.0))) == SpeedStep(0.5)
    assert planner.step(item(speed, params=(0.0, -1.0, -1.0, 0.0))) == SpeedStep(None)
    assert planner.step(item(speed, params=(1.0, -2.0, -1.0, 0.0))) == SpeedStep(MissionParams().speed_mps)


# --- refusals -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("bad", "result", "words"),
    [
        (item(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), mavlink.MAV_MISSION_UNSUPPORTED, "NAV_RETURN_TO_LAUNCH"),
        (item(mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST), mavlink.MAV_MISSION_UNSUPPORTED, "is not supported"),
        (item(WAYPOINT, frame=mavlink.MAV_FRAME_BODY_FRD), mavlink.MAV_MISSION_UNSUPPORTED_FRAME, "BODY_FRD"),
        (
            item(WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT),
            mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
            "TERRAIN",
        ),
        (item(WAYPOINT, 60.0, 0.0), mavlink.MAV_MISSION_INVALID_PARAM5_X, "60.0 m north"),
        (item(WAYPOINT, 3.0, -51.0), mavlink.MAV_MISSION_INVALID_PARAM6_Y, "at most 50 m"),
        (item(WAYPOINT, NAN, 1.0), mavlink.MAV_MISSION_INVALID_PARAM5_X, "needs a position"),
        (item(WAYPOINT, math.inf, 0.0), mavlink.MAV_MISSION_INVALID_PARAM5_X, "inf"),
        (item(WAYPOINT, 1.0, 1.0, 0.0), mavlink.MAV_MISSION_INVALID_PARAM7, "height 0.00 m"),
        (item(WAYPOINT, 1.0, 1.0, 0.5), mavlink.MAV_MISSION_INVALID_PARAM7, "height -0.50 m"),
        (item(TAKEOFF, z=-0.2), mavlink.MAV_MISSION_INVALID_PARAM7, "[0.5, 10.0] m"),
        (item(TAKEOFF, z=-25.0), mavlink.MAV_MISSION_INVALID_PARAM7, "25.00 m"),
        (
            item(WAYPOINT, params=(-1.0, 0.0, 0.0, NAN)),
            mavlink.MAV_MISSION_INVALID_PARAM1,
            "hold time -1.0 s",
        ),
        (item(WAYPOINT, params=(1e6, 0.0, 0.0, NAN)), mavlink.MAV_MISSION_INVALID_PARAM1, "[0, 600] s"),
        (item(WAYPOINT, params=(0.0, math.inf, 0.0, NAN)), mavlink.MAV_MISSION_INVALID_PARAM2, "radius"),
        (item(WAYPOINT, params=(0.0, 0.0, 0.0, math.inf)), mavlink.MAV_MISSION_INVALID_PARAM4, "heading"),
        (
            item(mavlink.MAV_CMD_NAV_DELAY, params=(-1.0, 12.0, 30.0, 0.0)),
            mavlink.MAV_MISSION_INVALID_PARAM1,
            "time of day",
        ),
        (
            item(mavlink.MAV_CMD_DO_CHANGE_SPEED, params=(1.0, 5.0, -1.0, 0.0)),
            mavlink.MAV_MISSION_INVALID_PARAM2,
            "up to 1.0 m/s",
        ),
        (
            item(mavlink.MAV_CMD_DO_CHANGE_SPEED, params=(2.0, 0.5, -1.0, 0.0)),
            mavlink.MAV_MISSION_INVALID_PARAM1,
            "speed type 2.0",
        ),
        (
            item(WAYPOINT, 91.0, 0.0, 2.0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT),
            mavlink.MAV_MISSION_INVALID_PARAM5_X,
            "latitude 91.0",
        ),
        (
            item(WAYPOINT, ORIGIN.lat_deg + 0.01, ORIGIN.lon_deg, 2.0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT),
            mavlink.MAV_MISSION_INVALID_PARAM5_X,
            "1109.5 m from the take-off point",
        ),
    ],
)
def test_an_item_the_vehicle_cannot_fly_is_refused_with_its_result(
    planner: Planner, bad: MissionItem, result: int, words: str
) -> None:
    error = refusal(planner, bad)
    assert error.result == result and error.seq == bad.seq
    assert words in str(error)


def test_without_an_origin_global_frames_are_refused_and_local_ones_taken() -> None:
    planner = Planner(MissionParams(), None, 1.0)
    error = refusal(planner, item(WAYPOINT, 35.6, 140.1, 2.0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT))
    assert error.result == mavlink.MAV_MISSION_UNSUPPORTED_FRAME and "origin" in error.reason
    assert isinstance(planner.step(item(WAYPOINT, 1.0, 0.0)), GoToStep)


def test_a_whole_mission_takes_off_first_and_ends_at_its_landing(planner: Planner) -> None:
    good = [item(TAKEOFF, seq=0), item(WAYPOINT, 1.0, 0.0, seq=1), item(LAND, seq=2)]
    plan = planner.plan(good)
    assert [type(s) for s in plan.steps] == [TakeoffStep, GoToStep, LandStep] and plan.items == tuple(good)
    late_takeoff = [item(WAYPOINT, 1.0, 0.0, seq=0), item(TAKEOFF, seq=1)]
    with pytest.raises(PlanError, match="take-off can only be the first") as raised:
        planner.plan(late_takeoff)
    assert raised.value.result == mavlink.MAV_MISSION_INVALID_SEQUENCE and raised.value.seq == 1
    after_landing = [item(TAKEOFF, seq=0), item(LAND, seq=1), item(WAYPOINT, 1.0, 0.0, seq=2)]
    with pytest.raises(PlanError, match="follows the landing") as raised:
        planner.plan(after_landing)
    assert raised.value.result == mavlink.MAV_MISSION_INVALID_SEQUENCE and raised.value.seq == 2
    # Flown from the air: no take-off needed.
    assert len(planner.plan([item(WAYPOINT, 1.0, 0.0, seq=0)])) == 1


def test_mission_params_are_checked() -> None:
    with pytest.raises(ValueError, match="settle_time_s must be positive"):
        MissionParams(settle_time_s=0.0)
    with pytest.raises(ValueError, match="min_height_m"):
        MissionParams(min_height_m=5.0, max_height_m=4.0)
    with pytest.raises(ValueError, match="max_speed_mps"):
        Planner(MissionParams(), None, 0.0)
