"""The ground station node: the operator's side of the radio link.

It sends the GCS heartbeat and the operator's commands over the signed radio uplink, and keeps what
the vehicle reports (mode, armed, landed state, attitude, position, the barometer's height in ALTITUDE,
the vision estimator's state, its flow prediction, acknowledgements, status texts, the downlink's
packet loss), the simulator's truth, GPS and ground map (truth link, evaluation and display only) and
the video frames (video link). Its flow
stage (:mod:`ground.flow_stage`) computes the optic flow from the frames at 10 Hz, centred on the
vehicle's OFNAV_FLOW_PREDICTION, and sends OFNAV_FLOW_FIELD over the radio uplink. Its operator core
(:mod:`ground.operator`) turns the operator's commands into MAVLink, retries them and plays
trajectories, on this node's tasks: the same code under the lockstep and the real-time runner.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

from ground.flow_rate import FlowRate
from ground.flow_stage import FlowStage, FlowStageConfig
from ground.frame_checks import CameraHealth, FrameFault, FrameIntake
from ground.link_quality import SequenceLoss
from ground.operator.commander import Acknowledgement, Commander
from ground.operator.operator import Operator, OperatorConfig
from protocol.camera import CameraModel
from protocol.conventions import period_us
from protocol.flight_modes import FlightMode
from protocol.ground_map import GroundMap, GroundMapError, decode_ground_map
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec, wall_signing_timestamp
from protocol.mavlink.custom_mode import flight_mode_of
from protocol.mavlink.messages import FlowPredictionMessage, SimTruthMessage, VisionStateMessage
from protocol.runtime.bus import Bus
from protocol.runtime.clock import Clock
from protocol.runtime.ground_status import GroundStatus, TruthStatus, VehicleStatus, VideoStatus
from protocol.runtime.node import PeriodicTask
from protocol.topics import Link, Topics
from protocol.video import FrameChecksumError, FrameError, VideoFrame, decode_frame

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER

View = TypeVar("View")


@dataclass(frozen=True)
class GroundConfig:
    """Ground station settings.

    Attributes:
        vehicle_system_id: the vehicle's MAVLink system id.
        heartbeat_rate_hz: GCS heartbeat rate (>= 1 Hz: the vehicle's link monitor listens for it).
        manual_control_rate_hz: MANUAL_CONTROL stream rate while the pilot holds the sticks.
        signing_key: 32-byte radio signing key (None only for tests of the unsigned path).
        flow_enabled: compute the optic flow from the video and send it to the vehicle.
        flow: the flow stage's settings.
        camera: the vehicle's camera (frame size, focal length, mounting).
        operator: the operator core's retries and task periods.
    """

    vehicle_system_id: int = 1
    heartbeat_rate_hz: float = 2.0
    manual_control_rate_hz: float = 10.0
    signing_key: bytes | None = None
    flow_enabled: bool = True
    flow: FlowStageConfig = field(default_factory=FlowStageConfig)
    camera: CameraModel = field(default_factory=CameraModel)
    operator: OperatorConfig = field(default_factory=OperatorConfig)


def _for_the_ground(ack: mavlink.MAVLink_command_ack_message) -> bool:
    """Whether an ack answers the ground's own command, not another station's (0: untargeted)."""
    return ack.target_system in (0, GCS_SYSTEM_ID) and ack.target_component in (0, GCS_COMPONENT_ID)


#: STATUSTEXTs kept in the vehicle view (the process's event log has them all).
STATUS_TEXTS_KEPT = 200


@dataclass
class VehicleView:
    """The latest of what the vehicle said, as the ground sees it (times on the ground's clock).

    Attributes:
        downlink_us: when the last valid downlink message of the vehicle arrived.
        altitude: the vehicle's ALTITUDE (``altitude_relative``: its barometer's height above the
            take-off point).
        vision_state, flow_prediction: the vision estimator's OFNAV_VISION_STATE and
            OFNAV_FLOW_PREDICTION, when it sends them (their typed views; one that fails the
            message's checks is dropped and the one before kept).
        status_texts: (arrival time [us], severity, text), the latest :data:`STATUS_TEXTS_KEPT`.
        status_texts_received: all that came (the texts' count, though old ones are dropped).
        downlink_loss: packet loss of the downlink, from the MAVLink sequence numbers.
    """

    heartbeat_us: int | None = None
    downlink_us: int | None = None
    mode: FlightMode | None = None
    armed: bool = False
    system_status: int = 0
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    attitude: mavlink.MAVLink_attitude_message | None = None
    local_position: mavlink.MAVLink_local_position_ned_message | None = None
    position_target: mavlink.MAVLink_position_target_local_ned_message | None = None
    altitude: mavlink.MAVLink_altitude_message | None = None
    vision_state: VisionStateMessage | None = None
    flow_prediction: FlowPredictionMessage | None = None
    flow_prediction_us: int | None = None
    status_texts: deque[tuple[int, int, str]] = field(default_factory=lambda: deque(maxlen=STATUS_TEXTS_KEPT))
    status_texts_received: int = 0
    downlink_loss: SequenceLoss = field(default_factory=SequenceLoss)


class GroundNode:
    """The ground station.

    Args:
        config: settings.
        buses: the links this node is on (RADIO, VIDEO, TRUTH).
        clock: the ground's clock.
        topics: the vehicle's topic names.
        signing_timestamp: signing time source (the lockstep runner derives it from simulated time).
    """

    name = "ground"

    def __init__(
        self,
        config: GroundConfig,
        buses: Mapping[Link, Bus],
        clock: Clock,
        topics: Topics,
        signing_timestamp: Callable[[], int] = wall_signing_timestamp,
    ) -> None:
        self.config = config
        self.clock = clock
        self.topics = topics
        self._radio = buses[Link.RADIO]
        self.radio = MavlinkCodec(
            GCS_SYSTEM_ID,
            GCS_COMPONENT_ID,
            signing_key=config.signing_key,
            link_id=1,
            signing_timestamp=signing_timestamp,
        )
        self.truth_codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self.commander = Commander(target_system=config.vehicle_system_id)
        self.vehicle = VehicleView()
        self.truth: SimTruthMessage | None = None
        self.gps: mavlink.MAVLink_gps_raw_int_message | None = None
        #: The simulator's ground, for display only (:mod:`protocol.ground_map`).
        self.ground_map: GroundMap | None = None
        self.ground_maps_malformed = 0
        #: Dialect messages that decoded but failed their typed view's checks (a bad
        #: OFNAV_FLOW_PREDICTION is counted by the flow stage, its receiver, when there is one).
        self.messages_invalid = 0
        self.last_invalid = ""
        self.latest_frame: VideoFrame | None = None
        self.frames_received = 0
        self.frames_malformed = 0
        #: Frames the camera numbered that had not come when a later one did (gaps in the sequence
        #: numbers; a frame that comes out of order was counted in one).
        self.frames_missing = 0
        self._highest_seq: int | None = None
        #: The header checks of each frame (duplicate, out of order, late: :mod:`ground.frame_checks`).
        self.frame_intake = FrameIntake(config.flow.checks)
        #: The frames and pairs refused, by reason, and what the camera is doing now.
        self.camera = CameraHealth()
        #: The ground's notices of the camera, as they start: (time [us], text) (the process logs them).
        self.camera_notices: deque[tuple[int, str]] = deque(maxlen=STATUS_TEXTS_KEPT)
        self.frame_listeners: list[Callable[[VideoFrame], None]] = []
        self.ack_listeners: list[Callable[[Acknowledgement], None]] = []
        #: Called with each message the vehicle sent that the radio accepted (the MAVLink endpoint).
        self.downlink_listeners: list[Callable[[mavlink.MAVLink_message], None]] = []
        self.operator = Operator(config.operator, self.commander, self.vehicle, self.send)
        self.ack_listeners.append(self.operator.on_ack)
        self.flow: FlowStage | None = (
            FlowStage(config.flow, config.camera, publish=self.send) if config.flow_enabled else None
        )
        #: The rate of the flow fields sent, on this node's clock.
        self.flow_rate = FlowRate()
        if self.flow is not None:
            self.flow.field_listeners.append(lambda _: self.flow_rate.on_field(self.clock.now_us()))
            self.flow.refusal_listeners.append(lambda fault, _: self._refuse(fault))
        self._radio.subscribe(topics.downlink, self._on_downlink)
        if Link.TRUTH in buses:
            buses[Link.TRUTH].subscribe(topics.truth, self._on_truth)
            buses[Link.TRUTH].subscribe(topics.ground_map, self._on_ground_map)
        if Link.VIDEO in buses:
            buses[Link.VIDEO].subscribe(topics.video, self._on_video)

    def periodic_tasks(self) -> list[PeriodicTask]:
        return [
            PeriodicTask("heartbeat", period_us(self.config.heartbeat_rate_hz), self._heartbeat),
            PeriodicTask(
                "manual_control", period_us(self.config.manual_control_rate_hz), self._manual_control
            ),
            *self.operator.periodic_tasks(),
        ]

    def send(self, message: mavlink.MAVLink_message) -> None:
        """Send one message to the vehicle over the radio uplink."""
        self._radio.publish(self.topics.uplink, self.radio.encode(message))

    def relay(self, message: mavlink.MAVLink_message) -> None:
        """Send another station's message to the vehicle over the radio uplink, signed by the ground
        and as its sender sent it (system, component, sequence number)."""
        identity = (message.get_srcSystem(), message.get_srcComponent(), message.get_seq())
        self._radio.publish(self.topics.uplink, self.radio.encode_as(message, *identity))

    def _heartbeat(self, now_us: int) -> None:
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
            )
        )

    def _manual_control(self, now_us: int) -> None:
        sticks = self.operator.manual_sticks
        if sticks is not None:
            self.send(self.commander.manual(*sticks.as_tuple()))

    def _on_downlink(self, payload: bytes) -> None:
        message = self.radio.decode(payload)
        if message is None or message.get_srcSystem() != self.config.vehicle_system_id:
            return
        for passing_on in self.downlink_listeners:
            passing_on(message)
        now = self.clock.now_us()
        view = self.vehicle
        view.downlink_us = now
        view.downlink_loss.on_packet(message.get_seq())
        if isinstance(message, mavlink.MAVLink_heartbeat_message):
            view.heartbeat_us = now
            view.armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            view.system_status = message.system_status
            view.mode = flight_mode_of(message.custom_mode)
        elif isinstance(message, mavlink.MAVLink_extended_sys_state_message):
            view.landed_state = message.landed_state
        elif isinstance(message, mavlink.MAVLink_attitude_message):
            view.attitude = message
        elif isinstance(message, mavlink.MAVLink_local_position_ned_message):
            view.local_position = message
        elif isinstance(message, mavlink.MAVLink_position_target_local_ned_message):
            view.position_target = message
        elif isinstance(message, mavlink.MAVLink_altitude_message):
            view.altitude = message
        elif isinstance(message, mavlink.MAVLink_ofnav_vision_state_message):
            view.vision_state = self._read(VisionStateMessage.from_message, message) or view.vision_state
        elif isinstance(message, mavlink.MAVLink_statustext_message):
            view.status_texts.append((now, message.severity, message.text))
            view.status_texts_received += 1
            self.operator.on_status_text(message.text, now)
        elif isinstance(message, mavlink.MAVLink_ofnav_flow_prediction_message):
            if self.flow is not None:
                prediction = self.flow.on_prediction(message)
            else:
                prediction = self._read(FlowPredictionMessage.from_message, message)
            if prediction is not None:
                view.flow_prediction, view.flow_prediction_us = prediction, now
        elif isinstance(message, mavlink.MAVLink_command_ack_message) and _for_the_ground(message):
            record = self.commander.on_ack(message, now)
            if record is not None:
                for listener in self.ack_listeners:
                    listener(record)

    def _on_truth(self, payload: bytes) -> None:
        message = self.truth_codec.decode(payload)
        if message is None:
            return
        if isinstance(message, mavlink.MAVLink_ofnav_sim_truth_message):
            self.truth = self._read(SimTruthMessage.from_message, message) or self.truth
        elif isinstance(message, mavlink.MAVLink_gps_raw_int_message):
            self.gps = message

    def _read(self, read: Callable[[Any], View], message: mavlink.MAVLink_message) -> View | None:
        """The typed view ``read`` makes of ``message``, or None (counted) when it fails its checks."""
        try:
            return read(message)
        except ValueError as error:
            self.messages_invalid += 1
            self.last_invalid = f"{message.get_type()}: {error}"
            return None

    def _on_ground_map(self, payload: bytes) -> None:
        try:
            self.ground_map = decode_ground_map(payload)
        except GroundMapError:
            self.ground_maps_malformed += 1

    def _on_video(self, payload: bytes) -> None:
        # Only the header is read here: a deferred frame (lockstep) is rendered when something reads
        # its pixels, the flow stage for the frames of its pairs, or a listener.
        try:
            frame = decode_frame(payload)
        except FrameChecksumError:
            self.frames_malformed += 1
            self._refuse(FrameFault.CORRUPT)
            return
        except FrameError:
            self.frames_malformed += 1
            return
        self.frames_received += 1
        highest = self._highest_seq
        if highest is None or frame.seq > highest:
            if highest is not None:
                self.frames_missing += frame.seq - highest - 1
            self._highest_seq = frame.seq
        fault = self.frame_intake.check(frame.seq, frame.time_us, self.clock.now_us())
        if fault is not None:
            self._refuse(fault)
            return
        self.latest_frame = frame
        for listener in self.frame_listeners:
            listener(frame)
        if self.flow is not None:
            self.flow.on_frame(frame)

    def _refuse(self, fault: FrameFault) -> None:
        """Count a frame (or pair) refused for ``fault``; a new condition becomes a notice."""
        now = self.clock.now_us()
        if self.camera.refused(fault, now):
            self.camera_notices.append((now, self.camera.started()))

    def camera_notice(self, now_us: int) -> str:
        """What the camera is doing wrong now, in words, for the panel ("" when fine)."""
        return self.camera.notice(now_us)

    # --- what the ground knows ---------------------------------------------------------------------

    def status(self, now_us: int) -> GroundStatus:
        """What the ground knows at ``now_us`` (the process adds its links and its panel's figures)."""
        view, truth, flow = self.vehicle, self.truth, self.flow
        position = view.local_position
        ned = None if position is None else (round(position.x, 3), round(position.y, 3), round(position.z, 3))
        sticks = self.operator.manual_sticks
        return GroundStatus(
            vehicle=VehicleStatus(
                mode=view.mode.name if view.mode is not None else None,
                armed=view.armed,
                landed_state=view.landed_state,
                heartbeat_age_s=None
                if view.heartbeat_us is None
                else round((now_us - view.heartbeat_us) / 1e6, 3),
                height_m=None if position is None else round(-position.z, 3),
                position_ned_m=ned,
                last_text=view.status_texts[-1][2] if view.status_texts else None,
            ),
            truth=None
            if truth is None
            else TruthStatus(
                height_m=round(-truth.position_ned_m[2], 3),
                position_ned_m=(
                    round(float(truth.position_ned_m[0]), 3),
                    round(float(truth.position_ned_m[1]), 3),
                    round(float(truth.position_ned_m[2]), 3),
                ),
                on_ground=bool(truth.on_ground),
            ),
            radio=replace(self.radio.stats),
            truth_link=replace(self.truth_codec.stats),
            video=VideoStatus(
                frames_received=self.frames_received,
                frames_malformed=self.frames_malformed,
                frames_missing=self.frames_missing,
                last_frame_time_us=None if self.latest_frame is None else self.latest_frame.time_us,
                refused=self.camera.as_status(),
                camera_fault=self.camera.notice(now_us),
            ),
            commands=self.operator.commands_status(),
            manual_sticks=None if sticks is None else sticks.as_tuple(),
            flow=replace(
                self.flow_rate.status(now_us),
                fields_published=None if flow is None else flow.stats.fields_published,
                pairs_failed=None if flow is None else flow.stats.pairs_failed,
            ),
            trajectory=self.operator.trajectory_status(now_us),
        )
