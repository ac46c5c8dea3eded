"""The ``Bus`` interface (publish / subscribe of byte payloads on named topics) and its in-memory form.

A payload is one encoded protocol message: a MAVLink 2 packet (:mod:`protocol.mavlink.codec`) or a video frame
(:mod:`protocol.video`). The bus moves bytes and knows nothing of their content, like the network;
decoding, and counting what does not decode, is the receiver's job.

:class:`InMemoryBus` is the bus of the lockstep runner: a message published at time t is delivered at
the time its :class:`DeliveryModel` says (t plus a latency by default), in publication order among
messages due at the same time, or dropped; nothing moves until the runner calls :meth:`deliver_due`.
"""

from __future__ import annotations

import heapq
from collections import defaultdict
from collections.abc import Callable
from typing import Protocol

from protocol.runtime.clock import Clock

Callback = Callable[[bytes], None]


class Bus(Protocol):
    """Publish / subscribe of byte payloads on topics."""

    def publish(self, topic: str, payload: bytes) -> None:
        """Send ``payload`` to every subscriber of ``topic`` (best effort: it may be lost)."""
        ...

    def subscribe(self, topic: str, callback: Callback) -> None:
        """Call ``callback(payload)`` for every payload published on ``topic`` from now on."""
        ...


class DeliveryModel(Protocol):
    """Decides when a payload published at ``now_us`` arrives, or that it is lost (None)."""

    def delivery_time_us(self, topic: str, payload: bytes, now_us: int) -> int | None: ...


class FixedLatency:
    """Every payload arrives ``latency_us`` after it was published."""

    def __init__(self, latency_us: int = 0) -> None:
        if latency_us < 0:
            raise ValueError(f"latency must be >= 0, got {latency_us} us")
        self.latency_us = latency_us

    def delivery_time_us(self, topic: str, payload: bytes, now_us: int) -> int | None:
        return now_us + self.latency_us


class InMemoryBus:
    """A deterministic in-process bus on simulated time.

    Args:
        clock: the time publications are stamped with.
        delivery: when each payload arrives (default: at once).
    """

    def __init__(self, clock: Clock, delivery: DeliveryModel | None = None) -> None:
        self._clock = clock
        self.delivery: DeliveryModel = delivery or FixedLatency(0)
        self._subscribers: dict[str, list[Callback]] = defaultdict(list)
        #: Payloads in flight, a heap of (delivery time [us], sequence, topic, payload): read-only outside.
        self.queue: list[tuple[int, int, str, bytes]] = []
        self._seq = 0
        self.published = 0
        self.dropped = 0
        self.delivered = 0
        self._taps: list[Callable[[int, str, bytes], None]] = []

    def publish(self, topic: str, payload: bytes) -> None:
        now = self._clock.now_us()
        self.published += 1
        for tap in self._taps:
            tap(now, topic, payload)
        t = self.delivery.delivery_time_us(topic, payload, now)
        if t is None:
            self.dropped += 1
            return
        heapq.heappush(self.queue, (max(t, now), self._seq, topic, bytes(payload)))
        self._seq += 1

    def subscribe(self, topic: str, callback: Callback) -> None:
        self._subscribers[topic].append(callback)

    def tap(self, callback: Callable[[int, str, bytes], None]) -> None:
        """Call ``callback(time_us, topic, payload)`` for every publication, before any loss (logging)."""
        self._taps.append(callback)

    def next_delivery_us(self) -> int | None:
        """When the next queued payload is due, or None when nothing is queued."""
        return self.queue[0][0] if self.queue else None

    def deliver_due(self, now_us: int) -> int:
        """Deliver every payload due at or before ``now_us``; returns how many were delivered.

        Payloads published by the callbacks themselves are delivered too when they are due.
        """
        count = 0
        while self.queue and self.queue[0][0] <= now_us:
            _, _, topic, payload = heapq.heappop(self.queue)
            for callback in self._subscribers.get(topic, ()):
                callback(payload)
            count += 1
        self.delivered += count
        return count
