"""What each COMMAND_LONG and COMMAND_INT asks of the vehicle, and how setpoints become the mode
machine's references (frames, type masks, the panel's limits)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.mavlink.commands import (
    CommandContext,
    CommandRequest,
    Fly,
    GetInterval,
    NotMine,
    Refuse,
    RequestMessage,
    SetInterval,
    StartOffboard,
    interpret,
)
from onboard.mavlink.setpoints import Pose, SetpointLimits, global_setpoint, local_setpoint
from onboard.modes.commands import Arm, Disarm, Hover, Land, SetPosition, SetVelocity, Takeoff
from protocol.geometry.geodesy import SIMULATED_SITE, geodetic_from_ned
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.commanding import (
    IGNORE_ACCELERATION,
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
)

ORIGIN = SIMULATED_SITE
NAN = math.nan
CONTEXT = CommandContext(1.5, ORIGIN, np.array([2.0, -1.0]), 1.2)


def long(command: int, *params: float) -> CommandRequest:
    """A COMMAND_LONG from a MAVSDK-like client (system 245, component 190)."""
    p = [*params] + [0.0] * (7 - len(params))
    message = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
    message._header = mavlink.MAVLink_header(message.id, srcSystem=245, srcComponent=190)
    return CommandRequest.from_long(message)


def command_int(
    command: int, frame: int, *params: float, x: int = 0, y: int = 0, z: float = 0.0
) -> CommandRequest:
    p1, p2, p3, p4 = ([*params] + [0.0] * 4)[:4]
    message = mavlink.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
    message._header = mavlink.MAVLink_header(message.id, srcSystem=245, srcComponent=190)
    return CommandRequest.from_int(message)


def test_requests_keep_the_sender_for_the_ack() -> None:
    request = long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert (request.source_system, request.source_component) == (245, 190)
    assert request.frame is None and request.param(1) == 1.0


def test_arm_disarm_and_the_kill_switch() -> None:
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert interpret(long(arm, 1.0), CONTEXT) == Fly(Arm())
    assert interpret(long(arm, 0.0), CONTEXT) == Fly(Disarm(force=False))
    assert interpret(long(arm, 0.0, 21196.0), CONTEXT) == Fly(Disarm(force=True))
    refused = interpret(long(arm, 2.0), CONTEXT)
    assert isinstance(refused, Refuse) and "param1" in refused.reason


def test_takeoff_height_from_param7_or_the_takeoff_height_parameter() -> None:
    takeoff = mavlink.MAV_CMD_NAV_TAKEOFF
    # ofnav's ground and MAVSDK (generic autopilot) send the height in param7; MAVProxy's "takeoff 2" too.
    assert interpret(long(takeoff, 0, 0, 0, NAN, 0, 0, 2.0), CONTEXT) == Fly(Takeoff(2.0))
    # PX4-style: no height given.
    assert interpret(long(takeoff, 0, 0, 0, NAN, NAN, NAN, NAN), CONTEXT) == Fly(Takeoff(1.5))
    for bad in (0.0, -1.0, math.inf):
        refused = interpret(long(takeoff, 0, 0, 0, 0, 0, 0, bad), CONTEXT)
        assert isinstance(refused, Refuse) and "not above the ground" in refused.reason


def test_takeoff_in_a_global_frame_reads_z_in_that_frame() -> None:
    takeoff = mavlink.MAV_CMD_NAV_TAKEOFF
    amsl = command_int(takeoff, mavlink.MAV_FRAME_GLOBAL_INT, z=ORIGIN.alt_msl_m + 2.5)
    assert interpret(amsl, CONTEXT) == Fly(Takeoff(2.5))
    relative = command_int(takeoff, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=3.0)
    assert interpret(relative, CONTEXT) == Fly(Takeoff(3.0))
    local = interpret(command_int(takeoff, mavlink.MAV_FRAME_LOCAL_NED, z=3.0), CONTEXT)
    assert isinstance(local, Refuse) and "MAV_FRAME_LOCAL_NED is not a global frame" in local.reason


@pytest.mark.parametrize(
    ("command", "expected"),
    [
        (mavlink.MAV_CMD_NAV_LAND, Fly(Land())),
        (mavlink.MAV_CMD_DO_LAND_START, Fly(Land())),  # MAVProxy's "land"
        (mavlink.MAV_CMD_NAV_LOITER_UNLIM, Fly(Hover())),
        (
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            RequestMessage(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        ),
        (mavlink.MAV_CMD_GET_HOME_POSITION, RequestMessage(mavlink.MAVLINK_MSG_ID_HOME_POSITION)),
        (mavlink.MAV_CMD_MISSION_START, NotMine()),  # the mission service's
        (mavlink.MAV_CMD_DO_FLIGHTTERMINATION, NotMine()),
    ],
)
def test_simple_commands(command: int, expected: object) -> None:
    assert interpret(long(command, 1.0), CONTEXT) == expected


def test_message_requests_and_intervals() -> None:
    attitude = float(mavlink.MAVLINK_MSG_ID_ATTITUDE)
    assert interpret(long(mavlink.MAV_CMD_REQUEST_MESSAGE, attitude), CONTEXT) == RequestMessage(30, 0.0)
    available = float(mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES)
    assert interpret(long(mavlink.MAV_CMD_REQUEST_MESSAGE, available, 3.0), CONTEXT) == RequestMessage(
        435, 3.0
    )
    assert interpret(long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 20000.0), CONTEXT) == SetInterval(
        30, 20000.0
    )
    assert interpret(long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, attitude), CONTEXT) == GetInterval(30)
    bad = interpret(long(mavlink.MAV_CMD_REQUEST_MESSAGE, 30.5), CONTEXT)
    assert isinstance(bad, Refuse) and "not a message id" in bad.reason
    wide = interpret(long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 70000.0), CONTEXT)
    assert isinstance(wide, Refuse) and "beyond MESSAGE_INTERVAL's ids" in wide.reason


def test_set_mode_offboard_as_mavsdk_sends_it() -> None:
    # MAVSDK: param1 custom mode enabled | armed, param2 PX4 OFFBOARD.
    param1 = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert interpret(long(mavlink.MAV_CMD_DO_SET_MODE, param1, 6.0, 0.0), CONTEXT) == StartOffboard()
    refused = interpret(long(mavlink.MAV_CMD_DO_SET_MODE, 0.0, 6.0), CONTEXT)
    assert isinstance(refused, Refuse) and refused.result == mavlink.MAV_RESULT_DENIED


def test_a_standard_mode_the_vehicle_lacks_fails_as_the_protocol_asks() -> None:
    standard = mavlink.MAV_CMD_DO_SET_STANDARD_MODE
    assert interpret(long(standard, float(mavlink.MAV_STANDARD_MODE_LAND)), CONTEXT) == Fly(Land())
    refused = interpret(long(standard, float(mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY)), CONTEXT)
    assert isinstance(refused, Refuse) and refused.result == mavlink.MAV_RESULT_FAILED
    assert "MAV_STANDARD_MODE_SAFE_RECOVERY" in refused.reason


def reposition_target(request: CommandRequest) -> SetPosition:
    action = interpret(request, CONTEXT)
    assert isinstance(action, Fly) and isinstance(action.command, SetPosition), action
    return action.command


def test_reposition_flies_to_the_global_point_through_the_origin() -> None:
    lat, lon, alt = geodetic_from_ned(ORIGIN, [10.0, -4.0, -2.0])
    # MAVSDK's goto_location: COMMAND_INT, MAV_FRAME_GLOBAL_INT, altitude above mean sea level.
    request = command_int(
        mavlink.MAV_CMD_DO_REPOSITION,
        mavlink.MAV_FRAME_GLOBAL_INT,
        -1.0,
        1.0,
        0.0,
        math.radians(90.0),
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=alt,
    )
    target = reposition_target(request)
    # degE7 is 1.1 cm of latitude.
    np.testing.assert_allclose(target.position_ne_m, [10.0, -4.0], atol=0.02)
    assert target.height_m == pytest.approx(2.0, abs=1e-3)
    assert target.yaw_rad == pytest.approx(math.pi / 2)


def test_reposition_keeps_what_is_nan_and_reads_relative_altitudes() -> None:
    keep_place = command_int(
        mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 0, 0, NAN, z=3.0
    )
    keep_place = CommandRequest(
        keep_place.command, (*keep_place.params[:4], NAN, NAN, 3.0), keep_place.frame, 245, 190
    )
    target = reposition_target(keep_place)
    np.testing.assert_allclose(target.position_ne_m, CONTEXT.position_ne_m)
    assert target.height_m == 3.0 and target.yaw_rad is None
    lat, lon, _ = geodetic_from_ned(ORIGIN, [5.0, 5.0, 0.0])
    keep_height = reposition_target(long(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, NAN))
    assert keep_height.height_m == CONTEXT.height_m
    # COMMAND_LONG carries degrees as float32: a few decimetres at this latitude.
    np.testing.assert_allclose(keep_height.position_ne_m, [5.0, 5.0], atol=0.6)


@pytest.mark.parametrize(
    ("params", "frame", "words"),
    [
        ((-1, 0, 0, NAN, 35.0, NAN, 10.0), None, "together"),
        ((-1, 0, 0, NAN, NAN, NAN, 30.0), None, "height_m must be positive"),  # 30 m AMSL is underground
        ((-1, 0, 0, NAN, 1.0, 2.0, 3.0), mavlink.MAV_FRAME_LOCAL_NED, "not a global frame"),
    ],
)
def test_bad_repositions_say_why(params: tuple[float, ...], frame: int | None, words: str) -> None:
    p1, p2, p3, p4, p5, p6, p7 = params
    request = CommandRequest(mavlink.MAV_CMD_DO_REPOSITION, (p1, p2, p3, p4, p5, p6, p7), frame, 245, 190)
    refused = interpret(request, CONTEXT)
    assert isinstance(refused, Refuse) and words in refused.reason, refused


# --- setpoints -------------------------------------------------------------------------------------

LIMITS = SetpointLimits(max_speed_mps=1.0, max_climb_rate_mps=0.5)
POSE = Pose(np.array([1.0, 2.0]), 1.5, math.pi / 2)  # facing east
#: MAVSDK's masks (offboard_impl.cpp): velocity NED keeps the yaw, position NED ignores the velocity.
VELOCITY_MASK = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW_RATE
POSITION_MASK = IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE


def local(
    frame: int,
    mask: int,
    xyz: tuple[float, float, float],
    v: tuple[float, float, float],
    yaw: float = 0.0,
    yaw_rate: float = 0.0,
) -> mavlink.MAVLink_set_position_target_local_ned_message:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, *xyz, *v, 0, 0, 0, yaw, yaw_rate
    )


def test_a_velocity_setpoint_flies_velocity_within_the_limits() -> None:
    setpoint = local_setpoint(
        local(mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, (0, 0, 0), (0.3, -0.4, -0.2), yaw=1.0), POSE, LIMITS
    )
    assert isinstance(setpoint.command, SetVelocity) and not setpoint.limited
    np.testing.assert_allclose(setpoint.command.velocity_ne_mps, [0.3, -0.4])
    assert setpoint.command.climb_rate_mps == pytest.approx(0.2)
    assert setpoint.command.yaw_rate_radps == 0.0  # the yaw is not flown, the yaw rate is ignored by the mask


def test_a_fast_velocity_setpoint_is_scaled_down_and_says_so() -> None:
    setpoint = local_setpoint(
        local(mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, (0, 0, 0), (3.0, 4.0, -2.0)), POSE, LIMITS
    )
    assert isinstance(setpoint.command, SetVelocity)
    np.testing.assert_allclose(setpoint.command.velocity_ne_mps, [0.6, 0.8])  # the direction kept
    assert setpoint.command.climb_rate_mps == 0.5
    assert "SP_MAX_SPEED" in setpoint.limited and "SP_MAX_CLIMB" in setpoint.limited


def test_yaw_rate_is_flown_when_the_mask_keeps_it() -> None:
    mask = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW
    setpoint = local_setpoint(
        local(mavlink.MAV_FRAME_LOCAL_NED, mask, (0, 0, 0), (0, 0, 0), yaw_rate=0.3), POSE, LIMITS
    )
    assert isinstance(setpoint.command, SetVelocity) and setpoint.command.yaw_rate_radps == pytest.approx(0.3)


def test_a_position_setpoint_with_its_yaw_and_without() -> None:
    setpoint = local_setpoint(
        local(mavlink.MAV_FRAME_LOCAL_NED, POSITION_MASK, (3, -2, -1.8), (9, 9, 9), yaw=0.5), POSE, LIMITS
    )
    assert isinstance(setpoint.command, SetPosition)
    np.testing.assert_allclose(setpoint.command.position_ne_m, [3, -2])
    assert setpoint.command.height_m == pytest.approx(1.8) and setpoint.command.yaw_rad == pytest.approx(0.5)
    no_yaw = local_setpoint(
        local(mavlink.MAV_FRAME_LOCAL_NED, POSITION_MASK | IGNORE_YAW, (3, -2, -1.8), (0, 0, 0)), POSE, LIMITS
    )
    assert isinstance(no_yaw.command, SetPosition) and no_yaw.command.yaw_rad is None


def test_body_frames_turn_with_the_heading_and_offsets_start_at_the_vehicle() -> None:
    # Facing east: forward is east, right is south.
    body_velocity = local_setpoint(
        local(mavlink.MAV_FRAME_BODY_NED, VELOCITY_MASK, (0, 0, 0), (0.5, 0.2, 0.0)), POSE, LIMITS
    )
    assert isinstance(body_velocity.command, SetVelocity)
    np.testing.assert_allclose(body_velocity.command.velocity_ne_mps, [-0.2, 0.5], atol=1e-12)
    body_position = local_setpoint(
        local(mavlink.MAV_FRAME_BODY_OFFSET_NED, POSITION_MASK, (1.0, 0.0, -0.5), (0, 0, 0)), POSE, LIMITS
    )
    assert isinstance(body_position.command, SetPosition)
    np.testing.assert_allclose(body_position.command.position_ne_m, [1.0, 3.0], atol=1e-12)
    assert body_position.command.height_m == pytest.approx(2.0)
    offset = local_setpoint(
        local(mavlink.MAV_FRAME_LOCAL_OFFSET_NED, POSITION_MASK, (1.0, 0.0, 0.0), (0, 0, 0)), POSE, LIMITS
    )
    assert isinstance(offset.command, SetPosition)
    np.testing.assert_allclose(offset.command.position_ne_m, [2.0, 2.0])


@pytest.mark.parametrize(
    ("frame", "mask", "xyz", "words"),
    [
        (mavlink.MAV_FRAME_LOCAL_ENU, VELOCITY_MASK, (0, 0, 0), "MAV_FRAME_LOCAL_ENU is not a local frame"),
        (
            mavlink.MAV_FRAME_LOCAL_NED,
            IGNORE_POSITION | IGNORE_VELOCITY,
            (0, 0, 0),
            "neither position nor velocity",
        ),
        (mavlink.MAV_FRAME_LOCAL_NED, POSITION_MASK, (0, 0, 0.5), "height_m must be positive"),
    ],
)
def test_setpoints_that_cannot_be_flown_say_why(
    frame: int, mask: int, xyz: tuple[float, float, float], words: str
) -> None:
    setpoint = local_setpoint(local(frame, mask, xyz, (0, 0, 0)), POSE, LIMITS)
    assert setpoint.command is None and words in setpoint.refusal


def test_a_global_setpoint_goes_through_the_origin() -> None:
    lat, lon, alt = geodetic_from_ned(ORIGIN, [-3.0, 7.0, -2.5])

    def message(frame: int, altitude: float) -> mavlink.MAVLink_set_position_target_global_int_message:
        return mavlink.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            frame,
            POSITION_MASK,
            round(lat * 1e7),
            round(lon * 1e7),
            altitude,
            0,
            0,
            0,
            0,
            0,
            0,
            0.0,
            0.0,
        )

    for frame, altitude in (
        (mavlink.MAV_FRAME_GLOBAL_INT, alt),
        (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 2.5),
        (
            mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
            2.5,
        ),  # the flat ground: above the terrain is above the origin
    ):
        setpoint = global_setpoint(message(frame, altitude), ORIGIN, LIMITS)
        assert isinstance(setpoint.command, SetPosition), setpoint
        np.testing.assert_allclose(setpoint.command.position_ne_m, [-3.0, 7.0], atol=0.02)
        assert setpoint.command.height_m == pytest.approx(2.5, abs=1e-4)
    refused = global_setpoint(message(mavlink.MAV_FRAME_LOCAL_NED, 2.5), ORIGIN, LIMITS)
    assert refused.command is None and "not a global frame" in refused.refusal
