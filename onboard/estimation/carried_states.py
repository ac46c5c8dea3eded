"""The output predictor's states: the EKF state carried forward from its delayed horizon to each later
IMU sample, with the EKF odometer's position beside each (:mod:`onboard.estimation.vision_estimator`).

They are the rows of two arrays rather than a list of arrays, so that the correction the output
predictor applies to all of them at every IMU sample (about eight rows: the 0.15 s of the horizon at
50 Hz) is one numpy operation per array, not three per row (numpy's per-call overhead, about 1 us, is
more than the arithmetic on a 16-vector).
"""

from __future__ import annotations

import bisect

import numpy as np


class CarriedStates:
    """States (n,) and positions (2,) at increasing times [us], oldest first.

    The arrays returned by :meth:`state` and :meth:`position` are views of the rows: read them before
    the next :meth:`append` (which may move the rows), never keep them.

    Args:
        n_state: the state's length.
        capacity: rows kept before the array is compacted or grown (a few more than a horizon's worth).
    """

    def __init__(self, n_state: int, capacity: int = 32) -> None:
        self._states = np.empty((capacity, n_state))
        self._positions = np.empty((capacity, 2))
        self._start = 0
        #: The times [us] of the rows, oldest first (read-only use).
        self.times: list[int] = []

    def __len__(self) -> int:
        return len(self.times)

    def reset(self, time_us: int, state: np.ndarray, position_ne_m: np.ndarray) -> None:
        """Start again from one row."""
        self.times = [time_us]
        self._start = 0
        self._states[0] = state
        self._positions[0] = position_ne_m

    def append(self, time_us: int, state: np.ndarray, position_ne_m: np.ndarray) -> None:
        """Add a row after the latest (its values are copied)."""
        count = len(self.times)
        end = self._start + count
        if end == self._states.shape[0]:
            if 2 * count > self._states.shape[0]:
                # More than half full: twice the rows (the horizon stalled, or a long delay).
                self._states = np.concatenate((self._states, np.empty_like(self._states)))
                self._positions = np.concatenate((self._positions, np.empty_like(self._positions)))
            else:
                self._states[:count] = self._states[self._start : end]
                self._positions[:count] = self._positions[self._start : end]
                self._start = 0
            end = self._start + count
        self._states[end] = state
        self._positions[end] = position_ne_m
        self.times.append(time_us)

    def index(self, time_us: int) -> int | None:
        """The row of ``time_us``, None when there is none at that time."""
        i = bisect.bisect_left(self.times, time_us)
        return i if i < len(self.times) and self.times[i] == time_us else None

    def drop_first(self, count: int) -> None:
        """Forget the ``count`` oldest rows."""
        if count:
            del self.times[:count]
            self._start += count

    def state(self, i: int) -> np.ndarray:
        """The state of row ``i`` (negative: from the latest), a view."""
        row: np.ndarray = self._states[self._start + (i if i >= 0 else len(self.times) + i)]
        return row

    def position(self, i: int) -> np.ndarray:
        """The position of row ``i`` (negative: from the latest), a view."""
        row: np.ndarray = self._positions[self._start + (i if i >= 0 else len(self.times) + i)]
        return row

    def correct(
        self, state_error: np.ndarray, position_error: np.ndarray, floored: slice, floor: float
    ) -> None:
        """Add ``state_error`` to every state and ``position_error`` to every position, then raise the
        states' ``floored`` entries to at least ``floor``."""
        rows = slice(self._start, self._start + len(self.times))
        states = self._states[rows]
        states += state_error
        np.maximum(states[:, floored], floor, out=states[:, floored])
        self._positions[rows] += position_error
