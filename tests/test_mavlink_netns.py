"""The MAVLink endpoint's allowlist on real sockets with real addresses other than loopback: the
endpoint listens on a veth of this machine, two clients write to it from a network namespace of this
test's own (addresses 10.214.x.2 and .3 of a /29 that exists only between the two ends of the veth).
The allowed one is a client and hears the vehicle; the other is counted as not allowed, never becomes
a client and is sent nothing. Needs root and iproute2 (skipped without root)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from ground.mavlink_endpoint import EndpointSettings, MavlinkEndpoint
from ground.mavlink_router import RouterConfig
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.config import parse_networks
from protocol.runtime.realtime import Inbox
from tests.netns import ip
from tests.test_mavlink_endpoint import vehicle_heartbeat

if os.geteuid() != 0:
    pytest.skip("network namespaces need root", allow_module_level=True)

#: The clients, in the namespace: each sends one HEARTBEAT, says so, waits for "go", then reports
#: what each socket holds (the allowed one waits for the vehicle's heartbeat; the other is read
#: without waiting, after it: the endpoint sends to everyone it sends to before "go").
CLIENTS = r"""
import socket, sys
host, port, allowed_ip, other_ip = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
packet = bytes.fromhex(sys.argv[5])
allowed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); allowed.bind((allowed_ip, 0))
other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); other.bind((other_ip, 0))
allowed.sendto(packet, (host, port)); other.sendto(packet, (host, port))
print("sent", allowed.getsockname()[1], other.getsockname()[1], flush=True)
sys.stdin.readline()
allowed.settimeout(10.0)
data = allowed.recv(65535)
other.setblocking(False)
try:
    extra = other.recv(65535)
except BlockingIOError:
    extra = b""
print("allowed", len(data), "other", len(extra), flush=True)
"""


@dataclass(frozen=True)
class Namespace:
    name: str
    host_ip: str
    allowed_ip: str
    other_ip: str


@pytest.fixture
def namespace() -> Iterator[Namespace]:
    n = os.getpid() % 100_000
    subnet = f"10.214.{os.getpid() % 250}"
    ns = Namespace(f"ofnav-acl-{n}", f"{subnet}.1", f"{subnet}.2", f"{subnet}.3")
    host_if, ns_if = f"ofa{n}h", f"ofa{n}n"
    steps = [
        ("netns", "add", ns.name),
        ("link", "add", host_if, "type", "veth", "peer", "name", ns_if),
        ("link", "set", ns_if, "netns", ns.name),
        ("addr", "add", f"{ns.host_ip}/29", "dev", host_if),
        ("link", "set", host_if, "up"),
        ("netns", "exec", ns.name, "ip", "addr", "add", f"{ns.allowed_ip}/29", "dev", ns_if),
        ("netns", "exec", ns.name, "ip", "addr", "add", f"{ns.other_ip}/29", "dev", ns_if),
        ("netns", "exec", ns.name, "ip", "link", "set", ns_if, "up"),
    ]
    try:
        for step in steps:
            ip(*step)
    except (RuntimeError, FileNotFoundError) as error:
        _cleanup(ns.name, host_if)
        pytest.fail(f"cannot make the clients' network namespace (needs iproute2): {error}")
    try:
        yield ns
    finally:
        _cleanup(ns.name, host_if)


def _cleanup(name: str, host_if: str) -> None:
    for args in (("link", "del", host_if), ("netns", "del", name)):
        subprocess.run(["ip", *args], capture_output=True, check=False)


def test_a_client_not_allowed_is_counted_and_never_answered(namespace: Namespace) -> None:
    settings = EndpointSettings(
        (namespace.host_ip, 0),
        RouterConfig(vehicle_system_id=1, allowed=parse_networks(namespace.allowed_ip)),
    )
    endpoint = MavlinkEndpoint(settings, Inbox(), lambda message: None)
    endpoint.start()
    gcs = MavlinkCodec(255, 190)
    packet = gcs.encode(
        mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    )
    clients = subprocess.Popen(
        ["ip", "netns", "exec", namespace.name, sys.executable, "-c", CLIENTS, namespace.host_ip,
         str(endpoint.address[1]), namespace.allowed_ip, namespace.other_ip, packet.hex()],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert clients.stdout is not None and clients.stdin is not None
        sent, allowed_port, other_port = clients.stdout.readline().split()
        assert sent == "sent"
        allowed, other = f"{namespace.allowed_ip}:{allowed_port}", f"{namespace.other_ip}:{other_port}"
        deadline = time.monotonic() + 10.0
        status = endpoint.status().router
        while status.not_allowed < 1 or not any(c.counts.messages for c in status.clients):
            assert time.monotonic() < deadline, f"the endpoint did not take both datagrams: {status}"
            time.sleep(0.01)
            status = endpoint.status().router
        assert status.not_allowed == 1 and status.last_not_allowed == other
        assert [c.address for c in status.clients] == [allowed]
        vehicle = MavlinkCodec(1, mavlink.MAV_COMP_ID_AUTOPILOT1)
        heartbeat = vehicle.encode(vehicle_heartbeat())
        message = MavlinkCodec(255, 190).decode(heartbeat)
        assert message is not None
        endpoint.from_vehicle(message)
        clients.stdin.write("go\n")
        clients.stdin.flush()
        report = clients.stdout.readline().split()
        assert clients.wait(timeout=15.0) == 0
    finally:
        if clients.poll() is None:
            clients.kill()
        endpoint.stop()
    assert report == ["allowed", str(len(heartbeat)), "other", "0"]  # the heartbeat; to the other, nothing
    assert [c.counts.sent for c in endpoint.status().router.clients] == [1]
