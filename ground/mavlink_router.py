"""Which MAVLink client gets which of the vehicle's messages, and which of a client's messages go to
the vehicle: the routing of the ground's MAVLink endpoint (:mod:`ground.mavlink_endpoint`), the way
mavlink-router and MAVProxy route.

Pure: no sockets, threads or clock; addresses and times [us] come in as arguments.

- Who may be a client: loopback, the configured peers and the allowed networks
  (``mavlink.allowed_clients``). A datagram from any other address is counted and dropped unread, and
  that address is never sent anything: the endpoint answers only those it was told to.
- A *client* is a UDP address. The configured peers (where QGroundControl and the API clients listen)
  are clients from the start and are never forgotten; any other address becomes one with its first
  datagram and is forgotten after ``timeout_us`` of silence. Beyond ``max_clients`` of those, a new
  address is refused (counted) until one is forgotten.
- A client is *seen with* the MAVLink identities (system, component) of the messages it sent, each
  for ``timeout_us`` after the last.
- Vehicle to clients: a message without a target, or with target system 0, goes to every peer and to
  every client that sent a MAVLink message (an address that sent nothing but junk gets nothing: the
  endpoint is no reflector for forged source addresses); one targeted at (system, component) goes to
  the clients seen with that identity (any component of the system when the target component is 0),
  as a COMMAND_ACK answers its command's sender, and to no other (an ack of the ground's own panel
  goes to nobody).
- Client to vehicle: a message without a target (HEARTBEAT, MANUAL_CONTROL), or targeted at system 0
  or the vehicle's, is forwarded; one for another system, or one whose source claims the vehicle's
  own system id, is not (counted as ignored).
- Floods: each client has a token bucket of ``max_rate_hz`` datagrams per second and a burst of one
  second's worth; a datagram beyond it is counted as flooded and dropped before it is read.

A target is what mavgen calls one: the fields ``target_system`` and ``target_component``
(MANUAL_CONTROL's ``target`` is not one, to routers; the vehicle reads it itself).
"""

from __future__ import annotations

import enum
import ipaddress
from dataclasses import dataclass, field, replace

from protocol.mavlink import ofnav as mavlink

#: A client's UDP address: (host, port).
Address = tuple[str, int]
#: A MAVLink identity: (system id, component id).
Identity = tuple[int, int]
Network = ipaddress.IPv4Network | ipaddress.IPv6Network


@dataclass(frozen=True)
class Routing:
    """What routing needs of one MAVLink message: who sent it and whom it is for.

    Attributes:
        source: the sender's (system, component), from the packet's header.
        target: the (target_system, target_component) of its fields; None for a message without
            them (the component is 0 when the message has a target system alone).
    """

    source: Identity
    target: Identity | None = None

    @classmethod
    def of(cls, message: mavlink.MAVLink_message) -> Routing:
        """The routing of a decoded pymavlink message."""
        target_system = getattr(message, "target_system", None)
        target_component = getattr(message, "target_component", 0)
        target = None
        if isinstance(target_system, int):
            target = (target_system, target_component if isinstance(target_component, int) else 0)
        return cls((message.get_srcSystem(), message.get_srcComponent()), target)

    @property
    def target_system(self) -> int:
        """The target system; 0 (everyone) for a message without a target."""
        return 0 if self.target is None else self.target[0]

    @property
    def broadcast(self) -> bool:
        return self.target_system == 0


class Admission(enum.Enum):
    """What becomes of one datagram from a client."""

    ACCEPTED = "accepted"
    #: over the client's rate: dropped unread
    FLOODED = "flooded"
    #: a new address while ``max_clients`` are known: dropped unread
    REFUSED = "refused"
    #: an address neither loopback, a peer nor in the allowed networks: dropped unread, never answered
    NOT_ALLOWED = "not allowed"


