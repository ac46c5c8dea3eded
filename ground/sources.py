"""Frame sources: where the ground's video frames come from, behind one interface.

Every source yields :class:`protocol.video.VideoFrame`: a 320x240 (the camera model's size) 8-bit grey
image, its time (the middle of the exposure as well as the source knows it) [us] and a sequence
number. The simulated camera is one source among the others, as a real camera would be:

- :class:`VideoTopicSource`: the simulator's (or any sender's) video topic on a
  :class:`protocol.runtime.bus.Bus`;
- :class:`CaptureSource`: ``cv2.VideoCapture`` on a device index, a video file or a stream URL;
- :class:`ImageFolderSource`: a folder of images, in name order, at a stated frame rate.

Images of another size or in colour are converted (:func:`to_camera_image`): to grey, cropped at the
centre to the camera's aspect ratio, and resized with area averaging. A frame that cannot be read or
converted is counted in the source's ``stats`` and skipped.
"""

from __future__ import annotations

import abc
import math
import re
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from protocol.runtime.bus import Bus
from protocol.video import FrameError, VideoFrame, decode_frame

#: File name endings :class:`ImageFolderSource` reads.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".tif", ".tiff")


@dataclass
class SourceStats:
    """What a source delivered and what it could not."""

    frames: int = 0
    bad: int = 0
    converted: int = 0
    last_error: str = ""


