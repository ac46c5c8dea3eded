"""The :class:`protocol.runtime.bus.Bus` on Zenoh: one session per physical link (docs/architecture.md,
section 4).

Session settings (:func:`session_config`), the same for every link:

- Peer mode with explicit ``udp/`` endpoints: the listening side listens on its endpoint, the other side
  connects to it, and nothing else listens (Zenoh's default TCP listener on every interface is removed).
- No multicast scouting and no gossip: a session knows no endpoint but its configured ones. With gossip,
  the ground would learn the onboard's own address from the onboard and could connect straight to it,
  round the link emulator; a cut radio must cut.
- No shared memory: between processes of one machine Zenoh would otherwise pass large payloads through
  ``/dev/shm``, round the network that the tests cut.
- Lease 10 s, a keep-alive every 2.5 s (``zenoh.lease_ms``, ``keep_alive_per_lease``): an outage shorter
  than the lease keeps the session and traffic resumes as soon as datagrams pass again (the 4 s outage
  of the tests); a longer one closes it, and the connecting side opens a new one when the link returns.
  Both outlast the 5 s link-loss failsafe, which is the flight software's business, not Zenoh's.
- Handshake timeout 1 s (``open_timeout_ms``; Zenoh's default is 10 s): a connection attempt made while
  the link is down gives up after 1 s, so the next attempt comes soon after the link returns. Measured
  here: with the default, a session closed by a 12 s cut came back 8 s after the link did; with 1 s,
  0.5 s after.
- Connect retry every 0.25 s, doubling up to 1 s (``retry_period_*``): a restarted listener is found
  within about a second. The retry is set key by key inside ``connect``: replacing the whole
  ``connect`` object would drop its endpoints and silently carry no traffic.

UDP is best effort whatever the publisher asks for; what must arrive is made to by the protocol
(periodic heartbeats and telemetry, commands acknowledged and re-sent by the ground). Per-topic QoS
(:func:`topic_qos`): video is dropped rather than queued under congestion (the newest frame matters),
lowest priority, and a receiver keeps only the newest frame not yet handled; radio and wiring messages
are small, sent at once (express, no batching delay) at the highest priorities, and dropped rather
than allowed to block the sender's control loop.

Latency probes: with ``probes`` on, every payload carries a 17-byte attachment, the publication time
(``CLOCK_MONOTONIC`` [ns], shared by the processes of one machine) and the origin, the publication time
and topic of the message its sender was handling when it published (a flow computed from a frame, an
acknowledgement of a command). The runner turns them into per-path latencies.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import zenoh

from protocol.runtime.bus import Callback
from protocol.runtime.config import ZenohSection
from protocol.runtime.realtime import Delivery, Inbox
from protocol.runtime.shutdown import close_within
from protocol.topics import Topics

_PROBE = struct.Struct("<QQB")
#: Batches the transmit queue of the radio's and the wiring's priorities holds (Zenoh's most; 2 by
#: default).
TX_QUEUE_BATCHES = 16
#: Topics an origin can name in a probe (1 byte: the index + 1 of the topic's suffix).
_ORIGIN_SUFFIXES = ("video", "radio/uplink", "radio/downlink", "wiring/sensors", "wiring/actuators", "truth")


def session_config(
    listen: Sequence[str], connect: Sequence[str], settings: ZenohSection | None = None
) -> zenoh.Config:
    """The Zenoh configuration of one link's session (see the module docstring for each choice)."""
    s = settings or ZenohSection()
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5(
        "connect/retry",
        json.dumps(
            {
                "period_init_ms": s.retry_period_init_ms,
                "period_max_ms": s.retry_period_max_ms,
                "period_increase_factor": s.retry_period_increase_factor,
            }
        ),
    )
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("transport/shared_memory/enabled", "false")
    config.insert_json5("transport/link/tx/lease", str(s.lease_ms))
    config.insert_json5("transport/link/tx/keep_alive", str(s.keep_alive_per_lease))
    config.insert_json5("transport/unicast/open_timeout", str(s.open_timeout_ms))
    config.insert_json5("transport/unicast/accept_timeout", str(s.open_timeout_ms))
    # Express messages take a batch each, and a priority's queue holds 2 by default: a burst (a mode
    # change sends HEARTBEAT, EXTENDED_SYS_STATE, CURRENT_MODE and the COMMAND_ACK at once) on a
    # loaded machine, whose transmit thread waits more than the 1 ms before a drop, lost its last
    # messages, silently. The radio's and the wiring's priorities queue a burst instead.
    for priority in ("real_time", "interactive_high"):
        config.insert_json5(f"transport/link/tx/queue/size/{priority}", str(TX_QUEUE_BATCHES))
    return config


