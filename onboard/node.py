"""The onboard node: the flight computer's software (paper section 5.2, Fig. 6).

Sensor samples from the vehicle wiring feed the AHRS and the barometer-inertial height filter as
they arrive; the 50 Hz control task asks the mode machine what to fly and the controller how, and
sends thrust and torques to the motor controllers. Over the signed radio link it speaks standard
MAVLink to whoever operates it, ofnav's ground or a stock ground station behind it: the
microservices of :mod:`onboard.mavlink` (commands with their COMMAND_ACK, refusals explained in a
STATUSTEXT, setpoints, mode requests, the PARAM protocol over :mod:`onboard.parameters`, the
telemetry streams and their intervals). Any valid uplink message, from any sender the radio's
signature admits, resets the link monitor; 5 s without one and the mode machine lands the vehicle.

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
from importlib import metadata

import numpy as np

from onboard.control.controller import (
    AttitudeSetpoint,
    ControllerParams,
    FlightController,
    TranslationSetpoint,
    Wrench,
)
from onboard.control.starvation import (
    ControlLagMonitor,
    CpuStarvation,
    SimulatedCpu,
    WallCpu,
    starved_gains,
)
from onboard.estimation.ahrs import Ahrs, AhrsParams
from onboard.estimation.baro_height import BaroHeightFilter, BaroHeightParams
from onboard.estimation.estimate import StateEstimate, TranslationEstimator
from onboard.estimation.sfm_ekf import BARO_BIAS, SfmEkfParams
from onboard.estimation.vision_estimator import ImuInput, VisionEstimator, VisionParams
from onboard.health.baro_drift import BaroDriftMonitor
from onboard.health.imu_selector import ImuEventKind, ImuHealthEvent, ImuSelector
from onboard.mavlink.identity import AutopilotIdentity
from onboard.mavlink.parameters import ParameterService
from onboard.mavlink.services import MavlinkServices, ServiceSettings
from onboard.mavlink.setpoints import Pose, SetpointLimits
from onboard.mavlink.status import SensorHealth
from onboard.mavlink.telemetry import VehicleSnapshot
from onboard.mission.params import MissionParams
from onboard.mission.service import MissionService
from onboard.mission.uplink import MissionUplink
from onboard.mission.vehicle import ModeMachineVehicle
from onboard.modes.commands import Command, CommandResult, Land, ManualInput
from onboard.modes.events import ModeEvent
from onboard.modes.land_detector import LandDetector, LandDetectorParams
from onboard.modes.link_monitor import LinkMonitor
from onboard.modes.machine import ModeMachine, ModeOutput, ModeParams, VehicleInputs
from onboard.parameters.spec import Effect, ParameterSpec
from onboard.parameters.store import MemoryStore, ParameterStore, StoreError
from onboard.parameters.table import ParameterTable
from onboard.parameters.tunables import TUNABLES
from protocol.camera import CameraModel
from protocol.conventions import GRAVITY_MPS2, period_us, seconds_to_us
from protocol.faults import REDUNDANT_SENSORS, Fault
from protocol.flight_modes import FlightMode
from protocol.geometry.atmosphere import height_above_reference_m
from protocol.geometry.geodesy import SIMULATED_SITE, GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec, wall_signing_timestamp
from protocol.mavlink.messages import ActuatorWrenchMessage, FlowFieldMessage
from protocol.runtime.bus import Bus
from protocol.runtime.clock import Clock
from protocol.runtime.node import PeriodicTask
from protocol.topics import Link, Topics

#: A sensor whose last sample is older than this is reported unhealthy in SYS_STATUS [s] (five IMU
#: or barometer samples at 50 Hz).
SENSOR_STALE_S = 0.1
#: The same for the ground's flow fields [s] (five fields at 10 Hz).
FLOW_STALE_S = 0.5


def software_version() -> str:
    """ofnav's version, as installed (AUTOPILOT_VERSION's flight_sw_version)."""
    try:
        return metadata.version("ofnav")
    except metadata.PackageNotFoundError:
        return "0.0.0"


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

    The fields the PARAM protocol may change are listed in :mod:`onboard.parameters.tunables`.

    Attributes:
        system_id, component_id: the vehicle's MAVLink identity.
        imu_rate_hz: the IMU's sample rate (the paper: 50 Hz); the vision estimator's EKF is set to it.
        control_rate_hz: AHRS-fed control loop rate (the paper: 50 Hz); also the tick of the MAVLink
            streams (the fastest a stream can be asked to go).
        telemetry_rate_hz: default rate of ATTITUDE, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED and
            the other kinematic streams (:mod:`onboard.mavlink.services`).
        heartbeat_rate_hz: HEARTBEAT's rate (>= 1 Hz), and the status streams' default.
        resting_height_m: height of the body origin above the ground when landed (the landing gear);
            the height estimates start from it (the vision estimator's ``resting_height_m`` is set
            from it).
        signing_key: the radio's 32-byte MAVLink signing key (None only for unsigned test links).
        camera: the downward camera (intrinsics and mounting), for the vision estimator.
        vision: the vision estimator's settings (:func:`flight_vision_params`).
        flow_prediction: send OFNAV_FLOW_PREDICTION after each flow field (the 3NKF loop, section
            3.1); False opens the loop, for measuring what the prediction brings.
        origin: where the take-off point is on the Earth: the vision estimate is reported through
            it as a global position, and global targets are flown through it (never a GPS).
        takeoff_height_m: the take-off height when a command gives none [m] (TKO_HEIGHT).
        setpoints: the fastest velocity setpoint flown (SP_MAX_SPEED, SP_MAX_CLIMB).
        mission: the missions' limits, flight and transfer settings (:mod:`onboard.mission`).
    """

    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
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
    origin: GeodeticOrigin = SIMULATED_SITE
    takeoff_height_m: float = 1.5
    setpoints: SetpointLimits = field(default_factory=SetpointLimits)
    mission: MissionParams = field(default_factory=MissionParams)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.takeoff_height_m) and self.takeoff_height_m > 0):
            raise ValueError(f"takeoff_height_m must be positive and finite, got {self.takeoff_height_m}")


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


