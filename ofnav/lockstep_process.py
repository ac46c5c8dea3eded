"""A node of a lockstep flight that can be killed and started again, as a real-time process can.

Under the lockstep runner every node lives for the whole flight: the runner's task table is fixed, and
a node's subscriptions stay on the buses. :class:`RestartableNode` stands in the runner's table for
whichever instance is running: a killed instance's tasks stop, its buses (seen through
:class:`ProcessBus`) neither publish nor deliver any more, and a fresh instance, built by the factory
with fresh views of the buses, takes its place, on the same task schedule.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

from protocol.runtime.bus import Bus, Callback
from protocol.runtime.node import PeriodicTask
from protocol.topics import Link


class ProcessBus:
    """One process's view of a bus: dead, it sends and receives nothing (its sockets are gone)."""

    def __init__(self, bus: Bus) -> None:
        self._bus = bus
        self.alive = True

    def publish(self, topic: str, payload: bytes) -> None:
        if self.alive:
            self._bus.publish(topic, payload)

    def subscribe(self, topic: str, callback: Callback) -> None:
        self._bus.subscribe(topic, Delivery(self, callback))


@dataclass(frozen=True)
class Delivery:
    """A subscriber behind its process's view: called while the process lives (``callback`` is the
    node's own handler, which a test may inspect)."""

    view: ProcessBus
    callback: Callback

    def __call__(self, payload: bytes) -> None:
        if self.view.alive:
            self.callback(payload)


class _TaskNode(Protocol):
    def periodic_tasks(self) -> list[PeriodicTask]: ...


NodeT = TypeVar("NodeT", bound=_TaskNode)
#: Builds one instance of the node on its own views of the buses.
Factory = Callable[[Mapping[Link, Bus]], NodeT]


class RestartableNode(Generic[NodeT]):
    """The runner's node for a process that may be killed and restarted.

    Args:
        name: the node's name in the runner's statistics.
        buses: the flight's buses.
        factory: builds an instance on the views of the buses it is given.

    Attributes:
        node: the running instance (the last one, while it is down).
        down_since_us: when the running instance was killed (None: it runs).
        restarts: instances started after the first.
    """

    def __init__(self, name: str, buses: Mapping[Link, Bus], factory: Factory[NodeT]) -> None:
        self.name = name
        self._buses = buses
        self._factory = factory
        self._views: list[ProcessBus] = []
        self.node = self._start()
        self._tasks = self.node.periodic_tasks()
        self.down_since_us: int | None = None
        self.restarts = 0

    def _start(self) -> NodeT:
        views = {link: ProcessBus(bus) for link, bus in self._buses.items()}
        self._views = list(views.values())
        return self._factory(views)

    @property
    def up(self) -> bool:
        return self.down_since_us is None

    def kill(self, now_us: int) -> None:
        """The process dies at ``now_us``: no task, no message in or out."""
        for view in self._views:
            view.alive = False
        self.down_since_us = now_us

    def restart(self, now_us: int) -> NodeT:
        """A fresh instance takes over at ``now_us`` (the dead one stays dead); returns it."""
        if self.up:
            self.kill(now_us)
        node = self._start()
        tasks = node.periodic_tasks()
        if [(t.name, t.period_us) for t in tasks] != [(t.name, t.period_us) for t in self._tasks]:
            raise ValueError(f"{self.name}: a restarted instance must have the same tasks")
        self.node, self._tasks, self.down_since_us = node, tasks, None
        self.restarts += 1
        return node

    def periodic_tasks(self) -> list[PeriodicTask]:
        return [
            PeriodicTask(task.name, task.period_us, self._runs(index), task.phase_us)
            for index, task in enumerate(self._tasks)
        ]

    def _runs(self, index: int) -> Callable[[int], None]:
        def run(now_us: int) -> None:
            if self.up:
                self._tasks[index].callback(now_us)

        return run
