"""Sliding windows of samples for the live plots and the trails (pure; the panel's thread owns them).

Samples are kept with the ground's clock time [us]; the plots show them against the flight time
(seconds since the vehicle was last seen arming, negative before), so that a new arming starts the
axis at zero without losing the history.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np


class SlidingWindow:
    """The samples of the last ``window_s`` of ``columns`` values each.

    Args:
        columns: values per sample.
        window_s: how much time is kept [s].
    """

    def __init__(self, columns: int, window_s: float = 60.0) -> None:
        if columns < 1:
            raise ValueError(f"columns must be >= 1, got {columns}")
        if not window_s > 0:
            raise ValueError(f"window_s must be positive, got {window_s}")
        self.columns = columns
        self.window_us = round(window_s * 1e6)
        self._samples: deque[tuple[int, tuple[float, ...]]] = deque()

    def __len__(self) -> int:
        return len(self._samples)

    def append(self, time_us: int, values: Sequence[float | None]) -> None:
        """Add one sample (None values become NaN); samples older than the window fall off.
        A sample not after the last one is ignored."""
        if len(values) != self.columns:
            raise ValueError(f"a sample has {self.columns} values, got {len(values)}")
        if self._samples and time_us <= self._samples[-1][0]:
            return
        row = tuple(math.nan if v is None else float(v) for v in values)
        self._samples.append((int(time_us), row))
        start = time_us - self.window_us
        while self._samples and self._samples[0][0] < start:
            self._samples.popleft()

    def arrays(self, origin_us: int) -> tuple[np.ndarray, np.ndarray]:
        """(t, values): (N,) seconds from ``origin_us`` and (N, columns)."""
        if not self._samples:
            return np.zeros(0), np.zeros((0, self.columns))
        times = np.fromiter((t for t, _ in self._samples), dtype=np.int64, count=len(self._samples))
        values = np.array([row for _, row in self._samples], dtype=float)
        return (times - origin_us) / 1e6, values

    def latest(self) -> tuple[int, tuple[float, ...]] | None:
        return self._samples[-1] if self._samples else None

    def clear(self) -> None:
        """Forget every sample (a replay went back in time: later samples would hide the new ones)."""
        self._samples.clear()


def trail_segments(points: np.ndarray, min_step_m: float = 0.02) -> np.ndarray:
    """Line segments (M, 2, 3) joining successive finite points (N, 3) at least ``min_step_m`` apart
    (a hovering vehicle's thousand tiny steps are one segment); (0, 2, 3) when there are fewer than 2."""
    pts = np.asarray(points, dtype=float)
    pts = pts[np.all(np.isfinite(pts), axis=1)] if len(pts) else pts.reshape(0, 3)
    if len(pts) < 2:
        return np.zeros((0, 2, 3))
    kept = [pts[0]]
    for p in pts[1:]:
        if np.linalg.norm(p - kept[-1]) >= min_step_m:
            kept.append(p)
    if len(kept) < 2:
        kept.append(pts[-1])
    k = np.array(kept)
    return np.stack([k[:-1], k[1:]], axis=1)
