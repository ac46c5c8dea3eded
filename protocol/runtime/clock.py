"""The ``Clock`` interface: where a node gets the time, in integer microseconds.

Cores never read a clock; nodes read theirs and pass the time down. The lockstep runner gives every node
the same :class:`SimClock`, which only moves when the runner advances it; the real-time runner gives
each process a :class:`WallClock`.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A source of time [us]."""

    def now_us(self) -> int:
        """The current time in integer microseconds."""
        ...


class SimClock:
    """Simulated time, advanced explicitly; never goes backwards."""

    def __init__(self, start_us: int = 0) -> None:
        self._now_us = int(start_us)

    def now_us(self) -> int:
        return self._now_us

    def advance_to(self, t_us: int) -> None:
        """Move the clock to ``t_us``; raises ValueError when that is in the past."""
        if t_us < self._now_us:
            raise ValueError(f"simulated time cannot go back from {self._now_us} us to {t_us} us")
        self._now_us = int(t_us)


class WallClock:
    """Monotonic wall time since the clock was made (process start, on real hardware)."""

    def __init__(self) -> None:
        self._origin_ns = time.monotonic_ns()

    def now_us(self) -> int:
        return (time.monotonic_ns() - self._origin_ns) // 1000
