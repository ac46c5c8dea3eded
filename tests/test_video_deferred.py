"""Deferred video frames: a lockstep camera renders only the frames a receiver reads, and the frames
are the same whichever are rendered, in whatever order."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from ground.flow_stage import FlowStage
from protocol.faults import Fault, FaultKind
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.topics import Link, Topics
from protocol.video import HEADER_BYTES, DeferredFramePayload, VideoFrame, decode_frame, encode_frame
from sim.node import SimConfig, SimNode

TOPICS = Topics("1")


class Maker:
    """Makes a fixed image and counts the calls."""

    def __init__(self, image: np.ndarray) -> None:
        self.image = image
        self.calls = 0

    def __call__(self) -> np.ndarray:
        self.calls += 1
        return self.image


def grey(value: int, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    return np.full(shape, value, dtype=np.uint8)


def test_a_deferred_frame_makes_its_pixels_once_on_first_read_and_encodes_like_any_frame() -> None:
    maker = Maker(grey(7, (3, 4)))
    frame = VideoFrame.deferred(1_000, 5, 4, 3, maker)
    assert (frame.time_us, frame.seq, frame.width, frame.height) == (1_000, 5, 4, 3)
    assert not frame.has_pixels and maker.calls == 0 and "deferred" in repr(frame)
    payload = DeferredFramePayload(frame)
    assert decode_frame(payload) is frame and maker.calls == 0
    np.testing.assert_array_equal(frame.pixels, maker.image)
    frame.pixels  # noqa: B018 (read again: not made again)
    assert maker.calls == 1 and frame.has_pixels
    assert encode_frame(frame) == encode_frame(VideoFrame(1_000, 5, maker.image))
    # Its bytes are the header of that wire form, but for the checksum (its last 4 bytes): a deferred
    # frame has none.
    assert len(payload) == HEADER_BYTES
    assert bytes(payload)[:-4] == encode_frame(frame)[: HEADER_BYTES - 4] and payload[-4:] == bytes(4)


def test_a_deferred_frame_that_makes_the_wrong_image_says_so() -> None:
    frame = VideoFrame.deferred(0, 0, 4, 3, lambda: grey(1, (4, 3)))
    with pytest.raises(ValueError, match="deferred 4x3 frame made uint8 pixels of shape"):
        frame.pixels  # noqa: B018


def test_the_in_memory_bus_hands_over_the_deferred_payload_itself() -> None:
    bus = InMemoryBus(SimClock())
    received: list[bytes] = []
    tapped: list[bytes] = []
    bus.subscribe(TOPICS.video, received.append)
    bus.tap(lambda _t, _topic, payload: tapped.append(payload))
    payload = DeferredFramePayload(VideoFrame.deferred(0, 0, 320, 240, lambda: grey(0)))
    bus.publish(TOPICS.video, payload)
    bus.deliver_due(0)
    assert received[0] is payload and tapped[0] is payload


def test_the_flow_stage_reads_only_the_frames_of_its_pairs() -> None:
    stage = FlowStage()
    makers = [Maker(grey(100)) for _ in range(11)]
    for k, maker in enumerate(makers):
        stage.on_frame(VideoFrame.deferred(k * 40_000, k, 320, 240, maker))
    # 25 Hz frames, 10 Hz pairs: 0-3, 3-5, 5-8, 8-10.
    assert [k for k, m in enumerate(makers) if m.calls] == [0, 3, 5, 8, 10]
    assert all(m.calls <= 1 for m in makers) and stage.stats.pairs == 4
    # A deferred frame of the wrong size is bad by its header, never made.
    wrong = Maker(grey(0, (10, 10)))
    stage.on_frame(VideoFrame.deferred(11 * 40_000, 11, 10, 10, wrong))
    assert stage.stats.frames_bad == 1 and wrong.calls == 0


class ListBus:
    """A bus that is not in-memory (as a network's): the sim sends it encoded frames."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def publish(self, topic: str, payload: bytes) -> None:
        self.payloads.append(payload)

    def subscribe(self, topic: str, callback: Callable[[bytes], None]) -> None:
        pass


def sim_frames(video: InMemoryBus | ListBus, clock: SimClock, frames: int) -> tuple[SimNode, list[bytes]]:
    """``frames`` camera frames of a sim at rest (no latency), and what its video bus carried."""
    config = SimConfig(seed=4, ground="indoor_floor", video_latency_s=0.0)
    buses = {Link.WIRING: InMemoryBus(clock), Link.VIDEO: video, Link.TRUTH: InMemoryBus(clock)}
    node = SimNode(config, buses, clock, TOPICS)
    published: list[bytes] = []
    if isinstance(video, InMemoryBus):
        video.tap(lambda _t, _topic, payload: published.append(payload))
    for k in range(frames):
        clock.advance_to(k * 40_000)
        if k == frames - 2:  # the last two: the covered camera's frames
            node.inject_fault(Fault(FaultKind.CAMERA_COVER), clock.now_us())
        node._publish_frame(clock.now_us())
    if isinstance(video, ListBus):
        published = video.payloads
    return node, published


def test_lockstep_frames_are_rendered_when_read_and_equal_the_frames_sent_whole() -> None:
    deferred_clock, eager_clock = SimClock(), SimClock()
    lazy, deferred = sim_frames(InMemoryBus(deferred_clock), deferred_clock, 6)
    eager, whole = sim_frames(ListBus(), eager_clock, 6)
    assert all(isinstance(p, DeferredFramePayload) for p in deferred)
    assert not any(isinstance(p, DeferredFramePayload) for p in whole)
    assert lazy.frames_rendered == eager.frames_rendered == eager.images_made == 6
    assert lazy.images_made == 0
    # Read some, out of order: each is the frame the eager sim sent (the noise is per frame).
    for k in (5, 2, 0, 4):
        frame = decode_frame(deferred[k])
        np.testing.assert_array_equal(frame.pixels, decode_frame(whole[k]).pixels)
    assert lazy.images_made == 4
    assert decode_frame(deferred[4]).pixels.mean() < 20  # covered: the dark level


def test_a_failed_render_is_raised_not_counted_as_a_failed_pair() -> None:
    def below_ground() -> np.ndarray:
        raise ValueError("the camera's centre of projection is not above the ground")

    stage = FlowStage()
    stage.on_frame(VideoFrame.deferred(0, 0, 320, 240, lambda: grey(100)))
    with pytest.raises(ValueError, match="not above the ground"):
        stage.on_frame(VideoFrame.deferred(120_000, 3, 320, 240, below_ground))
