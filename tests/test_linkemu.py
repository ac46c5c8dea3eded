"""The link emulator's relay and control on loopback sockets, with the fault model's time given
explicitly (the relay's own clock is not read here)."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from protocol.runtime.json_dataclass import from_json, to_json
from protocol.runtime.link_requests import LinkRequest, LinkStatus, parse_link_request
from sim.link import LinkEmulator
from sim.linkemu import DOWNLINK, ROUTES, UPLINK, DropLog, LinkEmulatorControl, RadioRelay
from tests.udp_ports import free_udp_ports


def udp(host: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    s.settimeout(2.0)
    return s


#: The relay, the ground's socket connected to it, and the onboard's socket it relays to.
Rig = tuple[RadioRelay, socket.socket, socket.socket]


@pytest.fixture
def rig() -> Iterator[Rig]:
    onboard = udp()
    (port,) = free_udp_ports(1)
    relay = RadioRelay(
        ("127.0.0.1", port),
        onboard.getsockname(),
        LinkEmulator(np.random.default_rng(3), ROUTES),
        max_clients=2,
    )
    ground = udp()
    ground.connect(relay.address)
    try:
        yield relay, ground, onboard
    finally:
        relay.close()
        ground.close()
        onboard.close()


def pump(relay: RadioRelay, now_us: int, rounds: int = 20) -> None:
    """Handle what is waiting on the relay's sockets, then send what is due at ``now_us``."""
    for _ in range(rounds):
        ready = relay.selector.select(0.05)
        if not ready:
            break
        for key, _ in ready:
            assert isinstance(key.fileobj, socket.socket), "the relay registers its sockets"
            relay.handle_readable(key.fileobj, now_us, time.monotonic())
    relay.send_due(now_us)


def test_datagrams_go_both_ways_each_ground_peer_on_its_own_socket(rig: Rig) -> None:
    relay, ground, onboard = rig
    ground.send(b"up1")
    pump(relay, 0)
    data, upstream = onboard.recvfrom(100)
    assert data == b"up1"
    onboard.sendto(b"down1", upstream)
    pump(relay, 0)
    assert ground.recv(100) == b"down1"
    other = udp()
    other.sendto(b"up2", relay.address)
    pump(relay, 0)
    data, upstream2 = onboard.recvfrom(100)
    assert data == b"up2" and upstream2 != upstream
    other.close()
    assert len(relay.clients) == 2 and relay.counters.clients_seen == 2


def test_a_cut_drops_one_direction_and_a_delay_holds_datagrams(rig: Rig) -> None:
    relay, ground, onboard = rig
    ground.send(b"hello")
    pump(relay, 0)
    _, upstream = onboard.recvfrom(100)
    relay.emulator.cut(UPLINK)
    ground.send(b"lost")
    pump(relay, 1_000)
    onboard.sendto(b"still down", upstream)
    pump(relay, 1_000)
    assert ground.recv(100) == b"still down"
    assert relay.emulator.counters(UPLINK).dropped_cut == 1
    relay.emulator.restore(UPLINK)
    relay.emulator.configure(UPLINK, latency_ms=50.0)
    ground.send(b"late")
    pump(relay, 10_000)
    onboard.settimeout(0.2)
    with pytest.raises(TimeoutError):
        onboard.recvfrom(100)
    pump(relay, 60_000)
    assert onboard.recvfrom(100)[0] == b"late"


def test_peers_beyond_the_limit_are_refused_and_counted(rig: Rig) -> None:
    relay, _ground, _ = rig
    extra = [udp() for _ in range(3)]
    for s in extra:
        s.sendto(b"x", relay.address)
    pump(relay, 0)
    assert len(relay.clients) == 2 and relay.counters.refused_clients == 1
    relay.forget_idle(time.monotonic() + 3600)
    assert not relay.clients
    for s in extra:
        s.close()


def test_an_unreachable_onboard_is_counted_not_fatal(rig: Rig) -> None:
    relay, ground, onboard = rig
    onboard.close()  # nobody listens there any more: ICMP port unreachable
    for _ in range(3):
        ground.send(b"x")
        pump(relay, 0)
    assert relay.counters.unreachable_uplink >= 1


def test_control_requests(rig: Rig) -> None:
    relay, _, _ = rig
    logged: list[tuple[str, dict[str, Any]]] = []
    control = LinkEmulatorControl(relay, lambda event, **fields: logged.append((event, fields)))
    status = control.handle(parse_link_request({"op": "loss", "pct": 30, "direction": "up"}))
    assert status.directions[UPLINK].settings.loss_pct == 30.0
    assert status.directions[DOWNLINK].settings.loss_pct == 0.0
    control.handle(parse_link_request({"op": "delay", "ms": 20, "jitter_ms": 5}))
    control.handle(parse_link_request({"op": "cut"}))
    assert all(relay.emulator.settings(d).cut for d in (UPLINK, DOWNLINK))
    control.handle(parse_link_request({"op": "bandwidth", "bps": 0, "direction": "downlink"}))
    control.handle(parse_link_request({"op": "set", "direction": "uplink", "settings": {"cut": False}}))
    assert not relay.emulator.settings(UPLINK).cut and relay.emulator.settings(DOWNLINK).latency_ms == 20.0
    assert [e for e, _ in logged] == ["link_settings"] * 5
    status = control.handle(LinkRequest.status())
    assert status.relay.clients == 0
    # What travels is what the client reads back.
    assert from_json(LinkStatus, json.loads(json.dumps(to_json(status)))) == status


def test_drops_are_logged_as_counts_per_period(rig: Rig) -> None:
    relay, ground, _ = rig
    logged: list[dict[str, Any]] = []
    drops = DropLog(relay, lambda event, **fields: logged.append(fields))
    relay.emulator.cut(UPLINK)
    for _ in range(4):
        ground.send(b"x")
    pump(relay, 0)
    drops.flush()
    drops.flush()  # nothing new: nothing logged
    assert logged == [{"direction": UPLINK, "outage": 4, "loss": 0, "unreachable": 0, "passed": 0}]
