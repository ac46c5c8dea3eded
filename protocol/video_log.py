"""The frames file (``flight.frames``, ``ground.frames``): what a replay shows of a flight that is not
MAVLink, written beside its tlog.

A tlog (:mod:`protocol.mavlink.tlog`) holds every MAVLink packet; the camera view of a replay needs the
video too, and its 3D scene the ground map. This file holds them, compressed:

- **frames**: the newer frame of each flow pair (the one an OFNAV_FLOW_FIELD's ``time_us`` names: the
  frame the ground station drew the flow on), and, while no flow field names one (the flow is off or
  failing), a frame every 0.5 s, as the live panel shows the frames alone. Each is an 8-bit grey
  image compressed by OpenCV as JPEG (default quality :data:`DEFAULT_JPEG_QUALITY`) or PNG
  (lossless), with the camera's time and sequence number. 10 frames per second of 320x240 grass at
  JPEG quality 75 are 11.5 MB per minute of flight (19 KB a frame; PNG: 3.5 times that).
- **ground maps**: the simulator's map of the ground (:mod:`protocol.ground_map`, display only), each
  revision once.

It lives in ``protocol`` because two packages write it (the ground process in real time, the lockstep
recorder in ``ofnav``) and one reads it (the replay): a format shared across nodes is part of the
contract, like the tlog and the video frame.

Layout (little-endian). Header, 20 bytes: magic ``b"OFNAVFRM"``, version (u16), reserved (u16), the
epoch (u64: the Unix time [us] that the run's time 0 is written as in its tlog, so the two files share
one time base). Then records, each: kind (u8), body length (u32), arrival time (i64, the run's clock
[us]: when the ground station had it), then the body:

- kind 1, a frame: the frame's time (u64, the middle of the exposure, the camera's clock [us]), its
  sequence number (u32), the encoding (u8: 1 JPEG, 2 PNG), the quality it was written at (u8, JPEG
  only; 0 for PNG), then the image file's bytes;
- kind 2, a ground map: its wire payload.

A reader keeps what it can: a record of an unknown kind is skipped (counted), a file cut inside a
record ends at the last whole one (counted); an image that does not decode is refused when it is
decoded (:class:`VideoLogError`).
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from protocol.ground_map import GroundMapError, decode_ground_map
from protocol.video import VideoFrame

MAGIC = b"OFNAVFRM"
VERSION = 1
_HEADER = struct.Struct("<8sHHQ")
_RECORD = struct.Struct("<BIq")
_FRAME = struct.Struct("<QIBB")
#: The JPEG quality frames are written at unless told otherwise (OpenCV's scale, 1-100).
DEFAULT_JPEG_QUALITY = 75
#: While no flow field names a frame, one frame is kept this often (the live panel shows the frames
#: alone after half a second without a flow field) [us].
FRAMES_ALONE_PERIOD_US = 500_000
#: Frames held waiting for the flow field that names them (8 frames: 320 ms of 25 Hz video, longer
#: than the flow stage's longest pair).
FRAMES_HELD = 8
#: The largest body a record may claim (a 2048x2048 ground map, with room): a longer one is corrupt.
_MAX_BODY_BYTES = 16 * 1024 * 1024


class VideoLogError(ValueError):
    """A frames file, or an image in it, that cannot be read; the message says why."""


class FrameEncoding(IntEnum):
    """How a frame's pixels are compressed."""

    JPEG = 1
    PNG = 2


class RecordKind(IntEnum):
    FRAME = 1
    GROUND_MAP = 2


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """One recorded frame, still compressed.

    Attributes:
        arrival_us: when the ground station had it (the run's clock) [us].
        time_us, seq: the frame's own time (the camera's clock) [us] and number.
        encoding, quality: how it was compressed.
        data: the image file's bytes.
    """

    arrival_us: int
    time_us: int
    seq: int
    encoding: FrameEncoding
    quality: int
    data: bytes

    def decode(self) -> VideoFrame:
        """The frame with its pixels, (H, W) uint8; VideoLogError when the image does not decode."""
        try:
            pixels = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        except cv2.error:  # OpenCV asserts on some input (no bytes at all) instead of failing
            pixels = None
        if pixels is None or pixels.ndim != 2 or pixels.size == 0:
            raise VideoLogError(
                f"frame {self.seq} at {self.time_us} us: its {len(self.data)} bytes are not a "
                f"{self.encoding.name} image"
            )
        # Annotated: OpenCV's stubs type the decoded image loosely.
        image: np.ndarray = pixels
        return VideoFrame(time_us=self.time_us, seq=self.seq, pixels=image)


