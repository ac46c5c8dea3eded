"""The ground's checks of the camera's frames (ground.frame_checks), the flow stage's refusal of the
pairs they find bad, the video frame's checksum, and how the ground says what it refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ground.flow_stage import FlowStage, PairsRefused
from ground.frame_checks import CameraHealth, FrameCheckParams, FrameFault, FrameIntake, image_fault
from ground.gcs.status import LinkEmulatorView, status_markdown
from ground.node import GroundConfig, GroundNode
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.topics import Link, Topics
from protocol.video import FrameChecksumError, FrameError, VideoFrame, decode_frame, encode_frame
from tests.test_gcs_cores import _snapshot

PARAMS = FrameCheckParams()
FRAME_US = 40_000
SHAPE = (240, 320)


def scene(seed: int = 0) -> np.ndarray:
    """A textured scene [DN, float]: smoothed random blobs between about 40 and 200."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(40, 200, (SHAPE[0] // 8 + 1, SHAPE[1] // 8 + 1))
    return np.kron(coarse, np.ones((8, 8)))[: SHAPE[0], : SHAPE[1]]


def exposure(base: np.ndarray, noise_dn: float, seed: int) -> np.ndarray:
    """One frame of ``base`` with ``noise_dn`` of read noise of its own, 8-bit."""
    noise = noise_dn * np.random.default_rng(seed).standard_normal(base.shape)
    return np.clip(np.rint(base + noise), 0, 255).astype(np.uint8)


# --- the pair's images ---------------------------------------------------------------------------


@pytest.mark.parametrize("noise_dn", [0.5, 2.0])
def test_two_frames_of_a_still_scene_differ_by_their_noise_and_are_not_frozen(noise_dn: float) -> None:
    base = scene()
    assert image_fault(exposure(base, noise_dn, 1), exposure(base, noise_dn, 2), PARAMS) is None


def test_a_repeated_image_is_frozen_even_with_a_few_pixels_changed() -> None:
    image = exposure(scene(), 2.0, 1)
    again = image.copy()
    again[:10, :] ^= 1  # 3,200 pixels of 76,800: 4 %... more than the bound: not frozen
    assert image_fault(image, again, PARAMS) is None
    again = image.copy()
    again[:4, :] ^= 1  # 1.7 %: a damaged line or two of the same image
    assert image_fault(image, again, PARAMS) is FrameFault.FROZEN
    assert image_fault(image, image.copy(), PARAMS) is FrameFault.FROZEN


def test_dark_and_saturated_images_are_told_from_dim_and_bright_scenes() -> None:
    covered = exposure(np.full(SHAPE, 6.0), 2.0, 3)
    black = exposure(np.zeros(SHAPE), 2.0, 4)
    white = exposure(np.full(SHAPE, 255.0), 2.0, 5)
    good = exposure(scene(), 2.0, 6)
    assert image_fault(good, covered, PARAMS) is FrameFault.DARK
    assert image_fault(black, good, PARAMS) is FrameFault.DARK  # the older one: the pair is refused too
    assert image_fault(good, white, PARAMS) is FrameFault.SATURATED
    # A dim scene (texture at 10-60 DN) and a bright one (190-250 DN) are measured.
    dim = exposure(scene() / 4, 2.0, 7)
    bright = exposure(180 + scene() / 3, 2.0, 8)
    assert image_fault(dim, exposure(scene() / 4, 2.0, 9), PARAMS) is None
    assert image_fault(bright, exposure(180 + scene() / 3, 2.0, 10), PARAMS) is None


def test_bad_check_bounds_are_refused_naming_them() -> None:
    with pytest.raises(ValueError, match="max_extra_delay_s"):
        FrameCheckParams(max_extra_delay_s=0.0)
    with pytest.raises(ValueError, match="dark_dn < saturated_dn"):
        FrameCheckParams(dark_dn=240)
    with pytest.raises(ValueError, match="min_changed_fraction"):
        FrameCheckParams(min_changed_fraction=0.6)


# --- the arriving frames' headers ----------------------------------------------------------------


def test_the_intake_drops_duplicates_and_frames_out_of_order() -> None:
    intake = FrameIntake()
    offset = -7_000_000_000  # the ground's clock counts from another origin than the camera's
    take = [intake.check(k, k * FRAME_US, k * FRAME_US + 40_000 + offset) for k in range(3)]
    assert take == [None, None, None]
    assert intake.check(2, 2 * FRAME_US, 2 * FRAME_US + 50_000 + offset) is FrameFault.DUPLICATE
    assert intake.check(4, 4 * FRAME_US, 4 * FRAME_US + 40_000 + offset) is None
    assert intake.check(3, 3 * FRAME_US, 4 * FRAME_US + 41_000 + offset) is FrameFault.OUT_OF_ORDER
    # The same time under another number is the same frame again.
    assert intake.check(5, 4 * FRAME_US, 4 * FRAME_US + 42_000 + offset) is FrameFault.DUPLICATE


