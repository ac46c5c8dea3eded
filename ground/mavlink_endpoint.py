"""The ground's plain MAVLink 2 endpoint over UDP for stock ground stations and MAVLink tools
(QGroundControl, MAVProxy, MAVSDK, pymavlink), next to the signed radio, as PX4 SITL serves one.

One UDP socket, bound to ``mavlink.listen`` (:class:`protocol.runtime.config.MavlinkSection`). The
vehicle's messages go from it, unsigned, with the vehicle's own system, component and sequence
numbers, to the configured peers (QGroundControl listens on 14550, the API clients on 14540) and to
every address that wrote to it, as :mod:`ground.mavlink_router` decides; what a client sends for the
vehicle is re-signed by the ground with the radio's key, keeping the client's system, component and
sequence, and sent over the radio (:meth:`ground.node.GroundNode.relay`).

Threads: the endpoint reads on a thread of its own, which waits on the socket with a selector and, for
each datagram, asks the router to admit it (a new client, the rate of each), parses it with the
client's own parser (:mod:`ground.mavlink_datagrams`) and routes each message. Messages for the
vehicle wait in a bounded queue; one delivery in the runner's inbox at a time (conflated, so that an
inbox full of other deliveries cannot lose it) asks the runner to take them, at most
:data:`DRAIN_BATCH` per delivery (:meth:`MavlinkEndpoint.drain`, on the runner's thread, where the
radio codec lives). The vehicle's messages come the other way on the
runner's thread (:meth:`MavlinkEndpoint.from_vehicle`), sent with non-blocking ``sendto``. So nothing
a client does holds up the runner: junk, floods and silence cost it nothing; what overflows the
queue, and a send the socket cannot take at once, are counted and dropped.

Who is answered: loopback, the peers and ``mavlink.allowed_clients`` (the router's
:meth:`ground.mavlink_router.MavlinkRouter.allows`); a datagram from any other address is counted
(``not_allowed``) and dropped unread, and that address is never sent to.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

from ground.mavlink_datagrams import DatagramParser
from ground.mavlink_router import Address, Admission, MavlinkRouter, RouterConfig, RouterStatus, Routing
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.config import MavlinkSection, endpoint_host_port
from protocol.runtime.realtime import Delivery, Inbox

#: Messages for the vehicle waiting for the runner, at most (the rest are counted and dropped).
QUEUE_CAPACITY = 512
#: Messages the runner takes per delivery (it asks again for the rest, after its other work).
DRAIN_BATCH = 64
#: Datagrams read before the reader looks at its stop flag and its clients' silence again.
READ_BATCH = 256
#: The runner's name for the endpoint's deliveries (its per-topic counts and latencies).
MAVLINK_CLIENTS = "mavlink clients"
#: How often silent clients are forgotten [s].
EXPIRE_PERIOD_S = 0.5
MAX_DATAGRAM = 65_535

EventSink = Callable[..., None]


def _monotonic_us() -> int:
    return time.monotonic_ns() // 1000


@dataclass(frozen=True)
class EndpointSettings:
    """Attributes:
    listen: the (host, port) to bind (port 0: any free one, for tests).
    router: the routing's settings (its peers unresolved: host names are resolved once, at start).
    queue_capacity: messages for the vehicle that may wait for the runner.
    """

    listen: Address
    router: RouterConfig
    queue_capacity: int = QUEUE_CAPACITY

    @classmethod
    def from_config(cls, section: MavlinkSection, vehicle_system_id: int) -> EndpointSettings:
        peers = tuple(endpoint_host_port(e) for e in (section.gcs_peer, section.api_peer) if e)
        return cls(
            listen=endpoint_host_port(section.listen),
            router=RouterConfig(
                vehicle_system_id=vehicle_system_id,
                peers=peers,
                max_rate_hz=section.client_max_rate_hz,
                timeout_us=round(section.client_timeout_s * 1e6),
                max_clients=section.max_clients,
                allowed=section.networks(),
            ),
        )


@dataclass(frozen=True)
class EndpointStatus:
    """The endpoint's figures.

    Attributes:
        address: where it listens, ``udp/host:port``.
        router: its clients, each with its counts.
        queue_dropped: messages for the vehicle dropped because the runner had not taken the ones before.
        send_dropped: the vehicle's messages a client did not get: the socket could not take them.
        last_send_error: why the latest of them was not sent.
        read_errors: errors reading the socket (other than nothing to read).
    """

    address: str
    router: RouterStatus
    queue_dropped: int
    send_dropped: int
    last_send_error: str
    read_errors: int


class MavlinkEndpoint:
    """The UDP side of the endpoint (module docstring).

    Args:
        settings: where to listen, the routing.
        inbox: the runner's inbox, where the endpoint asks the runner to take the clients' messages.
        forward: sends one client message to the vehicle (on the runner's thread).
        on_event: logs an event (name, fields); thread-safe (clients coming and going).
        now_us: the monotonic clock of the rates and the silences [us].

    Raises:
        OSError: the address cannot be bound, or a peer's name does not resolve.
    """

    def __init__(
        self,
        settings: EndpointSettings,
        inbox: Inbox,
        forward: Callable[[mavlink.MAVLink_message], None],
        on_event: EventSink | None = None,
        now_us: Callable[[], int] = _monotonic_us,
    ) -> None:
        host, port = settings.listen
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._socket = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._socket.bind((host, port))
            peers = tuple(self._resolve(peer, family) for peer in settings.router.peers)
        except OSError:
            self._socket.close()
            raise
        self._socket.setblocking(False)
        bound = self._socket.getsockname()
        self.address: Address = (str(bound[0]), int(bound[1]))
        self._router = MavlinkRouter(replace(settings.router, peers=peers))
        self._lock = threading.Lock()  # the router: the reader and the runner both route
        self._parsers: dict[Address, DatagramParser] = {}
        self._queue: deque[mavlink.MAVLink_message] = deque()
        self._queue_capacity = settings.queue_capacity
        self._queue_lock = threading.Lock()
        self._runner_asked = False
        self._inbox = inbox
        self._forward = forward
        self._log = on_event or (lambda event, **fields: None)
        self._now_us = now_us
        #: Packs the vehicle's messages for the clients: unsigned, as the vehicle sent them.
        self._vehicle_codec = MavlinkCodec(settings.router.vehicle_system_id, mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.queue_dropped = 0
        self.send_dropped = 0
        self.last_send_error = ""
        self.read_errors = 0
        self._stop_reader, self._wake_reader = socket.socketpair()
        self._stopping = False
        self._thread = threading.Thread(target=self._read_loop, name="mavlink-endpoint", daemon=True)

    @staticmethod
    def _resolve(peer: Address, family: socket.AddressFamily) -> Address:
        info = socket.getaddrinfo(peer[0], peer[1], family, socket.SOCK_DGRAM)
        host, port = info[0][4][:2]
        return str(host), int(port)

    @property
    def endpoint(self) -> str:
        """The bound address as a configuration endpoint, ``udp/host:port``."""
        host = f"[{self.address[0]}]" if ":" in self.address[0] else self.address[0]
        return f"udp/{host}:{self.address[1]}"

    # --- life ----------------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop the reader and close the socket (idempotent)."""
        self._stopping = True
        with contextlib.suppress(OSError):
            self._wake_reader.send(b"\0")
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for s in (self._socket, self._stop_reader, self._wake_reader):
            s.close()

    # --- the runner's side ---------------------------------------------------------------------------

    def from_vehicle(self, message: mavlink.MAVLink_message) -> None:
        """Send one of the vehicle's messages to the clients it is for (on the runner's thread)."""
        routing = Routing.of(message)
        with self._lock:
            addresses = self._router.to_clients(routing, self._now_us())
        if not addresses:
            return
        try:
            packet = self._vehicle_codec.encode_as(message, *routing.source, message.get_seq())
        except (struct.error, ValueError) as error:  # a field pymavlink decoded but cannot pack again
            self.send_dropped += len(addresses)
            self.last_send_error = f"{message.get_type()}: {error}"
            return
        for address in addresses:
            try:
                self._socket.sendto(packet, address)
            except OSError as error:  # BlockingIOError included: the socket's buffer is full
                self.send_dropped += 1
                self.last_send_error = f"{address[0]}:{address[1]}: {error}"

    def drain(self) -> int:
        """Hand up to :data:`DRAIN_BATCH` waiting client messages to ``forward`` (on the runner's
        thread: the endpoint's delivery); asks the runner again when more wait. Returns how many."""
        with self._queue_lock:
            batch = [self._queue.popleft() for _ in range(min(DRAIN_BATCH, len(self._queue)))]
            self._runner_asked = bool(self._queue)
            again = self._runner_asked
        if again:  # first: a forward that raises must not leave the rest waiting for nothing
            self._ask_runner()
        for message in batch:
            self._forward(message)
        return len(batch)

    def _on_delivery(self, _: None) -> None:
        self.drain()

    def _ask_runner(self) -> None:
        delivery = Delivery(MAVLINK_CLIENTS, self._on_delivery, None, time.monotonic_ns())
        self._inbox.put(delivery, conflate=MAVLINK_CLIENTS)

    def status(self) -> EndpointStatus:
        with self._lock:
            router = self._router.status(self._now_us())
        return EndpointStatus(
            address=self.endpoint,
            router=router,
            queue_dropped=self.queue_dropped,
            send_dropped=self.send_dropped,
            last_send_error=self.last_send_error,
            read_errors=self.read_errors,
        )

    # --- the reader thread ---------------------------------------------------------------------------

    def _read_loop(self) -> None:
        selector = selectors.DefaultSelector()
        selector.register(self._socket, selectors.EVENT_READ)
        selector.register(self._stop_reader, selectors.EVENT_READ)
        next_expiry = time.monotonic() + EXPIRE_PERIOD_S
        try:
            while not self._stopping:
                for key, _ in selector.select(EXPIRE_PERIOD_S):
                    if key.fileobj is self._socket:
                        self._read_some()
                if time.monotonic() >= next_expiry:
                    self._expire()
                    next_expiry = time.monotonic() + EXPIRE_PERIOD_S
        finally:
            selector.close()

    def _read_some(self) -> None:
        for _ in range(READ_BATCH):
            try:
                data, source = self._socket.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return
            except OSError:
                self.read_errors += 1
                return
            self._on_datagram(data, (str(source[0]), int(source[1])))

    def _on_datagram(self, data: bytes, address: Address) -> None:
        now = self._now_us()
        with self._lock:
            new = not self._router.knows(address)
            admission = self._router.admit(address, now)
        if admission is not Admission.ACCEPTED:
            return
        if new:
            self._log("mavlink_client", address=f"{address[0]}:{address[1]}", state="new")
        parser = self._parsers.get(address)
        if parser is None:
            parser = self._parsers[address] = DatagramParser()
        parsed = parser.parse(data)
        with self._lock:
            self._router.malformed(address, parsed.malformed, parsed.error)
            forward = [m for m in parsed.messages if self._router.from_client(address, Routing.of(m), now)]
        if forward:
            self._hand_off(forward)

    def _hand_off(self, messages: list[mavlink.MAVLink_message]) -> None:
        with self._queue_lock:
            room = self._queue_capacity - len(self._queue)
            self._queue.extend(messages[:room])
            self.queue_dropped += max(0, len(messages) - room)
            ask = not self._runner_asked and bool(self._queue)
            self._runner_asked = self._runner_asked or ask
        if ask:
            self._ask_runner()

    def _expire(self) -> None:
        with self._lock:
            forgotten = self._router.expire(self._now_us())
        for address in forgotten:
            self._parsers.pop(address, None)
            self._log("mavlink_client", address=f"{address[0]}:{address[1]}", state="forgotten")
