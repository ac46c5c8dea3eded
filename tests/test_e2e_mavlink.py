"""End to end, real processes: MAVLink clients on the ground's MAVLink endpoint. A pymavlink client
where the API clients listen (MAVSDK's 14540) hears the vehicle's HEARTBEAT and arms it; two clients
at once, one listening, one writing first (as MAVProxy's ``udpout``), each hear the vehicle and the
acks of their own commands alone, not each other's nor the ground's own; 10,000 junk datagrams at the
endpoint while hovering are counted and dropped, and the vehicle hovers on, the flow at 10 Hz, the
clients served. The system's endpoint and its peers are on ports of the test's own
(:func:`tests.e2e_system.mavlink_endpoints`)."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import pytest

from protocol.mavlink import ofnav as mavlink
from protocol.runtime.operator_requests import Disarm
from tests.e2e_system import Event, System
from tests.mavlink_client import API_CLIENT, PROXY_CLIENT
from tests.mavlink_client import MavlinkClient as Client

pytestmark = pytest.mark.e2e

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
JUNK_DATAGRAMS = 10_000


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("mavlink")) as running:
        yield running


def pumping(clients: Sequence[Client], done: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Read the clients until ``done()``; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        for client in clients:
            client.pump()
        if done():
            return
        assert time.monotonic() < deadline, f"{what} within {timeout_s} s"
        time.sleep(0.02)


def wait_mode(system: System, mode: str, after_ns: int, clients: Sequence[Client]) -> Event:
    """The onboard's change into ``mode`` after ``after_ns``, reading the clients meanwhile."""
    pumping(clients, lambda: bool(system.events("onboard", "mode", after_ns, mode=mode)), 15.0, f"no {mode}")
    return system.events("onboard", "mode", after_ns, mode=mode)[0]


def hears_the_vehicle(clients: Sequence[Client], after_ns: int = 0) -> None:
    pumping(
        clients, lambda: all(c.vehicle_heartbeats(after_ns) for c in clients), 10.0, "no vehicle heartbeat"
    )


def mavlink_client(status: Event, address: tuple[str, int]) -> dict[str, Any]:
    """The endpoint's counts of the client at ``address`` in a ground ``status`` event."""
    wanted = f"{address[0]}:{address[1]}"
    found = [c for c in status["mavlink"]["router"]["clients"] if c["address"] == wanted]
    assert found, f"the endpoint does not know {wanted}: {status['mavlink']}"
    counts: dict[str, Any] = found[0]["counts"]
    return counts


def test_a_client_where_api_clients_listen_hears_the_vehicle_and_arms_it(system: System) -> None:
    ready = system.last_logged("ground", "ready")
    assert ready["mavlink"]["api_peer"] == system.config.mavlink.api_peer
    client = Client.api(system)
    try:
        hears_the_vehicle([client])
        heartbeat = client.vehicle_heartbeats()[0]
        assert heartbeat.type == mavlink.MAV_TYPE_QUADROTOR and heartbeat.get_srcComponent() == 1
        start = time.monotonic_ns()
        client.arm(True)
        wait_mode(system, "IDLE", start, [client])
        pumping([client], lambda: bool(client.acks()), 5.0, "no COMMAND_ACK")
        assert client.acks() == [(ARM, ACCEPTED, *API_CLIENT)]
        client.arm(False)
        wait_mode(system, "DISARMED", start, [client])
    finally:
        client.close()


def test_two_clients_at_once_each_hear_the_vehicle_and_their_own_acks_alone(system: System) -> None:
    a, b = Client.api(system), Client.proxy(system)
    both = [a, b]
    try:
        hears_the_vehicle(both)
        start = time.monotonic_ns()
        a.arm(True)
        wait_mode(system, "IDLE", start, both)
        # The ground's own operator disarms: its ack is the ground's, for neither client.
        system.ctl.command(Disarm())
        after_ground = wait_mode(system, "DISARMED", start, both)["mono_ns"]
        b.arm(True)
        wait_mode(system, "IDLE", after_ground, both)
        a.arm(False)
        wait_mode(system, "DISARMED", after_ground, both)
        pumping(both, lambda: len(a.acks()) >= 2 and len(b.acks()) >= 1, 5.0, "the clients' acks")
        last = time.monotonic_ns()
        hears_the_vehicle(both, last)  # a heartbeat after the last ack: nothing more is on its way
        assert a.acks() == [(ARM, ACCEPTED, *API_CLIENT), (ARM, ACCEPTED, *API_CLIENT)]
        assert b.acks() == [(ARM, ACCEPTED, *PROXY_CLIENT)]
    finally:
        a.close()
        b.close()


def test_ten_thousand_junk_datagrams_while_hovering_are_counted_and_the_vehicle_hovers_on(
    system: System,
) -> None:
    system.take_off(1.5)
    listener = Client.api(system)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(11)
    try:
        hears_the_vehicle([listener])
        start = time.monotonic_ns()
        target = system.mavlink_address("listen")
        for burst in range(JUNK_DATAGRAMS // 100):
            for _ in range(100):
                junk.sendto(rng.bytes(int(rng.integers(1, 400))), target)
            if burst % 10 == 9:
                listener.pump()
                time.sleep(0.01)  # the test's own pace; the endpoint's rate limit does the rest
        flood_ended = time.monotonic_ns()
        pumping([listener], lambda: time.monotonic_ns() - flood_ended > 3e9, 5.0, "the wait")
        status = system.wait_status("ground", lambda e: True, 5.0, time.monotonic_ns())
        counts = mavlink_client(status, ("127.0.0.1", junk.getsockname()[1]))
        # What reached the endpoint (the kernel drops what overflows the socket's buffer before it is
        # read) is counted, as malformed or flooded; nothing of it went to the vehicle.
        seen = counts["received"] + counts["flooded"]
        assert JUNK_DATAGRAMS * 0.9 <= seen <= JUNK_DATAGRAMS, counts
        assert counts["flooded"] > 0 and counts["malformed"] >= counts["received"] > 0
        assert counts["messages"] == 0 and counts["forwarded"] == 0
        # An address that sent junk alone gets none of the vehicle's messages.
        assert counts["sent"] == 0
        # The vehicle hovers on: no mode change, no link loss, the flow at 10 Hz, the client served.
        assert system.events("onboard", "mode", after_mono_ns=start) == []
        assert system.events("onboard", "uplink_lost", after_mono_ns=start) == []
        assert status["flow"]["rate_hz"] >= 9.0
        assert system.ctl.ground_status().vehicle.mode == "HOVER"
        assert listener.vehicle_heartbeats(flood_ended), "the listening client heard nothing after the flood"
    finally:
        junk.close()
        listener.close()
    system.land()
