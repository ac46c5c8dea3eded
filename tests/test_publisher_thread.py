"""The publisher thread: payloads go out in order, off the caller's thread; a full queue drops."""

from __future__ import annotations

import threading

from protocol.runtime.bus import Callback
from protocol.runtime.publisher_thread import PublisherThread


class GatedBus:
    """Records what is published and on which thread; each publish waits for ``gate`` to open."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.published: list[tuple[str, bytes, str]] = []
        self.subscribed: list[str] = []

    def publish(self, topic: str, payload: bytes) -> None:
        self.gate.wait(5.0)
        self.published.append((topic, payload, threading.current_thread().name))

    def subscribe(self, topic: str, callback: Callback) -> None:
        self.subscribed.append(topic)


def test_payloads_go_out_in_order_on_the_thread_and_a_full_queue_drops() -> None:
    bus = GatedBus()
    sender = PublisherThread(bus, "video-publisher", capacity=2)
    # The first is taken by the thread (which then waits at the gate); two wait; the fourth is dropped.
    sender.publish("video", b"0")
    while sender.counts()["waiting"]:
        pass
    for payload in (b"1", b"2", b"3"):
        sender.publish("video", payload)
    assert sender.counts() == {"queued": 3, "dropped": 1, "waiting": 2}
    bus.gate.set()
    sender.close()
    assert [p for _, p, _ in bus.published] == [b"0", b"1", b"2"]
    assert {name for _, _, name in bus.published} == {"video-publisher"}
    sender.subscribe("other", lambda payload: None)
    assert bus.subscribed == ["other"]
