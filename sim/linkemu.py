"""``python -m sim.linkemu``: the link emulator, a UDP relay on the radio path.

The ground's radio session connects to the emulator (``links.radio.relay_listen``); the emulator relays
each datagram to the onboard's radio endpoint (``links.radio.connect``) and back, from one upstream
socket per ground-side peer, so that the onboard sees each ground session as its own. The Zenoh
sessions run end to end through it; the emulator sees only datagrams, as a radio would. Each datagram
meets the radio fault model (:class:`sim.link.LinkEmulator`, the core the lockstep runner uses):
loss, latency, jitter, bandwidth and outage, each direction (``uplink`` ground -> onboard,
``downlink`` onboard -> ground) on its own.

Control: JSON requests on ``ofnav/<vehicle>/linkemu/control`` over the control link (``ofnav link cut |
restore | loss PCT | delay MS | status``, or the GCS), read as
:class:`protocol.runtime.link_requests.LinkRequest`; every reply is the
:class:`protocol.runtime.link_requests.LinkStatus`, which is also published every second on
``ofnav/<vehicle>/linkemu/status``.

Logged: ``link_settings`` (every change), ``dropped`` (per direction and period: datagrams dropped by
the outage, by random loss, and those the network refused, e.g. an interface down), ``client``
(a ground-side peer appears or is forgotten), ``status``.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import os
import queue
import selectors
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from protocol.runtime.config import ConfigError, DirectionSection, OfnavConfig, endpoint_host_port
from protocol.runtime.control import ControlServer, encode, linkemu_control_key, linkemu_status_key
from protocol.runtime.json_dataclass import to_json
from protocol.runtime.link_requests import (
    DirectionStatus,
    LinkDirection,
    LinkOp,
    LinkRequest,
    LinkSettings,
    LinkStatus,
    RelayStatus,
    parse_link_request,
)
from protocol.runtime.process import ProcessError, RealtimeProcess, fail, load_or_fail, parse_process_args
from protocol.runtime.realtime import install_stop_signals
from protocol.runtime.token import control_token
from sim.link import LinkEmulator

UPLINK = LinkDirection.UPLINK.value
DOWNLINK = LinkDirection.DOWNLINK.value
DIRECTIONS = (UPLINK, DOWNLINK)
#: The relay's names for the directions are their own.
ROUTES = {direction: direction.value for direction in LinkDirection}
_MAX_DATAGRAM = 65_535


def direction_settings(section: DirectionSection) -> LinkSettings:
    """A direction's initial settings from the configuration (``linkemu.uplink``, ``linkemu.downlink``)."""
    return LinkSettings(
        cut=section.cut,
        loss_pct=section.loss_pct,
        latency_ms=section.latency_ms,
        jitter_ms=section.jitter_ms,
        bandwidth_bps=section.bandwidth_bps or None,
    )


@dataclass
class _Client:
    address: tuple[str, int]
    upstream: socket.socket
    last_seen_s: float
    datagrams: int = 0


@dataclass
class RelayCounters:
    """What the relay did besides what the fault model decided.

    Attributes:
        unreachable: datagrams the network refused to send, per direction (e.g. an interface down).
        refused_clients: datagrams from ground-side peers beyond ``max_clients``.
        clients_seen: ground-side peers relayed since the start.
    """

    unreachable_uplink: int = 0
    unreachable_downlink: int = 0
    refused_clients: int = 0
    clients_seen: int = 0


