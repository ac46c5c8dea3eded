"""Publishing from a thread: a bus whose ``publish`` hands the payload to a thread that publishes it.

For a bulky payload published from a deadline-bound task: the simulator's video frames (77 KB each,
about 0.1 ms for Zenoh to take, 25 a second) are released by its physics step, whose period is 2 ms.
The step only queues the frame; the thread publishes them in order. The queue is short (a frame
later than that is worth nothing): past ``capacity`` waiting payloads, new ones are counted and dropped.

A :class:`protocol.runtime.zenoh_bus.ZenohBus` stamps each payload with the origin its inbox says the
runner's thread is handling; published from this thread, that would be another thread's origin. The
bus given here must therefore have an inbox of its own (nothing is received on it: a publish-only link).
"""

from __future__ import annotations

import queue
import threading

from protocol.runtime.bus import Bus, Callback


class PublisherThread:
    """A :class:`protocol.runtime.bus.Bus` publishing on ``bus`` from its own thread, in order.

    Args:
        bus: where the payloads go (its ``publish`` is called on this object's thread only).
        name: the thread's name.
        capacity: payloads that may wait; more are dropped.

    Attributes:
        queued, dropped: payloads accepted, and refused because ``capacity`` were waiting.
    """

    def __init__(self, bus: Bus, name: str, capacity: int = 8) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._bus = bus
        self._queue: queue.Queue[tuple[str, bytes] | None] = queue.Queue(maxsize=capacity)
        self.queued = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def publish(self, topic: str, payload: bytes) -> None:
        """Queue ``payload`` for the thread (never waits)."""
        try:
            self._queue.put_nowait((topic, payload))
            self.queued += 1
        except queue.Full:
            self.dropped += 1

    def subscribe(self, topic: str, callback: Callback) -> None:
        self._bus.subscribe(topic, callback)

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            self._bus.publish(*item)

    def counts(self) -> dict[str, int]:
        return {"queued": self.queued, "dropped": self.dropped, "waiting": self._queue.qsize()}

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what waits, then stop the thread (waiting up to ``timeout_s``)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(timeout_s)
