"""Records a flight: every MAVLink packet into a ``.tlog``, the frames a replay shows into a frames
file beside it, and the series the metrics and plots need.

The recorder taps the in-memory buses (it sees each packet as it is published, before any link loss),
so the log holds what every node said. It decodes without checking signatures: it is a passive
logger, not a receiver that acts on what it reads.

The frames file (:mod:`protocol.video_log`, ``flight.frames``) holds the video frame of each flow
field the ground sent (and one every 0.5 s while there is none) and the ground map, which are not
MAVLink; ``ofnav replay flight.tlog`` plays both back on the GCS panel (:mod:`ofnav.replay`). Both
files share the tlog's time base (simulated time from :data:`protocol.mavlink.tlog.SIM_EPOCH_UNIX_US`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol.geometry.atmosphere import height_above_reference_m
from protocol.geometry.geodesy import GeodeticOrigin, ned_from_geodetic
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import (
    VIEWS,
    ActuatorWrenchMessage,
    DialectMessage,
    FlowFieldMessage,
    SimTruthMessage,
    VisionStateMessage,
)
from protocol.mavlink.tlog import SIM_EPOCH_UNIX_US, TlogWriter
from protocol.topics import Link, Topics
from protocol.video import FrameError, decode_frame
from protocol.video_log import DEFAULT_JPEG_QUALITY, FrameEncoding, FramesRecorder, VideoLogWriter

_SERIES_MESSAGES = {
    "OFNAV_SIM_TRUTH",
    "GPS_RAW_INT",
    "LOCAL_POSITION_NED",
    "ATTITUDE",
    "HEARTBEAT",
    "SCALED_PRESSURE",
    "OFNAV_ACTUATOR_WRENCH",
    "STATUSTEXT",
    "COMMAND_ACK",
    "EXTENDED_SYS_STATE",
    "POSITION_TARGET_LOCAL_NED",
    "OFNAV_FLOW_FIELD",
    "OFNAV_VISION_STATE",
}


_NAMES = {msg_id: cls.msgname for msg_id, cls in mavlink.mavlink_map.items()}


@dataclass
class Series:
    """Time series of one quantity: times [s] and values (N, ...) as numpy arrays."""

    t_s: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    def window(self, start_s: float, end_s: float) -> Series:
        keep = (self.t_s >= start_s) & (self.t_s <= end_s)
        return Series(self.t_s[keep], self.values[keep])

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Values linearly interpolated at times ``t_s`` (per column)."""
        v = self.values.reshape(len(self.t_s), -1)
        out = np.column_stack([np.interp(t_s, self.t_s, v[:, i]) for i in range(v.shape[1])])
        return out.reshape((len(t_s), *self.values.shape[1:]))


@dataclass
class FlowRecord:
    """The flow fields the ground sent (OFNAV_FLOW_FIELD), as arrays over M messages.

    Attributes:
        time_us, time_prev_us: (M,) int, the newer and the older frame's time [us].
        positions_px: (M, 9, 2) positions in the newer frame, centred image coordinates [px].
        flow_pxps: (M, 9, 2) flow [px/s] (NaN where not valid).
        quality, flags, search_radius_px: (M, 9) int.
        prediction_mode: (M,) int.
    """

    time_us: np.ndarray
    time_prev_us: np.ndarray
    positions_px: np.ndarray
    flow_pxps: np.ndarray
    quality: np.ndarray
    flags: np.ndarray
    search_radius_px: np.ndarray
    prediction_mode: np.ndarray

    def __len__(self) -> int:
        return len(self.time_us)


@dataclass
class FlightRecord:
    """What a flight produced, as arrays (see :meth:`FlightRecorder.finish`)."""

    truth_position: Series
    truth_velocity: Series
    truth_attitude_rpy: Series
    truth_on_ground: Series
    truth_wind: Series
    estimate_position: Series
    estimate_velocity: Series
    estimate_attitude_rpy: Series
    gps_position: Series
    gps_velocity: Series
    baro_height: Series
    thrust: Series
    mode: Series
    armed: Series
    status_texts: list[tuple[float, str]] = field(default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)
    packets_by_type: dict[str, int] = field(default_factory=dict)
    #: Dialect messages that decoded but failed their typed view's checks, by type (left out of the
    #: series; the log has them).
    invalid_by_type: dict[str, int] = field(default_factory=dict)
    #: (w, x, y, z) attitude quaternion body to world, from the truth feed.
    truth_q_wxyz: Series | None = None
    flow: FlowRecord | None = None
    #: OFNAV_VISION_STATE (vehicle time): OFNAV_VISION_HEALTH bits, the flown odometer (2), the
    #: height's std [m], the flow vectors used in the last update.
    vision_health: Series | None = None
    vision_odometer: Series | None = None
    vision_height_std: Series | None = None
    vision_vectors_used: Series | None = None
    #: Both odometers of the vision estimator (north, east) [m] by source ("flow", "ekf"), when the
    #: lockstep runner sampled them (ofnav.flight.OdometerProbe).
    odometers: dict[str, Series] = field(default_factory=dict)