def test_frames_later_than_the_bound_are_late_and_the_bound_follows_a_slow_clock_drift() -> None:
    intake = FrameIntake()
    k = 0

    def arrive(transit_us: int) -> FrameFault | None:
        nonlocal k
        k += 1
        return intake.check(k, k * FRAME_US, k * FRAME_US + transit_us)

    assert [arrive(40_000) for _ in range(5)] == [None] * 5
    assert arrive(40_000 + 100_000) is None  # at the bound
    assert arrive(40_000 + 300_000) is FrameFault.LATE
    assert arrive(40_000 + 101_000) is FrameFault.LATE
    # Two clocks 20 ppm apart: over 10 minutes the transit grows 12 ms, none of it refused.
    drift = [arrive(40_000 + round(20e-6 * n * FRAME_US)) for n in range(15_000)]
    assert drift.count(None) == len(drift)
    # A frame that comes faster than any before resets the shortest transit.
    assert arrive(20_000) is None
    assert arrive(20_000 + 101_000) is FrameFault.LATE


# --- the flow stage -------------------------------------------------------------------------------


def test_the_flow_stage_sends_no_flow_on_a_frozen_run_nor_on_the_pair_after_it() -> None:
    stage = FlowStage()
    refusals: list[tuple[FrameFault, int]] = []
    stage.refusal_listeners.append(lambda fault, frame: refusals.append((fault, frame.seq)))
    base = scene()
    frozen_image = exposure(base, 2.0, 100)
    fields = []
    for k in range(21):
        image = frozen_image if 6 <= k <= 12 else exposure(base, 2.0, k)
        fields.append(stage.on_frame(VideoFrame(k * FRAME_US, k, image)) is not None)
    # Pairs 0-3, 3-5, 5-8, 8-10, 10-13, 13-15, 15-18, 18-20. Frames 6-12 repeat one image: 8-10 is
    # frozen, and so is 10-13 (frame 10's image is from before its time); 5-8 compares frame 5 with
    # the first of the run (a real exposure): measured.
    measured = [k for k, field in enumerate(fields) if field]
    assert measured == [3, 5, 8, 15, 18, 20]
    assert refusals == [(FrameFault.FROZEN, 10), (FrameFault.FROZEN, 13)]
    assert stage.stats.pairs_refused == PairsRefused(frozen=2) and stage.stats.pairs_failed == 0


# --- the checksum, and what the ground says -------------------------------------------------------


def test_a_damaged_frame_fails_its_checksum_and_a_whole_one_passes() -> None:
    payload = encode_frame(VideoFrame(123, 7, exposure(scene(), 2.0, 1)))
    assert decode_frame(payload).seq == 7
    damaged = bytearray(payload)
    damaged[5_000] ^= 0x10
    with pytest.raises(FrameChecksumError, match="frame 7: the pixels do not match"):
        decode_frame(bytes(damaged))
    assert issubclass(FrameChecksumError, FrameError)


def test_the_ground_counts_what_it_refused_and_says_so() -> None:
    clock = SimClock()
    video = InMemoryBus(clock)
    ground = GroundNode(
        GroundConfig(flow_enabled=True),
        {Link.RADIO: InMemoryBus(clock), Link.VIDEO: video},
        clock,
        Topics("1"),
    )
    base = scene()

    def send(k: int, damage: bool = False) -> None:
        payload = bytearray(encode_frame(VideoFrame(k * FRAME_US, k, exposure(base, 2.0, k))))
        if damage:
            payload[-1] ^= 0xFF
        clock.advance_to(max(clock.now_us(), k * FRAME_US + 40_000))
        video.publish(Topics("1").video, bytes(payload))
        video.deliver_due(clock.now_us())

    for k in range(4):
        send(k)
    assert ground.status(clock.now_us()).video.camera_fault == ""
    send(4, damage=True)
    send(5)
    send(5)
    status = ground.status(clock.now_us())
    assert dataclasses.asdict(status.video.refused) == {
        "corrupt": 1,
        "duplicate": 1,
        "out_of_order": 0,
        "late": 0,
        "dark": 0,
        "saturated": 0,
        "frozen": 0,
    }
    assert status.video.frames_malformed == 1 and status.video.frames_received == 6
    assert [text for _, text in ground.camera_notices] == [
        "camera: CORRUPT frames (checksum): dropped",
        "camera: DUPLICATE frames: dropped",
    ]
    assert status.video.camera_fault.startswith("DUPLICATE frames: dropped for 0.0 s (1 refused)")
    # A second after the last refusal the camera is fine again.
    clock.advance_to(clock.now_us() + 1_000_001)
    assert ground.camera_notice(clock.now_us()) == ""


def test_camera_health_holds_a_condition_while_refusals_keep_coming() -> None:
    health = CameraHealth()
    assert health.refused(FrameFault.FROZEN, 0)
    assert not health.refused(FrameFault.FROZEN, 100_000)
    assert health.notice(500_000) == "image FROZEN (frames repeat): no flow for 0.5 s (2 refused)"
    assert health.refused(FrameFault.DARK, 200_000)  # another reason: a new condition
    assert health.current(1_200_000) is FrameFault.DARK and health.current(1_200_001) is None
    assert health.refused(FrameFault.DARK, 2_500_000)  # after a quiet second: new again


def test_the_panel_shows_the_camera_notice() -> None:
    assert "**camera**" not in status_markdown(_snapshot(camera_notice=""), LinkEmulatorView(), {})
    said = _snapshot(camera_notice="image FROZEN (frames repeat): no flow for 1.2 s (12 refused)")
    text = status_markdown(said, LinkEmulatorView(), {})
    assert "**camera** image FROZEN (frames repeat): no flow for 1.2 s (12 refused)" in text
