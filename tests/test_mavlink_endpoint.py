"""The ground's MAVLink endpoint on real UDP sockets (loopback, ephemeral ports), in front of a ground
node whose runner is the real-time runner and whose radio is in memory: pymavlink clients see the
vehicle, their commands reach the radio re-signed with their own identity, each gets the acks of its
own commands and not another's; junk and floods are counted and cost the runner nothing; a stalled
runner cannot be buried under a client's messages."""

from __future__ import annotations

import queue
import socket
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any, TypeVar

import numpy as np
import pytest
from pymavlink import mavutil

from ground.mavlink_endpoint import DRAIN_BATCH, MAVLINK_CLIENTS, EndpointSettings, MavlinkEndpoint
from ground.mavlink_router import ClientStatus, RouterConfig
from ground.node import GCS_COMPONENT_ID, GCS_SYSTEM_ID, GroundConfig, GroundNode
from ground.operator.operator import OperatorConfig
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.bus import Callback
from protocol.runtime.clock import WallClock
from protocol.runtime.config import load_config
from protocol.runtime.operator_requests import Arm
from protocol.runtime.realtime import Delivery, Inbox, RealTimeRunner, StrictClock
from protocol.topics import Link, Topics
from tests.udp_ports import free_udp_ports

KEY = bytes(range(32))
VEHICLE = (1, mavlink.MAV_COMP_ID_AUTOPILOT1)
API_CLIENT = (245, 190)  # MAVSDK's identity as a ground station
PROXY_CLIENT = (255, 230)  # MAVProxy's
T = TypeVar("T")


class Radio:
    """The radio between the ground node and a vehicle played by the test: what the vehicle sends
    reaches the node through the runner's inbox, as Zenoh's deliveries do; what the ground sends is
    decoded at once by the vehicle's signed codec (so a message here passed the signature check)."""

    def __init__(self, inbox: Inbox, topics: Topics) -> None:
        self.inbox = inbox
        self.topics = topics
        self._vehicle_tx = MavlinkCodec(*VEHICLE, signing_key=KEY)  # the test's thread
        self._vehicle_rx = MavlinkCodec(*VEHICLE, signing_key=KEY)  # the runner's thread
        self.heard: queue.Queue[mavlink.MAVLink_message] = queue.Queue()
        self._subscribers: dict[str, list[Callback]] = defaultdict(list)

    def publish(self, topic: str, payload: bytes) -> None:
        assert topic == self.topics.uplink, "the ground publishes on the uplink only"
        message = self._vehicle_rx.decode(payload)
        assert message is not None, (
            f"the vehicle refused what the ground sent: {self._vehicle_rx.stats.last_error}"
        )
        self.heard.put(message)

    def subscribe(self, topic: str, callback: Callback) -> None:
        self._subscribers[topic].append(callback)

    def vehicle_sends(self, message: mavlink.MAVLink_message) -> int:
        """The vehicle sends ``message`` down; returns its sequence number."""
        payload = self._vehicle_tx.encode(message)
        for callback in self._subscribers[self.topics.downlink]:
            self.inbox.put(Delivery(self.topics.downlink, callback, payload, time.monotonic_ns()))
        return payload[4]

    def vehicle_hears(
        self, kind: type[T], timeout_s: float = 5.0, source: tuple[int, int] | None = None
    ) -> T:
        """The next uplink message of ``kind`` (from ``source``), skipping the ground's heartbeats."""
        deadline = time.monotonic() + timeout_s
        while True:
            message = self.heard.get(timeout=max(0.0, deadline - time.monotonic()))
            identity = (message.get_srcSystem(), message.get_srcComponent())
            if isinstance(message, kind) and (source is None or identity == source):
                return message


