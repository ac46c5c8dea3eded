"""What a runner needs from a node: its periodic tasks, each with a rate.

A node (one per process: ground, onboard, sim) owns its cores, subscribes its message handlers on the
buses it is given, and declares periodic tasks. Runners call each task at its rate with the current
time: the lockstep runner on simulated time, the real-time runner on the wall clock. Tasks of one node
due at the same time run in the order the node declares them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class PeriodicTask:
    """A task ``callback(now_us)`` run every ``period_us``, first at ``phase_us``."""

    name: str
    period_us: int
    callback: Callable[[int], None]
    phase_us: int = 0

    def __post_init__(self) -> None:
        if self.period_us <= 0:
            raise ValueError(f"task {self.name!r}: period must be positive, got {self.period_us} us")
        if not 0 <= self.phase_us < self.period_us:
            raise ValueError(f"task {self.name!r}: phase must be in [0, period), got {self.phase_us} us")


class Node(Protocol):
    """A process's flight-software, ground or simulator logic, independent of how it is run."""

    name: str

    def periodic_tasks(self) -> list[PeriodicTask]:
        """The node's periodic tasks, in the order they run when due together."""
        ...