def to_camera_image(image: np.ndarray, width_px: int = 320, height_px: int = 240) -> np.ndarray:
    """``image`` as a (height, width) uint8 grey image.

    Colour (BGR or BGRA, as OpenCV reads it) becomes grey; 16-bit images are scaled to 8 bits; the
    image is cropped at the centre to the target aspect ratio (square pixels kept) and resized, by
    area averaging when shrinking. ValueError for anything that is not an image.
    """
    a = np.asarray(image)
    if a.size == 0 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)):
        raise ValueError(f"not an image: shape {a.shape}")
    if a.dtype == np.uint16:
        a = (a >> 8).astype(np.uint8)
    elif a.dtype != np.uint8:
        raise ValueError(f"images must be 8- or 16-bit, got {a.dtype}")
    if a.ndim == 3:
        code = {1: None, 3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}[a.shape[2]]
        a = a[:, :, 0] if code is None else cv2.cvtColor(a, code)
    h, w = a.shape
    if (w, h) == (width_px, height_px):
        return np.ascontiguousarray(a)
    target = width_px / height_px
    if w / h > target:
        cw = round(h * target)
        a = a[:, (w - cw) // 2 : (w - cw) // 2 + cw]
    else:
        ch = round(w / target)
        a = a[(h - ch) // 2 : (h - ch) // 2 + ch, :]
    shrink = a.shape[1] >= width_px
    return cv2.resize(a, (width_px, height_px), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


class FrameSource(abc.ABC):
    """A source of camera frames. Iterating yields frames until :meth:`read` has none to give."""

    def __init__(self, width_px: int = 320, height_px: int = 240) -> None:
        self.width_px = width_px
        self.height_px = height_px
        self.stats = SourceStats()

    @abc.abstractmethod
    def read(self) -> VideoFrame | None:
        """The next frame, or None when there is none now (a bus) or any more (a file, a folder)."""

    @property
    def ended(self) -> bool:
        """True once the source can give no more frames."""
        return False

    def close(self) -> None:  # noqa: B027 (most sources hold nothing to release)
        """Release what the source holds."""

    def __iter__(self) -> Iterator[VideoFrame]:
        while True:
            frame = self.read()
            if frame is None:
                return
            yield frame

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _convert(self, image: np.ndarray) -> np.ndarray | None:
        try:
            out = to_camera_image(image, self.width_px, self.height_px)
        except ValueError as error:
            self.stats.bad += 1
            self.stats.last_error = str(error)
            return None
        if out is not image:
            self.stats.converted += 1
        return out


class VideoTopicSource(FrameSource):
    """Frames from a video topic (:mod:`protocol.video` payloads), queued as they arrive.

    Args:
        bus: the video link.
        topic: the video topic.
        max_queued: frames kept when they are not read fast enough (the oldest are dropped and
            counted: the newest frame matters most).
    """

    def __init__(self, bus: Bus, topic: str, max_queued: int = 8, width_px: int = 320, height_px: int = 240):
        super().__init__(width_px, height_px)
        self._queue: deque[VideoFrame] = deque()
        self.max_queued = max_queued
        self.overflowed = 0
        bus.subscribe(topic, self._on_payload)

    def _on_payload(self, payload: bytes) -> None:
        try:
            frame = decode_frame(payload)
        except FrameError as error:
            self.stats.bad += 1
            self.stats.last_error = str(error)
            return
        if frame.pixels.shape != (self.height_px, self.width_px):
            pixels = self._convert(frame.pixels)
            if pixels is None:
                return
            frame = VideoFrame(frame.time_us, frame.seq, pixels)
        if len(self._queue) >= self.max_queued:
            self._queue.popleft()
            self.overflowed += 1
        self._queue.append(frame)

    def read(self) -> VideoFrame | None:
        if not self._queue:
            return None
        self.stats.frames += 1
        return self._queue.popleft()


class CaptureSource(FrameSource):
    """Frames from ``cv2.VideoCapture``: a camera (device index), a video file or a stream URL.

    Timestamps: the capture's own (``CAP_PROP_POS_MSEC``: a file's presentation times, a V4L2
    device's buffer times) when they increase; otherwise frame count over the stream's frame rate
    (files), or, for a live device or stream that gives none, ``clock()`` at capture (the moment the
    frame grabber delivered it, as a frame grabber stamps frames).

    Args:
        spec: a device index, or a file path or URL.
        clock: time source [us] for live sources without timestamps (e.g. ``WallClock().now_us``).
        fps_hint: frame rate to assume when the source states none.
    """

    def __init__(
        self,
        spec: int | str,
        clock: Callable[[], int] | None = None,
        fps_hint: float = 25.0,
        width_px: int = 320,
        height_px: int = 240,
    ) -> None:
        super().__init__(width_px, height_px)
        self.spec = spec
        self._capture = cv2.VideoCapture(spec)
        if not self._capture.isOpened():
            raise OSError(f"cannot open video source {spec!r}")
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = fps if math.isfinite(fps) and 1.0 <= fps <= 1000.0 else fps_hint
        self.live = isinstance(spec, int) or "://" in str(spec)
        self._clock = clock
        self._index = 0
        self._last_us: int | None = None
        self._ended = False

    @property
    def ended(self) -> bool:
        return self._ended

    def _timestamp_us(self) -> int:
        t_ms = self._capture.get(cv2.CAP_PROP_POS_MSEC)
        t_us = round(t_ms * 1000.0) if math.isfinite(t_ms) else -1
        if t_us < 0 or (self._last_us is not None and t_us <= self._last_us) or (t_us == 0 and self._index):
            if self.live and self._clock is not None:
                t_us = int(self._clock())
            else:
                t_us = round(self._index * 1e6 / self.fps)
            if self._last_us is not None and t_us <= self._last_us:
                t_us = self._last_us + 1
        return t_us

    def read(self) -> VideoFrame | None:
        while not self._ended:
            ok, image = self._capture.read()
            if not ok or image is None:
                self._ended = True
                return None
            t_us = self._timestamp_us()
            seq = self._index
            self._index += 1
            pixels = self._convert(image)
            if pixels is None:
                continue
            self._last_us = t_us
            self.stats.frames += 1
            return VideoFrame(t_us, seq, pixels)
        return None

    def close(self) -> None:
        self._capture.release()
        self._ended = True


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


class ImageFolderSource(FrameSource):
    """Frames from the images of a folder, in natural name order (frame2 before frame10).

    Args:
        folder: the folder.
        rate_hz: the frame rate the images were taken at: frame k is at k / rate_hz.
    """

    def __init__(self, folder: str | Path, rate_hz: float = 25.0, width_px: int = 320, height_px: int = 240):
        super().__init__(width_px, height_px)
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise OSError(f"not a folder: {self.folder}")
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.rate_hz = rate_hz
        self.paths = sorted(
            (p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key
        )
        self._index = 0

    @property
    def ended(self) -> bool:
        return self._index >= len(self.paths)

    def read(self) -> VideoFrame | None:
        while self._index < len(self.paths):
            k = self._index
            self._index += 1
            image = cv2.imread(str(self.paths[k]), cv2.IMREAD_UNCHANGED)
            if image is None:
                self.stats.bad += 1
                self.stats.last_error = f"cannot read {self.paths[k].name}"
                continue
            pixels = self._convert(image)
            if pixels is None:
                continue
            self.stats.frames += 1
            return VideoFrame(round(k * 1e6 / self.rate_hz), k, pixels)
        return None


def open_source(
    spec: str, rate_hz: float = 25.0, clock: Callable[[], int] | None = None
) -> CaptureSource | ImageFolderSource:
    """The source ``spec`` names: a device index ("0"), a folder of images, a video file or a URL.

    Raises:
        FileNotFoundError: a path that does not exist (and is not a URL or a device index).
        OSError: a source OpenCV cannot open.
    """
    if spec.isdigit():
        return CaptureSource(int(spec), clock=clock, fps_hint=rate_hz)
    if "://" in spec:
        return CaptureSource(spec, clock=clock, fps_hint=rate_hz)
    path = Path(spec)
    if path.is_dir():
        return ImageFolderSource(path, rate_hz)
    if not path.exists():
        raise FileNotFoundError(f"no such video file or folder: {spec}")
    return CaptureSource(str(path), fps_hint=rate_hz)