def _rpy_from_q(q_wxyz: np.ndarray) -> tuple[float, float, float]:
    w, x, y, z = q_wxyz
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class FlightRecorder:
    """Taps buses and keeps what a flight report needs.

    Args:
        topics: the vehicle's topics (the video and the ground map are not MAVLink: they go to the
            frames file).
        tlog_path: where to write the telemetry log, or None for no log.
        gps_origin: the geodetic origin the simulated GPS reports relative to (to compare GPS in NED).
        frames_path: where to write the frames file, or None for none.
        frame_encoding, jpeg_quality: how its frames are compressed.
    """

    def __init__(
        self,
        topics: Topics,
        tlog_path: Path | None,
        gps_origin: GeodeticOrigin,
        frames_path: Path | None = None,
        frame_encoding: FrameEncoding = FrameEncoding.JPEG,
        jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    ) -> None:
        self.topics = topics
        self._tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        self.frames = (
            FramesRecorder(VideoLogWriter(frames_path, SIM_EPOCH_UNIX_US), frame_encoding, jpeg_quality)
            if frames_path is not None
            else None
        )
        # A codec without a key decodes signed packets without checking them, and counts what is bad.
        self.codec = MavlinkCodec(0, 0)
        self._gps_origin = gps_origin
        self._series_ids = {mavlink_id for mavlink_id, name in _NAMES.items() if name in _SERIES_MESSAGES}
        self._rows: dict[str, list] = defaultdict(list)
        self._baro_reference_hpa: float | None = None
        self.status_texts: list[tuple[float, str]] = []
        self.acks: list[tuple[float, int, int]] = []
        self.packets_by_type: dict[str, int] = defaultdict(int)
        self.invalid_by_type: dict[str, int] = defaultdict(int)
        self._flow_rows: list[FlowFieldMessage] = []

    def tap(self, time_us: int, topic: str, payload: bytes) -> None:
        """Bus tap: log one publication."""
        if topic == self.topics.video or topic == self.topics.ground_map:
            self._tap_frames(time_us, topic, payload)
            return
        if self._tlog is not None:
            self._tlog.write(time_us, payload)
        if len(payload) > 9 and payload[0] == mavlink.PROTOCOL_MARKER_V2:
            msg_id = int.from_bytes(payload[7:10], "little")
            if msg_id not in self._series_ids:
                # Logged, not needed for the series: count it without paying for a decode.
                self.packets_by_type[_NAMES.get(msg_id, "UNKNOWN")] += 1
                return
        message = self.codec.decode(payload)
        if message is None:
            self.packets_by_type["BAD_DATA"] += 1
            return
        kind = message.get_type()
        self.packets_by_type[kind] += 1
        if kind in _SERIES_MESSAGES:
            self._record(kind, message, time_us / 1e6, self.topics.link_of(topic))

    def _tap_frames(self, time_us: int, topic: str, payload: bytes) -> None:
        """A video frame or a ground map: for the frames file (the ground's flow fields pick the frames).

        A lockstep frame is deferred (:class:`protocol.video.DeferredFramePayload`): the file holds it
        unrendered and reads the pixels only of the frames it writes, the frames of the flow fields,
        which the ground has rendered already (and, when no field names one for a while, the frame it
        keeps alone, rendered then)."""
        if self.frames is None:
            return
        if topic == self.topics.ground_map:
            self.frames.on_ground_map(time_us, payload)
            return
        try:
            frame = decode_frame(payload)
        except FrameError:
            self.packets_by_type["BAD_FRAME"] += 1
            return
        self.frames.on_frame(time_us, frame)

    def record_ground_map(self, time_us: int, payload: bytes) -> None:
        """The simulated ground's map (:mod:`protocol.ground_map`), for the replay's 3D scene (a lockstep
        simulator does not send it: nothing but a replay would read it)."""
        if self.frames is not None:
            self.frames.on_ground_map(time_us, payload)

    def _record(self, kind: str, m: mavlink.MAVLink_message, t: float, link: Link) -> None:
        rows = self._rows
        if kind in VIEWS:
            try:
                view = VIEWS[kind].from_message(m)
            except ValueError:
                self.invalid_by_type[kind] += 1
                return
            self._record_view(view)
        elif isinstance(m, mavlink.MAVLink_gps_raw_int_message):
            t = m.time_usec / 1e6
            ned = ned_from_geodetic(self._gps_origin, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0)
            rows["gps_position"].append((t, ned))
            speed = m.vel / 100.0
            course = math.radians(m.cog / 100.0)
            rows["gps_velocity"].append((t, (speed * math.cos(course), speed * math.sin(course))))
        elif isinstance(m, mavlink.MAVLink_local_position_ned_message):
            rows["estimate_position"].append((t, (m.x, m.y, m.z)))
            rows["estimate_velocity"].append((t, (m.vx, m.vy, m.vz)))
        elif isinstance(m, mavlink.MAVLink_attitude_message):
            rows["estimate_attitude_rpy"].append((t, (m.roll, m.pitch, m.yaw)))
        elif isinstance(m, mavlink.MAVLink_heartbeat_message):
            if link is Link.RADIO and m.get_srcSystem() != 255:
                rows["mode"].append((t, m.custom_mode))
                rows["armed"].append((t, int(bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))))
        elif isinstance(m, mavlink.MAVLink_scaled_pressure_message):
            t = m.time_boot_ms / 1e3
            if self._baro_reference_hpa is None:
                self._baro_reference_hpa = m.press_abs
            rows["baro_height"].append((t, height_above_reference_m(m.press_abs, self._baro_reference_hpa)))
        elif isinstance(m, mavlink.MAVLink_statustext_message):
            if m.get_srcSystem() != 255:
                self.status_texts.append((t, m.text))
        elif isinstance(m, mavlink.MAVLink_command_ack_message):
            self.acks.append((t, m.command, m.result))

    def _record_view(self, view: DialectMessage) -> None:
        """The series of a dialect message, on its sender's clock."""
        rows = self._rows
        if isinstance(view, SimTruthMessage):
            t = view.time_us / 1e6
            rows["truth_position"].append((t, view.position_ned_m))
            rows["truth_velocity"].append((t, view.velocity_ned_mps))
            rows["truth_attitude_rpy"].append((t, _rpy_from_q(view.q_wxyz)))
            rows["truth_on_ground"].append((t, view.on_ground))
            rows["truth_wind"].append((t, view.wind_ned_mps))
            rows["truth_q_wxyz"].append((t, view.q_wxyz))
        elif isinstance(view, ActuatorWrenchMessage):
            rows["thrust"].append((view.time_us / 1e6, view.thrust_n if view.armed else 0.0))
        elif isinstance(view, VisionStateMessage):
            t = view.time_us / 1e6
            rows["vision_health"].append((t, int(view.health)))
            rows["vision_odometer"].append((t, view.odometer_ne_m))
            rows["vision_height_std"].append((t, view.height_std_m))
            rows["vision_vectors_used"].append((t, view.vectors_used))
        elif isinstance(view, FlowFieldMessage):
            self._flow_rows.append(view)
            if self.frames is not None:
                self.frames.on_flow_field(view.time_us)

    def _series(self, name: str, width: int) -> Series:
        rows = self._rows.get(name, [])
        if not rows:
            return Series(np.zeros(0), np.zeros((0, width)) if width > 1 else np.zeros(0))
        t = np.array([r[0] for r in rows], dtype=float)
        v = np.array([r[1] for r in rows], dtype=float)
        return Series(t, v)

    def finish(self) -> FlightRecord:
        """Close the log and the frames file and return the recorded series."""
        if self._tlog is not None:
            self._tlog.close()
        if self.frames is not None:
            self.frames.close()
        s = self._series
        return FlightRecord(
            truth_position=s("truth_position", 3),
            truth_velocity=s("truth_velocity", 3),
            truth_attitude_rpy=s("truth_attitude_rpy", 3),
            truth_on_ground=s("truth_on_ground", 1),
            truth_wind=s("truth_wind", 3),
            estimate_position=s("estimate_position", 3),
            estimate_velocity=s("estimate_velocity", 3),
            estimate_attitude_rpy=s("estimate_attitude_rpy", 3),
            gps_position=s("gps_position", 3),
            gps_velocity=s("gps_velocity", 2),
            baro_height=s("baro_height", 1),
            thrust=s("thrust", 1),
            mode=s("mode", 1),
            armed=s("armed", 1),
            status_texts=list(self.status_texts),
            acks=list(self.acks),
            packets_by_type=dict(self.packets_by_type),
            invalid_by_type=dict(self.invalid_by_type),
            truth_q_wxyz=s("truth_q_wxyz", 4),
            flow=self._flow_record(),
            vision_health=s("vision_health", 1),
            vision_odometer=s("vision_odometer", 2),
            vision_height_std=s("vision_height_std", 1),
            vision_vectors_used=s("vision_vectors_used", 1),
        )

    def _flow_record(self) -> FlowRecord:
        rows = self._flow_rows
        if not rows:
            empty = np.zeros((0, 9))
            return FlowRecord(
                np.zeros(0, dtype=np.int64),
                np.zeros(0, dtype=np.int64),
                np.zeros((0, 9, 2)),
                np.zeros((0, 9, 2)),
                empty,
                empty,
                empty,
                np.zeros(0, dtype=np.int64),
            )
        return FlowRecord(
            time_us=np.array([f.time_us for f in rows], dtype=np.int64),
            time_prev_us=np.array([f.time_prev_us for f in rows], dtype=np.int64),
            positions_px=np.array([f.positions_px for f in rows]),
            flow_pxps=np.array([f.flow_pxps for f in rows]),
            quality=np.array([f.quality for f in rows], dtype=np.int64),
            flags=np.array([f.flags for f in rows], dtype=np.int64),
            search_radius_px=np.array([f.search_radius_px for f in rows], dtype=np.int64),
            prediction_mode=np.array([int(f.prediction_mode) for f in rows], dtype=np.int64),
        )
