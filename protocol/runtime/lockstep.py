"""The lockstep runner: every node in one process on one simulated clock, deterministically.

Time jumps from event to event (a periodic task falling due, a message arriving, a scheduled action).
At each time the runner delivers the messages due, then runs the due tasks node by node in the order
the nodes were given, delivering after each node, so that a sensor sample published by the simulator
at t reaches the flight software's task at t, as on a real vehicle where the sample arrives just
before the control step it feeds. Nothing here reads the wall clock except to report speed.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.node import Node, PeriodicTask


@dataclass
class TaskStats:
    """How often a task ran (lockstep tasks never miss a deadline; the count checks their rate) and
    the wall time it took, message handling it caused excluded."""

    node: str
    task: str
    period_us: int
    runs: int = 0
    wall_s: float = 0.0


class LockstepRunner:
    """Runs nodes and delivers their buses on simulated time.

    Args:
        clock: the clock shared by every node.
        nodes: in the order their tasks run when due at the same time.
        buses: the in-memory buses the nodes talk over.
    """

    def __init__(self, clock: SimClock, nodes: Sequence[Node], buses: Sequence[InMemoryBus]) -> None:
        self.clock = clock
        self.nodes = list(nodes)
        self.buses = list(buses)
        self.stats: list[TaskStats] = []
        # (due time, node index, task index) -> task; the heap orders same-time tasks by node, then task.
        self._heap: list[tuple[int, int, int]] = []
        self._tasks: dict[tuple[int, int], PeriodicTask] = {}
        now = clock.now_us()
        for n, node in enumerate(self.nodes):
            for k, task in enumerate(node.periodic_tasks()):
                self._tasks[(n, k)] = task
                self.stats.append(TaskStats(node.name, task.name, task.period_us))
                first = now + ((task.phase_us - now) % task.period_us)
                heapq.heappush(self._heap, (first, n, k))
        self._stat_index = {key: i for i, key in enumerate(self._tasks)}
        self._actions: list[tuple[int, int, Callable[[int], None]]] = []
        self._action_seq = 0
        #: Wall time spent delivering messages (in the receivers' handlers) [s].
        self.delivery_wall_s = 0.0

    def at(self, t_us: int, action: Callable[[int], None]) -> None:
        """Run ``action(t_us)`` once at simulated time ``t_us`` (before the tasks due then)."""
        if t_us < self.clock.now_us():
            raise ValueError(f"cannot schedule an action in the past ({t_us} us < {self.clock.now_us()} us)")
        heapq.heappush(self._actions, (t_us, self._action_seq, action))
        self._action_seq += 1

    def _deliver(self, now: int) -> None:
        # Called several times per event: look at the queue heads before paying for anything else.
        due = [bus for bus in self.buses if bus.queue and bus.queue[0][0] <= now]
        if not due:
            return
        start = time.perf_counter()
        for bus in due:
            bus.deliver_due(now)
        # Handlers may have published more for now, on any bus.
        for bus in self.buses:
            bus.deliver_due(now)
        self.delivery_wall_s += time.perf_counter() - start

    def _next_event_us(self) -> int | None:
        t = self._heap[0][0] if self._heap else None
        if self._actions and (t is None or self._actions[0][0] < t):
            t = self._actions[0][0]
        for bus in self.buses:
            if bus.queue and (t is None or bus.queue[0][0] < t):
                t = bus.queue[0][0]
        return t

    def run_until(self, end_us: int) -> None:
        """Advance simulated time to ``end_us``, running everything due up to and including it."""
        heap, tasks, stats = self._heap, self._tasks, self.stats
        while True:
            t = self._next_event_us()
            if t is None or t > end_us:
                break
            self.clock.advance_to(t)
            self._deliver(t)
            while self._actions and self._actions[0][0] <= t:
                _, _, action = heapq.heappop(self._actions)
                action(t)
                self._deliver(t)
            current_node = None
            while heap and heap[0][0] <= t:
                due, n, k = heapq.heappop(heap)
                if current_node is not None and n != current_node:
                    self._deliver(t)
                current_node = n
                task = tasks[(n, k)]
                start = time.perf_counter()
                task.callback(t)
                record = stats[self._stat_index[(n, k)]]
                record.wall_s += time.perf_counter() - start
                record.runs += 1
                heapq.heappush(heap, (due + task.period_us, n, k))
            self._deliver(t)
        self.clock.advance_to(max(end_us, self.clock.now_us()))
