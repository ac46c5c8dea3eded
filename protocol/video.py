"""Video frames on the wire: a small fixed header, then the 8-bit grey pixels row by row.

Header (little-endian, 24 bytes): magic ``b"OFVF"``, version (u8), pixel format (u8, 0 = GREY8),
width (u16), height (u16), reserved (u16), sequence (u32), time (u64, us, the middle of the exposure).
A 320x240 frame is 76,824 bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"OFVF"
VERSION = 1
FORMAT_GREY8 = 0
_HEADER = struct.Struct("<4sBBHHHIQ")
HEADER_BYTES = _HEADER.size


class FrameError(ValueError):
    """A payload that is not a valid video frame; the message says why."""


@dataclass(frozen=True, eq=False)
class VideoFrame:
    """One camera frame.

    Attributes:
        time_us: time of the middle of the exposure [us].
        seq: frame sequence number (counts every frame the camera produced).
        pixels: (height, width) uint8 grey image.
    """

    time_us: int
    seq: int
    pixels: np.ndarray

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])


def encode_frame(frame: VideoFrame) -> bytes:
    """The wire form of ``frame``; ValueError for anything but a 2-D uint8 image."""
    pixels = frame.pixels
    if pixels.dtype != np.uint8 or pixels.ndim != 2:
        raise ValueError(f"frames are 2-D uint8 images, got {pixels.dtype} with shape {pixels.shape}")
    height, width = pixels.shape
    header = _HEADER.pack(
        MAGIC, VERSION, FORMAT_GREY8, width, height, 0, frame.seq & 0xFFFFFFFF, frame.time_us
    )
    return header + np.ascontiguousarray(pixels).tobytes()


def decode_frame(payload: bytes) -> VideoFrame:
    """The frame in ``payload``; raises :class:`FrameError` saying what is wrong with it."""
    if len(payload) < HEADER_BYTES:
        raise FrameError(
            f"frame payload of {len(payload)} bytes is shorter than the {HEADER_BYTES}-byte header"
        )
    magic, version, fmt, width, height, _, seq, time_us = _HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise FrameError(f"bad frame magic {magic!r}")
    if version != VERSION:
        raise FrameError(f"unsupported frame version {version}")
    pixels = grey8_pixels(payload, HEADER_BYTES, fmt, width, height, FrameError, "frame")
    return VideoFrame(time_us=time_us, seq=seq, pixels=pixels)


def grey8_pixels(
    payload: bytes,
    header_bytes: int,
    fmt: int,
    width: int,
    height: int,
    error: type[ValueError],
    what: str,
) -> np.ndarray:
    """The (height, width) uint8 image that follows a ``header_bytes`` header in ``payload`` (a view,
    no copy), after checking what the header says of it: the GREY8 format, a size that is not empty,
    and exactly the bytes that size needs. Raises ``error`` saying which, naming the payload ``what``
    (a video frame, a ground map: the wire formats that carry 8-bit grey images)."""
    if fmt != FORMAT_GREY8:
        raise error(f"unsupported {what} pixel format {fmt}")
    expected = header_bytes + width * height
    if width == 0 or height == 0 or len(payload) != expected:
        raise error(f"{width}x{height} {what} needs {expected} bytes, got {len(payload)}")
    pixels = np.frombuffer(payload, dtype=np.uint8, count=width * height, offset=header_bytes)
    return pixels.reshape(height, width)