class Rig:
    """A ground node run by the real-time runner on its own thread, its MAVLink endpoint on loopback."""

    def __init__(self, router: RouterConfig, queue_capacity: int = 512, run: bool = True) -> None:
        self.inbox = Inbox()
        self.clock = StrictClock(WallClock())
        topics = Topics("1")
        self.radio = Radio(self.inbox, topics)
        # The ground's own commands wait a minute for their ack: long enough to see one still waiting.
        config = GroundConfig(
            signing_key=KEY, flow_enabled=False, operator=OperatorConfig(retries=0, retry_s=60.0)
        )
        self.node = GroundNode(config, {Link.RADIO: self.radio}, self.clock, topics)
        self.events: list[tuple[str, dict[str, Any]]] = []
        settings = EndpointSettings(("127.0.0.1", 0), router, queue_capacity)
        self.endpoint = MavlinkEndpoint(
            settings, self.inbox, self.node.relay, on_event=lambda e, **f: self.events.append((e, f))
        )
        self.node.downlink_listeners.append(self.endpoint.from_vehicle)
        self.endpoint.start()
        self.runner = RealTimeRunner(self.node, self.clock, self.inbox)
        self._thread = threading.Thread(target=self.runner.run, daemon=True)
        if run:
            self._thread.start()

    @property
    def listen(self) -> str:
        return f"{self.endpoint.address[0]}:{self.endpoint.address[1]}"

    def on_runner(self, function: Callable[[], T], timeout_s: float = 5.0) -> T:
        """``function()`` run on the runner's thread, as the ground's control link runs a request."""
        results: queue.Queue[T] = queue.Queue()
        self.inbox.put(Delivery("test", lambda _: results.put(function()), None, time.monotonic_ns()))
        return results.get(timeout=timeout_s)

    def client(self, address: str, timeout_s: float = 5.0) -> ClientStatus:
        """The endpoint's figures of the client at ``host:port`` (waiting for it to be known)."""
        deadline = time.monotonic() + timeout_s
        while True:
            found = [c for c in self.endpoint.status().router.clients if c.address == address]
            if found:
                return found[0]
            assert time.monotonic() < deadline, f"the endpoint never knew {address}"
            time.sleep(0.01)

    def wait_counted(
        self, address: str, predicate: Callable[[ClientStatus], bool], timeout_s: float = 10.0
    ) -> ClientStatus:
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.client(address, timeout_s)
            if predicate(status):
                return status
            assert time.monotonic() < deadline, f"{address}: {status.counts}"
            time.sleep(0.01)

    def close(self) -> None:
        self.runner.stop()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.endpoint.stop()


def router_config(peers: tuple[tuple[str, int], ...] = (), **changes: Any) -> RouterConfig:
    return replace(RouterConfig(vehicle_system_id=1, peers=peers, max_rate_hz=500.0), **changes)


@pytest.fixture
def api_port() -> int:
    return free_udp_ports(1)[0]


@pytest.fixture
def rig(api_port: int) -> Iterator[Rig]:
    rig = Rig(router_config(peers=(("127.0.0.1", api_port),)))
    yield rig
    rig.close()


def vehicle_heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_STANDBY, 3
    )


def ack_to(command: int, client: tuple[int, int]) -> mavlink.MAVLink_command_ack_message:
    return mavlink.MAVLink_command_ack_message(command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, *client)


def until_heartbeat(connection: mavutil.mavfile, seq: int, timeout_s: float = 5.0) -> list[Any]:
    """What ``connection`` receives up to and including the vehicle's heartbeat number ``seq``."""
    received = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = connection.recv_match(blocking=True, timeout=0.2)
        if message is None:
            continue
        received.append(message)
        if message.get_type() == "HEARTBEAT" and message.get_srcSystem() == 1 and message.get_seq() == seq:
            return received
    raise AssertionError(
        f"no vehicle heartbeat {seq} within {timeout_s} s; got {[m.get_type() for m in received]}"
    )


def accounted_for(total: int) -> Callable[[ClientStatus], bool]:
    """Whether a client's datagrams, read or flooded, come to ``total``."""
    return lambda c: c.counts.received + c.counts.flooded == total


def forwarded(total: int) -> Callable[[ClientStatus], bool]:
    return lambda c: c.counts.forwarded == total


def acks_in(messages: list[Any]) -> list[tuple[int, int, int]]:
    return [
        (m.command, m.target_system, m.target_component) for m in messages if m.get_type() == "COMMAND_ACK"
    ]