def open_session(
    listen: Sequence[str], connect: Sequence[str], settings: ZenohSection | None = None
) -> zenoh.Session:
    """Open one link's session; raises ``zenoh.ZError`` when a listen endpoint cannot be bound."""
    return zenoh.open(session_config(listen, connect, settings))


def close_sessions(sessions: Mapping[str, zenoh.Session], timeout_s: float) -> list[str]:
    """Close ``sessions`` (name -> session) together, within ``timeout_s`` [s] in all; returns the names
    of those whose close did not return in time (left closing on a daemon thread:
    :func:`protocol.runtime.shutdown.close_within`). Zenoh's close waits for its transports, and once
    never returned."""
    return close_within({name: _closer(session) for name, session in sessions.items()}, timeout_s)


def _closer(session: zenoh.Session) -> Callable[[], None]:
    def close() -> None:
        session.close()  # type: ignore[no-untyped-call]  # zenoh's stubs leave close() untyped

    return close


@dataclass(frozen=True)
class TopicQos:
    """How a topic's payloads travel.

    Attributes:
        congestion_control, priority, express, reliability: the Zenoh publisher's settings.
        conflate: the receiver keeps only the newest payload not yet handled.
    """

    congestion_control: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool
    reliability: zenoh.Reliability
    conflate: bool = False


_VIDEO_QOS = TopicQos(
    zenoh.CongestionControl.DROP, zenoh.Priority.DATA_LOW, False, zenoh.Reliability.BEST_EFFORT, True
)
_RADIO_QOS = TopicQos(
    zenoh.CongestionControl.DROP, zenoh.Priority.INTERACTIVE_HIGH, True, zenoh.Reliability.RELIABLE
)
_WIRING_QOS = TopicQos(
    zenoh.CongestionControl.DROP, zenoh.Priority.REAL_TIME, True, zenoh.Reliability.RELIABLE
)
_TRUTH_QOS = TopicQos(zenoh.CongestionControl.DROP, zenoh.Priority.DATA, True, zenoh.Reliability.BEST_EFFORT)
_DEFAULT_QOS = TopicQos(zenoh.CongestionControl.DROP, zenoh.Priority.DATA, True, zenoh.Reliability.RELIABLE)


def topic_qos(topics: Topics, topic: str) -> TopicQos:
    """The QoS of one of the vehicle's topics (a topic of no link gets the default)."""
    if topic == topics.video:
        return _VIDEO_QOS
    if topic in (topics.uplink, topics.downlink):
        return _RADIO_QOS
    if topic in (topics.sensors, topics.actuators):
        return _WIRING_QOS
    if topic == topics.truth:
        return _TRUTH_QOS
    return _DEFAULT_QOS


