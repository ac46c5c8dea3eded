"""The onboard node: the flight computer's software (paper section 5.2, Fig. 6).

Sensor samples from the vehicle wiring feed the AHRS and the barometer-inertial height filter as
they arrive; the 50 Hz control task asks the mode machine what to fly and the controller how, and
sends thrust and torques to the motor controllers. Over the signed radio link it takes the operator's
commands (each answered with a COMMAND_ACK, refusals explained in a STATUSTEXT) and reports itself the
way standard MAVLink clients expect: HEARTBEAT, EXTENDED_SYS_STATE, ATTITUDE, LOCAL_POSITION_NED,
POSITION_TARGET_LOCAL_NED, STATUSTEXT. Any valid uplink message resets the link monitor; 5 s without
one and the mode machine lands the vehicle. Missions (the MISSION protocol, MISSION_START, the flight of
a plan through the mode machine's commands) are the mission service's (:mod:`onboard.mission.service`):
the node hands it every mission message and steps it each control period.

The translation estimator is the vision estimator (:mod:`onboard.estimation.vision_estimator`) unless the
caller hands the node another (the lockstep runner's or the real-time process's TEST ONLY truth estimator).
The node feeds the vision estimator what the flight computer has and nothing else: every IMU sample
after the AHRS update, every barometer sample, the ground's OFNAV_FLOW_FIELD from the radio, and, while
the vehicle stands on its landing gear, that it does (zero-velocity updates). It closes the paper's
3NKF loop (section 3.1): right after each flow field it sends OFNAV_FLOW_PREDICTION (rates, predicted
velocity and depths) to the ground, whose next flow field is searched around it (the next frame pair's
middle is about as far after the latest IMU sample as the video and radio latency, a few tens of
milliseconds); and it reports the estimator's state at the telemetry rate (OFNAV_VISION_STATE).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from onboard.control.controller import (
    AttitudeSetpoint,
    ControllerParams,
    FlightController,
    TranslationSetpoint,
    Wrench,
)
from onboard.estimation.ahrs import Ahrs, AhrsParams
from onboard.estimation.baro_height import BaroHeightFilter, BaroHeightParams
from onboard.estimation.estimate import StateEstimate, TranslationEstimator
from onboard.estimation.sfm_ekf import SfmEkfParams
from onboard.estimation.vision_estimator import ImuInput, VisionEstimator, VisionParams
from onboard.mission.output import MissionOutput
from onboard.mission.params import MissionParams
from onboard.mission.service import MissionService
from onboard.mission.vehicle import ModeMachineVehicle
from onboard.modes.commands import (
    Arm,
    Command,
    CommandResult,
    Disarm,
    EmergencyLand,
    Hover,
    Land,
    ManualInput,
    SetMode,
    SetPosition,
    SetVelocity,
    Takeoff,
)
from onboard.modes.events import ModeEvent
from onboard.modes.land_detector import LandDetector, LandDetectorParams
from onboard.modes.link_monitor import LinkMonitor
from onboard.modes.machine import ModeMachine, ModeOutput, ModeParams, VehicleInputs
from protocol.camera import CameraModel
from protocol.conventions import period_us
from protocol.flight_modes import FlightMode
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec, wall_signing_timestamp
from protocol.mavlink.commanding import (
    FORCE_DISARM_MAGIC,
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
)
from protocol.mavlink.messages import ActuatorWrenchMessage, FlowFieldMessage
from protocol.runtime.bus import Bus
from protocol.runtime.clock import Clock
from protocol.runtime.node import PeriodicTask
from protocol.topics import Link, Topics

_STATUSTEXT_CHUNK = 50


def flight_vision_params() -> VisionParams:
    """The vision estimator as the vehicle flies it: the estimator's defaults but two.

    - ``position_source = "ekf"``: the odometer flown is the integrated EKF velocity, not the paper's
      integrated centre flow. Both share the EKF's depth, hence its scale; the EKF velocity fuses all
      nine vectors with the IMU, where the centre flow is one vector (and, when it is missing, bridged
      with the EKF anyway). In the lockstep flights of bench/vision_scenarios.py the two come within
      a few millimetres of each other, the EKF's a little closer to truth on most flights.
    - ``SfmEkfParams.tilt_random_walk_per_accel = 0.005`` instead of 0.035. That default is chosen
      for the covariance's honesty while coasting on the IMU (tests/test_vision_estimator.py). In
      closed loop, where every manoeuvre changes the horizontal specific force, so much freedom lets
      the tilt-error state wander by degrees, and through its product with the horizontal velocity in
      eq. 17 the depths (the scale) with it: on the trajectories of sim/scenarios/trajectories_gusts
      the height's RMS error was 0.24 m and the velocity's 0.10 m/s with 0.035, 0.05 m and 0.03 m/s
      with 0.005 (0.1 m and 0.05 m/s with 0.01, worse again with 0.002 and 0), for the same 0.02-0.04 m
      in the 200 s hover. The cost: the velocity's covariance grows more slowly than its error while
      the vision is lost, which the 0.7 s coasting limit (SfmEkfParams.max_coast_s) bounds.
    """
    return VisionParams(ekf=SfmEkfParams(tilt_random_walk_per_accel=0.005), position_source="ekf")


@dataclass(frozen=True)
class OnboardConfig:
    """Flight software settings.

    Attributes:
        system_id, component_id: the vehicle's MAVLink identity.
        gcs_system_id: the ground station whose messages count as uplink.
        imu_rate_hz: the IMU's sample rate (the paper: 50 Hz); the vision estimator's EKF is set to it.
        control_rate_hz: AHRS-fed control loop rate (the paper: 50 Hz).
        telemetry_rate_hz: ATTITUDE, LOCAL_POSITION_NED and POSITION_TARGET_LOCAL_NED rate.
        heartbeat_rate_hz: HEARTBEAT and EXTENDED_SYS_STATE rate (>= 1 Hz).
        resting_height_m: height of the body origin above the ground when landed (the landing gear);
            the height estimates start from it (the vision estimator's ``resting_height_m`` is set
            from it).
        signing_key: the radio's 32-byte MAVLink signing key (None only for unsigned test links).
        camera: the downward camera (intrinsics and mounting), for the vision estimator.
        vision: the vision estimator's settings (:func:`flight_vision_params`).
        flow_prediction: send OFNAV_FLOW_PREDICTION after each flow field (the 3NKF loop, section
            3.1); False opens the loop, for measuring what the prediction brings.
        mission: the missions' limits, flight and transfer settings (:mod:`onboard.mission`).
        origin: the geodetic position of the take-off point, through which mission items in a global
            frame are converted into the local frame; None: only MAV_FRAME_LOCAL_NED items are taken.
    """

    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    gcs_system_id: int = 255
    imu_rate_hz: float = 50.0
    control_rate_hz: float = 50.0
    telemetry_rate_hz: float = 10.0
    heartbeat_rate_hz: float = 1.0
    resting_height_m: float = 0.08
    signing_key: bytes | None = None
    modes: ModeParams = field(default_factory=ModeParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    ahrs: AhrsParams = field(default_factory=AhrsParams)
    baro_height: BaroHeightParams = field(default_factory=BaroHeightParams)
    land_detector: LandDetectorParams = field(default_factory=LandDetectorParams)
    camera: CameraModel = field(default_factory=CameraModel)
    vision: VisionParams = field(default_factory=flight_vision_params)
    flow_prediction: bool = True
    mission: MissionParams = field(default_factory=MissionParams)
    origin: GeodeticOrigin | None = None


def _descent_commanded(output: ModeOutput, hover_thrust_n: float) -> bool:
    """Whether this step asks the vehicle to go down (the land detector then looks for a touchdown):
    the landing modes, a negative climb rate in any mode, or the pilot's thrust below hover."""
    if output.mode in (FlightMode.LAND, FlightMode.EMERGENCY_LAND):
        return True
    control = output.control
    if isinstance(control, TranslationSetpoint):
        return control.climb_rate_mps < 0.0
    if isinstance(control, AttitudeSetpoint):
        if control.climb_rate_mps is not None:
            return control.climb_rate_mps < 0.0
        return control.thrust_n is not None and control.thrust_n < hover_thrust_n
    return False


