"""What the ground process records of a flight: ``ground.tlog`` and ``ground.frames`` (``python -m
ground --out DIR``; ``ofnav up`` passes its ``--out``, ``out/up`` by default), which ``ofnav replay``
plays back on the panel.

The ground station is where everything of a flight arrives: the radio both ways (what the vehicle
said, what the ground and the MAVLink clients it relays sent), the simulator's truth and ground map,
the video. :class:`GroundFlightLog` wraps the node's buses (:meth:`GroundFlightLog.wrap`) and records
each payload as the node handles it, on the ground's clock, in the order it handled them:

- every MAVLink packet into the tlog (:mod:`protocol.mavlink.tlog`), the radio's still signed;
- the frames a replay shows and the ground map into the frames file (:mod:`protocol.video_log`): the
  frame of each OFNAV_FLOW_FIELD the ground sends (and one every 0.5 s while there is none).

Both files share one time base: the tlog's stamps are the Unix time at which the ground's clock was 0
plus the clock (the frames file's epoch). The files are written anew at each start of the process.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import FlowFieldMessage
from protocol.mavlink.tlog import TlogWriter, packet_header
from protocol.runtime.bus import Bus, Callback
from protocol.runtime.clock import Clock
from protocol.topics import Topics
from protocol.video import FrameError, decode_frame
from protocol.video_log import FramesRecorder, VideoLogWriter

TLOG_NAME = "ground.tlog"
FRAMES_NAME = "ground.frames"

Record = Callable[[str, bytes], None]


def flow_field_in(packet: bytes, codec: MavlinkCodec) -> FlowFieldMessage | None:
    """The OFNAV_FLOW_FIELD a recorded uplink packet holds, decoded by ``codec``; None when it holds
    another message or does not decode (the codec counts it), ValueError when it fails the message's
    checks."""
    header = packet_header(packet)
    if header is None or header.message_id != mavlink.MAVLINK_MSG_ID_OFNAV_FLOW_FIELD:
        return None
    message = codec.decode(packet)
    return None if message is None else FlowFieldMessage.from_message(message)


class RecordingBus:
    """A bus that hands every payload published on it, and every payload delivered from it, to
    ``record`` (topic, payload) first (a payload delivered to several subscribers of a topic once).

    Args:
        bus: the bus the node talks on.
        record: what records a payload (called on the thread that publishes or delivers).
    """

    def __init__(self, bus: Bus, record: Record) -> None:
        self._bus = bus
        self._record = record
        self._recorded_topics: set[str] = set()

    def publish(self, topic: str, payload: bytes) -> None:
        self._record(topic, payload)
        self._bus.publish(topic, payload)

    def subscribe(self, topic: str, callback: Callback) -> None:
        if topic in self._recorded_topics:
            self._bus.subscribe(topic, callback)
            return
        self._recorded_topics.add(topic)
        record = self._record

        def recorded(payload: bytes) -> None:
            record(topic, payload)
            callback(payload)

        self._bus.subscribe(topic, recorded)


class GroundFlightLog:
    """The ground's tlog and frames file in ``directory`` (see the module docstring).

    Args:
        directory: where the files go (made if missing).
        clock: the ground's clock (the records' times).
        topics: the vehicle's topics (which payload is a frame, a ground map, a flow field).
    """

    def __init__(self, directory: Path, clock: Clock, topics: Topics) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        self.topics = topics
        epoch_us = time.time_ns() // 1000 - clock.now_us()
        self.tlog = TlogWriter(directory / TLOG_NAME, epoch_us)
        self.frames = FramesRecorder(VideoLogWriter(directory / FRAMES_NAME, epoch_us))
        # Reads the ground's own flow fields back (their frame time), without the radio's key.
        self._codec = MavlinkCodec(0, 0)
        self._lock = threading.Lock()
        self._closed = False
        self.frames_malformed = 0

    def wrap(self, bus: Bus) -> RecordingBus:
        """``bus``, recording what goes through it."""
        return RecordingBus(bus, self.record)

    def record(self, topic: str, payload: bytes) -> None:
        """Record one payload the ground sent or handled, now."""
        with self._lock:
            if self._closed:
                return
            now_us = self.clock.now_us()
            if topic == self.topics.video:
                try:
                    self.frames.on_frame(now_us, decode_frame(payload))
                except FrameError:
                    self.frames_malformed += 1
            elif topic == self.topics.ground_map:
                self.frames.on_ground_map(now_us, payload)
            else:
                self.tlog.write(now_us, payload)
                if topic == self.topics.uplink:
                    self._flow_field(payload)

    def _flow_field(self, packet: bytes) -> None:
        try:
            flow_field = flow_field_in(packet, self._codec)
        except ValueError:
            return  # the vehicle counts it; the frames file has nothing to keep for it
        if flow_field is not None:
            self.frames.on_flow_field(flow_field.time_us)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self.tlog.close()
            self.frames.close()