@dataclass(frozen=True)
class GroundMapRecord:
    """One ground map, as its wire payload (:func:`protocol.ground_map.decode_ground_map` reads it)."""

    arrival_us: int
    payload: bytes


@dataclass
class VideoLog:
    """A frames file as read (:func:`read_video_log`).

    Attributes:
        epoch_us: the Unix time [us] the run's time 0 is written as in its tlog.
        frames, ground_maps: the records, in arrival order.
        unknown_records: records of a kind this reader does not know (skipped).
        truncated: the file ends inside a record (what came before it is kept).
        problem: the first problem met, in words ("" when none).
    """

    epoch_us: int
    frames: list[FrameRecord] = field(default_factory=list)
    ground_maps: list[GroundMapRecord] = field(default_factory=list)
    unknown_records: int = 0
    truncated: bool = False
    problem: str = ""


def encode_pixels(pixels: np.ndarray, encoding: FrameEncoding, quality: int) -> bytes:
    """A grey image (H, W) uint8 compressed as ``encoding`` (``quality`` 1-100 for JPEG)."""
    if pixels.dtype != np.uint8 or pixels.ndim != 2:
        raise ValueError(f"frames are 2-D uint8 images, got {pixels.dtype} with shape {pixels.shape}")
    if encoding is FrameEncoding.JPEG:
        if not 1 <= quality <= 100:
            raise ValueError(f"JPEG quality must be 1-100, got {quality}")
        ok, data = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, quality])
    else:
        ok, data = cv2.imencode(".png", pixels)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {pixels.shape} frame as {encoding.name}")
    return data.tobytes()


class VideoLogWriter:
    """Writes a frames file (see the module docstring).

    Args:
        path: the file (created or replaced).
        epoch_us: the Unix time [us] the run's time 0 is written as in its tlog.
    """

    def __init__(self, path: Path | str, epoch_us: int) -> None:
        self.path = Path(path)
        self._file: BinaryIO = self.path.open("wb")
        self._file.write(_HEADER.pack(MAGIC, VERSION, 0, epoch_us))
        self.frames = 0
        self.ground_maps = 0
        self.bytes_written = _HEADER.size

    def _record(self, kind: RecordKind, arrival_us: int, body: bytes) -> None:
        self._file.write(_RECORD.pack(kind, len(body), arrival_us))
        self._file.write(body)
        self.bytes_written += _RECORD.size + len(body)

    def write_frame(
        self,
        arrival_us: int,
        frame: VideoFrame,
        encoding: FrameEncoding = FrameEncoding.JPEG,
        quality: int = DEFAULT_JPEG_QUALITY,
    ) -> None:
        """Compress and record ``frame``, which the ground had at ``arrival_us``."""
        data = encode_pixels(frame.pixels, encoding, quality)
        stored_quality = quality if encoding is FrameEncoding.JPEG else 0
        header = _FRAME.pack(frame.time_us, frame.seq & 0xFFFFFFFF, encoding, stored_quality)
        self._record(RecordKind.FRAME, arrival_us, header + data)
        self.frames += 1

    def write_ground_map(self, arrival_us: int, payload: bytes) -> None:
        """Record a ground map's wire payload."""
        self._record(RecordKind.GROUND_MAP, arrival_us, bytes(payload))
        self.ground_maps += 1

    def close(self) -> None:
        self._file.close()


