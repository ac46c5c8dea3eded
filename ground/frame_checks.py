"""What the ground refuses of the camera's frames, and why: the checks that keep a bad frame from
turning into a confident optic flow.

Two places look, both cheap (tens of microseconds a frame, nothing at all for most frames):

- :class:`FrameIntake`, on every frame's header as it arrives (the ground node's video intake):
  a frame whose sequence number was seen already (``duplicate``), a frame older than the last one
  taken (``out_of_order``: pairs are only formed from increasing times), and a frame that came much
  later than frames usually do (``late``: its transit, arrival time minus exposure time, more than
  :attr:`FrameCheckParams.max_extra_delay_s` above the shortest seen). The transit is measured
  against the shortest because the ground's clock and the camera's need not share an origin (each
  real-time process counts from its own start); the shortest creeps up slowly
  (:attr:`FrameCheckParams.transit_creep`) so that two clocks' drift is followed, not a delay.
  Frames whose bytes were damaged fail the video decoder's CRC-32 (``corrupt``,
  :class:`protocol.video.FrameChecksumError`) before they get here.
- :func:`image_fault`, on the images of each frame pair the flow measures (10 a second), before
  the flow does: ``dark`` (a covered lens or a black video: nearly every pixel near black),
  ``saturated`` (a white, blinded image), ``frozen`` (the two images of the pair identical in
  nearly every pixel: a real sensor's read noise never repeats, so a camera or a grabber that
  sends one image again and again is told from a still scene, whose frames still differ by the
  noise). A frozen image would give a zero flow that says "not moving" while the vehicle drifts;
  no flow at all makes the vehicle fly blind on its barometer and IMU instead, which is the safe
  side.

:class:`CameraHealth` counts the refusals by reason and says, for the panel and the status, what the
camera is doing now.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from protocol.runtime.ground_status import FramesRefused


class FrameFault(StrEnum):
    """Why a frame, or a frame pair, was refused."""

    CORRUPT = "corrupt"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    LATE = "late"
    DARK = "dark"
    SATURATED = "saturated"
    FROZEN = "frozen"


#: What each refusal means, for the operator.
FAULT_WORDS: dict[FrameFault, str] = {
    FrameFault.CORRUPT: "CORRUPT frames (checksum): dropped",
    FrameFault.DUPLICATE: "DUPLICATE frames: dropped",
    FrameFault.OUT_OF_ORDER: "frames OUT OF ORDER: dropped",
    FrameFault.LATE: "frames LATE on the video link: dropped",
    FrameFault.DARK: "image DARK (covered lens or black video): no flow",
    FrameFault.SATURATED: "image SATURATED (white): no flow",
    FrameFault.FROZEN: "image FROZEN (frames repeat): no flow",
}


@dataclass(frozen=True)
class FrameCheckParams:
    """Bounds of the frame checks.

    Attributes:
        max_extra_delay_s: a frame whose transit exceeds the shortest seen by more than this is late
            [s]. 0.1 s: the vehicle fuses a flow field at most ``fusion_delay_s`` (0.15 s) after the
            middle of its pair, and the nominal path (camera pipeline, flow, radio) uses about half.
        transit_creep: how fast the shortest transit is let rise [s per s of frame time]: 1e-4 follows
            a drift between two crystal clocks (tens of ppm) and takes an hour to accept a 0.3 s delay.
        dark_dn, saturated_dn: a pixel at or below ``dark_dn`` is dark, at or above ``saturated_dn``
            saturated [DN of 255].
        max_clipped_fraction: an image with more than this fraction of its pixels dark (or saturated)
            is dark (saturated).
        min_changed_fraction: a pair whose images differ in fewer than this fraction of their pixels is
            frozen: with 2 DN of read noise about 86 % of the pixels of two frames of a still scene
            differ; with 0.5 DN still about half.
    """

    max_extra_delay_s: float = 0.1
    transit_creep: float = 1e-4
    dark_dn: int = 20
    saturated_dn: int = 235
    max_clipped_fraction: float = 0.9
    min_changed_fraction: float = 0.02

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_extra_delay_s) and self.max_extra_delay_s > 0):
            raise ValueError(f"max_extra_delay_s must be positive, got {self.max_extra_delay_s}")
        if not 0 <= self.transit_creep < 0.01:
            raise ValueError(f"transit_creep must be in [0, 0.01), got {self.transit_creep}")
        if not 0 <= self.dark_dn < self.saturated_dn <= 255:
            raise ValueError(
                f"need 0 <= dark_dn < saturated_dn <= 255, got {self.dark_dn}, {self.saturated_dn}"
            )
        if not 0.5 <= self.max_clipped_fraction < 1:
            raise ValueError(f"max_clipped_fraction must be in [0.5, 1), got {self.max_clipped_fraction}")
        if not 0 < self.min_changed_fraction < 0.5:
            raise ValueError(f"min_changed_fraction must be in (0, 0.5), got {self.min_changed_fraction}")


class FrameIntake:
    """The header checks of every arriving frame (module docstring): duplicate, out of order, late.

    Args:
        params: the bounds.
    """

    def __init__(self, params: FrameCheckParams | None = None) -> None:
        self.params = params if params is not None else FrameCheckParams()
        self._max_extra_us = round(self.params.max_extra_delay_s * 1e6)
        self._last_seq: int | None = None
        self._last_time_us: int | None = None
        self._shortest_transit_us: float | None = None

    def check(self, seq: int, time_us: int, arrival_us: int) -> FrameFault | None:
        """The reason to refuse the frame ``seq`` exposed at ``time_us`` that arrived at ``arrival_us``
        (the ground's clock), or None to take it (and remember it as the latest)."""
        if self._last_seq is not None and self._last_time_us is not None:
            if seq == self._last_seq or time_us == self._last_time_us:
                return FrameFault.DUPLICATE
            if time_us < self._last_time_us:
                return FrameFault.OUT_OF_ORDER
        transit_us = arrival_us - time_us
        shortest = self._shortest_transit_us
        if shortest is None or transit_us < shortest:
            shortest = float(transit_us)
        elif self._last_time_us is not None:
            shortest += self.params.transit_creep * (time_us - self._last_time_us)
        self._shortest_transit_us = shortest
        # Late frames move the sequence on: the frames after them are judged against them, not
        # refused as out of order for the rest of the delay.
        self._last_seq, self._last_time_us = seq, time_us
        if transit_us - shortest > self._max_extra_us:
            return FrameFault.LATE
        return None


#: The image checks look at every this-many-th row: 60 of a 320x240 frame's 240, 19,200 pixels, which
#: know a fraction of the image to about half a percent, for a few microseconds a check.
SAMPLE_ROW_STEP = 4


def image_fault(older: np.ndarray, newer: np.ndarray, params: FrameCheckParams) -> FrameFault | None:
    """Why the pair (``older``, ``newer``: (H, W) uint8 images) must not be measured, or None: either
    image dark or saturated, or the two frozen (identical in nearly every pixel). Both are judged on
    every :data:`SAMPLE_ROW_STEP`-th row."""
    older, newer = older[::SAMPLE_ROW_STEP], newer[::SAMPLE_ROW_STEP]
    fault = _level_fault(newer, params) or _level_fault(older, params)
    if fault is not None:
        return fault
    if np.count_nonzero(older != newer) < params.min_changed_fraction * newer.size:
        return FrameFault.FROZEN
    return None


def _level_fault(image: np.ndarray, params: FrameCheckParams) -> FrameFault | None:
    """Dark or saturated, or None."""
    limit = params.max_clipped_fraction * image.size
    if np.count_nonzero(image <= params.dark_dn) > limit:
        return FrameFault.DARK
    if np.count_nonzero(image >= params.saturated_dn) > limit:
        return FrameFault.SATURATED
    return None


#: A refusal this recent still describes the camera now [us].
NOTICE_HOLD_US = 1_000_000


@dataclass
class CameraHealth:
    """The refusals by reason, and the latest (its reason, since when and last when, the ground's
    clock [us])."""

    counts: dict[FrameFault, int] = field(default_factory=lambda: dict.fromkeys(FrameFault, 0))
    fault: FrameFault | None = None
    since_us: int = 0
    last_us: int = 0

    def refused(self, fault: FrameFault, now_us: int) -> bool:
        """Count one refusal at ``now_us``; True when it starts a new condition (for a notice)."""
        self.counts[fault] += 1
        new = fault is not self.fault or now_us - self.last_us > NOTICE_HOLD_US
        if new:
            self.fault, self.since_us = fault, now_us
        self.last_us = now_us
        return new

    def current(self, now_us: int) -> FrameFault | None:
        """The camera's fault now: the latest refusal, when it is recent."""
        if self.fault is None or now_us - self.last_us > NOTICE_HOLD_US:
            return None
        return self.fault

    def started(self) -> str:
        """The notice of the condition just started (:meth:`refused` said it was new)."""
        return "" if self.fault is None else f"camera: {FAULT_WORDS[self.fault]}"

    def notice(self, now_us: int) -> str:
        """The camera's state in words for the operator ("" when fine)."""
        fault = self.current(now_us)
        if fault is None:
            return ""
        return (
            f"{FAULT_WORDS[fault]} for {(now_us - self.since_us) / 1e6:.1f} s ({self.counts[fault]} refused)"
        )

    def as_status(self) -> FramesRefused:
        c = self.counts
        return FramesRefused(
            corrupt=c[FrameFault.CORRUPT],
            duplicate=c[FrameFault.DUPLICATE],
            out_of_order=c[FrameFault.OUT_OF_ORDER],
            late=c[FrameFault.LATE],
            dark=c[FrameFault.DARK],
            saturated=c[FrameFault.SATURATED],
            frozen=c[FrameFault.FROZEN],
        )