class RadioRelay:
    """The relay: sockets, the fault model and the queue of datagrams being delayed.

    Args:
        listen: (host, port) the ground connects to.
        upstream: (host, port) of the onboard's radio endpoint.
        emulator: the fault model, with directions ``uplink`` and ``downlink``.
        max_clients, client_idle_s: ground-side peers relayed at once, and how long one may be silent.
        on_client: ``on_client(address, appeared)`` when a peer appears or is forgotten.
    """

    def __init__(
        self,
        listen: tuple[str, int],
        upstream: tuple[str, int],
        emulator: LinkEmulator,
        *,
        max_clients: int = 16,
        client_idle_s: float = 30.0,
        on_client: Callable[[tuple[str, int], bool], None] | None = None,
    ) -> None:
        self.emulator = emulator
        self.upstream_address = upstream
        self.max_clients = max_clients
        self.client_idle_s = client_idle_s
        self._on_client = on_client or (lambda address, appeared: None)
        family = socket.AF_INET6 if ":" in listen[0] else socket.AF_INET
        self.front = socket.socket(family, socket.SOCK_DGRAM)
        self.front.bind(listen)
        self.front.setblocking(False)
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.front, selectors.EVENT_READ, None)
        self.clients: dict[tuple[str, int], _Client] = {}
        self._by_socket: dict[socket.socket, _Client] = {}
        self._queue: list[tuple[int, int, str, socket.socket, bytes, tuple[str, int] | None]] = []
        self._seq = itertools.count()
        self.counters = RelayCounters()

    @property
    def address(self) -> tuple[str, int]:
        address: tuple[str, int] = self.front.getsockname()[:2]  # typeshed types socket addresses as Any
        return address

    def _client(self, address: tuple[str, int], now_s: float) -> _Client | None:
        client = self.clients.get(address)
        if client is not None:
            client.last_seen_s = now_s
            return client
        if len(self.clients) >= self.max_clients:
            self.counters.refused_clients += 1
            return None
        family = socket.AF_INET6 if ":" in self.upstream_address[0] else socket.AF_INET
        upstream = socket.socket(family, socket.SOCK_DGRAM)
        upstream.setblocking(False)
        # Connected: the kernel passes only the onboard's datagrams to this socket.
        # Unreachable now (an interface down)? Then the sends fail, and are counted.
        with contextlib.suppress(OSError):
            upstream.connect(self.upstream_address)
        client = _Client(address, upstream, now_s)
        self.clients[address] = client
        self._by_socket[upstream] = client
        self.selector.register(upstream, selectors.EVENT_READ, client)
        self.counters.clients_seen += 1
        self._on_client(address, True)
        return client

    def forget_idle(self, now_s: float) -> None:
        for address, client in list(self.clients.items()):
            if now_s - client.last_seen_s > self.client_idle_s:
                self._drop_client(client)
                self._on_client(address, False)

    def _drop_client(self, client: _Client) -> None:
        self.selector.unregister(client.upstream)
        client.upstream.close()
        del self._by_socket[client.upstream]
        del self.clients[client.address]
        self._queue = [item for item in self._queue if item[3] is not client.upstream]
        heapq.heapify(self._queue)

    def handle_readable(self, sock: socket.socket, now_us: int, now_s: float) -> None:
        """Read every datagram waiting on ``sock`` and pass each to the fault model."""
        while True:
            try:
                data, address = sock.recvfrom(_MAX_DATAGRAM)
            except BlockingIOError:
                return
            except OSError:
                # An ICMP error (the onboard's port closed, for a while) reported on this socket.
                if sock is not self.front:
                    self.counters.unreachable_uplink += 1
                return
            if sock is self.front:
                client = self._client(address[:2], now_s)
                if client is None:
                    continue
                client.datagrams += 1
                self._schedule(UPLINK, client.upstream, data, None, now_us)
            else:
                client = self._by_socket.get(sock)
                if client is not None:
                    client.last_seen_s = now_s
                    self._schedule(DOWNLINK, self.front, data, client.address, now_us)

    def _schedule(
        self, direction: str, sock: socket.socket, data: bytes, to: tuple[str, int] | None, now_us: int
    ) -> None:
        due = self.emulator.delivery_time_us(direction, data, now_us)
        if due is None:
            return
        if due <= now_us and not self._queue:
            self._send(direction, sock, data, to)
        else:
            heapq.heappush(self._queue, (due, next(self._seq), direction, sock, data, to))

    def _send(self, direction: str, sock: socket.socket, data: bytes, to: tuple[str, int] | None) -> None:
        try:
            if to is None:
                sock.send(data)
            else:
                sock.sendto(data, to)
        except OSError:
            if direction == UPLINK:
                self.counters.unreachable_uplink += 1
            else:
                self.counters.unreachable_downlink += 1

    def send_due(self, now_us: int) -> None:
        while self._queue and self._queue[0][0] <= now_us:
            _, _, direction, sock, data, to = heapq.heappop(self._queue)
            self._send(direction, sock, data, to)

    def next_due_us(self) -> int | None:
        return self._queue[0][0] if self._queue else None

    def close(self) -> None:
        for client in list(self.clients.values()):
            self._drop_client(client)
        self.selector.unregister(self.front)
        self.front.close()
        self.selector.close()


class LinkEmulatorControl:
    """The control requests, applied to the fault model (on the emulator's loop thread)."""

    def __init__(self, relay: RadioRelay, log: Callable[..., None]) -> None:
        self.relay = relay
        self.emulator = relay.emulator
        self._log = log

    def handle(self, request: LinkRequest) -> LinkStatus:
        """Carry out ``request`` (RequestError for a bad value: nothing changes); the reply is the status."""
        if request.op is LinkOp.STATUS:
            return self.status()
        self.emulator.apply(request)
        self._log(
            "link_settings",
            op=request.op.value,
            direction=None if request.direction is None else request.direction.value,
            **{d: asdict(self.emulator.settings(d)) for d in DIRECTIONS},
        )
        return self.status()

    def status(self) -> LinkStatus:
        return LinkStatus(
            directions={
                d: DirectionStatus(self.emulator.settings(d), replace(self.emulator.counters(d)))
                for d in DIRECTIONS
            },
            relay=RelayStatus(**asdict(self.relay.counters), clients=len(self.relay.clients)),
            clients={f"{c.address[0]}:{c.address[1]}": c.datagrams for c in self.relay.clients.values()},
            listen=self.relay.address,
            upstream=self.relay.upstream_address,
        )


