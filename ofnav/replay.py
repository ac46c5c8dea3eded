"""A recorded flight replayed into the ground station: ``ofnav replay flight.tlog`` (ofnav/cli/replay.py).

What a flight left behind: its tlog (every MAVLink packet with its time: :mod:`protocol.mavlink.tlog`)
and, beside it, its frames file (the camera frames the flow was drawn on, and the ground map:
:mod:`protocol.video_log`). Lockstep runs write ``flight.tlog`` and ``flight.frames``
(:mod:`ofnav.recorder`); the real-time ground process writes ``ground.tlog`` and ``ground.frames``
under ``ofnav up``'s ``--out`` (``out/up``: :mod:`ground.flight_log`).

The replay reuses the ground station whole. A :class:`ReplaySession` is a ground node
(:class:`ground.node.GroundNode`, its flow stage off: the flow is recorded) on in-memory buses, fed
the recorded payloads at their recorded times on a simulated clock, with the panel's feed
(:class:`ground.gcs.feed.PanelFeed`) taking its snapshots at 10 Hz of that clock as the live ground
process does. The recorded OFNAV_FLOW_FIELDs go to the feed with the frames they name, as the flow
stage's would. The GCS panel shows that feed unchanged; its *Replay* tab drives a
:class:`ReplayPlayer`, which plays the session on the wall clock through a :class:`ReplayClock`
(play, pause, speed, seek).

The tlog has no topics: the streams are told apart by their source and message
(:func:`classify`): the simulator's component (truth and GPS; its sensors are not replayed), the
vehicle's system (the radio downlink; its actuator commands are the wiring, not replayed), anyone else
(the ground station and the MAVLink clients it relayed: the radio uplink, whose flow fields the camera
view shows). The radio is signed: the replay decodes it without the key, verifying nothing, and never
transmits: nothing reaches a vehicle.

Seeking forward plays on without showing the frames in between (nor the truth a snapshot would not
read); seeking back builds a new session and plays it from the start of the recording as fast as it
can (a 4-minute flight in 1.5 s on the 2-core test machine), which is what a ground node's state
needs (the GPS home, the downlink's loss, the latest of everything the vehicle said): its codecs
cannot be copied, so there are no checkpoints. Each rebuild is a new feed: the panel follows it by its
generation.

Every vehicle message played is also handed to an endpoint (:class:`VehicleMessageSink`): the ground's
MAVLink endpoint, so that a stock ground station can replay the flight too.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Protocol

import numpy as np

from ground.flight_log import flow_field_in
from ground.gcs.feed import PanelFeed
from ground.gcs.replay_controls import ReplayState
from ground.node import GroundConfig, GroundNode
from ground.process import SNAPSHOT_PERIOD_US
from protocol.camera import CameraModel
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import LinkStats, MavlinkCodec
from protocol.mavlink.messages import FlowFieldMessage
from protocol.mavlink.tlog import Tlog, TlogError, packet_header, read_tlog
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.realtime import Inbox
from protocol.topics import Link, Topics
from protocol.video import VideoFrame, encode_frame
from protocol.video_log import VideoLog, VideoLogError, read_video_log
from sim.node import SIM_COMPONENT_ID, SIM_SYSTEM_ID

#: The fastest and slowest the replay plays (recorded seconds per wall second).
MIN_SPEED, MAX_SPEED = 0.05, 64.0
#: A seek shows the frames and flow of this much of the flight before its target (a panel that joins
#: there sees the camera view as it was) [us].
SEEK_SHOWN_US = 1_000_000
#: Snapshots a replay's feed keeps: the plots' window (60 s at 10 Hz), with room, so that after a
#: seek the panel's plots start full.
SNAPSHOTS_KEPT = 640
#: A frames file and a tlog of the same flight overlap; more apart than this, they are not one flight.
_SAME_FLIGHT_SLACK_US = 10_000_000
_TRUTH_MESSAGES = frozenset({mavlink.MAVLINK_MSG_ID_OFNAV_SIM_TRUTH, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT})


class ReplayError(Exception):
    """A recording that cannot be replayed; the message says why."""


class Stream(IntEnum):
    """What a tlog record was (:func:`classify`)."""

    VEHICLE = 0  # the radio downlink: the vehicle's telemetry, acks, texts, flow prediction
    UPLINK = 1  # the radio uplink: the ground station's (and its MAVLink clients') messages
    TRUTH = 2  # the simulator's truth and GPS (the truth link)
    WIRING = 3  # the vehicle's own wiring: sensors and actuators (not replayed)
    UNREADABLE = 4  # too short for a MAVLink header


class EventKind(IntEnum):
    """What the replay delivers: a tlog record of a stream, or a record of the frames file."""

    VEHICLE = Stream.VEHICLE
    UPLINK = Stream.UPLINK
    TRUTH = Stream.TRUTH
    FRAME = 10
    GROUND_MAP = 11


def classify(packet: bytes, vehicle_system_id: int) -> Stream:
    """Which stream a recorded packet belongs to, from its source and message id (a tlog has no topics).

    The simulator sends as system 1, component :data:`sim.node.SIM_COMPONENT_ID`: its truth and GPS
    (the truth link) and its sensors (the wiring). The vehicle's system sends the radio downlink, and
    its actuator commands on the wiring. Every other system is the uplink: the ground station (255)
    and the MAVLink clients whose messages it relays.
    """
    header = packet_header(packet)
    if header is None:
        return Stream.UNREADABLE
    system, component, message_id = header
    if system == SIM_SYSTEM_ID and component == SIM_COMPONENT_ID:
        return Stream.TRUTH if message_id in _TRUTH_MESSAGES else Stream.WIRING
    if system == vehicle_system_id:
        return Stream.WIRING if message_id == mavlink.MAVLINK_MSG_ID_OFNAV_ACTUATOR_WRENCH else Stream.VEHICLE
    return Stream.UPLINK


def _vehicle_system_id(tlog: Tlog, default: int) -> int:
    """The system of the first HEARTBEAT that is not a ground station's nor the simulator's."""
    codec = MavlinkCodec(0, 0)
    for i in range(len(tlog)):
        packet = tlog.packet(i)
        header = packet_header(packet)
        if header is None or header.message_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            continue
        if header.component == SIM_COMPONENT_ID:
            continue
        message = codec.decode(packet)
        if isinstance(message, mavlink.MAVLink_heartbeat_message) and message.type != mavlink.MAV_TYPE_GCS:
            return int(message.get_srcSystem())
    return default


@dataclass(frozen=True)
class RecordingSummary:
    """What a recording holds and what of it could not be read.

    Attributes:
        records_by_stream: tlog records per :class:`Stream` name.
        skipped_bytes, skips, truncated, tlog_problem: the tlog's unreadable parts
            (:class:`protocol.mavlink.tlog.Tlog`).
        frames, ground_maps: records of the frames file (None: no frames file).
        frames_problem: why the frames file is not used, or what of it could not be read ("": none).
        duration_s: from the first record to the last.
        radio_signed: the vehicle's radio packets are signed.
    """

    tlog: str
    vehicle_system_id: int
    records_by_stream: dict[str, int]
    skipped_bytes: int
    skips: int
    truncated: bool
    tlog_problem: str
    frames_file: str | None
    frames: int | None
    ground_maps: int | None
    frames_problem: str
    duration_s: float
    radio_signed: bool

    def lines(self) -> list[str]:
        streams = ", ".join(f"{n} {name.lower()}" for name, n in self.records_by_stream.items() if n)
        lines = [
            f"{self.tlog}: {self.duration_s:.1f} s, vehicle system {self.vehicle_system_id} "
            f"({'signed' if self.radio_signed else 'unsigned'} radio); records: {streams or 'none'}"
        ]
        if self.skips or self.truncated:
            lines.append(
                f"  not readable: {self.skipped_bytes} bytes in {self.skips} places"
                + (", the last record cut short" if self.truncated else "")
                + f" (first: {self.tlog_problem})"
            )
        if self.frames_file is None:
            lines.append("  no frames file: the camera view shows the flow on a grey image")
        elif self.frames is None:
            lines.append(f"  frames file {self.frames_file} not used: {self.frames_problem}")
        else:
            lines.append(
                f"  frames file {self.frames_file}: {self.frames} frames, {self.ground_maps} ground maps"
                + (f" ({self.frames_problem})" if self.frames_problem else "")
            )
        return lines


@dataclass
class Recording:
    """A flight as the replay plays it: the tlog, the frames file, and the events to deliver in order.

    Attributes:
        times_us, kinds, indices: (E,) the events: the run's time [us], :class:`EventKind`, and the
            index of the record in the tlog or the frames file; in time order (at equal times, the
            frames file's records first: a frame comes before the flow field drawn on it).
        superseded: (E,) bool: a truth event that another of its message follows before the next
            snapshot (the ground node keeps the latest truth and GPS fix, which is all a snapshot
            reads): a seek skips it.
        start_us, end_us: the first and last event's time.
    """

    name: str
    tlog: Tlog
    video: VideoLog | None
    vehicle_system_id: int
    summary: RecordingSummary
    times_us: np.ndarray
    kinds: np.ndarray
    indices: np.ndarray
    superseded: np.ndarray
    start_us: int
    end_us: int

    @property
    def duration_us(self) -> int:
        return self.end_us - self.start_us


def frames_path_for(tlog_path: Path) -> Path:
    """The frames file beside a tlog: ``flight.tlog`` -> ``flight.frames``."""
    return tlog_path.with_suffix(".frames")


def load_recording(tlog_path: Path, frames_path: Path | None = None, default_system_id: int = 1) -> Recording:
    """The recording of ``tlog_path`` and its frames file (default: beside it, when there is one).

    Raises ReplayError when the tlog cannot be read or holds no record at all; what cannot be read of
    it is skipped and counted (:class:`RecordingSummary`), and so is a frames file that cannot be used.
    """
    tlog_path = Path(tlog_path)
    if not tlog_path.exists():
        raise ReplayError(f"{tlog_path}: no such file")
    try:
        tlog = read_tlog(tlog_path)
    except TlogError as error:
        raise ReplayError(str(error)) from None
    if len(tlog) == 0:
        size = len(tlog.data)
        why = "it is empty" if size == 0 else f"none of its {size} bytes frames as a tlog record"
        raise ReplayError(f"{tlog_path}: not a tlog with MAVLink records: {why}")
    system_id = _vehicle_system_id(tlog, default_system_id)
    streams = np.array([classify(tlog.packet(i), system_id) for i in range(len(tlog))], dtype=np.int64)
    video, frames_file, frames_problem = _frames_for(tlog, tlog_path, frames_path)
    epoch_us = video.epoch_us if video is not None else int(tlog.stamps_us[0])
    tlog_times = tlog.stamps_us - epoch_us
    if video is not None and not _same_flight(tlog_times, video):
        frames_problem = "its times do not overlap the tlog's: another flight's"
        video = None
        epoch_us = int(tlog.stamps_us[0])
        tlog_times = tlog.stamps_us - epoch_us
    played = np.flatnonzero(np.isin(streams, (Stream.VEHICLE, Stream.UPLINK, Stream.TRUTH)))
    parts_t, parts_k, parts_i = [], [], []
    if video is not None:
        parts_t.append(np.array([f.arrival_us for f in video.frames], dtype=np.int64))
        parts_k.append(np.full(len(video.frames), EventKind.FRAME, dtype=np.int64))
        parts_i.append(np.arange(len(video.frames), dtype=np.int64))
        parts_t.append(np.array([g.arrival_us for g in video.ground_maps], dtype=np.int64))
        parts_k.append(np.full(len(video.ground_maps), EventKind.GROUND_MAP, dtype=np.int64))
        parts_i.append(np.arange(len(video.ground_maps), dtype=np.int64))
    parts_t.append(tlog_times[played])
    parts_k.append(streams[played])
    parts_i.append(played.astype(np.int64))
    times = np.concatenate(parts_t)
    order = np.argsort(times, kind="stable")
    times, kinds, indices = times[order], np.concatenate(parts_k)[order], np.concatenate(parts_i)[order]
    vehicle = streams == Stream.VEHICLE
    signed = bool(
        vehicle.any() and tlog.data[int(tlog.offsets[np.argmax(vehicle)]) + 2] & mavlink.MAVLINK_IFLAG_SIGNED
    )
    start = int(times[0]) if len(times) else int(tlog_times[0])
    end = int(times[-1]) if len(times) else int(tlog_times[-1])
    summary = RecordingSummary(
        tlog=str(tlog_path),
        vehicle_system_id=system_id,
        records_by_stream={s.name: int(np.count_nonzero(streams == s)) for s in Stream},
        skipped_bytes=tlog.skipped_bytes,
        skips=tlog.skips,
        truncated=tlog.truncated,
        tlog_problem=tlog.problem,
        frames_file=None if frames_file is None else str(frames_file),
        frames=None if video is None else len(video.frames),
        ground_maps=None if video is None else len(video.ground_maps),
        frames_problem=frames_problem,
        duration_s=(end - start) / 1e6,
        radio_signed=signed,
    )
    superseded = _superseded_truth(tlog, times, kinds, indices)
    return Recording(
        tlog_path.name, tlog, video, system_id, summary, times, kinds, indices, superseded, start, end
    )


def _superseded_truth(tlog: Tlog, times: np.ndarray, kinds: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Which truth events another of the same message follows before the next snapshot (the 10 Hz grid
    a snapshot at t after the events at t) and none reads before it."""
    superseded = np.zeros(len(times), dtype=bool)
    seen: set[tuple[int, int]] = set()
    for e in np.flatnonzero(kinds == EventKind.TRUTH)[::-1].tolist():
        header = packet_header(tlog.packet(int(indices[e])))
        assert header is not None  # classified as truth by its header
        snapshot = -(-int(times[e]) // SNAPSHOT_PERIOD_US)
        key = (header.message_id, snapshot)
        superseded[e] = key in seen
        seen.add(key)
    return superseded


def _frames_for(
    tlog: Tlog, tlog_path: Path, frames_path: Path | None
) -> tuple[VideoLog | None, Path | None, str]:
    """The frames file to use, its path, and what is wrong with it."""
    path = frames_path if frames_path is not None else frames_path_for(tlog_path)
    if not path.exists():
        if frames_path is not None:
            return None, path, "no such file"
        return None, None, ""
    try:
        video = read_video_log(path)
    except VideoLogError as error:
        return None, path, str(error)
    problem = video.problem
    if video.unknown_records:
        problem = f"{video.unknown_records} records of unknown kinds skipped; " + problem
    return video, path, problem


def _same_flight(tlog_times_us: np.ndarray, video: VideoLog) -> bool:
    arrivals = [f.arrival_us for f in video.frames] + [g.arrival_us for g in video.ground_maps]
    if not arrivals or not len(tlog_times_us):
        return True
    low, high = int(tlog_times_us.min()), int(tlog_times_us.max())
    return min(arrivals) <= high + _SAME_FLIGHT_SLACK_US and max(arrivals) >= low - _SAME_FLIGHT_SLACK_US


@dataclass(frozen=True)
class RecordingCheck:
    """Every played record of a recording decoded (``ofnav replay --summary``): what would be dropped.

    Attributes:
        packets: the radio and truth packets decoded without the key (:class:`LinkStats`: the drops by
            reason, the last one's words).
        frames, frames_undecodable: frames decoded, and those whose image did not decode.
        last_frame_problem: why the last undecodable one did not.
    """

    packets: LinkStats
    frames: int
    frames_undecodable: int
    last_frame_problem: str

    def lines(self) -> list[str]:
        p = self.packets
        reasons = ", ".join(
            f"{n} {name}"
            for name, n in (
                ("malformed", p.malformed),
                ("unknown", p.unknown),
                ("unsigned", p.unsigned),
                ("bad signature", p.bad_signature),
                ("replayed", p.replayed),
            )
            if n
        )
        dropped = f"dropped {p.dropped}" + (f" ({reasons})" if reasons else "")
        lines = [f"  decoded {p.received} packets, {dropped}"]
        if p.dropped:
            lines.append(f"    last: {p.last_error}")
        if self.frames or self.frames_undecodable:
            lines.append(f"  decoded {self.frames} frames, {self.frames_undecodable} did not decode")
        if self.frames_undecodable:
            lines.append(f"    last: {self.last_frame_problem}")
        return lines


def check_recording(recording: Recording) -> RecordingCheck:
    """Decode every record the replay would play, as its receivers would (the packets without the key)."""
    codec = MavlinkCodec(0, 0)
    frames = undecodable = 0
    problem = ""
    for kind, index in zip(recording.kinds.tolist(), recording.indices.tolist(), strict=True):
        if kind == EventKind.FRAME:
            assert recording.video is not None
            try:
                recording.video.frames[index].decode()
                frames += 1
            except VideoLogError as error:
                undecodable += 1
                problem = str(error)
        elif kind != EventKind.GROUND_MAP:
            codec.decode(recording.tlog.packet(index))
    return RecordingCheck(codec.stats, frames, undecodable, problem)


# --- the endpoint -------------------------------------------------------------------------------------


class VehicleMessageSink(Protocol):
    """Where the replay hands each vehicle message it plays, in order (the ground's MAVLink endpoint,
    which serves them to stock ground stations as it serves the live vehicle's)."""

    def from_vehicle(self, message: mavlink.MAVLink_message) -> None: ...


# --- the replay clock ----------------------------------------------------------------------------------


class ReplayClock:
    """Where a replay is in its recording as wall time goes: play, pause, speed and seek. Pure: the wall
    time comes in as an argument [s] (any monotonic clock), positions are the recording's time [us].

    Args:
        start_us, end_us: the recording's first and last time.
        speed: recorded seconds per wall second (:data:`MIN_SPEED` to :data:`MAX_SPEED`).
        playing: playing from the start (else paused there).
        wall_s: the wall time now.
    """

    def __init__(
        self, start_us: int, end_us: int, speed: float = 1.0, playing: bool = True, wall_s: float = 0.0
    ) -> None:
        if end_us < start_us:
            raise ValueError(f"the recording ends ({end_us} us) before it starts ({start_us} us)")
        self.start_us, self.end_us = int(start_us), int(end_us)
        self.speed = check_speed(speed)
        self.playing = playing
        self._anchor_us = self.start_us
        self._anchor_wall_s = wall_s

    def position_us(self, wall_s: float) -> int:
        """The position at wall time ``wall_s``: it stays at the end once there."""
        if not self.playing:
            return self._anchor_us
        elapsed_us = round(max(0.0, wall_s - self._anchor_wall_s) * self.speed * 1e6)
        return min(self.end_us, self._anchor_us + elapsed_us)

    def _rebase(self, wall_s: float) -> None:
        self._anchor_us, self._anchor_wall_s = self.position_us(wall_s), wall_s

    def play(self, wall_s: float) -> None:
        """Play on from where it is; from the start when it is at the end."""
        self._rebase(wall_s)
        if self._anchor_us >= self.end_us:
            self._anchor_us = self.start_us
        self.playing = True

    def pause(self, wall_s: float) -> None:
        self._rebase(wall_s)
        self.playing = False

    def set_speed(self, speed: float, wall_s: float) -> None:
        """Change the speed from now on (ValueError outside the range)."""
        speed = check_speed(speed)
        self._rebase(wall_s)
        self.speed = speed

    def seek(self, position_us: int, wall_s: float) -> None:
        """Go to ``position_us`` (clamped to the recording), playing on from there if playing."""
        self._anchor_us = min(self.end_us, max(self.start_us, int(position_us)))
        self._anchor_wall_s = wall_s


def check_speed(speed: float) -> float:
    """``speed`` when the replay can play at it, else ValueError saying the range."""
    if not (math.isfinite(speed) and MIN_SPEED <= speed <= MAX_SPEED):
        raise ValueError(f"speed must be between {MIN_SPEED:g} and {MAX_SPEED:g}, got {speed:g}")
    return float(speed)


# --- a pass of the recording through a ground node ---------------------------------------------------


def _no_commands(function: Callable[[], None]) -> None:
    """A replay's feed takes no operator commands: there is no vehicle to send them to (the panel
    shows no command controls on a replay)."""


@dataclass
class SessionCounts:
    """What a session delivered and what it could not use."""

    delivered: dict[str, int] = field(default_factory=lambda: {k.name: 0 for k in EventKind})
    flow_fields: int = 0
    flow_fields_invalid: int = 0
    frames_undecodable: int = 0
    last_problem: str = ""


class ReplaySession:
    """One pass of a recording through a ground node, from the recording's start (see the module
    docstring). On the thread that calls it; the panel reads only its feed's copies.

    Args:
        recording: what to play.
        camera: the vehicle's camera (the frames' size, the predicted flow).
        sink: where each vehicle message goes as it is played (None: nowhere).
    """

    def __init__(
        self, recording: Recording, camera: CameraModel, sink: VehicleMessageSink | None = None
    ) -> None:
        self.recording = recording
        self.camera = camera
        self.sink = sink
        self.clock = SimClock(recording.start_us)
        self.topics = Topics()
        self.buses = {link: InMemoryBus(self.clock) for link in (Link.RADIO, Link.TRUTH, Link.VIDEO)}
        config = GroundConfig(
            vehicle_system_id=recording.vehicle_system_id, signing_key=None, flow_enabled=False, camera=camera
        )
        self.node = GroundNode(config, self.buses, self.clock, self.topics)
        self.feed = PanelFeed(
            self.node, _no_commands, SNAPSHOTS_KEPT, radio_signed=recording.summary.radio_signed
        )
        self.counts = SessionCounts()
        # The uplink's flow fields and the endpoint's messages, decoded without the radio's key.
        self._decoder = MavlinkCodec(0, 0)
        radio = self.buses[Link.RADIO]
        radio.subscribe(self.topics.uplink, self._on_uplink)
        if sink is not None:
            radio.subscribe(self.topics.downlink, self._on_downlink)
        self._grey = np.full((camera.height_px, camera.width_px), 128, np.uint8)
        self._cursor = 0
        first = recording.start_us
        self._next_snapshot_us = -(-first // SNAPSHOT_PERIOD_US) * SNAPSHOT_PERIOD_US
        self.position_us = first
        self._showing = True
        self._skipped_frame: int | None = None

    def run_to(self, target_us: int, fast: bool = False) -> None:
        """Deliver every event up to ``target_us`` at its time, and the feed's snapshots on their 10 Hz
        grid (a snapshot at t after the events at t). ``fast``: the frames, flow fields and endpoint
        messages older than :data:`SEEK_SHOWN_US` before the target are not shown (a seek)."""
        if target_us < self.position_us:
            raise ValueError(f"a session only goes forward ({self.position_us} us -> {target_us} us)")
        rec = self.recording
        times, kinds, indices = rec.times_us, rec.kinds, rec.indices
        n = len(times)
        shown_from = target_us - SEEK_SHOWN_US if fast else -math.inf
        superseded = rec.superseded
        while self._cursor < n and times[self._cursor] <= target_us:
            i = self._cursor
            t = int(times[i])
            self._cursor += 1
            self._showing = t >= shown_from
            if superseded[i] and not self._showing:
                continue
            self._snapshots_until(t - 1)
            self.clock.advance_to(t)
            self._deliver(EventKind(int(kinds[i])), int(indices[i]), t)
        self._showing = True
        if self._skipped_frame is not None:
            # No frame was shown near the target: show the latest one (the camera view as it was).
            self._publish_frame(self._skipped_frame, self.clock.now_us())
        self._snapshots_until(target_us)
        self.clock.advance_to(max(target_us, self.clock.now_us()))
        self.position_us = target_us

    def _snapshots_until(self, t_us: int) -> None:
        while self._next_snapshot_us <= t_us:
            self.clock.advance_to(self._next_snapshot_us)
            self.feed.capture(self._next_snapshot_us)
            self._next_snapshot_us += SNAPSHOT_PERIOD_US

    def _deliver(self, kind: EventKind, index: int, t_us: int) -> None:
        rec, topics = self.recording, self.topics
        self.counts.delivered[kind.name] += 1
        if kind is EventKind.FRAME:
            if self._showing:
                self._publish_frame(index, t_us)
            else:
                self._skipped_frame = index
            return
        if kind is EventKind.GROUND_MAP:
            assert rec.video is not None
            self._publish(Link.TRUTH, topics.ground_map, rec.video.ground_maps[index].payload, t_us)
            return
        packet = rec.tlog.packet(index)
        if kind is EventKind.VEHICLE:
            self._publish(Link.RADIO, topics.downlink, packet, t_us)
        elif kind is EventKind.UPLINK:
            self._publish(Link.RADIO, topics.uplink, packet, t_us)
        else:
            self._publish(Link.TRUTH, topics.truth, packet, t_us)

    def _publish(self, link: Link, topic: str, payload: bytes, t_us: int) -> None:
        bus = self.buses[link]
        bus.publish(topic, payload)
        bus.deliver_due(t_us)

    def _publish_frame(self, index: int, t_us: int) -> None:
        self._skipped_frame = None
        video = self.recording.video
        assert video is not None
        try:
            frame = video.frames[index].decode()
        except VideoLogError as error:
            self.counts.frames_undecodable += 1
            self.counts.last_problem = str(error)
            return
        self._publish(Link.VIDEO, self.topics.video, encode_frame(frame), t_us)

    def _on_uplink(self, payload: bytes) -> None:
        try:
            flow_field = flow_field_in(payload, self._decoder)
        except ValueError as error:
            self.counts.flow_fields_invalid += 1
            self.counts.last_problem = f"OFNAV_FLOW_FIELD: {error}"
            return
        if flow_field is None:
            return
        self.counts.flow_fields += 1
        self.node.flow_rate.on_field(self.clock.now_us())
        if self._showing:
            self.feed.show_recorded_field(self._frame_of(flow_field), flow_field)

    def _frame_of(self, flow_field: FlowFieldMessage) -> VideoFrame:
        """The frame a flow field was measured on: the latest one when it is that one, else a grey
        image (the recording has no frames, or not this one)."""
        latest = self.node.latest_frame
        if latest is not None and latest.time_us == flow_field.time_us:
            return latest
        return VideoFrame(flow_field.time_us, 0, self._grey)

    def _on_downlink(self, payload: bytes) -> None:
        if not self._showing or self.sink is None:
            return
        message = self._decoder.decode(payload)
        if message is not None and message.get_srcSystem() == self.recording.vehicle_system_id:
            self.sink.from_vehicle(message)


class Replay:
    """A recording played through a ground node, forward in time or by seeks (on one thread).

    Args:
        recording: what to play.
        camera: the vehicle's camera.
        sink: where the vehicle's messages go as they are played.
    """

    def __init__(
        self,
        recording: Recording,
        camera: CameraModel | None = None,
        sink: VehicleMessageSink | None = None,
    ) -> None:
        self.recording = recording
        self.camera = camera if camera is not None else CameraModel()
        self.sink = sink
        self.session = ReplaySession(recording, self.camera, sink)
        #: Counts the sessions: a new one after each seek back.
        self.generation = 0
        #: How long the last seek took [s] (wall time).
        self.last_seek_s = 0.0

    @property
    def feed(self) -> PanelFeed:
        return self.session.feed

    @property
    def position_us(self) -> int:
        return self.session.position_us

    def clamp(self, position_us: int) -> int:
        return min(self.recording.end_us, max(self.recording.start_us, int(position_us)))

    def advance_to(self, position_us: int) -> None:
        """Play on to ``position_us`` (not before the current position), showing everything."""
        self.session.run_to(max(self.clamp(position_us), self.session.position_us))

    def seek(self, position_us: int) -> None:
        """Go to ``position_us``: forward, playing on without showing what is in between; back, a new
        session played from the start as fast as it can."""
        target = self.clamp(position_us)
        started = time.perf_counter()
        if target < self.session.position_us:
            # The panel keeps the old feed until the new one has caught up.
            session = ReplaySession(self.recording, self.camera, self.sink)
            session.run_to(target, fast=True)
            self.session = session
            self.generation += 1
        else:
            self.session.run_to(target, fast=True)
        self.last_seek_s = time.perf_counter() - started


class ReplayPlayer:
    """A replay on the wall clock, driven by the panel (:class:`ground.gcs.replay_controls.ReplayControls`):
    :meth:`step` (the player's thread, every ``period_s``) plays the session up to where the
    :class:`ReplayClock` says; the controls may be called from any thread.

    Args:
        replay: the replay.
        speed, playing: how it starts.
        wall: the wall clock [s] (monotonic).
        period_s: how often the player's thread steps.
        inbox: deliveries to carry out on the player's thread after each step, as the real-time runner
            does on its own (a MAVLink endpoint's requests to take its clients' messages); None: none.
    """

    def __init__(
        self,
        replay: Replay,
        speed: float = 1.0,
        playing: bool = True,
        wall: Callable[[], float] = time.monotonic,
        period_s: float = 0.02,
        inbox: Inbox | None = None,
    ) -> None:
        self.replay = replay
        self._wall = wall
        self.period_s = period_s
        self.inbox = inbox
        recording = replay.recording
        self.clock = ReplayClock(recording.start_us, recording.end_us, speed, playing, wall())
        self._lock = threading.Lock()
        self._pending_seek_us: int | None = None
        self._seeking = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # --- the controls (any thread) ---------------------------------------------------------------------

    @property
    def feed(self) -> PanelFeed:
        return self.replay.feed

    def state(self) -> ReplayState:
        with self._lock:
            start = self.replay.recording.start_us
            position = self.clock.position_us(self._wall())
            return ReplayState(
                name=self.replay.recording.name,
                position_s=(position - start) / 1e6,
                duration_s=self.replay.recording.duration_us / 1e6,
                speed=self.clock.speed,
                playing=self.clock.playing,
                generation=self.replay.generation,
                seeking=self._seeking or self._pending_seek_us is not None,
            )

    def play(self) -> None:
        with self._lock:
            self.clock.play(self._wall())

    def pause(self) -> None:
        with self._lock:
            self.clock.pause(self._wall())

    def set_speed(self, speed: float) -> None:
        with self._lock:
            self.clock.set_speed(speed, self._wall())

    def seek(self, position_s: float) -> None:
        """Go to ``position_s`` from the recording's start (the latest of several seeks wins)."""
        if not math.isfinite(position_s):
            raise ValueError(f"a position must be a number of seconds, got {position_s}")
        with self._lock:
            target = self.replay.clamp(self.replay.recording.start_us + round(position_s * 1e6))
            self._pending_seek_us = target
            self.clock.seek(target, self._wall())

    # --- the player's thread -------------------------------------------------------------------------

    def step(self) -> None:
        """Carry out a pending seek, else play up to the clock's position; then the inbox's deliveries."""
        self._play()
        while self.inbox is not None:
            delivery = self.inbox.get(0.0)
            if delivery is None:
                break
            delivery.callback(delivery.payload)

    def _play(self) -> None:
        with self._lock:
            target = self._pending_seek_us
            self._pending_seek_us = None
            self._seeking = target is not None
            if target is None:
                target = self.clock.position_us(self._wall())
        if self._seeking:
            self.replay.seek(target)
            with self._lock:
                self._seeking = False
                if self._pending_seek_us is None:
                    # Play on from the target, not from where the wall clock went while seeking.
                    self.clock.seek(target, self._wall())
        elif target >= self.replay.position_us:
            self.replay.advance_to(target)
        else:
            self.replay.seek(target)  # the clock went back: played again from the start

    def run(self) -> None:
        """Step until :meth:`stop` (on the calling thread)."""
        while not self._stop.is_set():
            self.step()
            self._stop.wait(self.period_s)

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="replay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