@dataclass
class ClientCounts:
    """What one client sent and got.

    Attributes:
        received: datagrams admitted and read.
        messages: MAVLink messages decoded from them.
        malformed: packets (or the junk rest of a datagram) that did not decode.
        flooded: datagrams over the client's rate, dropped unread.
        forwarded: messages passed on to the vehicle.
        ignored: messages decoded but not for the vehicle (another system's, or claiming its identity).
        sent: the vehicle's messages sent to it.
    """

    received: int = 0
    messages: int = 0
    malformed: int = 0
    flooded: int = 0
    forwarded: int = 0
    ignored: int = 0
    sent: int = 0


@dataclass(frozen=True)
class ClientStatus:
    """One client as the router knows it.

    Attributes:
        address: ``host:port``.
        peer: a configured peer (sent to unasked, never forgotten).
        identities: the (system, component) pairs it was seen with lately.
        silent_s: since its last datagram [s] (None: a peer that never wrote).
        counts: its counts.
        last_error: why its latest malformed packet did not decode ("" when none did not).
    """

    address: str
    peer: bool
    identities: tuple[Identity, ...]
    silent_s: float | None
    counts: ClientCounts
    last_error: str


@dataclass(frozen=True)
class RouterStatus:
    """Every client; the datagrams of addresses refused for want of room, and of addresses not allowed
    (with the latest such address, ``host:port``, "" when none)."""

    clients: tuple[ClientStatus, ...]
    refused: int
    forgotten: int
    not_allowed: int = 0
    last_not_allowed: str = ""


@dataclass(frozen=True)
class RouterConfig:
    """Attributes:
    vehicle_system_id: the vehicle's MAVLink system id.
    peers: addresses sent to unasked (QGroundControl's, the API clients').
    max_rate_hz: datagrams per second a client may send (a burst of one second's worth) [Hz].
    timeout_us: a silent client is forgotten, an identity not seen is dropped, after this [us].
    max_clients: clients at once besides the peers.
    allowed: the networks whose addresses may be clients besides loopback and the peers.
    """

    vehicle_system_id: int
    peers: tuple[Address, ...] = ()
    max_rate_hz: float = 200.0
    timeout_us: int = 10_000_000
    max_clients: int = 16
    allowed: tuple[Network, ...] = ()

    def __post_init__(self) -> None:
        if not 1 <= self.vehicle_system_id <= 254:
            raise ValueError(f"vehicle_system_id must be in [1, 254], got {self.vehicle_system_id}")
        if not self.max_rate_hz > 0 or self.timeout_us <= 0 or self.max_clients < 1:
            raise ValueError(
                f"max_rate_hz and timeout_us must be positive and max_clients >= 1, got "
                f"{self.max_rate_hz}, {self.timeout_us}, {self.max_clients}"
            )


@dataclass
class _Client:
    address: Address
    peer: bool
    tokens: float
    last_us: int | None = None
    refilled_us: int | None = None
    identities: dict[Identity, int] = field(default_factory=dict)
    counts: ClientCounts = field(default_factory=ClientCounts)
    last_error: str = ""


