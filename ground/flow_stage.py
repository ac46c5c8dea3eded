"""The ground's optic-flow stage: video frames and the vehicle's predictions in, OFNAV_FLOW_FIELD out.

It takes the camera frames (25 Hz, from the video link) and the vehicle's OFNAV_FLOW_PREDICTION (from
the radio downlink), picks frame pairs for a 10 Hz flow, runs :class:`ground.flow.PredictiveFlow`
on each pair and publishes the flow field on the radio uplink. Everything is driven by the frames'
own timestamps (the middle of each exposure), never by a clock: a replayed video gives the same
output as the live one.

Choosing the pairs (:class:`FramePairSelector`): the output ticks every 100 ms of frame time from the
first frame; the first frame at or after a tick closes a pair whose older frame is the one that closed
the previous pair. The pairs are contiguous (each frame interval of the video is covered by exactly
one pair, so the flows integrate to the whole image motion, as the visual odometer needs), and at
25 Hz they alternate 120 ms and 80 ms (frames 0-3, 3-5, 5-8, ...): 10 Hz exactly on average, each
message with the exact interval of its own pair. Frames in between are not used, and their pixels
are never read: the choice looks at each frame's time and sequence only, so a deferred frame (see
:mod:`protocol.video`) that no pair takes is never rendered. A pair longer than
``max_pair_interval_s`` (a video outage) is not measured: the stage restarts from the newer frame.

Counted and skipped, never a crash: frames of the wrong size or type, frames whose time is not after
the last frame taken (repeated or out of order: "late"), and the frames the camera produced that never
arrived (gaps in the sequence numbers: "dropped").

Before a pair is measured its images are checked (:func:`ground.frame_checks.image_fault`): a dark,
saturated or frozen image gives no flow field at all (counted by reason in ``pairs_refused``), so that
the vehicle flies blind rather than on a flow that says "not moving" while it drifts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from ground.flow import FlowField, FlowParams, PredictiveFlow
from ground.frame_checks import FrameCheckParams, FrameFault, image_fault
from protocol.camera import CameraModel
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.messages import FlowPredictionMessage
from protocol.video import VideoFrame


@dataclass(frozen=True)
class FlowStageConfig:
    """Flow stage settings.

    Attributes:
        rate_hz: flow output rate (the paper's 10 Hz, section 5.2).
        max_pair_interval_s: longest frame pair measured [s]; 0.3 s is three flow periods: a frame
            or two lost is bridged, an outage is not (the motion over it may leave the search area).
        tick_tolerance_s: a frame this close before a tick counts as on it (timestamp jitter) [s].
        flow: the optic-flow settings.
        checks: the bounds of the frame checks (:mod:`ground.frame_checks`).
    """

    rate_hz: float = 10.0
    max_pair_interval_s: float = 0.3
    tick_tolerance_s: float = 0.002
    flow: FlowParams = field(default_factory=FlowParams)
    checks: FrameCheckParams = field(default_factory=FrameCheckParams)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        if not self.max_pair_interval_s > 0:
            raise ValueError(f"max_pair_interval_s must be positive, got {self.max_pair_interval_s}")
        if not 0 <= self.tick_tolerance_s < 0.5 / self.rate_hz:
            raise ValueError(f"tick_tolerance_s must be in [0, half a period), got {self.tick_tolerance_s}")


@dataclass
class FramePairStats:
    """What the pair selector saw."""

    frames: int = 0
    late: int = 0
    dropped: int = 0
    gaps: int = 0
    pairs: int = 0


class FramePairSelector:
    """Picks the frame pairs of a fixed-rate flow from timestamped frames (see the module docstring).

    Args:
        rate_hz: output rate.
        max_pair_interval_s: longest pair.
        tick_tolerance_s: jitter tolerance at a tick.
    """

    def __init__(self, rate_hz: float, max_pair_interval_s: float, tick_tolerance_s: float = 0.0) -> None:
        self.period_us = round(1e6 / rate_hz)
        self.max_pair_us = round(max_pair_interval_s * 1e6)
        self.tolerance_us = round(tick_tolerance_s * 1e6)
        self.stats = FramePairStats()
        self._anchor: VideoFrame | None = None
        self._next_tick_us = 0
        self._last_time_us: int | None = None
        self._last_seq: int | None = None

    def offer(self, frame: VideoFrame) -> tuple[VideoFrame, VideoFrame] | None:
        """Take one frame; returns (older, newer) when it closes a pair."""
        s = self.stats
        if self._last_time_us is not None and frame.time_us <= self._last_time_us:
            s.late += 1
            return None
        if self._last_seq is not None and frame.seq > self._last_seq + 1:
            s.dropped += frame.seq - self._last_seq - 1
        s.frames += 1
        self._last_time_us, self._last_seq = frame.time_us, frame.seq
        anchor = self._anchor
        if anchor is None or frame.time_us - anchor.time_us > self.max_pair_us:
            if anchor is not None:
                s.gaps += 1
            self._anchor = frame
            self._next_tick_us = frame.time_us + self.period_us
            return None
        if frame.time_us + self.tolerance_us < self._next_tick_us:
            return None
        # Ticks stay on the grid of the first frame: the long-run rate is exactly rate_hz.
        while self._next_tick_us <= frame.time_us + self.tolerance_us:
            self._next_tick_us += self.period_us
        self._anchor = frame
        s.pairs += 1
        return anchor, frame


@dataclass
class PairsRefused:
    """Frame pairs not measured, by the reason their images gave (:class:`ground.frame_checks.FrameFault`)."""

    dark: int = 0
    saturated: int = 0
    frozen: int = 0

    def count(self, fault: FrameFault) -> None:
        setattr(self, fault.value, getattr(self, fault.value) + 1)


@dataclass
class FlowStageStats:
    """Counters of the flow stage (all since start)."""

    frames_received: int = 0
    frames_bad: int = 0
    frames_late: int = 0
    frames_dropped: int = 0
    video_gaps: int = 0
    pairs: int = 0
    fields_published: int = 0
    pairs_failed: int = 0
    pairs_refused: PairsRefused = field(default_factory=PairsRefused)
    predictions_received: int = 0
    predictions_bad: int = 0
    predictions_out_of_order: int = 0
    fields_by_mode: dict[str, int] = field(default_factory=dict)
    last_error: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class FlowStage:
    """The bus-facing flow stage (see the module docstring).

    Args:
        config: settings.
        camera: the camera the frames come from (size, focal length, mounting).
        publish: sends one MAVLink message on the radio uplink (the ground node's signed codec), or
            None to only return the fields.
    """

    def __init__(
        self,
        config: FlowStageConfig | None = None,
        camera: CameraModel | None = None,
        publish: Callable[[mavlink.MAVLink_message], None] | None = None,
    ) -> None:
        self.config = config if config is not None else FlowStageConfig()
        self.camera = camera if camera is not None else CameraModel()
        self.publish = publish
        self.flow = PredictiveFlow(self.camera, self.config.flow)
        self.pairs = FramePairSelector(
            self.config.rate_hz, self.config.max_pair_interval_s, self.config.tick_tolerance_s
        )
        self.stats = FlowStageStats()
        self.last_field: FlowField | None = None
        self.field_listeners: list[Callable[[FlowField], None]] = []
        #: Called with each pair refused: the reason (dark, saturated, frozen) and the newer frame.
        self.refusal_listeners: list[Callable[[FrameFault, VideoFrame], None]] = []
        self._seq = 0
        # The last pair's newer frame's sequence number, when the pair's two images were identical.
        self._frozen_seq: int | None = None

    def on_prediction(self, message: mavlink.MAVLink_message) -> FlowPredictionMessage | None:
        """Take an OFNAV_FLOW_PREDICTION from the vehicle; returns its view, or None when it fails the
        message's checks (counted and dropped)."""
        self.stats.predictions_received += 1
        try:
            prediction = FlowPredictionMessage.from_message(message)
        except ValueError as error:
            self.stats.predictions_bad += 1
            self.stats.last_error = f"prediction: {error}"
            return None
        self.on_vehicle_prediction(prediction)
        return prediction

    def on_vehicle_prediction(self, prediction: FlowPredictionMessage) -> None:
        """Take a prediction already read (replays, or rates from another source)."""
        if not self.flow.on_prediction(prediction):
            self.stats.predictions_out_of_order += 1

    def on_frame(self, frame: VideoFrame) -> FlowField | None:
        """Take one video frame; returns the flow field when the frame closes a pair."""
        s = self.stats
        s.frames_received += 1
        shape = (self.camera.height_px, self.camera.width_px)
        if not _is_grey_image(frame, shape):
            s.frames_bad += 1
            s.last_error = f"frame {frame.seq}: not a {shape[1]}x{shape[0]} uint8 grey image"
            return None
        pair = self.pairs.offer(frame)
        p = self.pairs.stats
        s.frames_late, s.frames_dropped, s.video_gaps = p.late, p.dropped, p.gaps
        if pair is None:
            return None
        s.pairs += 1
        older, newer = pair
        # The first read of a deferred frame's pixels (the frames of pairs only) renders it; outside the
        # try: a failed render is the simulator's error, not a pair the flow failed on.
        older_pixels, newer_pixels = older.pixels, newer.pixels
        fault = image_fault(older_pixels, newer_pixels, self.config.checks)
        after_freeze, self._frozen_seq = older.seq == self._frozen_seq, None
        if fault is FrameFault.FROZEN:
            self._frozen_seq = newer.seq
        elif fault is None and after_freeze:
            # The older image is the frozen one: an old scene under a new time, whose flow would be
            # the motion since the freeze began over one pair's interval.
            fault = FrameFault.FROZEN
        if fault is not None:
            s.pairs_refused.count(fault)
            s.last_error = f"pair {older.seq}-{newer.seq}: not measured: image {fault.value}"
            for refusal_listener in self.refusal_listeners:
                refusal_listener(fault, newer)
            return None
        try:
            flow_field = self.flow.process(older_pixels, older.time_us, newer_pixels, newer.time_us)
        except (ValueError, cv2.error) as error:
            s.pairs_failed += 1
            s.last_error = f"pair {older.seq}-{newer.seq}: {error}"
            return None
        self.last_field = flow_field
        mode = flow_field.prediction_mode.name
        s.fields_by_mode[mode] = s.fields_by_mode.get(mode, 0) + 1
        if self.publish is not None:
            try:
                message = flow_field.message(self._seq)
            except ValueError as error:
                s.pairs_failed += 1
                s.last_error = f"pair {older.seq}-{newer.seq}: not sent: {error}"
            else:
                self.publish(message.to_message())
                s.fields_published += 1
        self._seq += 1
        for listener in self.field_listeners:
            listener(flow_field)
        return flow_field


def _is_grey_image(frame: VideoFrame, shape: tuple[int, int]) -> bool:
    """``frame`` is an 8-bit grey image of ``shape`` (rows, columns). A deferred frame is one by
    construction: its header's size is checked, and its pixels are not made."""
    if not frame.has_pixels:
        return (frame.height, frame.width) == shape
    pixels = frame.pixels
    return isinstance(pixels, np.ndarray) and pixels.dtype == np.uint8 and pixels.shape == shape