class FramesRecorder:
    """Chooses the frames a replay shows and writes them (see the module docstring): the frame each
    flow field names, and a frame every :data:`FRAMES_ALONE_PERIOD_US` while no field names one; and
    each revision of the ground map once.

    Feed it every frame the ground station takes (:meth:`on_frame`), the frame time of each flow field
    it sends (:meth:`on_flow_field`) and each ground map (:meth:`on_ground_map`), in the order they
    happen.

    Args:
        writer: where the records go.
        encoding, quality: how frames are compressed.
    """

    def __init__(
        self,
        writer: VideoLogWriter,
        encoding: FrameEncoding = FrameEncoding.JPEG,
        quality: int = DEFAULT_JPEG_QUALITY,
    ) -> None:
        self.writer = writer
        self.encoding = encoding
        self.quality = quality
        self._held: deque[tuple[int, VideoFrame]] = deque()
        self._last_written_time_us: int | None = None
        self._map_seqs: set[int] = set()
        #: Flow fields whose frame was not among the frames held (counted, nothing written).
        self.fields_without_frame = 0

    def on_frame(self, arrival_us: int, frame: VideoFrame) -> None:
        self._held.append((arrival_us, frame))
        while len(self._held) > FRAMES_HELD:
            self._release(*self._held.popleft())

    def _release(self, arrival_us: int, frame: VideoFrame) -> None:
        """A frame no flow field named: kept when none was kept for a while (the frames alone)."""
        last = self._last_written_time_us
        if last is None or frame.time_us - last >= FRAMES_ALONE_PERIOD_US:
            self._write(arrival_us, frame)

    def _write(self, arrival_us: int, frame: VideoFrame) -> None:
        self.writer.write_frame(arrival_us, frame, self.encoding, self.quality)
        self._last_written_time_us = frame.time_us

    def on_flow_field(self, frame_time_us: int) -> None:
        """A flow field was sent, measured on the frame of time ``frame_time_us`` (its ``time_us``)."""
        while self._held:
            arrival_us, frame = self._held[0]
            if frame.time_us > frame_time_us:
                break
            self._held.popleft()
            if frame.time_us == frame_time_us:
                self._write(arrival_us, frame)
                return
            self._release(arrival_us, frame)
        self.fields_without_frame += 1

    def on_ground_map(self, arrival_us: int, payload: bytes) -> None:
        """A ground map: written when its revision is new (the simulator repeats it for late joiners);
        one that does not decode is not written."""
        try:
            seq = decode_ground_map(payload).seq
        except GroundMapError:
            return
        if seq not in self._map_seqs:
            self._map_seqs.add(seq)
            self.writer.write_ground_map(arrival_us, payload)

    def close(self) -> None:
        """Keep what the held frames call for (no field can name them now), and close the file."""
        while self._held:
            self._release(*self._held.popleft())
        self.writer.close()


def read_video_log(path: Path | str) -> VideoLog:
    """The frames file at ``path``; VideoLogError when it cannot be opened or is not a frames file
    (what follows a good header is read as far as it goes, see :class:`VideoLog`)."""
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise VideoLogError(f"{path}: cannot read: {error.strerror or error}") from None
    if len(data) < _HEADER.size:
        raise VideoLogError(f"{path}: {len(data)} bytes, shorter than a frames file's header")
    magic, version, _, epoch_us = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise VideoLogError(f"{path}: not a frames file (magic {magic!r})")
    if version != VERSION:
        raise VideoLogError(f"{path}: frames file version {version}, this reader knows {VERSION}")
    log = VideoLog(epoch_us=epoch_us)
    offset = _HEADER.size
    while offset < len(data):
        start = offset
        if offset + _RECORD.size > len(data):
            _truncated(log, f"a record header cut at byte {start}")
            break
        kind, length, arrival_us = _RECORD.unpack_from(data, offset)
        if length > _MAX_BODY_BYTES:
            _truncated(log, f"a record at byte {start} claims {length} bytes: the rest is unreadable")
            break
        body_start = offset + _RECORD.size
        body = data[body_start : body_start + length]
        if len(body) < length:
            _truncated(log, f"a record cut at byte {start} ({len(body)} of {length} bytes)")
            break
        offset = body_start + length
        if kind == RecordKind.FRAME and length >= _FRAME.size:
            time_us, seq, encoding, quality = _FRAME.unpack_from(body)
            if encoding in (FrameEncoding.JPEG, FrameEncoding.PNG):
                log.frames.append(
                    FrameRecord(
                        arrival_us, time_us, seq, FrameEncoding(encoding), quality, body[_FRAME.size :]
                    )
                )
                continue
        elif kind == RecordKind.GROUND_MAP:
            log.ground_maps.append(GroundMapRecord(arrival_us, body))
            continue
        log.unknown_records += 1
        log.problem = log.problem or f"a record of unknown kind {kind} at byte {start}"
    return log


def _truncated(log: VideoLog, why: str) -> None:
    log.truncated = True
    log.problem = log.problem or why
