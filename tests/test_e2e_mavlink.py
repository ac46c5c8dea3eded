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
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from protocol.mavlink import ofnav as mavlink
from protocol.runtime.operator_requests import Disarm
from tests.e2e_system import Event, System

pytestmark = pytest.mark.e2e

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
API_CLIENT = (245, 190)  # MAVSDK's identity as a ground station
PROXY_CLIENT = (250, 1)
JUNK_DATAGRAMS = 10_000


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("mavlink")) as running:
        yield running


def api_client(system: System) -> Any:
    """A pymavlink client listening where the ground sends unasked (MAVSDK's ``udpin://:14540``)."""
    host, port = system.mavlink_address("api_peer")
    return mavutil.mavlink_connection(
        f"udpin:{host}:{port}", source_system=API_CLIENT[0], source_component=API_CLIENT[1]
    )


def proxy_client(system: System) -> Any:
    """A pymavlink client that writes first, as ``mavproxy.py --master=udpout:...`` does."""
    host, port = system.mavlink_address("listen")
    client = mavutil.mavlink_connection(
        f"udpout:{host}:{port}", source_system=PROXY_CLIENT[0], source_component=PROXY_CLIENT[1]
    )
    client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return client


def vehicle_heartbeat(client: Any, timeout_s: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = client.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if message is not None and message.get_srcSystem() == 1:
            return message
    raise AssertionError(f"no vehicle heartbeat within {timeout_s} s")


def arm_command(client: Any, arm: bool) -> None:
    client.mav.command_long_send(1, 1, ARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0)


def collect(client: Any, seconds: float) -> list[Any]:
    """Everything ``client`` receives for ``seconds``."""
    received = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        message = client.recv_match(blocking=True, timeout=0.1)
        if message is not None:
            received.append(message)
    return received


def acks(messages: list[Any]) -> list[tuple[int, int, int, int]]:
    return [
        (m.command, m.result, m.target_system, m.target_component)
        for m in messages
        if m.get_type() == "COMMAND_ACK"
    ]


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
    client = api_client(system)
    try:
        heartbeat = vehicle_heartbeat(client)
        assert heartbeat.type == mavlink.MAV_TYPE_QUADROTOR and heartbeat.get_srcComponent() == 1
        start = time.monotonic_ns()
        arm_command(client, True)
        system.wait_mode("IDLE", 10.0, start)
        assert (ARM, mavlink.MAV_RESULT_ACCEPTED, *API_CLIENT) in acks(collect(client, 1.0))
        arm_command(client, False)
        system.wait_mode("DISARMED", 10.0, start)
    finally:
        client.close()


def test_two_clients_at_once_each_hear_the_vehicle_and_their_own_acks_alone(system: System) -> None:
    a, b = api_client(system), proxy_client(system)
    try:
        vehicle_heartbeat(a)
        vehicle_heartbeat(b)
        start = time.monotonic_ns()
        arm_command(a, True)
        system.wait_mode("IDLE", 10.0, start)
        # The ground's own operator disarms: its ack is the ground's, for neither client.
        system.ctl.command(Disarm())
        after_ground = system.wait_mode("DISARMED", 10.0, start)["mono_ns"]
        arm_command(b, True)
        system.wait_mode("IDLE", 10.0, after_ground)
        arm_command(a, False)
        system.wait_mode("DISARMED", 10.0, after_ground)
        heard_a, heard_b = collect(a, 1.5), collect(b, 1.5)
        accepted = mavlink.MAV_RESULT_ACCEPTED
        assert acks(heard_a) == [(ARM, accepted, *API_CLIENT), (ARM, accepted, *API_CLIENT)]
        assert acks(heard_b) == [(ARM, accepted, *PROXY_CLIENT)]
        # Both kept hearing the vehicle meanwhile.
        for heard in (heard_a, heard_b):
            assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in heard)
    finally:
        a.close()
        b.close()


def test_ten_thousand_junk_datagrams_while_hovering_are_counted_and_the_vehicle_hovers_on(
    system: System,
) -> None:
    system.take_off(1.5)
    listener = api_client(system)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(11)
    try:
        vehicle_heartbeat(listener)
        start = time.monotonic_ns()
        target = system.mavlink_address("listen")
        for burst in range(JUNK_DATAGRAMS // 100):
            for _ in range(100):
                junk.sendto(rng.bytes(int(rng.integers(1, 400))), target)
            if burst % 10 == 9:
                time.sleep(0.01)  # the test's own pace; the endpoint's rate limit does the rest
        flood_ended = time.monotonic_ns()
        time.sleep(3.0)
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
        assert vehicle_heartbeat(listener, 3.0) is not None
        assert status["mono_ns"] > flood_ended
    finally:
        junk.close()
        listener.close()
    system.land()