def _flow_field_to(vision: VisionEstimator, message: mavlink.MAVLink_message) -> None:
    """The ground's flow field to the vision estimator (one that fails the message's checks is counted
    there and dropped)."""
    try:
        flow = FlowFieldMessage.from_message(message)
    except ValueError:
        vision.on_bad_flow()
        return
    vision.on_flow(flow)


def _landed_state(mode: FlightMode) -> int:
    if mode in (FlightMode.DISARMED, FlightMode.IDLE):
        return mavlink.MAV_LANDED_STATE_ON_GROUND
    if mode is FlightMode.TAKEOFF:
        return mavlink.MAV_LANDED_STATE_TAKEOFF
    if mode in (FlightMode.LAND, FlightMode.EMERGENCY_LAND):
        return mavlink.MAV_LANDED_STATE_LANDING
    return mavlink.MAV_LANDED_STATE_IN_AIR


def _system_status(mode: FlightMode) -> int:
    if mode is FlightMode.EMERGENCY_LAND:
        return mavlink.MAV_STATE_EMERGENCY
    if mode in (FlightMode.DISARMED, FlightMode.IDLE):
        return mavlink.MAV_STATE_STANDBY
    return mavlink.MAV_STATE_ACTIVE


def _base_mode(mode: FlightMode) -> int:
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode is not FlightMode.DISARMED:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if mode is FlightMode.MANUAL:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode is not FlightMode.DISARMED:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    return flags


