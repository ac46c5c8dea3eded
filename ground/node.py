"""The ground station node: the operator's side of the radio link.

It sends the GCS heartbeat and the operator's commands over the signed radio uplink, and keeps what
the vehicle reports (mode, armed, landed state, attitude, position, the barometer's height in ALTITUDE,
the vision estimator's state, its flow prediction, acknowledgements, status texts, the downlink's
packet loss), the simulator's truth, GPS and ground map (truth link, evaluation and display only) and
the video frames (video link). Its flow
stage (:mod:`ground.flow_stage`) computes the optic flow from the frames at 10 Hz, centred on the
vehicle's OFNAV_FLOW_PREDICTION, and sends OFNAV_FLOW_FIELD over the radio uplink.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from ground.flow_stage import FlowStage, FlowStageConfig
from ground.link_quality import SequenceLoss
from ground.operator.commander import Acknowledgement, Commander
from protocol.camera import CameraModel
from protocol.conventions import period_us
from protocol.flight_modes import FlightMode
from protocol.ground_map import GroundMap, GroundMapError, decode_ground_map
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec, wall_signing_timestamp
from protocol.mavlink.messages import FlowPredictionMessage, SimTruthMessage, VisionStateMessage
from protocol.runtime.bus import Bus
from protocol.runtime.clock import Clock
from protocol.runtime.node import PeriodicTask
from protocol.topics import Link, Topics
from protocol.video import FrameError, VideoFrame, decode_frame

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
    """

    vehicle_system_id: int = 1
    heartbeat_rate_hz: float = 2.0
    manual_control_rate_hz: float = 10.0
    signing_key: bytes | None = None
    flow_enabled: bool = True
    flow: FlowStageConfig = field(default_factory=FlowStageConfig)
    camera: CameraModel = field(default_factory=CameraModel)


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
        status_texts: (arrival time [us], severity, text).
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
    status_texts: list[tuple[int, int, str]] = field(default_factory=list)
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
        self.frame_listeners: list[Callable[[VideoFrame], None]] = []
        #: The pilot's sticks (roll, pitch, yaw, thrust), streamed as MANUAL_CONTROL while not None.
        self.manual_sticks: tuple[float, float, float, float] | None = None
        self.ack_listeners: list[Callable[[Acknowledgement], None]] = []
        self.flow: FlowStage | None = (
            FlowStage(config.flow, config.camera, publish=self.send) if config.flow_enabled else None
        )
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
        ]

    def send(self, message: mavlink.MAVLink_message) -> None:
        """Send one message to the vehicle over the radio uplink."""
        self._radio.publish(self.topics.uplink, self.radio.encode(message))

    def _heartbeat(self, now_us: int) -> None:
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
            )
        )

    def _manual_control(self, now_us: int) -> None:
        if self.manual_sticks is not None:
            self.send(self.commander.manual(*self.manual_sticks))

    def _on_downlink(self, payload: bytes) -> None:
        message = self.radio.decode(payload)
        if message is None or message.get_srcSystem() != self.config.vehicle_system_id:
            return
        now = self.clock.now_us()
        kind = message.get_type()
        view = self.vehicle
        view.downlink_us = now
        view.downlink_loss.on_packet(message.get_seq())
        if kind == "HEARTBEAT":
            view.heartbeat_us = now
            view.armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            view.system_status = message.system_status
            try:
                view.mode = FlightMode(message.custom_mode)
            except ValueError:
                view.mode = None
        elif kind == "EXTENDED_SYS_STATE":
            view.landed_state = message.landed_state
        elif kind == "ATTITUDE":
            view.attitude = message
        elif kind == "LOCAL_POSITION_NED":
            view.local_position = message
        elif kind == "POSITION_TARGET_LOCAL_NED":
            view.position_target = message
        elif kind == "ALTITUDE":
            view.altitude = message
        elif kind == "OFNAV_VISION_STATE":
            view.vision_state = self._read(VisionStateMessage.from_message, message) or view.vision_state
        elif kind == "STATUSTEXT":
            view.status_texts.append((now, message.severity, message.text))
        elif kind == "OFNAV_FLOW_PREDICTION":
            if self.flow is not None:
                prediction = self.flow.on_prediction(message)
            else:
                prediction = self._read(FlowPredictionMessage.from_message, message)
            if prediction is not None:
                view.flow_prediction, view.flow_prediction_us = prediction, now
        elif kind == "COMMAND_ACK":
            record = self.commander.on_ack(message, now)
            if record is not None:
                for listener in self.ack_listeners:
                    listener(record)

    def _on_truth(self, payload: bytes) -> None:
        message = self.truth_codec.decode(payload)
        if message is None:
            return
        if message.get_type() == "OFNAV_SIM_TRUTH":
            self.truth = self._read(SimTruthMessage.from_message, message) or self.truth
        elif message.get_type() == "GPS_RAW_INT":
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
        try:
            frame = decode_frame(payload)
        except FrameError:
            self.frames_malformed += 1
            return
        self.frames_received += 1
        self.latest_frame = frame
        for listener in self.frame_listeners:
            listener(frame)
        if self.flow is not None:
            self.flow.on_frame(frame)
