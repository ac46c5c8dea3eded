"""The vehicle's state as the standard MAVLink messages a stock client reads.

The node takes a :class:`VehicleSnapshot` at each stream tick; each builder here turns it into one
message, or None when the vehicle has nothing to say in it yet (no attitude before the AHRS has
initialised, no global position without a horizontal position estimate). Units and frames are
MAVLink's: local NED metres from the take-off point, heights up positive converted to NED down,
geodetic positions from the vision estimate through the configured origin
(:mod:`protocol.geometry.geodesy`), never a GPS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.control.controller import ControlCommand, TranslationSetpoint
from onboard.estimation.estimate import StateEstimate
from protocol.flight_modes import FlightMode
from protocol.geometry.geodesy import GeodeticOrigin, geodetic_from_ned
from protocol.mavlink import ofnav as mavlink

#: MAVLink's "unknown" of the uint16 heading fields.
UNKNOWN_HEADING = 65535
#: The MAVLink version number HEARTBEAT carries (MAVLink 2 sends 3, as every stack does).
MAVLINK_VERSION = 3

_AUTONOMOUS = (FlightMode.TAKEOFF, FlightMode.HOVER, FlightMode.LAND, FlightMode.EMERGENCY_LAND)
_GUIDED = (FlightMode.VELOCITY, FlightMode.POSITION)


@dataclass(frozen=True, eq=False)
class VehicleSnapshot:
    """What the telemetry reports, taken at one instant.

    Attributes:
        time_us: the node's time [us].
        mode: the flight mode.
        custom_mode: HEARTBEAT.custom_mode for it (:mod:`protocol.mavlink.custom_mode`).
        estimate: the main state estimate, None before the AHRS has initialised.
        euler_rad: (3,) roll, pitch, yaw (ZYX) of the AHRS [rad], None with the estimate.
        baro_height_m: the barometer-inertial height [m], NaN when unknown.
        control: what the controller flies now (None before the first control step).
    """

    time_us: int
    mode: FlightMode
    custom_mode: int
    estimate: StateEstimate | None
    euler_rad: np.ndarray | None
    baro_height_m: float
    control: ControlCommand | None

    @property
    def boot_ms(self) -> int:
        """MAVLink's time_boot_ms (wraps at 2^32 ms)."""
        return (self.time_us // 1000) & 0xFFFFFFFF


def base_mode(mode: FlightMode) -> int:
    """HEARTBEAT.base_mode: custom mode always; armed unless DISARMED; stabilised in the air; the
    pilot's input in MANUAL; AUTO where the vehicle flies to its own goals (take-off, hover, the
    landings), GUIDED where it flies the setpoints it is sent (VELOCITY, POSITION)."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode is not FlightMode.DISARMED:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if mode.airborne:
        flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode is FlightMode.MANUAL:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode in _AUTONOMOUS:
        flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    elif mode in _GUIDED:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    return flags


def system_status(mode: FlightMode) -> int:
    """HEARTBEAT.system_status: STANDBY on the ground, EMERGENCY in the failsafe landing, else ACTIVE."""
    if mode is FlightMode.EMERGENCY_LAND:
        return mavlink.MAV_STATE_EMERGENCY
    if mode in (FlightMode.DISARMED, FlightMode.IDLE):
        return mavlink.MAV_STATE_STANDBY
    return mavlink.MAV_STATE_ACTIVE


def landed_state(mode: FlightMode) -> int:
    """EXTENDED_SYS_STATE.landed_state of a flight mode."""
    if mode in (FlightMode.DISARMED, FlightMode.IDLE):
        return mavlink.MAV_LANDED_STATE_ON_GROUND
    if mode is FlightMode.TAKEOFF:
        return mavlink.MAV_LANDED_STATE_TAKEOFF
    if mode in (FlightMode.LAND, FlightMode.EMERGENCY_LAND):
        return mavlink.MAV_LANDED_STATE_LANDING
    return mavlink.MAV_LANDED_STATE_IN_AIR


def heartbeat(snapshot: VehicleSnapshot) -> mavlink.MAVLink_heartbeat_message:
    mode = snapshot.mode
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_GENERIC,
        base_mode(mode),
        snapshot.custom_mode,
        system_status(mode),
        MAVLINK_VERSION,
    )


def extended_sys_state(snapshot: VehicleSnapshot) -> mavlink.MAVLink_extended_sys_state_message:
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state(snapshot.mode)
    )


def attitude(snapshot: VehicleSnapshot) -> mavlink.MAVLink_attitude_message | None:
    if snapshot.estimate is None or snapshot.euler_rad is None:
        return None
    roll, pitch, yaw = (float(a) for a in snapshot.euler_rad)
    rates = snapshot.estimate.rates_frd_radps
    return mavlink.MAVLink_attitude_message(snapshot.boot_ms, roll, pitch, yaw, rates[0], rates[1], rates[2])


def local_position_ned(snapshot: VehicleSnapshot) -> mavlink.MAVLink_local_position_ned_message | None:
    """LOCAL_POSITION_NED from the estimate (NaN where it has no value: position before the odometer
    has one, height in velocity-only flight)."""
    estimate = snapshot.estimate
    if estimate is None:
        return None
    p, v = estimate.position_ne_m, estimate.velocity_ned_mps
    return mavlink.MAVLink_local_position_ned_message(
        snapshot.boot_ms, p[0], p[1], -estimate.height_m, v[0], v[1], v[2]
    )


def _cm_per_s(value: float) -> int:
    """A velocity [m/s] in MAVLink's int16 cm/s (0 when unknown, clipped to the field)."""
    return min(max(round(value * 100.0), -32768), 32767) if math.isfinite(value) else 0


def global_position_int(
    snapshot: VehicleSnapshot, origin: GeodeticOrigin
) -> mavlink.MAVLink_global_position_int_message | None:
    """GLOBAL_POSITION_INT: the vision estimate's position and height through the origin; None while
    the estimate has no horizontal position or no height (MAVLink has no "unknown" for them)."""
    estimate = snapshot.estimate
    if estimate is None or not (estimate.has_position and estimate.has_height):
        return None
    north, east = (float(x) for x in estimate.position_ne_m)
    lat_deg, lon_deg, alt_msl_m = geodetic_from_ned(origin, [north, east, -estimate.height_m])
    v = estimate.velocity_ned_mps
    heading = UNKNOWN_HEADING
    if snapshot.euler_rad is not None:
        heading = round(math.degrees(float(snapshot.euler_rad[2])) % 360.0 * 100.0) % 36000
    return mavlink.MAVLink_global_position_int_message(
        snapshot.boot_ms,
        round(lat_deg * 1e7),
        round(lon_deg * 1e7),
        round(alt_msl_m * 1000.0),
        round(estimate.height_m * 1000.0),
        _cm_per_s(float(v[0])),
        _cm_per_s(float(v[1])),
        _cm_per_s(float(v[2])),
        heading,
    )


def altitude(snapshot: VehicleSnapshot, origin: GeodeticOrigin) -> mavlink.MAVLink_altitude_message | None:
    """ALTITUDE: the estimate's height (local and, through the origin, above mean sea level) and the
    barometer-inertial height beside it (``altitude_relative``), for the ground to compare."""
    estimate = snapshot.estimate
    if estimate is None:
        return None
    nan = math.nan
    height = estimate.height_m
    return mavlink.MAVLink_altitude_message(
        snapshot.time_us, nan, origin.alt_msl_m + height, height, snapshot.baro_height_m, nan, nan
    )


def position_target_local_ned(
    snapshot: VehicleSnapshot,
) -> mavlink.MAVLink_position_target_local_ned_message | None:
    """POSITION_TARGET_LOCAL_NED: what the translation loops track now (the echo of a setpoint); None
    in the modes that fly an attitude or nothing."""
    control = snapshot.control
    if snapshot.estimate is None or not isinstance(control, TranslationSetpoint):
        return None
    position = control.position_ne_m if control.position_ne_m is not None else np.full(2, np.nan)
    height = control.height_m if control.height_m is not None else math.nan
    return mavlink.MAVLink_position_target_local_ned_message(
        snapshot.boot_ms,
        mavlink.MAV_FRAME_LOCAL_NED,
        0,
        position[0],
        position[1],
        -height,
        control.velocity_ne_mps[0],
        control.velocity_ne_mps[1],
        -control.climb_rate_mps,
        0,
        0,
        0,
        control.yaw_rad if control.yaw_rad is not None else math.nan,
        control.yaw_rate_radps,
    )


def home_position(snapshot: VehicleSnapshot, origin: GeodeticOrigin) -> mavlink.MAVLink_home_position_message:
    """HOME_POSITION: the take-off point, the local frame's origin (0, 0, 0), at the configured origin."""
    return mavlink.MAVLink_home_position_message(
        round(origin.lat_deg * 1e7),
        round(origin.lon_deg * 1e7),
        round(origin.alt_msl_m * 1000.0),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        snapshot.time_us,
    )


def gps_global_origin(
    snapshot: VehicleSnapshot, origin: GeodeticOrigin
) -> mavlink.MAVLink_gps_global_origin_message:
    """GPS_GLOBAL_ORIGIN: the configured origin of the local frame (its name is MAVLink's; no GPS)."""
    return mavlink.MAVLink_gps_global_origin_message(
        round(origin.lat_deg * 1e7),
        round(origin.lon_deg * 1e7),
        round(origin.alt_msl_m * 1000.0),
        snapshot.time_us,
    )
