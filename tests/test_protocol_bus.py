"""In-memory bus and simulated clock: ordering, latency, loss; video frame wire format."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from protocol.runtime.bus import FixedLatency, InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.topics import Link, Topics
from protocol.video import HEADER_BYTES, FrameError, VideoFrame, decode_frame, encode_frame


def test_messages_wait_for_their_latency_and_keep_their_order() -> None:
    clock = SimClock()
    bus = InMemoryBus(clock, FixedLatency(5_000))
    got: list[tuple[int, bytes]] = []
    bus.subscribe("a", lambda p: got.append((clock.now_us(), p)))
    bus.publish("a", b"1")
    bus.publish("a", b"2")
    assert bus.deliver_due(4_999) == 0
    assert bus.next_delivery_us() == 5_000
    clock.advance_to(5_000)
    assert bus.deliver_due(5_000) == 2
    assert got == [(5_000, b"1"), (5_000, b"2")]


def test_only_subscribers_of_the_topic_receive() -> None:
    clock = SimClock()
    bus = InMemoryBus(clock)
    a: list[bytes] = []
    b: list[bytes] = []
    bus.subscribe("a", a.append)
    bus.subscribe("b", b.append)
    bus.publish("a", b"x")
    bus.deliver_due(0)
    assert a == [b"x"] and b == []


class DropEverySecond:
    def __init__(self) -> None:
        self.n = 0

    def delivery_time_us(self, topic: str, payload: bytes, now_us: int) -> int | None:
        self.n += 1
        return None if self.n % 2 == 0 else now_us


def test_a_delivery_model_can_drop_and_taps_see_everything() -> None:
    clock = SimClock()
    bus = InMemoryBus(clock, DropEverySecond())
    seen: list[bytes] = []
    got: list[bytes] = []
    bus.tap(lambda t, topic, p: seen.append(p))
    bus.subscribe("a", got.append)
    for i in range(4):
        bus.publish("a", bytes([i]))
    bus.deliver_due(0)
    assert got == [b"\x00", b"\x02"] and len(seen) == 4
    assert bus.dropped == 2


def test_messages_published_while_delivering_are_delivered_when_due() -> None:
    clock = SimClock()
    bus = InMemoryBus(clock)
    got: list[bytes] = []
    bus.subscribe("ping", lambda p: bus.publish("pong", p))
    bus.subscribe("pong", got.append)
    bus.publish("ping", b"x")
    bus.deliver_due(0)
    assert got == [b"x"]


def test_sim_clock_never_goes_back() -> None:
    clock = SimClock(10)
    clock.advance_to(20)
    with pytest.raises(ValueError, match="cannot go back"):
        clock.advance_to(19)


def test_topics_name_their_link() -> None:
    topics = Topics("7")
    assert topics.uplink == "ofnav/7/radio/uplink"
    assert topics.link_of(topics.downlink) is Link.RADIO
    assert topics.link_of(topics.sensors) is Link.WIRING
    assert topics.link_of(topics.video) is Link.VIDEO
    assert topics.link_of(topics.truth) is Link.TRUTH
    with pytest.raises(ValueError, match="not a topic"):
        topics.link_of("ofnav/8/video")
    with pytest.raises(ValueError, match="vehicle id"):
        Topics("a/b")


def test_video_frame_round_trip() -> None:
    pixels = np.random.default_rng(0).integers(0, 256, (240, 320), dtype=np.uint8)
    payload = encode_frame(VideoFrame(time_us=123_456, seq=9, pixels=pixels))
    assert len(payload) == HEADER_BYTES + 76_800
    frame = decode_frame(payload)
    assert frame.time_us == 123_456 and frame.seq == 9 and (frame.width, frame.height) == (320, 240)
    np.testing.assert_array_equal(frame.pixels, pixels)


@pytest.mark.parametrize(
    ("mangle", "message"),
    [
        (lambda p: p[:10], "shorter than"),
        (lambda p: p[:-1], "needs"),
        (lambda p: b"XXXX" + p[4:], "magic"),
        (lambda p: p[:4] + b"\x09" + p[5:], "version"),
        (lambda p: p + b"\x00", "needs"),
    ],
)
def test_bad_frames_say_what_is_wrong(mangle: Callable[[bytes], bytes], message: str) -> None:
    payload = encode_frame(VideoFrame(0, 0, np.zeros((240, 320), np.uint8)))
    with pytest.raises(FrameError, match=message):
        decode_frame(mangle(payload))


def test_only_grey_images_are_encoded() -> None:
    with pytest.raises(ValueError, match="uint8"):
        encode_frame(VideoFrame(0, 0, np.zeros((240, 320), np.float32)))
