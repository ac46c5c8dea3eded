"""The telemetry messages built from a snapshot of the vehicle: HEARTBEAT's flags, the global position
through the origin, what is not sent before there is something to say, SYS_STATUS's bits, and
AUTOPILOT_VERSION."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from onboard.control.controller import MotorsIdle, TranslationSetpoint
from onboard.estimation.estimate import StateEstimate
from onboard.mavlink.identity import CAPABILITIES, MISSION_CAPABILITIES, AutopilotIdentity
from onboard.mavlink.status import SensorHealth, sys_status
from onboard.mavlink.statustext import StatusTexts
from onboard.mavlink.telemetry import (
    VehicleSnapshot,
    altitude,
    attitude,
    base_mode,
    global_position_int,
    gps_global_origin,
    heartbeat,
    home_position,
    landed_state,
    local_position_ned,
    position_target_local_ned,
)
from protocol.flight_modes import FlightMode
from protocol.geometry.geodesy import GeodeticOrigin, geodetic_from_ned, ned_from_geodetic
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.custom_mode import custom_mode

ORIGIN = GeodeticOrigin(47.3977, 8.5456, 488.0)  # not the simulator's site: the origin is the config's


def snapshot(mode: FlightMode = FlightMode.HOVER, estimate: StateEstimate | None = None) -> VehicleSnapshot:
    if estimate is None:
        estimate = StateEstimate(
            time_us=12_345_678,
            velocity_ned_mps=np.array([0.5, -0.25, -0.1]),
            height_m=1.5,
            position_ne_m=np.array([12.0, -30.0]),
            healthy=True,
        )
    control = TranslationSetpoint(np.array([12.5, -30.0]), np.zeros(2), 1.5, 0.0, None)
    return VehicleSnapshot(
        12_345_678,
        mode,
        custom_mode(mode),
        estimate,
        np.array([0.01, -0.02, math.radians(-90.0)]),
        1.47,
        control,
    )


def test_heartbeat_says_what_the_vehicle_is_and_its_mode() -> None:
    m = heartbeat(snapshot(FlightMode.VELOCITY))
    assert (m.type, m.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC)
    assert m.custom_mode == custom_mode(FlightMode.VELOCITY) and m.mavlink_version == 3
    assert m.system_status == mavlink.MAV_STATE_ACTIVE


@pytest.mark.parametrize(
    ("mode", "on", "off"),
    [
        (
            FlightMode.DISARMED,
            0,
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED,
        ),
        (FlightMode.IDLE, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED),
        (
            FlightMode.MANUAL,
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED,
            mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED,
        ),
        (FlightMode.HOVER, mavlink.MAV_MODE_FLAG_AUTO_ENABLED, mavlink.MAV_MODE_FLAG_GUIDED_ENABLED),
        (FlightMode.POSITION, mavlink.MAV_MODE_FLAG_GUIDED_ENABLED, mavlink.MAV_MODE_FLAG_AUTO_ENABLED),
        (
            FlightMode.EMERGENCY_LAND,
            mavlink.MAV_MODE_FLAG_AUTO_ENABLED,
            mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
        ),
    ],
)
def test_base_mode_flags(mode: FlightMode, on: int, off: int) -> None:
    flags = base_mode(mode)
    assert flags & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert flags & on == on and flags & off == 0


def test_landed_states() -> None:
    assert landed_state(FlightMode.IDLE) == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert landed_state(FlightMode.TAKEOFF) == mavlink.MAV_LANDED_STATE_TAKEOFF
    assert landed_state(FlightMode.EMERGENCY_LAND) == mavlink.MAV_LANDED_STATE_LANDING
    assert landed_state(FlightMode.MANUAL) == mavlink.MAV_LANDED_STATE_IN_AIR


def test_the_global_position_is_the_local_estimate_through_the_origin() -> None:
    m = global_position_int(snapshot(), ORIGIN)
    assert m is not None
    lat, lon, alt = geodetic_from_ned(ORIGIN, [12.0, -30.0, -1.5])
    assert (m.lat, m.lon) == (round(lat * 1e7), round(lon * 1e7))
    assert (m.alt, m.relative_alt) == (round(alt * 1000), 1500)
    assert alt == pytest.approx(489.5)
    assert (m.vx, m.vy, m.vz) == (50, -25, -10) and m.hdg == 27000
    # And back: the map is invertible to the degE7 quantisation (1 cm).
    back = ned_from_geodetic(ORIGIN, m.lat / 1e7, m.lon / 1e7, m.alt / 1000)
    np.testing.assert_allclose(back, [12.0, -30.0, -1.5], atol=0.01)


def test_home_and_origin_are_the_configured_origin() -> None:
    home = home_position(snapshot(), ORIGIN)
    assert (home.latitude, home.longitude, home.altitude) == (473977000, 85456000, 488000)
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    origin = gps_global_origin(snapshot(), ORIGIN)
    assert (origin.latitude, origin.longitude, origin.altitude) == (473977000, 85456000, 488000)


def test_nothing_is_said_before_there_is_something_to_say() -> None:
    before = VehicleSnapshot(
        0, FlightMode.DISARMED, custom_mode(FlightMode.DISARMED), None, None, math.nan, None
    )
    assert (
        attitude(before) is None and local_position_ned(before) is None and altitude(before, ORIGIN) is None
    )
    assert global_position_int(before, ORIGIN) is None and position_target_local_ned(before) is None
    velocity_only = StateEstimate(velocity_ned_mps=np.zeros(3), height_m=1.0, healthy=True)
    assert global_position_int(snapshot(estimate=velocity_only), ORIGIN) is None
    idle = VehicleSnapshot(0, FlightMode.IDLE, 0, velocity_only, np.zeros(3), 0.0, MotorsIdle())
    assert position_target_local_ned(idle) is None


def test_local_position_attitude_altitude_and_the_setpoints_echo() -> None:
    s = snapshot()
    local = local_position_ned(s)
    assert local is not None and (local.x, local.y, local.z) == (12.0, -30.0, -1.5)
    assert local.time_boot_ms == 12_345
    att = attitude(s)
    assert att is not None and att.yaw == pytest.approx(math.radians(-90.0), abs=1e-6)
    alt = altitude(s, ORIGIN)
    assert (
        alt is not None
        and alt.altitude_amsl == pytest.approx(489.5)
        and alt.altitude_relative == pytest.approx(1.47)
    )
    echo = position_target_local_ned(s)
    assert echo is not None and (echo.x, echo.z) == (12.5, -1.5) and math.isnan(echo.yaw)


ALL_WELL = SensorHealth(
    imu_ok=True,
    baro_ok=True,
    ahrs_ok=True,
    vision=True,
    flow_ok=True,
    estimate_ok=True,
    armed=False,
    translation_control=False,
    position_control=False,
    armable=True,
)


def health(**changes: Any) -> SensorHealth:
    return replace(ALL_WELL, **changes)


def bits(value: int, *names: str) -> bool:
    return all(value & getattr(mavlink, f"MAV_SYS_STATUS_{name}") for name in names)


def test_sys_status_reports_the_vision_sensors_and_what_mavsdk_reads() -> None:
    m = sys_status(health())
    present = ("SENSOR_3D_GYRO", "SENSOR_3D_ACCEL", "SENSOR_3D_MAG", "SENSOR_ABSOLUTE_PRESSURE")
    vision = ("SENSOR_OPTICAL_FLOW", "SENSOR_VISION_POSITION")
    assert bits(m.onboard_control_sensors_present, *present, *vision, "AHRS", "PREARM_CHECK")
    assert bits(m.onboard_control_sensors_health, *present, *vision, "PREARM_CHECK")
    # No GPS: never claimed.
    assert not m.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert not m.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_EXTERNAL_GROUND_TRUTH
    lost = sys_status(health(flow_ok=False, estimate_ok=False, armable=False, imu_ok=False))
    assert bits(lost.onboard_control_sensors_present, *vision, "SENSOR_3D_GYRO")
    for name in (*vision, "PREARM_CHECK", "SENSOR_3D_GYRO"):
        assert not bits(lost.onboard_control_sensors_health, name), name


def test_sys_status_enables_the_control_loops_that_fly_and_reports_the_uplinks_drops() -> None:
    idle = sys_status(health())
    assert not bits(idle.onboard_control_sensors_enabled, "SENSOR_ATTITUDE_STABILIZATION")
    flying = sys_status(
        health(
            armed=True,
            translation_control=True,
            position_control=True,
            uplink_drop_rate=0.0123,
            uplink_errors=7,
        )
    )
    assert bits(
        flying.onboard_control_sensors_enabled,
        "SENSOR_ATTITUDE_STABILIZATION",
        "SENSOR_Z_ALTITUDE_CONTROL",
        "SENSOR_XY_POSITION_CONTROL",
        "SENSOR_MOTOR_OUTPUTS",
    )
    assert (flying.drop_rate_comm, flying.errors_comm) == (123, 7)
    assert flying.battery_remaining == -1  # no battery monitor


def test_the_test_truth_estimator_is_reported_as_external_ground_truth() -> None:
    m = sys_status(health(vision=False))
    assert m.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_EXTERNAL_GROUND_TRUTH
    assert not m.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW


def test_autopilot_version_states_the_protocols() -> None:
    m = AutopilotIdentity("0.1.2", "1").message()
    for name in (
        "MAVLINK2",
        "PARAM_FLOAT",
        "PARAM_ENCODE_BYTEWISE",
        "COMMAND_INT",
        "SET_POSITION_TARGET_LOCAL_NED",
    ):
        assert m.capabilities & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{name}"), name
    assert not m.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not CAPABILITIES & MISSION_CAPABILITIES  # missions are promised by the mission service
    assert m.flight_sw_version == (0 << 24) | (1 << 16) | (2 << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV
    assert m.uid != 0 and m.uid == AutopilotIdentity("9.9.9", "1").uid != AutopilotIdentity("0.1.2", "2").uid
    with pytest.raises(ValueError, match=r"major\.minor\.patch"):
        AutopilotIdentity("1.2", "1")


def test_long_status_texts_are_chunked_with_an_id() -> None:
    texts = StatusTexts()
    assert [(m.id, m.chunk_seq) for m in texts.messages("short", 6)] == [(0, 0)]
    long = "x" * 120
    chunks = texts.messages(long, 4)
    assert [(m.id, m.chunk_seq) for m in chunks] == [(1, 0), (1, 1), (1, 2)]
    assert b"".join(m.text if isinstance(m.text, bytes) else m.text.encode() for m in chunks) == long.encode()
    assert texts.messages(long, 4)[0].id == 2