class MavlinkRouter:
    """The clients of the endpoint and the routes between them and the vehicle (module docstring)."""

    def __init__(self, config: RouterConfig) -> None:
        self.config = config
        self._clients: dict[Address, _Client] = {
            address: _Client(address, peer=True, tokens=config.max_rate_hz) for address in config.peers
        }
        self.refused = 0
        self.forgotten = 0
        self.not_allowed = 0
        self.last_not_allowed = ""

    def allows(self, host: str) -> bool:
        """Whether a new address at ``host`` (an IP address, as a socket gives it) may be a client:
        loopback, or in an allowed network (an IPv4 address mapped into IPv6 counts as itself)."""
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            return False
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        return ip.is_loopback or any(ip in network for network in self.config.allowed)

    def knows(self, address: Address) -> bool:
        return address in self._clients

    def admit(self, address: Address, now_us: int) -> Admission:
        """Whether a datagram from ``address`` at ``now_us`` is read: a new client is made, its rate
        checked, its silence ended."""
        client = self._clients.get(address)
        if client is None:
            if not self.allows(address[0]):
                self.not_allowed += 1
                self.last_not_allowed = f"{address[0]}:{address[1]}"
                return Admission.NOT_ALLOWED
            if self._others() >= self.config.max_clients:
                self.refused += 1
                return Admission.REFUSED
            client = self._clients[address] = _Client(address, peer=False, tokens=self.config.max_rate_hz)
        self._refill(client, now_us)
        client.last_us = now_us
        if client.tokens < 1.0:
            client.counts.flooded += 1
            return Admission.FLOODED
        client.tokens -= 1.0
        client.counts.received += 1
        return Admission.ACCEPTED

    def malformed(self, address: Address, count: int, reason: str) -> None:
        """``count`` packets of a datagram ``address`` sent did not decode, the first for ``reason``."""
        client = self._clients.get(address)
        if client is not None and count > 0:
            client.counts.malformed += count
            client.last_error = reason

    def from_client(self, address: Address, routing: Routing, now_us: int) -> bool:
        """Whether a message a client sent goes to the vehicle; the client is seen with its source."""
        client = self._clients.get(address)
        if client is None:
            return False
        client.counts.messages += 1
        if routing.source[0] == self.config.vehicle_system_id:
            client.counts.ignored += 1
            return False
        client.identities[routing.source] = now_us
        if routing.target_system in (0, self.config.vehicle_system_id):
            client.counts.forwarded += 1
            return True
        client.counts.ignored += 1
        return False

    def to_clients(self, routing: Routing, now_us: int) -> list[Address]:
        """The clients one of the vehicle's messages goes to (each counts it as sent)."""
        if routing.broadcast:
            chosen = [c for c in self._clients.values() if c.peer or c.counts.messages > 0]
        else:
            assert routing.target is not None  # not broadcast: targeted
            chosen = [c for c in self._clients.values() if self._seen_with(c, routing.target, now_us)]
        for client in chosen:
            client.counts.sent += 1
        return [client.address for client in chosen]

    def expire(self, now_us: int) -> list[Address]:
        """Forget the clients and the identities silent for ``timeout_us``; returns the clients forgotten."""
        limit = now_us - self.config.timeout_us
        forgotten = []
        for address, client in list(self._clients.items()):
            client.identities = {i: t for i, t in client.identities.items() if t > limit}
            if not client.peer and client.last_us is not None and client.last_us <= limit:
                del self._clients[address]
                forgotten.append(address)
        self.forgotten += len(forgotten)
        return forgotten

    def status(self, now_us: int) -> RouterStatus:
        return RouterStatus(
            clients=tuple(
                ClientStatus(
                    address=f"{c.address[0]}:{c.address[1]}",
                    peer=c.peer,
                    identities=tuple(sorted(c.identities)),
                    silent_s=None if c.last_us is None else round((now_us - c.last_us) / 1e6, 3),
                    counts=replace(c.counts),
                    last_error=c.last_error,
                )
                for c in self._clients.values()
            ),
            refused=self.refused,
            forgotten=self.forgotten,
            not_allowed=self.not_allowed,
            last_not_allowed=self.last_not_allowed,
        )

    def _others(self) -> int:
        return sum(1 for c in self._clients.values() if not c.peer)

    def _refill(self, client: _Client, now_us: int) -> None:
        if client.refilled_us is not None and now_us > client.refilled_us:
            earned = (now_us - client.refilled_us) * self.config.max_rate_hz / 1e6
            client.tokens = min(self.config.max_rate_hz, client.tokens + earned)
        if client.refilled_us is None or now_us > client.refilled_us:
            client.refilled_us = now_us

    def _seen_with(self, client: _Client, target: Identity, now_us: int) -> bool:
        limit = now_us - self.config.timeout_us
        system, component = target
        return any(
            seen > limit and s == system and (component == 0 or c == component)
            for (s, c), seen in client.identities.items()
        )