class DropLog:
    """Logs the drops of each direction over each period (counts, not one line per datagram)."""

    def __init__(self, relay: RadioRelay, log: Callable[..., None]) -> None:
        self.relay = relay
        self._log = log
        self._last = self._snapshot()

    def _snapshot(self) -> dict[str, tuple[int, int, int, int]]:
        c = self.relay.counters
        unreachable = {UPLINK: c.unreachable_uplink, DOWNLINK: c.unreachable_downlink}
        out = {}
        for d in DIRECTIONS:
            k = self.relay.emulator.counters(d)
            out[d] = (k.dropped_cut, k.dropped_loss, unreachable[d], k.passed)
        return out

    def flush(self) -> None:
        now = self._snapshot()
        for d in DIRECTIONS:
            cut, loss, unreachable, passed = (a - b for a, b in zip(now[d], self._last[d], strict=True))
            if cut or loss or unreachable:
                self._log(
                    "dropped", direction=d, outage=cut, loss=loss, unreachable=unreachable, passed=passed
                )
        self._last = now


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_process_args("sim.linkemu", argv, "The radio link emulator: a UDP relay with faults.")
    config = load_or_fail("linkemu", args.config)
    process = RealtimeProcess("linkemu", config)
    try:
        return run(process, config, args.duration)
    except ProcessError as error:
        process.close()
        fail("linkemu", str(error), process.log)


def run(process: RealtimeProcess, config: OfnavConfig, duration_s: float | None) -> int:
    log = process.log.event
    emulator = LinkEmulator(np.random.default_rng(config.linkemu.seed), ROUTES)
    emulator.configure(UPLINK, **asdict(direction_settings(config.linkemu.uplink)))
    emulator.configure(DOWNLINK, **asdict(direction_settings(config.linkemu.downlink)))
    radio = config.links.radio
    try:
        relay = RadioRelay(
            endpoint_host_port(radio.relay_listen),
            endpoint_host_port(radio.connect),
            emulator,
            max_clients=config.linkemu.max_clients,
            client_idle_s=config.linkemu.client_idle_s,
            on_client=lambda address, appeared: log(
                "client", address=f"{address[0]}:{address[1]}", state="new" if appeared else "forgotten"
            ),
        )
    except OSError as error:
        raise ProcessError(f"links.radio.relay_listen {radio.relay_listen}: cannot bind: {error}") from None
    requests: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
    wake_read, wake_write = socket.socketpair()
    wake_read.setblocking(False)
    relay.selector.register(wake_read, selectors.EVENT_READ, "wake")

    def enqueue(key: str, function: Callable[[], None]) -> None:
        requests.put(function)
        with contextlib.suppress(OSError):
            wake_write.send(b"\0")

    control = LinkEmulatorControl(relay, log)
    try:
        token = control_token(config, "linkemu_control")
    except ConfigError as error:
        raise ProcessError(str(error)) from None
    session = process.open_session("linkemu_control", listen=[config.links.linkemu_control.listen])
    server = ControlServer(
        session,
        linkemu_control_key(process.topics),
        parse_link_request,
        control.handle,
        enqueue,
        accept_puts=True,
        token=token,
    )
    status_publisher = session.declare_publisher(linkemu_status_key(process.topics))
    drops = DropLog(relay, log)
    stopping = False

    def stop() -> None:
        nonlocal stopping
        stopping = True

    restore = install_stop_signals(stop)
    clock = process.clock
    started = time.monotonic()
    drop_period = config.linkemu.drop_log_period_s
    next_drop_log = started + drop_period
    next_status = started + config.realtime.status_period_s
    log(
        "ready",
        pid=os.getpid(),
        listen=radio.relay_listen,
        upstream=radio.connect,
        uplink=asdict(emulator.settings(UPLINK)),
        downlink=asdict(emulator.settings(DOWNLINK)),
    )
    try:
        while not stopping:
            now_s = time.monotonic()
            if duration_s is not None and now_s - started >= duration_s:
                break
            timeout = min(next_drop_log, next_status) - now_s
            due = relay.next_due_us()
            if due is not None:
                timeout = min(timeout, (due - clock.now_us()) / 1e6)
            for key, _ in relay.selector.select(max(0.0, min(timeout, 0.05))):
                if key.data == "wake":
                    try:
                        while wake_read.recv(4096):
                            pass
                    except BlockingIOError:
                        pass
                    continue
                assert isinstance(key.fileobj, socket.socket), "the relay registers sockets only"
                relay.handle_readable(key.fileobj, clock.now_us(), time.monotonic())
            while True:
                try:
                    requests.get_nowait()()
                except queue.Empty:
                    break
            relay.send_due(clock.now_us())
            now_s = time.monotonic()
            if now_s >= next_drop_log:
                drops.flush()
                next_drop_log += drop_period
            if now_s >= next_status:
                relay.forget_idle(now_s)
                status = to_json(control.status())
                log(
                    "status",
                    **status,
                    control=server.counts(),
                    cpu_s=round(time.process_time(), 3),
                    links=process.links_up(),
                )
                with contextlib.suppress(Exception):
                    status_publisher.put(encode(status | {"control": server.counts()}))
                next_status += config.realtime.status_period_s
    finally:
        restore()
        drops.flush()
        log("stopped", **to_json(control.status()), cpu_s=round(time.process_time(), 3))
        relay.close()
        wake_read.close()
        wake_write.close()
        process.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