class OnboardNode:
    """The flight software.

    Args:
        config: settings; the parameters kept in ``parameters`` are applied over them.
        buses: RADIO (uplink in, downlink out) and WIRING (sensors in, actuators out).
        clock: the flight computer's clock.
        topics: the vehicle's topic names.
        estimator: where velocity, height and position come from; None: the vision estimator, made
            from ``config``.
        signing_timestamp: signing time source (the lockstep runner derives it from simulated time).
        parameters: where the parameters set over MAVLink are kept (None: in memory, as lockstep runs
            do; the real-time process passes the parameter file).

    Attributes:
        parameter_problems: what could not be taken from ``parameters`` at the start (a value out of
            range, an unknown name, an unreadable file), one sentence each.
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
        parameters: ParameterStore | None = None,
    ) -> None:
        store: ParameterStore = parameters if parameters is not None else MemoryStore()
        self.parameter_table = ParameterTable(TUNABLES, config)
        self.parameter_problems: list[str] = []
        try:
            self.parameter_problems += self.parameter_table.load(store.load())
        except StoreError as error:
            self.parameter_problems.append(f"parameters not read, defaults flown: {error}")
        config = self.parameter_table.settings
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
        # When the latest barometer sample and flow field arrived, on the node's clock [us] (the IMUs'
        # monitors keep theirs).
        self._last_baro_us: int | None = None
        self._last_flow_us: int | None = None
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
        #: The IMUs' health and the one flown on (:mod:`onboard.health`).
        self.imus = ImuSelector(REDUNDANT_SENSORS["imu"])
        self.baro = BaroHeightFilter(config.baro_height)
        # The vision estimator's barometric heights: above the first pressure's, shifted by the steps
        # the height filter found (the estimator's own referencing, done here so it can be shifted).
        self._vision_baro_reference_hpa: float | None = None
        self._vision_baro_shift_m = 0.0
        self._baro_steps_seen = 0
        #: The barometer's drift, judged on the vision estimator's estimate of its error.
        self.baro_drift = BaroDriftMonitor()
        self._drift_checked_us: int | None = None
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
        self._control_period_us = period_us(config.control_rate_hz)
        self._control_dt_s = self._control_period_us / 1e6
        self._last_output: ModeOutput | None = None
        self._last_wrench: Wrench | None = None
        self._landed = True
        self._reported_mode: FlightMode | None = None
        self.commands_handled = 0
        #: Called with each mode event the node reports, after its STATUSTEXT (the real-time process
        #: logs them, the lockstep flight keeps them).
        self.mode_event_listeners: list[Callable[[ModeEvent], None]] = []
        #: Called with each status text (text, MAV_SEVERITY) before it is sent (the real-time process
        #: logs them).
        self.status_text_listeners: list[Callable[[str, int], None]] = []
        #: The injected CPU starvation (``cpu_starve``), the CPU that carries it out (the wall clock's;
        #: a lockstep host hands a :class:`SimulatedCpu`) and the loop's watch on its own lag.
        self.cpu_starvation = CpuStarvation()
        self.cpu: WallCpu | SimulatedCpu = WallCpu(clock.now_us)
        self.control_lag = ControlLagMonitor()
        self._next_control_due_us: int | None = None
        self.mavlink = MavlinkServices(
            self,
            ServiceSettings(
                telemetry_rate_hz=config.telemetry_rate_hz,
                heartbeat_rate_hz=config.heartbeat_rate_hz,
                tick_rate_hz=config.control_rate_hz,
                system_id=config.system_id,
                component_id=config.component_id,
            ),
            ParameterService(self.parameter_table, store),
            AutopilotIdentity(software_version(), topics.vehicle),
            config.origin,
            self._send_radio,
            config.setpoints,
            config.takeoff_height_m,
            on_parameter=self._on_parameter,
            status_text_listeners=[self._notify_status_text],
        )
        self.mission_uplink = MissionUplink(
            self.missions, self._mission_vehicle, self._send_radio, self.status_text
        )
        self.mavlink.extra_services.append(self.mission_uplink)
        self._radio_bus.subscribe(topics.uplink, self._on_uplink)
        self._wiring_bus.subscribe(topics.sensors, self._on_sensor)

    def periodic_tasks(self) -> list[PeriodicTask]:
        c = self.config
        return [
            PeriodicTask("control", period_us(c.control_rate_hz), self._control),
            PeriodicTask("telemetry", period_us(c.control_rate_hz), self.mavlink.tick),
            PeriodicTask("heartbeat", period_us(c.heartbeat_rate_hz), self.mavlink.heartbeat),
        ]

    @property
    def mode(self) -> FlightMode:
        return self.modes.mode

    # --- sensors -------------------------------------------------------------------------------

    def _on_sensor(self, payload: bytes) -> None:
        message = self.wiring.decode(payload)
        if message is None:
            return
        now_us = self.clock.now_us()
        if isinstance(message, mavlink.MAVLink_highres_imu_message):
            self._on_imu(message, now_us)
        elif isinstance(message, mavlink.MAVLink_scaled_pressure_message):
            self._on_pressure(message, now_us)

    def _on_imu(self, message: mavlink.MAVLink_highres_imu_message, now_us: int) -> None:
        """One IMU's sample: judged by its monitor, and fed to the estimators when it is the IMU flown
        on and fit (:mod:`onboard.health`)."""
        reading = self.imus.on_sample(
            message.id,
            message.time_usec,
            (message.xacc, message.yacc, message.zacc),
            (message.xgyro, message.ygyro, message.zgyro),
            (message.xmag, message.ymag, message.zmag),
        )
        self._report_imu_events(self.imus.take_events())
        if reading is None:
            return
        self._sensor_offset_us = int(message.time_usec) - now_us
        accel, gyro, mag = np.array(reading[0:3]), np.array(reading[3:6]), np.array(reading[6:9])
        self.ahrs.update(message.time_usec, gyro, accel, mag)
        accel_up = self.ahrs.climb_acceleration_mps2(accel)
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

    def _report_imu_events(self, events: list[ImuHealthEvent]) -> None:
        """Each IMU event to the ground; a switch to an IMU not yet aligned with the primary restarts
        the AHRS's gyro bias."""
        for event in events:
            if event.kind is ImuEventKind.SWITCHED and not event.aligned:
                self.ahrs.sensor_changed()
            elif event.kind is ImuEventKind.ALL_FAILED:
                self.baro.accelerometer_lost()
            self.status_text(event.text, _IMU_EVENT_SEVERITY[event.kind])

    def _on_pressure(self, message: mavlink.MAVLink_scaled_pressure_message, now_us: int) -> None:
        self._last_baro_us = now_us
        time_us, pressure = message.time_boot_ms * 1000, message.press_abs
        if self.modes.mode is FlightMode.DISARMED:
            # On the ground the barometer's reference follows the weather until arming, so the
            # height starts at the landing gear's at take-off.
            self.baro.set_reference(pressure, height_m=self.config.resting_height_m)
        self.baro.update_pressure(time_us, pressure)
        if self.baro.steps_detected > self._baro_steps_seen:
            self._baro_steps_seen = self.baro.steps_detected
            self._vision_baro_shift_m -= self.baro.last_step_m
            self.status_text(
                f"baro stepped {self.baro.last_step_m:+.1f} m: re-referenced", mavlink.MAV_SEVERITY_WARNING
            )
        if self.vision is None:
            return
        if not (math.isfinite(pressure) and pressure > 0.0):
            self.vision.on_pressure(time_us, pressure)  # counted there as rejected
            return
        if self._vision_baro_reference_hpa is None:
            self._vision_baro_reference_hpa = float(pressure)
        height = height_above_reference_m(float(pressure), self._vision_baro_reference_hpa)
        self.vision.on_baro_height(
            time_us, float(height) + self.vision.params.resting_height_m + self._vision_baro_shift_m
        )
        self._check_baro_drift(now_us)

    def _check_baro_drift(self, now_us: int) -> None:
        """Twice a second: the vision estimator's barometer error to the drift monitor."""
        if self.vision is None or (
            self._drift_checked_us is not None and now_us - self._drift_checked_us < _DRIFT_CHECK_US
        ):
            return
        self._drift_checked_us = now_us
        observed = self.vision.initialised and self._fresh(self._last_flow_us, now_us, FLOW_STALE_S)
        baro_error_m = float(self.vision.ekf.state_view[BARO_BIAS])
        if self.baro_drift.update(now_us, baro_error_m, observed):
            self.status_text(
                f"baro drifting {self.baro_drift.rate_mps:+.2f} m/s: flying on vision height",
                mavlink.MAV_SEVERITY_WARNING,
            )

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
            time_us=now_us, R_WB=self.ahrs.R_WB_matrix, rates_frd_radps=self.ahrs.rates_frd_radps
        )
        self.estimator.fill(estimate, self.sensor_time_us(now_us))
        return estimate

    def sensor_time_us(self, now_us: int) -> int:
        """The node's time ``now_us`` on the sensors' clock, which the estimators run on [us]."""
        return now_us + self._sensor_offset_us

    def _baro_inertial_estimate(self, estimate: StateEstimate) -> StateEstimate:
        """The estimate EMERGENCY_LAND flies on: attitude, barometer-inertial height, nothing horizontal.

        With no IMU left the attitude is unknown: the AHRS's froze at the last sample used. The
        controller is then told the vehicle is level and still, so it holds the torques at zero
        (the airframe keeps whatever attitude it had, with nothing to correct a disturbance) and
        flies the descent on the barometer's climb rate, whose filter predicts with the thrust's
        acceleration instead of the accelerometers' (:meth:`_predict_height_on_thrust`)."""
        if not self.imus.any_left:
            estimate = replace(estimate, R_WB=np.eye(3), rates_frd_radps=np.zeros(3))
        return replace(
            estimate,
            velocity_ned_mps=np.array([np.nan, np.nan, -self.baro.climb_rate_mps]),
            height_m=self.baro.height_m,
            climb_rate_mps=self.baro.climb_rate_mps,
            position_ne_m=np.full(2, np.nan),
            source="barometer-inertial",
            healthy=True,
        )

    def _predict_height_on_thrust(self, sensor_now_us: int) -> None:
        """With no accelerometer left, the height filter predicts with the acceleration of the thrust
        last sent, taken as vertical: g (thrust / hover thrust - 1), up positive."""
        if self._last_wrench is None or self.baro.time_us is None or sensor_now_us <= self.baro.time_us:
            return
        ratio = float(self._last_wrench.thrust_n) / self.config.controller.hover_thrust_n
        self.baro.predict(sensor_now_us, GRAVITY_MPS2 * (ratio - 1.0))

    def _inputs(self, now_us: int, estimate: StateEstimate) -> VehicleInputs:
        # A silent IMU is found here when no IMU speaks at all (else by another's next sample).
        sensor_now_us = self.sensor_time_us(now_us)
        self.imus.check_gaps(sensor_now_us)
        self._report_imu_events(self.imus.take_events())
        if not self.imus.any_left:
            self._predict_height_on_thrust(sensor_now_us)
        return VehicleInputs(
            now_us=now_us,
            estimate=estimate,
            baro_height_m=self.baro.height_m,
            baro_climb_rate_mps=self.baro.climb_rate_mps,
            landed=self._landed,
            uplink_age_s=self.link.age_s(now_us),
            imu_failures=self.imus.failures,
            imu_left=self.imus.any_left,
        )

    def inject_fault(self, fault: Fault, now_us: int) -> None:
        """Starve the flight computer (``cpu_starve``) from ``now_us``, or end it (``clear``)."""
        self.cpu_starvation.inject(fault, now_us)

    def _step_due_us(self, now_us: int) -> int:
        """When the step run at ``now_us`` was due: the latest occurrence of the control period not
        after it, on the schedule kept here (the occurrences missed meanwhile are skipped, as the
        runner skips them). The schedule follows the runner's: a step run earlier than it expects
        (the first one was late) moves it there."""
        period = self._control_period_us
        due = self._next_control_due_us
        if due is None or now_us < due:
            due = now_us
        else:
            due += (now_us - due) // period * period
        self._next_control_due_us = due + period
        return due

    def _control(self, now_us: int) -> None:
        due_us = self._step_due_us(now_us)
        if due_us < self.cpu.free_at_us:
            return  # it fell due while a starved CPU held the last step's command
        if not self.ahrs.initialised:
            self._send_wiring(ActuatorWrenchMessage(now_us, 0.0, np.zeros(3), armed=False).to_message())
            return
        estimate = self.estimate(now_us)
        output = self.modes.step(self._inputs(now_us, estimate))
        for event in output.events:
            self._report_event(event)
        if output.reset_controller:
            self.controller.reset()
        flown = estimate if output.flight_estimate == "main" else self._baro_inertial_estimate(estimate)
        wrench = self.controller.update(flown, output.control, self._control_dt_s)
        command = ActuatorWrenchMessage(
            now_us, wrench.thrust_n, wrench.torque_frd_nm, wrench.motors_on
        ).to_message()
        delay_us = self.cpu_starvation.delay_us(now_us)
        if delay_us > 0:
            # The state read now reaches the motors delay_us later (the CPU was not ours meanwhile).
            self.cpu.hold(now_us, delay_us, lambda sent_us: self._command_out(command, due_us, sent_us))
        else:
            self._command_out(command, due_us, now_us)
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

    def _command_out(self, command: mavlink.MAVLink_message, due_us: int, sent_us: int) -> None:
        """Send a step's actuator command to the motors, and watch how late it left: a lag beyond the
        bound (:mod:`onboard.control.starvation`) lands the vehicle."""
        self._send_wiring(command)
        report = self.control_lag.on_command(due_us, sent_us, self.modes.mode.airborne)
        if self.control_lag.late:
            self.controller.retune(starved_gains(self.config.controller, self.control_lag.episode_lag_ms))
        elif report.text is not None:
            self.controller.retune(self.config.controller)
        if report.text is not None:
            severity = mavlink.MAV_SEVERITY_CRITICAL if report.critical else mavlink.MAV_SEVERITY_WARNING
            self.status_text(report.text, severity)
        if report.land:
            inputs = self._inputs(sent_us, self.estimate(sent_us))
            if self.modes.handle(Land(), inputs).accepted:
                self.mission_uplink.operator_took_over()
            self._report_mode_change(sent_us)

    # --- uplink --------------------------------------------------------------------------------

    def _on_uplink(self, payload: bytes) -> None:
        # From any system: the signature proves the ground sent it (its own, or a station's it relays).
        message = self.radio.decode(payload)
        if message is None:
            return
        now = self.clock.now_us()
        self.link.on_valid_uplink(now)
        if isinstance(message, mavlink.MAVLink_ofnav_flow_field_message):
            if self.vision is not None:
                self._last_flow_us = now
                _flow_field_to(self.vision, message)
                self._send_flow_prediction()
        elif isinstance(message, mavlink.MAVLink_manual_control_message):
            if message.target in (0, self.config.system_id):
                self._on_sticks(message, now)
        else:
            self.mavlink.on_uplink(message, now)

    def _on_sticks(self, message: mavlink.MAVLink_manual_control_message, now_us: int) -> None:
        """MANUAL_CONTROL: the pilot's sticks (flown in MANUAL), scaled by 1/1000."""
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
        self.fly(sticks, now_us)

    def _report_event(self, event: ModeEvent) -> None:
        """A mode event to the ground, in its words, and to the listeners, as it is."""
        self.mavlink.on_mode_event(event)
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

    def fly(self, command: Command, now_us: int) -> CommandResult:
        """Hand an operator's command to the mode machine (whoever sent it: every check is its own)."""
        self.commands_handled += 1
        result = self.modes.handle(command, self._inputs(now_us, self.estimate(now_us)))
        self._report_mode_change(now_us)
        if result.accepted:
            self.mission_uplink.operator_took_over()
        return result

    def _report_mode_change(self, now_us: int) -> None:
        """HEARTBEAT, EXTENDED_SYS_STATE and CURRENT_MODE at once when the mode changed."""
        if self.modes.mode is not self._reported_mode:
            self._reported_mode = self.modes.mode
            self.mavlink.on_mode_change(now_us)

    # --- parameters ----------------------------------------------------------------------------

    def _on_parameter(self, spec: ParameterSpec) -> None:
        """A parameter changed: the cores take the new settings (those read at the start only are
        kept for the next start)."""
        if spec.effect is not Effect.IMMEDIATE:
            return
        config = self.parameter_table.settings
        self.config = replace(self.config, **{name: getattr(config, name) for name in _LIVE_SETTINGS})
        self.modes.params = config.modes
        self.controller.retune(config.controller)
        self.link.set_timeout(config.modes.link_loss_timeout_s)
        self.mavlink.retune(config.setpoints, config.takeoff_height_m)

    # --- what the MAVLink services read --------------------------------------------------------

    def snapshot(self, now_us: int) -> VehicleSnapshot:
        initialised = self.ahrs.initialised
        mode = self.modes.mode
        return VehicleSnapshot(
            time_us=now_us,
            mode=mode,
            custom_mode=self.mavlink.custom_mode(mode),
            estimate=self.estimate(now_us) if initialised else None,
            euler_rad=self.ahrs.euler_321 if initialised else None,
            baro_height_m=self.baro.height_m,
            control=self._last_output.control if self._last_output is not None else None,
        )

    def _fresh(self, last_us: int | None, now_us: int, stale_s: float) -> bool:
        return last_us is not None and now_us - last_us <= seconds_to_us(stale_s)

    def sensor_health(self, now_us: int) -> SensorHealth:
        initialised = self.ahrs.initialised
        estimate = self.estimate(now_us) if initialised else None
        flyable = estimate is not None and estimate.healthy and estimate.has_velocity and estimate.has_height
        control = self._last_output.control if self._last_output is not None else None
        stats = self.radio.stats
        seen = stats.received + stats.dropped
        sensor_now_us = self.sensor_time_us(now_us)
        return SensorHealth(
            imu_ok=initialised and self.imus.fresh(0, sensor_now_us, SENSOR_STALE_S),
            imu2_present=1 in self.imus.monitors,
            imu2_ok=self.imus.fresh(1, sensor_now_us, SENSOR_STALE_S),
            baro_ok=math.isfinite(self.baro.height_m)
            and not self.baro_drift.drifting
            and self._fresh(self._last_baro_us, now_us, SENSOR_STALE_S),
            ahrs_ok=initialised,
            vision=self.vision is not None,
            flow_ok=self.vision is not None
            and self.vision.initialised
            and self._fresh(self._last_flow_us, now_us, FLOW_STALE_S),
            estimate_ok=flyable,
            armed=self.modes.armed,
            translation_control=isinstance(control, TranslationSetpoint)
            or (isinstance(control, AttitudeSetpoint) and control.climb_rate_mps is not None),
            position_control=isinstance(control, TranslationSetpoint) and control.position_ne_m is not None,
            armable=self.modes.mode is FlightMode.DISARMED and self._landed and flyable,
            uplink_drop_rate=stats.dropped / seen if seen else 0.0,
            uplink_errors=stats.dropped,
        )

    def pose(self, now_us: int) -> Pose:
        if not self.ahrs.initialised:
            return Pose(np.full(2, np.nan), math.nan, math.nan)
        estimate = self.estimate(now_us)
        return Pose(np.array(estimate.position_ne_m), estimate.height_m, float(self.ahrs.euler_321[2]))

    def vision_state(self, now_us: int) -> mavlink.MAVLink_message | None:
        if self.vision is None or not self.ahrs.initialised:
            return None
        try:
            state = self.vision.vision_state(self.sensor_time_us(now_us))
        except ValueError as error:
            self._vision_message_invalid(error)
            return None
        return state.to_message() if state is not None else None

    # --- missions ------------------------------------------------------------------------------

    def _mission_vehicle(self, now_us: int) -> ModeMachineVehicle:
        """The vehicle as the mission executor flies it: the mode machine at this instant's inputs."""
        return ModeMachineVehicle(self.modes, lambda: self._inputs(now_us, self.estimate(now_us)))

    # --- downlink ------------------------------------------------------------------------------

    def _send_radio(self, message: mavlink.MAVLink_message) -> None:
        self._radio_bus.publish(self.topics.downlink, self.radio.encode(message))

    def _send_wiring(self, message: mavlink.MAVLink_message) -> None:
        self._wiring_bus.publish(self.topics.actuators, self.wiring.encode(message))

    def _notify_status_text(self, text: str, severity: int) -> None:
        for listener in self.status_text_listeners:
            listener(text, severity)

    def status_text(self, text: str, severity: int) -> None:
        """Send ``text`` as STATUSTEXT, in 50-byte chunks sharing an id when it is longer."""
        self.mavlink.status_text(text, severity)


#: How often the barometer's drift is judged [us].
_DRIFT_CHECK_US = 500_000
#: How loud each IMU event is said (MAV_SEVERITY).
_IMU_EVENT_SEVERITY = {
    ImuEventKind.SPIKE_REJECTED: mavlink.MAV_SEVERITY_WARNING,
    ImuEventKind.GAP_RIDDEN: mavlink.MAV_SEVERITY_WARNING,
    ImuEventKind.BACKUP_LOST: mavlink.MAV_SEVERITY_WARNING,
    ImuEventKind.SWITCHED: mavlink.MAV_SEVERITY_CRITICAL,
    ImuEventKind.ALL_FAILED: mavlink.MAV_SEVERITY_EMERGENCY,
}

#: The settings the node itself reads while it flies (the cores have their own copies).
_LIVE_SETTINGS = ("modes", "controller", "flow_prediction", "setpoints", "takeoff_height_m")
