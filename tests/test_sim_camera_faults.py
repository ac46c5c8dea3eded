"""The simulator's camera faults, frame by frame, on each of its paths: deferred frames (lockstep),
frames rendered in-process and sent whole, and frames rendered on the render thread (real time)."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
import pytest

from protocol.faults import Fault, FaultKind
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.topics import Link, Topics
from protocol.video import DeferredFramePayload, FrameChecksumError, VideoFrame, decode_frame
from sim import node as sim_node
from sim import render_worker
from sim.node import SimConfig, SimNode
from sim.world import GroundTexture, make_ground

TOPICS = Topics("1")
FRAME_US = 40_000
LATENCY_US = 40_000
#: The fault starts with frame 5 and lasts 6 frames (5..10); 16 frames are exposed in all.
START_US, FAULT_FRAMES, FRAMES = 5 * FRAME_US, 6, 16
PATHS = ("deferred", "whole", "thread")


_GROUNDS: dict[str, GroundTexture] = {}


def _same_ground(name: str, rng: np.random.Generator) -> GroundTexture:
    """The ground of the first call (every sim here has the same seed): built once, not per test."""
    if name not in _GROUNDS:
        _GROUNDS[name] = make_ground(name, rng)
    return _GROUNDS[name]


@pytest.fixture(autouse=True)
def _ground_built_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sim_node, "make_ground", _same_ground)
    monkeypatch.setattr(render_worker, "make_ground", _same_ground)


class RecordingBus:
    """A bus that is not in-memory (a network's): the sim sends it frames whole; it keeps each with
    its publication time."""

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.received: list[tuple[int, bytes]] = []

    def publish(self, topic: str, payload: bytes) -> None:
        self.received.append((self.clock.now_us(), payload))

    def subscribe(self, topic: str, callback: Callable[[bytes], None]) -> None:
        pass


def fly_camera(path: str, fault: Fault | None) -> tuple[SimNode, list[tuple[int, bytes]]]:
    """The camera of a sim at rest for FRAMES frames, ``fault`` injected at START_US: (the sim, every
    video payload with the time it was published)."""
    clock = SimClock()
    config = SimConfig(
        seed=3, ground="grass", video_latency_s=LATENCY_US / 1e6, camera_in_thread=path == "thread"
    )
    received: list[tuple[int, bytes]] = []
    video: InMemoryBus | RecordingBus
    if path == "deferred":
        video = InMemoryBus(clock)
        video.tap(lambda t, _topic, payload: received.append((t, payload)))
    else:
        video = RecordingBus(clock)
        received = video.received
    sim = SimNode(config, {Link.WIRING: InMemoryBus(clock), Link.VIDEO: video}, clock, TOPICS)
    try:
        end_us = FRAMES * FRAME_US + LATENCY_US + 400_000
        for t in range(0, end_us, 2_000):
            clock.advance_to(t)
            if fault is not None and t == START_US:
                sim.inject_fault(fault, t)
            if t % FRAME_US == 0 and t < FRAMES * FRAME_US:
                sim._publish_frame(t)
            else:
                sim._release_frames(t)
    finally:
        sim.close()
    return sim, received


def frames_of(received: list[tuple[int, bytes]]) -> list[VideoFrame]:
    frames = [decode_frame(payload) for _, payload in received]
    deferred = [isinstance(payload, DeferredFramePayload) for _, payload in received]
    assert deferred == [not f.has_pixels for f in frames]
    return frames


def during(frame: VideoFrame) -> bool:
    return START_US <= frame.time_us < START_US + FAULT_FRAMES * FRAME_US


def fault(kind: FaultKind, magnitude: float | None = None) -> Fault:
    return Fault(kind, duration_s=FAULT_FRAMES * FRAME_US / 1e6, magnitude=magnitude)


@pytest.mark.parametrize("path", PATHS)
def test_a_frozen_camera_repeats_its_first_image_under_new_times_and_numbers(path: str) -> None:
    sim, received = fly_camera(path, fault(FaultKind.CAMERA_FREEZE))
    frames = frames_of(received)
    assert [f.seq for f in frames] == list(range(FRAMES))
    assert [f.time_us for f in frames] == [k * FRAME_US for k in range(FRAMES)]
    frozen = [f for f in frames if during(f)]
    assert len(frozen) == FAULT_FRAMES
    for f in frozen[1:]:
        np.testing.assert_array_equal(f.pixels, frozen[0].pixels)
    # Before and after, every frame has its own noise.
    others = [f for f in frames if not during(f)]
    assert all(
        np.count_nonzero(a.pixels != b.pixels) > 0.5 * a.pixels.size for a, b in itertools.pairwise(others)
    )
    assert not np.array_equal(frozen[0].pixels, others[len(others) // 2].pixels)
    if path != "thread":
        # The repeated image is made once.
        assert sim.images_made == FRAMES - FAULT_FRAMES + 1


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize(
    ("kind", "low", "high"), [(FaultKind.CAMERA_BLACK, 0, 12), (FaultKind.CAMERA_WHITE, 243, 255)]
)
def test_a_black_or_white_camera_sends_its_level_and_the_read_noise(
    path: str, kind: FaultKind, low: int, high: int
) -> None:
    _, received = fly_camera(path, fault(kind))
    for f in frames_of(received):
        inside = bool(np.all((f.pixels >= low) & (f.pixels <= high)))
        assert inside == during(f), f
        if during(f):
            assert f.pixels.std() > 0.5  # the read noise, clipped on one side


@pytest.mark.parametrize("path", PATHS)
def test_duplicated_frames_come_twice(path: str) -> None:
    _, received = fly_camera(path, fault(FaultKind.CAMERA_DUPLICATE))
    seqs = [f.seq for f in frames_of(received)]
    twice = [k for k in range(FRAMES) if seqs.count(k) == 2]
    # The frames released while the fault was on: those exposed one latency before it, to its end.
    assert twice == list(range(4, 4 + FAULT_FRAMES))
    assert sorted(set(seqs)) == list(range(FRAMES)) and seqs == sorted(seqs)


@pytest.mark.parametrize("path", PATHS)
def test_reordered_frames_come_swapped_in_twos(path: str) -> None:
    _, received = fly_camera(path, fault(FaultKind.CAMERA_REORDER))
    seqs = [f.seq for f in frames_of(received)]
    assert sorted(seqs) == list(range(FRAMES))
    assert seqs == [0, 1, 2, 3, 5, 4, 7, 6, 9, 8, *range(10, FRAMES)]


@pytest.mark.parametrize("path", PATHS)
def test_corrupt_frames_fail_their_checksum(path: str) -> None:
    _, received = fly_camera(path, fault(FaultKind.CAMERA_CORRUPT))
    bad = []
    for _, payload in received:
        try:
            decode_frame(payload)
        except FrameChecksumError as error:
            bad.append(int(str(error).split()[1].rstrip(":")))
    # The odd frames released while the fault was on.
    assert bad == [5, 7, 9] and len(received) == FRAMES


@pytest.mark.parametrize("path", PATHS)
def test_delayed_frames_are_held_on_the_link_and_keep_their_order(path: str) -> None:
    _, received = fly_camera(path, fault(FaultKind.CAMERA_DELAY, magnitude=120.0))
    frames = frames_of(received)
    assert [f.seq for f in frames] == list(range(FRAMES))
    for (t, _), f in zip(received, frames, strict=True):
        if during(f):
            assert t - f.time_us == LATENCY_US + 120_000
        else:
            # The link is first in, first out: a frame after the delay waits for those before it.
            assert LATENCY_US <= t - f.time_us <= LATENCY_US + 120_000
    assert received[0][0] - frames[0].time_us == LATENCY_US