class OnboardNode:
    """The flight software.

    Args:
        config: settings.
        buses: RADIO (uplink in, downlink out) and WIRING (sensors in, actuators out).
        clock: the flight computer's clock.
        topics: the vehicle's topic names.
        estimator: where velocity, height and position come from; None: the vision estimator, made
            from ``config``.
        signing_timestamp: signing time source (the lockstep runner derives it from simulated time).
    """

    name = "onboard"

    def __init__(
        self,
        config: OnboardConfig,
        buses: Mapping[Link, Bus],
        clock: Clock,
        topics: Topics,
        estimator: TranslationEstimator | None = None,
        signing_timestamp: Callable[[], int] = wall_signing_timestamp,
    ) -> None:
        self.config = config
        self.clock = clock
        self.topics = topics
        if estimator is None:
            vision = replace(
                config.vision,
                ekf=replace(config.vision.ekf, imu_rate_hz=config.imu_rate_hz),
                resting_height_m=config.resting_height_m,
            )
            estimator = VisionEstimator(vision, config.camera)
        self.estimator = estimator
        #: The estimator when it is the vision estimator (the node then feeds it), else None.
        self.vision: VisionEstimator | None = estimator if isinstance(estimator, VisionEstimator) else None
        self.predictions_sent = 0
        #: OFNAV_FLOW_PREDICTION and OFNAV_VISION_STATE not sent: the estimator's values failed the
        #: message's checks (an estimator gone numerically wrong); the last reason in ``last_invalid``.
        self.vision_messages_invalid = 0
        self.last_invalid = ""
        self._gear_on_ground = False
        # The sensors' time stamps minus the node's clock at the latest IMU sample [us]. The estimators
        # run on the sensors' time (the IMU, the barometer and the camera frames share it); the node's
        # tasks on its own clock. In lockstep the two are one; in real time the simulator's clock
        # started elsewhere, as a separate sensor board's would on a vehicle.
        self._sensor_offset_us = 0
        self._radio_bus = buses[Link.RADIO]
        self._wiring_bus = buses[Link.WIRING]
        self.radio = MavlinkCodec(
            config.system_id,
            config.component_id,
            signing_key=config.signing_key,
            link_id=0,
            signing_timestamp=signing_timestamp,
        )
        self.wiring = MavlinkCodec(config.system_id, config.component_id)
        self.ahrs = Ahrs(config.ahrs)
        self.baro = BaroHeightFilter(config.baro_height)
        self.modes = ModeMachine(config.modes, config.controller)
        self.controller = FlightController(config.controller)
        self.land_detector = LandDetector(config.land_detector)
        self.link = LinkMonitor(config.modes.link_loss_timeout_s)
        self.missions = MissionService(
            config.mission,
            config.origin,
            config.modes.approach_speed_mps,
            config.system_id,
            config.component_id,
        )
        self._control_dt_s = period_us(config.control_rate_hz) / 1e6
        self._last_output: ModeOutput | None = None
        self._last_wrench: Wrench | None = None
        self._landed = True
        self._reported_mode: FlightMode | None = None
        self._status_id = 0
        self.commands_handled = 0
        #: Called with each mode event the node reports, after its STATUSTEXT (the real-time process
        #: logs them, the lockstep flight keeps them).
        self.mode_event_listeners: list[Callable[[ModeEvent], None]] = []
        #: Called with each status text (text, MAV_SEVERITY) before it is sent (the real-time process
        #: logs them).
        self.status_text_listeners: list[Callable[[str, int], None]] = []
        self._radio_bus.subscribe(topics.uplink, self._on_uplink)
        self._wiring_bus.subscribe(topics.sensors, self._on_sensor)

    def periodic_tasks(self) -> list[PeriodicTask]:
        c = self.config
        return [
            PeriodicTask("control", period_us(c.control_rate_hz), self._control),
            PeriodicTask("telemetry", period_us(c.telemetry_rate_hz), self._telemetry),
            PeriodicTask("heartbeat", period_us(c.heartbeat_rate_hz), self._heartbeat),
        ]

    # --- sensors -------------------------------------------------------------------------------

    def _on_sensor(self, payload: bytes) -> None:
        message = self.wiring.decode(payload)
        if message is None:
            return
        if isinstance(message, mavlink.MAVLink_highres_imu_message):
            self._sensor_offset_us = int(message.time_usec) - self.clock.now_us()
            gyro = np.array([message.xgyro, message.ygyro, message.zgyro])
            accel = np.array([message.xacc, message.yacc, message.zacc])
            mag = np.array([message.xmag, message.ymag, message.zmag])
            self.ahrs.update(message.time_usec, gyro, accel, mag)
            accel_up = -float(self.ahrs.world_acceleration_mps2(accel)[2])
            self.baro.predict(message.time_usec, accel_up)
            if self.vision is not None and self.ahrs.initialised:
                self.vision.on_imu(
                    ImuInput(message.time_usec, accel, self.ahrs.rates_frd_radps, self.ahrs.R_WB_matrix)
                )
                if self._standing() or self._gear_down(message.time_usec):
                    # From arming on, the odometer's origin is the take-off point; elsewhere (after
                    # a landing) the position stays where the vehicle came down.
                    keep = self.modes.mode not in (FlightMode.IDLE, FlightMode.TAKEOFF)
                    self.vision.on_ground(message.time_usec, keep_position=keep)
        elif isinstance(message, mavlink.MAVLink_scaled_pressure_message):
            if self.vision is not None:
                self.vision.on_pressure(message.time_boot_ms * 1000, message.press_abs)
            if self.modes.mode is FlightMode.DISARMED:
                # On the ground the barometer's reference follows the weather until arming, so the
                # height starts at the landing gear's at take-off.
                self.baro.set_reference(message.press_abs, height_m=self.config.resting_height_m)
            self.baro.update_pressure(message.time_boot_ms * 1000, message.press_abs)

    def _gear_down(self, now_us: int) -> bool:
        """A landing flown on the vision estimate (LAND) whose height has come down to the landing
        gear's: the gear is on the ground (it cannot be lower over the flat ground); EMERGENCY_LAND
        flies on the barometer-inertial filter instead. The vision estimate needs telling: the flow
        fades out in the last 0.15 m (the ground too close to the camera), and the touchdown's
        deceleration, a few milliseconds long, falls between the 50 Hz accelerometer samples, while
        on the gear the specific force is the same as in a hover. Left alone, the estimate descends
        on through the ground at the landing's rate, and the controller, seeing the descent it
        asked for, never pulls the thrust down for the land detector to see."""
        if self.vision is None or self.modes.mode is not FlightMode.LAND:
            self._gear_on_ground = False
            return False
        if not self._gear_on_ground:
            # Once down, it stays down until the landing ends (the land detector's confirmation takes
            # 0.5 s, and a zero-velocity update lifts the height above the gear's by its noise).
            estimate = StateEstimate(time_us=now_us)
            self.vision.fill(estimate, now_us)
            self._gear_on_ground = estimate.has_height and estimate.height_m <= self.config.resting_height_m
        return self._gear_on_ground

    def _standing(self) -> bool:
        """The vehicle rests on its landing gear: on the ground modes, or taking off while the land
        detector still sees it landed (the rotors spinning up)."""
        mode = self.modes.mode
        return mode in (FlightMode.DISARMED, FlightMode.IDLE) or (mode is FlightMode.TAKEOFF and self._landed)

    # --- estimate and control ------------------------------------------------------------------

    def estimate(self, now_us: int) -> StateEstimate:
        """The main estimate: attitude from the AHRS, translation from the estimator."""
        estimate = StateEstimate(
            time_us=now_us, R_WB=self.ahrs.R_WB_matrix, rates_frd_radps=self.ahrs.rates_frd_radps.copy()
        )
        self.estimator.fill(estimate, self.sensor_time_us(now_us))
        return estimate

    def sensor_time_us(self, now_us: int) -> int:
        """The node's time ``now_us`` on the sensors' clock, which the estimators run on [us]."""
        return now_us + self._sensor_offset_us

    def _baro_inertial_estimate(self, estimate: StateEstimate) -> StateEstimate:
        """The estimate EMERGENCY_LAND flies on: attitude, barometer-inertial height, nothing horizontal."""
        return replace(
            estimate,
            velocity_ned_mps=np.array([np.nan, np.nan, -self.baro.climb_rate_mps]),
            height_m=self.baro.height_m,
            climb_rate_mps=self.baro.climb_rate_mps,
            position_ne_m=np.full(2, np.nan),
            source="barometer-inertial",
            healthy=True,
        )

    def _inputs(self, now_us: int, estimate: StateEstimate) -> VehicleInputs:
        return VehicleInputs(
            now_us=now_us,
            estimate=estimate,
            baro_height_m=self.baro.height_m,
            baro_climb_rate_mps=self.baro.climb_rate_mps,
            landed=self._landed,
            uplink_age_s=self.link.age_s(now_us),
        )

    def _control(self, now_us: int) -> None:
        if not self.ahrs.initialised:
            self._send_wiring(ActuatorWrenchMessage(now_us, 0.0, np.zeros(3), armed=False).to_message())
            return
        estimate = self.estimate(now_us)
        inputs = self._inputs(now_us, estimate)
        # A mission flies through the mode machine's commands, given before the machine steps.
        self._send_mission(self.missions.step(now_us, ModeMachineVehicle(self.modes, lambda: inputs)))
        output = self.modes.step(inputs)
        for event in output.events:
            self._report_event(event)
        if output.reset_controller:
            self.controller.reset()
        flown = estimate if output.flight_estimate == "main" else self._baro_inertial_estimate(estimate)
        wrench = self.controller.update(flown, output.control, self._control_dt_s)
        self._send_wiring(
            ActuatorWrenchMessage(
                now_us, wrench.thrust_n, wrench.torque_frd_nm, wrench.motors_on
            ).to_message()
        )
        descending = _descent_commanded(output, self.config.controller.hover_thrust_n)
        climb = flown.climb_rate_mps if math.isfinite(flown.climb_rate_mps) else 0.0
        self._landed = self.land_detector.update(
            now_us,
            climb,
            float(wrench.thrust_n),
            self.config.controller.hover_thrust_n,
            estimate.rates_frd_radps,
            descending,
        )
        self._last_output, self._last_wrench = output, wrench
        self._report_mode_change(now_us)

    # --- uplink --------------------------------------------------------------------------------

    def _on_uplink(self, payload: bytes) -> None:
        message = self.radio.decode(payload)
        if message is None or message.get_srcSystem() != self.config.gcs_system_id:
            return
        now = self.clock.now_us()
        self.link.on_valid_uplink(now)
        if self.missions.takes(message):
            vehicle = ModeMachineVehicle(self.modes, lambda: self._inputs(now, self.estimate(now)))
            self._send_mission(self.missions.on_message(message, now, vehicle))
            return
        ours = (0, self.config.system_id)
        if isinstance(message, mavlink.MAVLink_command_long_message) and message.target_system in ours:
            self._on_command_long(message, now)
        elif (
            isinstance(message, mavlink.MAVLink_set_position_target_local_ned_message)
            and message.target_system in ours
        ):
            self._on_position_target(message, now)
        elif isinstance(message, mavlink.MAVLink_manual_control_message) and message.target in ours:
            try:
                sticks = ManualInput(
                    roll=message.y / 1000.0,
                    pitch=message.x / 1000.0,
                    yaw=message.r / 1000.0,
                    thrust=message.z / 1000.0,
                )
            except ValueError as error:
                self.status_text(f"manual input ignored: {error}", mavlink.MAV_SEVERITY_WARNING)
                return
            self._handle(sticks, now)
        elif isinstance(message, mavlink.MAVLink_ofnav_flow_field_message) and self.vision is not None:
            _flow_field_to(self.vision, message)
            self._send_flow_prediction()

    def _report_event(self, event: ModeEvent) -> None:
        """A mode event to the ground, in its words, and to the listeners, as it is."""
        self.status_text(event.text, mavlink.MAV_SEVERITY_NOTICE)
        for listener in self.mode_event_listeners:
            listener(event)

    def _send_flow_prediction(self) -> None:
        """OFNAV_FLOW_PREDICTION for the ground's next flow field (the 3NKF loop, section 3.1)."""
        if self.vision is None or not self.config.flow_prediction:
            return
        try:
            prediction = self.vision.prediction()
        except ValueError as error:
            self._vision_message_invalid(error)
            return
        if prediction is not None:
            self._send_radio(prediction.to_message())
            self.predictions_sent += 1

    def _vision_message_invalid(self, error: ValueError) -> None:
        self.vision_messages_invalid += 1
        self.last_invalid = str(error)

    def _handle(self, command: Command, now_us: int) -> CommandResult:
        self.commands_handled += 1
        result = self.modes.handle(command, self._inputs(now_us, self.estimate(now_us)))
        self._report_mode_change(now_us)
        if result.accepted:
            self._send_mission(self.missions.operator_command())
        return result

    def _report_mode_change(self, now_us: int) -> None:
        """A HEARTBEAT at once when the mode changed, so the ground does not wait for the next one."""
        if self.modes.mode is not self._reported_mode:
            self._heartbeat(now_us)

    def _command_from_long(self, m: mavlink.MAVLink_command_long_message) -> Command | None:
        cmd = m.command
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 == 1.0:
                return Arm()
            return Disarm(force=int(m.param2) == FORCE_DISARM_MAGIC)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return Takeoff(height_m=m.param7)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return Land()
        if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return Hover()
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                raise ValueError(
                    "set mode: only custom modes (param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)"
                )
            mode = FlightMode(int(m.param2))
            if mode is FlightMode.LAND:
                return Land()
            if mode is FlightMode.EMERGENCY_LAND:
                return EmergencyLand()
            return SetMode(mode)
        return None

    def _on_command_long(self, m: mavlink.MAVLink_command_long_message, now_us: int) -> None:
        try:
            command = self._command_from_long(m)
        except ValueError as error:
            self._ack(m, mavlink.MAV_RESULT_DENIED, f"command {m.command} refused: {error}")
            return
        if command is None:
            self._ack(m, mavlink.MAV_RESULT_UNSUPPORTED, f"command {m.command} is not supported")
            return
        result = self._handle(command, now_us)
        self._ack(
            m,
            mavlink.MAV_RESULT_ACCEPTED if result.accepted else mavlink.MAV_RESULT_DENIED,
            "" if result.accepted else result.reason,
        )

    def _ack(self, m: mavlink.MAVLink_command_long_message, result: int, reason: str) -> None:
        self._send_radio(
            mavlink.MAVLink_command_ack_message(
                m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        )
        if reason:
            self.status_text(reason, mavlink.MAV_SEVERITY_WARNING)

    def _on_position_target(
        self, m: mavlink.MAVLink_set_position_target_local_ned_message, now_us: int
    ) -> None:
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.status_text(
                f"setpoint refused: frame {m.coordinate_frame} is not MAV_FRAME_LOCAL_NED",
                mavlink.MAV_SEVERITY_WARNING,
            )
            return
        try:
            if not m.type_mask & IGNORE_POSITION:
                yaw = None if m.type_mask & IGNORE_YAW else m.yaw
                command: Command = SetPosition(np.array([m.x, m.y]), height_m=-m.z, yaw_rad=yaw)
            elif not m.type_mask & IGNORE_VELOCITY:
                yaw_rate = 0.0 if m.type_mask & IGNORE_YAW_RATE else m.yaw_rate
                command = SetVelocity(np.array([m.vx, m.vy]), climb_rate_mps=-m.vz, yaw_rate_radps=yaw_rate)
            else:
                raise ValueError("neither position nor velocity given (type_mask ignores both)")
        except ValueError as error:
            self.status_text(f"setpoint refused: {error}", mavlink.MAV_SEVERITY_WARNING)
            return
        result = self._handle(command, now_us)
        if not result.accepted:
            self.status_text(result.reason, mavlink.MAV_SEVERITY_WARNING)

    # --- missions ------------------------------------------------------------------------------

    def _send_mission(self, out: MissionOutput) -> None:
        for message in out.messages:
            self._send_radio(message)
        for text in out.texts:
            self.status_text(text.text, text.severity)

    # --- downlink ------------------------------------------------------------------------------

    def _send_radio(self, message: mavlink.MAVLink_message) -> None:
        self._radio_bus.publish(self.topics.downlink, self.radio.encode(message))

    def _send_wiring(self, message: mavlink.MAVLink_message) -> None:
        self._wiring_bus.publish(self.topics.actuators, self.wiring.encode(message))

    def status_text(self, text: str, severity: int) -> None:
        """Send ``text`` as STATUSTEXT, in 50-byte chunks sharing an id when it is longer."""
        for listener in self.status_text_listeners:
            listener(text, severity)
        data = text.encode("utf-8", errors="replace")
        chunks = [data[i : i + _STATUSTEXT_CHUNK] for i in range(0, len(data), _STATUSTEXT_CHUNK)] or [b""]
        if len(chunks) > 1:
            self._status_id = self._status_id % 65535 + 1
        status_id = self._status_id if len(chunks) > 1 else 0
        for seq, chunk in enumerate(chunks):
            self._send_radio(mavlink.MAVLink_statustext_message(severity, chunk, status_id, seq))

    def _heartbeat(self, now_us: int) -> None:
        mode = self.modes.mode
        self._reported_mode = mode
        self._send_radio(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_GENERIC,
                _base_mode(mode),
                int(mode),
                _system_status(mode),
                3,
            )
        )
        self._send_radio(
            mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, _landed_state(mode))
        )

    def _telemetry(self, now_us: int) -> None:
        if not self.ahrs.initialised:
            return
        estimate = self.estimate(now_us)
        boot_ms = (now_us // 1000) & 0xFFFFFFFF
        roll, pitch, yaw = self.ahrs.euler_321
        rates = estimate.rates_frd_radps
        self._send_radio(
            mavlink.MAVLink_attitude_message(boot_ms, roll, pitch, yaw, rates[0], rates[1], rates[2])
        )
        p, v = estimate.position_ne_m, estimate.velocity_ned_mps
        self._send_radio(
            mavlink.MAVLink_local_position_ned_message(
                boot_ms, p[0], p[1], -estimate.height_m, v[0], v[1], v[2]
            )
        )
        # The barometer's own height beside the estimate's, for the ground to compare.
        nan = math.nan
        self._send_radio(
            mavlink.MAVLink_altitude_message(
                now_us, nan, nan, estimate.height_m, self.baro.height_m, nan, nan
            )
        )
        control = self._last_output.control if self._last_output is not None else None
        if isinstance(control, TranslationSetpoint):
            position = control.position_ne_m if control.position_ne_m is not None else np.full(2, np.nan)
            height = control.height_m if control.height_m is not None else math.nan
            self._send_radio(
                mavlink.MAVLink_position_target_local_ned_message(
                    boot_ms,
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
            )
        if self.vision is not None:
            try:
                state = self.vision.vision_state(self.sensor_time_us(now_us))
            except ValueError as error:
                self._vision_message_invalid(error)
                return
            if state is not None:
                self._send_radio(state.to_message())
