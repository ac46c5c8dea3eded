"""The Zenoh bus on loopback UDP: session settings, payloads whole and handed to the inbox, probes,
link events. Real sessions, no timing assertions (only generous waits for delivery)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from protocol.runtime.realtime import Delivery, Inbox
from protocol.runtime.zenoh_bus import LinkWatch, ZenohBus, open_session, session_config, topic_qos
from protocol.topics import Topics
from tests.udp_ports import free_udp_ports

TOPICS = Topics("t1")


def wait_for(condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def drain(inbox: Inbox, count: int, timeout_s: float = 10.0) -> list[Delivery]:
    got: list[Delivery] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        d = inbox.get(0.05)
        if d is not None:
            got.append(d)
    return got


#: Two connected sessions (the listener, the connector) and a link watch on each.
Pair = tuple[zenoh.Session, zenoh.Session, list[LinkWatch]]


@pytest.fixture
def pair() -> Iterator[Pair]:
    (port,) = free_udp_ports(1)
    endpoint = f"udp/127.0.0.1:{port}"
    listener = open_session([endpoint], [])
    connector = open_session([], [endpoint])
    events: list[tuple[str, bool]] = []
    watches = [
        LinkWatch(listener, "l", lambda name, up, zid, n: events.append((name, up))),
        LinkWatch(connector, "c", lambda name, up, zid, n: events.append((name, up))),
    ]
    try:
        assert wait_for(lambda: all(w.up for w in watches)), "the two sessions did not connect"
        yield listener, connector, watches
    finally:
        connector.close()
        listener.close()


def test_session_config_keeps_its_endpoints_with_the_retry_set() -> None:
    config = session_config(["udp/127.0.0.1:7000"], ["udp/127.0.0.1:7001"])
    connect = json.loads(config.get_json("connect"))
    assert connect["endpoints"] == ["udp/127.0.0.1:7001"]
    assert connect["retry"] == {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2.0}
    assert json.loads(config.get_json("listen/endpoints")) == ["udp/127.0.0.1:7000"]
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(config.get_json("transport/link/tx/lease")) == 10_000
    assert json.loads(config.get_json("transport/unicast/open_timeout")) == 1000


def test_video_drops_under_congestion_and_conflates_radio_does_not() -> None:
    video, radio = topic_qos(TOPICS, TOPICS.video), topic_qos(TOPICS, TOPICS.uplink)
    assert video.congestion_control == zenoh.CongestionControl.DROP and video.conflate
    assert video.reliability == zenoh.Reliability.BEST_EFFORT
    assert radio.express and not radio.conflate


def test_payloads_arrive_whole_with_their_probe(pair: Pair) -> None:
    listener, connector, _ = pair
    sender_inbox, receiver_inbox = Inbox(), Inbox()
    sender = ZenohBus(connector, sender_inbox, TOPICS, "c")
    receiver = ZenohBus(listener, receiver_inbox, TOPICS, "l")
    handler = lambda payload: None  # noqa: E731
    receiver.subscribe(TOPICS.uplink, handler)
    receiver.subscribe(TOPICS.video, handler)
    frame = bytes(range(256)) * 300 + b"end"  # 76,803 bytes: fragmented over UDP
    time.sleep(0.3)  # let the subscriptions reach the sender
    sender.publish(TOPICS.uplink, b"\xfd" + b"m" * 40)
    # Published while handling a frame: the probe names the frame as the origin.
    sender_inbox.current_origin = (123_456, TOPICS.video)
    sender.publish(TOPICS.video, frame)
    sender_inbox.current_origin = None
    got = drain(receiver_inbox, 2)
    by_topic = {d.topic: d for d in got}
    assert by_topic[TOPICS.uplink].payload == b"\xfd" + b"m" * 40
    assert by_topic[TOPICS.uplink].callback is handler
    assert by_topic[TOPICS.video].payload == frame
    assert by_topic[TOPICS.video].origin_topic == TOPICS.video
    assert by_topic[TOPICS.video].origin_ns == 123_456
    for d in got:
        assert d.publish_ns is not None and d.publish_ns <= d.received_ns


def test_an_attachment_that_is_not_a_probe_is_counted(pair: Pair) -> None:
    listener, connector, _ = pair
    inbox = Inbox()
    receiver = ZenohBus(listener, inbox, TOPICS, "l")
    receiver.subscribe(TOPICS.truth, lambda payload: None)
    time.sleep(0.3)
    connector.put(TOPICS.truth, b"x", attachment=b"garbage")
    (delivery,) = drain(inbox, 1)
    assert delivery.publish_ns is None and receiver.bad_probes == 1


def test_link_watch_follows_the_peer(pair: Pair) -> None:
    _listener, connector, watches = pair
    assert watches[0].peers == 1 and watches[1].up
    connector.close()
    assert wait_for(lambda: not watches[0].up), "the listener did not see the peer leave"