def test_clients_see_the_vehicle_and_each_gets_the_acks_of_its_own_commands(rig: Rig, api_port: int) -> None:
    # An API client listening where the ground sends unasked (MAVSDK's udpin://:14540), and one that
    # writes first (MAVProxy's --master=udpout:...).
    api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api_port}", source_system=245, source_component=190)
    proxy = mavutil.mavlink_connection(f"udpout:{rig.listen}", source_system=255, source_component=230)
    try:
        proxy.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        proxy_address = f"127.0.0.1:{proxy.port.getsockname()[1]}"
        rig.client(proxy_address)
        assert rig.radio.vehicle_hears(mavlink.MAVLink_heartbeat_message, source=PROXY_CLIENT)

        seq = rig.radio.vehicle_sends(vehicle_heartbeat())
        for connection in (api, proxy):
            (heartbeat,) = [m for m in until_heartbeat(connection, seq) if m.get_type() == "HEARTBEAT"]
            assert (heartbeat.get_srcSystem(), heartbeat.get_srcComponent()) == VEHICLE
            assert heartbeat.type == mavlink.MAV_TYPE_QUADROTOR and not heartbeat.get_signed()

        # The ground's own panel arms; its command is pending until the vehicle answers the ground.
        rig.on_runner(lambda: rig.node.operator.dispatch(Arm(), rig.clock.now_us()))
        rig.radio.vehicle_hears(
            mavlink.MAVLink_command_long_message, source=(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        )

        arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        api.mav.command_long_send(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
        relayed = rig.radio.vehicle_hears(mavlink.MAVLink_command_long_message, source=API_CLIENT)
        # Re-signed by the ground (the vehicle's signed codec accepted it), the client's own identity kept.
        assert relayed.command == arm and relayed.param1 == 1 and relayed.target_system == 1
        land = mavlink.MAV_CMD_NAV_LAND
        proxy.mav.command_long_send(1, 1, land, 0, 0, 0, 0, 0, 0, 0, 0)
        assert (
            rig.radio.vehicle_hears(mavlink.MAVLink_command_long_message, source=PROXY_CLIENT).command == land
        )

        rig.radio.vehicle_sends(ack_to(arm, API_CLIENT))
        rig.radio.vehicle_sends(ack_to(land, PROXY_CLIENT))
        marker = rig.radio.vehicle_sends(vehicle_heartbeat())
        assert acks_in(until_heartbeat(api, marker)) == [(arm, *API_CLIENT)]
        assert acks_in(until_heartbeat(proxy, marker)) == [(land, *PROXY_CLIENT)]
        # The client's ack did not answer the panel's own ARM, still waiting for its ack.
        assert rig.on_runner(lambda: arm in rig.node.commander.pending)
        counts = rig.client(f"127.0.0.1:{api_port}").counts
        assert counts.forwarded == 1 and counts.malformed == 0 and counts.flooded == 0
    finally:
        api.close()
        proxy.close()
    assert ("mavlink_client", {"address": proxy_address, "state": "new"}) in rig.events


def test_junk_and_a_flood_are_counted_and_cost_the_runner_nothing() -> None:
    rig = Rig(router_config(max_rate_hz=50.0))
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = mavutil.mavlink_connection(f"udpout:{rig.listen}", source_system=250, source_component=1)
    rng = np.random.default_rng(3)
    try:
        junk.sendto(b"x", rig.endpoint.address)
        address = f"127.0.0.1:{junk.getsockname()[1]}"
        rig.wait_counted(address, accounted_for(1))
        sent = 1
        for _ in range(30):
            for _ in range(100):
                junk.sendto(rng.bytes(int(rng.integers(1, 300))), rig.endpoint.address)
            sent += 100
            # Paced, so that the kernel's buffer never overflows and every datagram is accounted for.
            rig.wait_counted(address, accounted_for(sent))
            # Meanwhile another client is heard, on a rate of its own.
            client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        status = rig.client(address).counts
        assert status.received + status.flooded == 3001
        # Each datagram read is junk, at least once (one may hold a packet-like start and then junk).
        assert status.flooded > 0 and status.malformed >= status.received
        assert status.messages == 0 and status.forwarded == 0
        heartbeats = [
            rig.radio.vehicle_hears(mavlink.MAVLink_heartbeat_message, source=(250, 1)) for _ in range(30)
        ]
        assert len(heartbeats) == 30
        # The runner was asked once per batch of the client's messages at most, never for junk.
        handled = rig.on_runner(lambda: rig.runner.topics[MAVLINK_CLIENTS].handled)
        assert 1 <= handled <= 30
    finally:
        junk.close()
        client.close()
        rig.close()


def test_a_stalled_runner_is_asked_once_and_the_client_s_surplus_is_dropped() -> None:
    rig = Rig(router_config(max_rate_hz=10_000.0), queue_capacity=100, run=False)
    client = mavutil.mavlink_connection(f"udpout:{rig.listen}", source_system=250, source_component=1)
    try:
        for start in range(0, 300, 50):
            for _ in range(50):
                client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            address = f"127.0.0.1:{client.port.getsockname()[1]}"
            rig.wait_counted(address, forwarded(start + 50))
        # 300 for the vehicle, 100 kept, one request in the runner's inbox whatever came after.
        assert rig.endpoint.queue_dropped == 200
        assert len(rig.inbox) == 1
        handed = []
        while (delivery := rig.inbox.get(0)) is not None:
            assert delivery.topic == MAVLINK_CLIENTS
            before = rig.radio.heard.qsize()
            delivery.callback(delivery.payload)
            handed.append(rig.radio.heard.qsize() - before)
        assert handed == [DRAIN_BATCH, 100 - DRAIN_BATCH]
    finally:
        client.close()
        rig.close()


def test_the_settings_come_from_the_configuration_and_a_port_in_use_is_refused() -> None:
    (port,) = free_udp_ports(1)
    section = load_config(
        environ={"OFNAV_MAVLINK_LISTEN": f"udp/127.0.0.1:{port}", "OFNAV_MAVLINK_GCS_PEER": ""},
        use_file=False,
    ).mavlink
    settings = EndpointSettings.from_config(section, vehicle_system_id=3)
    assert settings.listen == ("127.0.0.1", port)
    assert settings.router.peers == (("127.0.0.1", 14540),)
    assert settings.router.vehicle_system_id == 3 and settings.router.timeout_us == 10_000_000
    first = MavlinkEndpoint(settings, Inbox(), lambda m: None)
    try:
        assert first.endpoint == f"udp/127.0.0.1:{port}"
        with pytest.raises(OSError):
            MavlinkEndpoint(settings, Inbox(), lambda m: None)
    finally:
        first.stop()
