"""The flight software's tunables: what a user may change over MAVLink's PARAM protocol, and within what.

Each is a field of :class:`onboard.node.OnboardConfig` (its path), so the flight software has one
source of its settings; the defaults are the configuration's own values. The ranges keep the vehicle
flyable: the link-loss failsafe, for one, cannot be turned off (LINK_TIMEOUT is at most 30 s, 5 s by
default, paper 6.1). The estimator's settings are read when the flight software starts; their new
values are kept and flown from the next start.
"""

from __future__ import annotations

from onboard.parameters.spec import Effect, ParameterSpec, ParamKind

_INT = ParamKind.INT32
_RESTART = Effect.RESTART

TUNABLES: tuple[ParameterSpec, ...] = (
    # --- take-off, landing ---------------------------------------------------------------------
    ParameterSpec(
        "TKO_HEIGHT", "takeoff_height_m", "m", 0.3, 10.0,
        "take-off height above the take-off point when the command gives none (NAV_TAKEOFF param7 NaN)",
    ),
    ParameterSpec(
        "TKO_CLIMB_RATE", "modes.takeoff_climb_rate_mps", "m/s", 0.1, 1.0,
        "climb rate of the take-off",
    ),
    ParameterSpec(
        "LND_FAST_RATE", "modes.land_fast_descent_mps", "m/s", 0.1, 1.0,
        "descent rate of LAND above LND_SLOW_BELOW",
    ),
    ParameterSpec(
        "LND_SLOW_RATE", "modes.land_slow_descent_mps", "m/s", 0.1, 0.5,
        "descent rate of LAND below LND_SLOW_BELOW (the touchdown)",
    ),
    ParameterSpec(
        "LND_SLOW_BELOW", "modes.land_slow_below_m", "m", 0.2, 5.0,
        "height under which LAND slows down",
    ),
    ParameterSpec(
        "EMER_DESC_RATE", "modes.emergency_descent_mps", "m/s", 0.2, 1.0,
        "descent rate of EMERGENCY_LAND (barometer and IMU alone)",
    ),
    # --- failsafes -----------------------------------------------------------------------------
    ParameterSpec(
        "LINK_TIMEOUT", "modes.link_loss_timeout_s", "s", 1.0, 30.0,
        "no valid uplink for this long in the air: EMERGENCY_LAND (cannot be turned off)",
    ),
    ParameterSpec(
        "EST_TIMEOUT", "modes.estimator_loss_timeout_s", "s", 1.0, 30.0,
        "an unusable state estimate for this long: EMERGENCY_LAND (meanwhile level on the barometer)",
    ),
    ParameterSpec(
        "IDLE_DISARM_T", "modes.idle_disarm_timeout_s", "s", 2.0, 60.0,
        "armed on the ground this long without a take-off: disarm",
    ),
    # --- hover, position, setpoints ------------------------------------------------------------
    ParameterSpec(
        "HOVER_POS_HOLD", "modes.hover_uses_position", "", 0, 1,
        "1: HOVER holds the position it was entered at (paper 6.3); 0: zero velocity (paper 6.2)",
        kind=_INT,
    ),
    ParameterSpec(
        "POS_APPR_SPEED", "modes.approach_speed_mps", "m/s", 0.1, 2.0,
        "speed at which POSITION moves to a new target",
    ),
    ParameterSpec(
        "POS_APPR_YAWRATE", "modes.approach_yaw_rate_radps", "rad/s", 0.1, 2.0,
        "rate at which POSITION turns to a new heading",
    ),
    ParameterSpec(
        "SP_MAX_SPEED", "setpoints.max_speed_mps", "m/s", 0.1, 2.0,
        "fastest horizontal velocity setpoint flown (the jog speed's limit); faster ones are scaled down",
    ),
    ParameterSpec(
        "SP_MAX_CLIMB", "setpoints.max_climb_rate_mps", "m/s", 0.1, 1.0,
        "fastest climb or descent of a velocity setpoint; faster ones are clipped",
    ),
    # --- the pilot's sticks (MANUAL) -----------------------------------------------------------
    ParameterSpec(
        "MAN_MAX_TILT", "modes.manual_max_tilt_rad", "rad", 0.05, 0.6,
        "roll and pitch at full stick in MANUAL",
    ),
    ParameterSpec(
        "MAN_MAX_YAWRATE", "modes.manual_max_yaw_rate_radps", "rad/s", 0.2, 3.0,
        "yaw rate at full stick in MANUAL",
    ),
    # --- the controller ------------------------------------------------------------------------
    ParameterSpec(
        "CTL_POS_BW", "controller.position_bandwidth_radps", "1/s", 0.1, 2.0,
        "position loop gain",
    ),
    ParameterSpec(
        "CTL_VEL_BW", "controller.velocity_bandwidth_radps", "1/s", 0.5, 5.0,
        "velocity loop gain",
    ),
    ParameterSpec(
        "CTL_VEL_I", "controller.velocity_integral_gain", "1/s^2", 0.0, 3.0,
        "velocity-error integral gain (wind)",
    ),
    ParameterSpec(
        "CTL_HGT_BW", "controller.height_bandwidth_radps", "1/s", 0.2, 3.0,
        "height loop gain",
    ),
    ParameterSpec(
        "CTL_CLIMB_BW", "controller.climb_bandwidth_radps", "1/s", 0.5, 8.0,
        "climb-rate loop gain",
    ),
    ParameterSpec(
        "CTL_CLIMB_I", "controller.climb_integral_gain", "1/s^2", 0.0, 5.0,
        "climb-rate-error integral gain (thrust offset)",
    ),
    ParameterSpec(
        "CTL_ATT_BW", "controller.attitude_bandwidth_radps", "rad/s", 3.0, 15.0,
        "roll and pitch loop natural frequency",
    ),
    ParameterSpec(
        "CTL_YAW_BW", "controller.yaw_bandwidth_radps", "rad/s", 0.5, 6.0,
        "yaw loop natural frequency",
    ),
    ParameterSpec(
        "CTL_ATT_DAMP", "controller.attitude_damping", "", 0.4, 1.5,
        "damping ratio of the attitude loops",
    ),
    ParameterSpec(
        "CTL_MAX_TILT", "controller.max_tilt_rad", "rad", 0.1, 0.6,
        "largest tilt the translation loops ask for",
    ),
    ParameterSpec(
        "CTL_MAX_SPEED", "controller.max_horizontal_speed_mps", "m/s", 0.2, 3.0,
        "fastest speed the position loop asks for",
    ),
    # --- the optic flow and the estimator ------------------------------------------------------
    ParameterSpec(
        "FLOW_PRED_EN", "flow_prediction", "", 0, 1,
        "1: send the ground the flow prediction (the 3NKF loop, paper 3.1); 0: open the loop",
        kind=_INT,
    ),
    ParameterSpec(
        "FLOW_MIN_QUAL", "vision.min_quality", "", 1, 255,
        "flow vectors of lower quality are left out",
        kind=_INT, effect=_RESTART,
    ),
    ParameterSpec(
        "FLOW_SIGMA_PX", "vision.flow_displacement_sigma_px", "px", 0.02, 2.0,
        "std of a full-quality flow vector's displacement",
        effect=_RESTART,
    ),
    ParameterSpec(
        "EKF_FLOW_GATE", "vision.ekf.flow_gate_nis", "", 4.0, 100.0,
        "chi-square gate of one flow vector's innovation (2 dof; 13.82: 99.9 %)",
        effect=_RESTART,
    ),
    ParameterSpec(
        "EKF_BARO_GATE", "vision.ekf.baro_gate_nis", "", 3.0, 100.0,
        "chi-square gate of a barometric height (1 dof; 10.83: 99.9 %)",
        effect=_RESTART,
    ),
    ParameterSpec(
        "EKF_MAX_COAST", "vision.ekf.max_coast_s", "s", 0.2, 3.0,
        "the estimate is unusable after this long without an accepted flow update",
        effect=_RESTART,
    ),
    ParameterSpec(
        "EKF_MAX_VEL_SD", "vision.ekf.max_velocity_sigma_mps", "m/s", 0.1, 2.0,
        "the estimate is unusable while a velocity std exceeds this",
        effect=_RESTART,
    ),
)  # fmt: skip