class ZenohBus:
    """A :class:`protocol.runtime.bus.Bus` on one Zenoh session; received payloads go to ``inbox``.

    Args:
        session: the link's session (owned by the caller, who closes it).
        inbox: where subscriptions put what arrives, for the runner's thread.
        topics: the vehicle's topics (for the QoS and the probes' origin codes).
        name: the link's name (logs).
        probes: attach the latency probe to every payload.

    Attributes:
        published, publish_errors: payloads handed to Zenoh, and refused by it (session closed).
        received, bad_probes, receive_errors: payloads that arrived, with an attachment that was not a
            probe, and that could not be queued.
    """

    def __init__(
        self, session: zenoh.Session, inbox: Inbox, topics: Topics, name: str, *, probes: bool = True
    ) -> None:
        self.session = session
        self.inbox = inbox
        self.topics = topics
        self.name = name
        self.probes = probes
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber[None]] = []  # callback subscribers
        prefix = f"ofnav/{topics.vehicle}/"
        self._origin_code = {prefix + s: i + 1 for i, s in enumerate(_ORIGIN_SUFFIXES)}
        self._origin_topic = {code: topic for topic, code in self._origin_code.items()}
        self.published = 0
        self.publish_errors = 0
        self.received = 0
        self.bad_probes = 0
        self.receive_errors = 0
        self._lock = threading.Lock()

    def _publisher(self, topic: str) -> zenoh.Publisher:
        publisher = self._publishers.get(topic)
        if publisher is None:
            q = topic_qos(self.topics, topic)
            publisher = self.session.declare_publisher(
                topic,
                congestion_control=q.congestion_control,
                priority=q.priority,
                express=q.express,
                reliability=q.reliability,
            )
            self._publishers[topic] = publisher
        return publisher

    def publish(self, topic: str, payload: bytes) -> None:
        attachment = None
        if self.probes:
            origin_ns, code = 0, 0
            origin = self.inbox.current_origin
            if origin is not None:
                code = self._origin_code.get(origin[1], 0)
                origin_ns = origin[0] if code else 0
            attachment = _PROBE.pack(time.monotonic_ns(), origin_ns, code)
        try:
            self._publisher(topic).put(payload, attachment=attachment)
            self.published += 1
        except zenoh.ZError:
            self.publish_errors += 1

    def subscribe(self, topic: str, callback: Callback) -> None:
        conflate = (topic, id(callback)) if topic_qos(self.topics, topic).conflate else None

        def on_sample(sample: zenoh.Sample) -> None:
            # A Zenoh thread: copy the payload, read the probe and queue; nothing else.
            try:
                received_ns = time.monotonic_ns()
                payload = sample.payload.to_bytes()
                publish_ns = origin_ns = origin_topic = None
                attachment = sample.attachment
                if attachment is not None:
                    raw = attachment.to_bytes()
                    if len(raw) == _PROBE.size:
                        publish_ns, o_ns, code = _PROBE.unpack(raw)
                        origin_topic = self._origin_topic.get(code)
                        origin_ns = o_ns if origin_topic is not None else None
                    else:
                        with self._lock:
                            self.bad_probes += 1
                with self._lock:
                    self.received += 1
                self.inbox.put(
                    Delivery(topic, callback, payload, received_ns, publish_ns, origin_ns, origin_topic),
                    conflate,
                )
            except Exception:
                with self._lock:
                    self.receive_errors += 1

        self._subscribers.append(self.session.declare_subscriber(topic, on_sample))

    def counts(self) -> dict[str, int]:
        return {
            "published": self.published,
            "publish_errors": self.publish_errors,
            "received": self.received,
            "bad_probes": self.bad_probes,
            "receive_errors": self.receive_errors,
        }


class LinkWatch:
    """Follows a session's peers (Zenoh transport events) and reports each change.

    Args:
        session: the link's session.
        name: the link's name.
        report: ``report(name, up, peer_zid, peers)`` for each change, on a Zenoh thread.
    """

    def __init__(
        self, session: zenoh.Session, name: str, report: Callable[[str, bool, str, int], None]
    ) -> None:
        self.name = name
        self._report = report
        self._peers: set[str] = set()
        self._lock = threading.Lock()
        self.changes = 0
        self.last_change_ns: int | None = None
        self._listener = session.info.declare_transport_events_listener(self._on_event, history=True)

    def _on_event(self, event: zenoh.TransportEvent) -> None:
        try:
            zid = str(event.transport.zid)
            up = event.kind == zenoh.SampleKind.PUT
            with self._lock:
                if up:
                    self._peers.add(zid)
                else:
                    self._peers.discard(zid)
                peers = len(self._peers)
                self.changes += 1
                self.last_change_ns = time.monotonic_ns()
            self._report(self.name, up, zid, peers)
        except Exception:  # a Zenoh thread: never let an exception out
            pass

    @property
    def up(self) -> bool:
        with self._lock:
            return bool(self._peers)

    @property
    def peers(self) -> int:
        with self._lock:
            return len(self._peers)


def init_zenoh_logging() -> None:
    """Zenoh's own log: errors only, unless ``RUST_LOG`` asks for more."""
    zenoh.init_log_from_env_or("error")
