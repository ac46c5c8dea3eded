"""SYS_STATUS: which sensors and controllers the vehicle has, which it uses, and which are healthy.

=============================  ====================================  ==================================
bit                            present                               healthy
=============================  ====================================  ==================================
3D_GYRO, 3D_ACCEL, 3D_MAG      always (IMU 0, the primary)           its sample within 0.1 s, not failed
                                                                     (onboard.health), AHRS up
3D_GYRO2, 3D_ACCEL2, 3D_MAG2   once IMU 1 has sent a sample          the same for IMU 1
ABSOLUTE_PRESSURE              always (the barometer)                a sample within 0.1 s, a height
OPTICAL_FLOW                   with the vision estimator             a flow field within 0.5 s and
                                                                     the estimator using the flow
VISION_POSITION                with the vision estimator             its estimate can be flown on
EXTERNAL_GROUND_TRUTH          with the TEST ONLY truth estimator    its estimate can be flown on
AHRS                           always                                initialised
ANGULAR_RATE_CONTROL,          always; enabled when armed            always
ATTITUDE_STABILIZATION,
YAW_POSITION
Z_ALTITUDE_CONTROL,            always; enabled when the translation  the estimate can be flown on
XY_POSITION_CONTROL            loops fly (XY: with a position)
MOTOR_OUTPUTS                  always; enabled when armed            always
PREARM_CHECK                   always                                an arm and a take-off would be
                                                                     accepted now (MAVSDK's armable)
=============================  ====================================  ==================================

A sensor is enabled when it is present (each feeds the estimate all the time). MAVSDK's health reads
these bits: ``is_local_position_ok`` from OPTICAL_FLOW or VISION_POSITION, ``is_armable`` from
PREARM_CHECK; ``is_global_position_ok`` stays false, as there is no GPS (GPS is not set, never faked).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.mavlink import ofnav as mavlink

_S = mavlink
IMU_BITS = (
    _S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL | _S.MAV_SYS_STATUS_SENSOR_3D_MAG
)
IMU2_BITS = (
    _S.MAV_SYS_STATUS_SENSOR_3D_GYRO2 | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL2 | _S.MAV_SYS_STATUS_SENSOR_3D_MAG2
)
ATTITUDE_CONTROL_BITS = (
    _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
)
#: drop_rate_comm's unit: centi-percent.
_CENTI_PERCENT = 10_000
#: SYS_STATUS's "unknown" for the battery's voltage and current, and its remaining charge.
_UNKNOWN_U16 = 65535
_UNKNOWN_CURRENT = -1
_UNKNOWN_REMAINING = -1


@dataclass(frozen=True)
class SensorHealth:
    """What SYS_STATUS reports, as the node sees it at one instant.

    Attributes:
        imu_ok: IMU 0 (the primary) sent a sample recently, has not failed, and the AHRS has
            initialised.
        imu2_present: IMU 1 has sent a sample.
        imu2_ok: IMU 1 sent a sample recently and has not failed.
        baro_ok: a barometer sample arrived recently and the height filter has a height.
        ahrs_ok: the AHRS has initialised.
        vision: the estimator is the vision estimator (optic flow and vision position are present).
        flow_ok: flow fields arrive and the estimator is using them.
        estimate_ok: the translational estimate can be flown on.
        armed: the motors are armed.
        translation_control: the translation loops fly (a TranslationSetpoint or the blind climb rate).
        position_control: they hold a horizontal position.
        armable: an arm and a take-off would be accepted now.
        uplink_drop_rate: the fraction of the uplink packets dropped (bad, unsigned...), [0, 1].
        uplink_errors: uplink packets dropped since the start.
    """

    imu_ok: bool
    baro_ok: bool
    ahrs_ok: bool
    vision: bool
    flow_ok: bool
    estimate_ok: bool
    armed: bool
    translation_control: bool
    position_control: bool
    armable: bool
    uplink_drop_rate: float = 0.0
    uplink_errors: int = 0
    imu2_present: bool = False
    imu2_ok: bool = False


def _bits(*pairs: tuple[int, bool]) -> int:
    out = 0
    for bit, on in pairs:
        if on:
            out |= bit
    return out


def sys_status(health: SensorHealth) -> mavlink.MAVLink_sys_status_message:
    """The SYS_STATUS of ``health`` (module docstring's table); battery fields unknown (no battery
    monitor), the uplink's drop rate and drop count as the communication errors."""
    h = health
    estimator_bit = (
        _S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if h.vision
        else _S.MAV_SYS_STATUS_SENSOR_EXTERNAL_GROUND_TRUTH
    )
    flow_bit = _S.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW if h.vision else 0
    imu2_bits = IMU2_BITS if h.imu2_present else 0
    translation_bits = (
        _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    )
    present = (
        IMU_BITS
        | imu2_bits
        | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | flow_bit
        | estimator_bit
        | _S.MAV_SYS_STATUS_AHRS
        | ATTITUDE_CONTROL_BITS
        | translation_bits
        | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | _S.MAV_SYS_STATUS_PREARM_CHECK
    )
    enabled = (
        IMU_BITS
        | imu2_bits
        | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | flow_bit
        | estimator_bit
        | _S.MAV_SYS_STATUS_AHRS
        | _S.MAV_SYS_STATUS_PREARM_CHECK
        | _bits(
            (ATTITUDE_CONTROL_BITS | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, h.armed),
            (_S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL, h.translation_control),
            (_S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL, h.position_control),
        )
    )
    healthy = _bits(
        (IMU_BITS, h.imu_ok),
        (imu2_bits, h.imu2_ok),
        (_S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, h.baro_ok),
        (flow_bit, h.flow_ok),
        (estimator_bit, h.estimate_ok),
        (_S.MAV_SYS_STATUS_AHRS, h.ahrs_ok),
        (ATTITUDE_CONTROL_BITS | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, True),
        (translation_bits, h.estimate_ok),
        (_S.MAV_SYS_STATUS_PREARM_CHECK, h.armable),
    )
    drop_rate = round(min(max(h.uplink_drop_rate, 0.0), 1.0) * _CENTI_PERCENT)
    return mavlink.MAVLink_sys_status_message(
        present,
        enabled,
        healthy,
        0,
        _UNKNOWN_U16,
        _UNKNOWN_CURRENT,
        _UNKNOWN_REMAINING,
        drop_rate,
        min(h.uplink_errors, _UNKNOWN_U16 - 1),
        0,
        0,
        0,
        0,
    )
