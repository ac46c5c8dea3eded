"""Video frames on the wire: a small fixed header, then the 8-bit grey pixels row by row.

Header (little-endian, 28 bytes): magic ``b"OFVF"``, version (u8), pixel format (u8, 0 = GREY8),
width (u16), height (u16), reserved (u16), sequence (u32), time (u64, us, the middle of the exposure),
the CRC-32 of the pixels (u32, :func:`zlib.crc32`): a frame whose bytes were damaged on the way
fails :func:`decode_frame` (:class:`FrameChecksumError`). A 320x240 frame is 76,828 bytes.

Inside one process a frame may travel deferred (:class:`DeferredFramePayload`): the header, with the
pixels made only when a receiver reads them. A lockstep simulator publishes its camera frames so, and
the ground, which measures the flow on 10 of the camera's 25 frames a second, renders only those: it
decides from the header (time, sequence, size) whether a frame closes a pair before it touches the
pixels. A deferred frame has no checksum: it never leaves the process, so nothing can damage it.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable

import numpy as np

MAGIC = b"OFVF"
VERSION = 2
FORMAT_GREY8 = 0
_HEADER = struct.Struct("<4sBBHHHIQI")
HEADER_BYTES = _HEADER.size


class FrameError(ValueError):
    """A payload that is not a valid video frame; the message says why."""


class FrameChecksumError(FrameError):
    """A frame whose pixels do not match its header's CRC-32: bytes damaged on the way."""


class VideoFrame:
    """One camera frame (immutable).

    Attributes:
        time_us: time of the middle of the exposure [us].
        seq: frame sequence number (counts every frame the camera produced).
        pixels: (height, width) uint8 grey image. A deferred frame (:meth:`deferred`) makes it on first
            read and keeps it.
        width, height: the image size [px], known without making the pixels.
    """

    __slots__ = ("_make", "_pixels", "_seq", "_size", "_time_us")

    def __init__(self, time_us: int, seq: int, pixels: np.ndarray) -> None:
        self._time_us = time_us
        self._seq = seq
        self._pixels: np.ndarray | None = pixels
        self._make: Callable[[], np.ndarray] | None = None
        self._size: tuple[int, int] | None = None

    @classmethod
    def deferred(
        cls, time_us: int, seq: int, width: int, height: int, make: Callable[[], np.ndarray]
    ) -> VideoFrame:
        """A frame whose pixels ``make()`` returns, called once, when they are first read: a
        (``height``, ``width``) uint8 image (checked then; ValueError otherwise)."""
        frame = cls.__new__(cls)
        frame._time_us, frame._seq = time_us, seq
        frame._pixels, frame._make, frame._size = None, make, (width, height)
        return frame

    @property
    def time_us(self) -> int:
        return self._time_us

    @property
    def seq(self) -> int:
        return self._seq

    @property
    def pixels(self) -> np.ndarray:
        if self._pixels is None:
            assert self._make is not None and self._size is not None
            pixels = self._make()
            width, height = self._size
            if pixels.dtype != np.uint8 or pixels.shape != (height, width):
                raise ValueError(
                    f"a deferred {width}x{height} frame made {pixels.dtype} pixels of shape {pixels.shape}"
                )
            self._pixels, self._make = pixels, None
        return self._pixels

    @property
    def has_pixels(self) -> bool:
        """The pixels exist already (always, but for a deferred frame nobody has read yet)."""
        return self._pixels is not None

    @property
    def width(self) -> int:
        return self._size[0] if self._size is not None else int(self.pixels.shape[1])

    @property
    def height(self) -> int:
        return self._size[1] if self._size is not None else int(self.pixels.shape[0])

    def __repr__(self) -> str:
        state = "" if self.has_pixels else ", deferred"
        return f"VideoFrame(time_us={self._time_us}, seq={self._seq}, {self.width}x{self.height}{state})"


class DeferredFramePayload(bytes):
    """A video frame on an in-process bus, its pixels not made yet: the bytes are the frame's header
    only, and :attr:`frame` is the (deferred) frame itself, which :func:`decode_frame` returns.

    Only a bus that hands every subscriber the very object published may carry it (the lockstep
    runner's :class:`protocol.runtime.bus.InMemoryBus`); :func:`encode_frame` of :attr:`frame` is its
    wire form. Every receiver of one payload shares its frame, so the pixels are made at most once.
    """

    frame: VideoFrame

    def __new__(cls, frame: VideoFrame) -> DeferredFramePayload:
        payload = super().__new__(cls, _header(frame))
        payload.frame = frame
        return payload

    def __bytes__(self) -> bytes:
        # bytes(payload), the in-memory bus's snapshot of what it queues, keeps this object (and so
        # the frame): a copy would be the header alone.
        return self


def _header(frame: VideoFrame, crc32: int = 0) -> bytes:
    return _HEADER.pack(
        MAGIC,
        VERSION,
        FORMAT_GREY8,
        frame.width,
        frame.height,
        0,
        frame.seq & 0xFFFFFFFF,
        frame.time_us,
        crc32,
    )


def encode_frame(frame: VideoFrame) -> bytes:
    """The wire form of ``frame``; ValueError for anything but a 2-D uint8 image."""
    pixels = frame.pixels
    if pixels.dtype != np.uint8 or pixels.ndim != 2:
        raise ValueError(f"frames are 2-D uint8 images, got {pixels.dtype} with shape {pixels.shape}")
    data = np.ascontiguousarray(pixels).tobytes()
    return _header(frame, zlib.crc32(data)) + data


def decode_frame(payload: bytes) -> VideoFrame:
    """The frame in ``payload``; raises :class:`FrameError` saying what is wrong with it.

    The pixels are a view of ``payload`` (no copy); a :class:`DeferredFramePayload` gives its frame,
    pixels still to make.
    """
    if isinstance(payload, DeferredFramePayload):
        return payload.frame
    if len(payload) < HEADER_BYTES:
        raise FrameError(
            f"frame payload of {len(payload)} bytes is shorter than the {HEADER_BYTES}-byte header"
        )
    magic, version, fmt, width, height, _, seq, time_us, crc32 = _HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise FrameError(f"bad frame magic {magic!r}")
    if version != VERSION:
        raise FrameError(f"unsupported frame version {version}")
    pixels = grey8_pixels(payload, HEADER_BYTES, fmt, width, height, FrameError, "frame")
    # About 30 us for a 320x240 frame.
    if zlib.crc32(memoryview(payload)[HEADER_BYTES:]) != crc32:
        raise FrameChecksumError(f"frame {seq}: the pixels do not match the header's CRC-32")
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
