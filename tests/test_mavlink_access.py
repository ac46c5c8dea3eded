"""Who the ground's MAVLink endpoint answers: loopback, its peers and the allowed networks
(``mavlink.allowed_clients``), nobody else. The router's decision on source addresses that are not
loopback (as values: no datagram leaves this machine), and the endpoint on real loopback sockets,
where a client is still served as before."""

from __future__ import annotations

import ipaddress
from collections.abc import Iterator

import pytest
from pymavlink import mavutil

from ground.mavlink_endpoint import EndpointSettings
from ground.mavlink_router import Admission, MavlinkRouter, RouterConfig, Routing
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.config import ConfigError, load_config, parse_networks
from tests.test_mavlink_endpoint import Rig, router_config, until_heartbeat, vehicle_heartbeat

QGC = (255, 190)


def router(allowed: str = "", peers: tuple[tuple[str, int], ...] = ()) -> MavlinkRouter:
    return MavlinkRouter(RouterConfig(vehicle_system_id=1, peers=peers, allowed=parse_networks(allowed)))


#: Sources a router allowing "192.168.1.20, 10.0.0.7/24, fd00::/64" takes, and those it does not.
ALLOWED = (
    "127.0.0.1",
    "127.0.0.2",
    "::1",
    "192.168.1.20",
    "10.0.0.1",
    "10.0.0.255",
    "fd00::42",
    "::ffff:10.0.0.9",
)
NOT_ALLOWED = ("192.168.1.21", "10.0.1.1", "8.8.8.8", "fd00:0:0:1::1", "::ffff:192.168.1.21", "0.0.0.0")


def test_only_loopback_and_the_allowed_networks_become_clients() -> None:
    r = router("192.168.1.20, 10.0.0.7/24, fd00::/64")
    for host in ALLOWED:
        assert r.admit((host, 40_000), 0) is Admission.ACCEPTED, host
    for host in NOT_ALLOWED:
        assert r.admit((host, 40_000), 0) is Admission.NOT_ALLOWED, host
    status = r.status(0)
    assert status.not_allowed == len(NOT_ALLOWED) and status.last_not_allowed == "0.0.0.0:40000"
    assert sorted(c.address for c in status.clients) == sorted(f"{h}:40000" for h in ALLOWED)


def test_an_address_not_allowed_is_never_answered_nor_forwarded() -> None:
    r = router()
    stranger, local = ("192.168.1.30", 14550), ("127.0.0.1", 14551)
    for _ in range(3):
        assert r.admit(stranger, 0) is Admission.NOT_ALLOWED
    assert r.admit(local, 0) is Admission.ACCEPTED
    # Even were its messages read, nothing of the stranger's goes to the vehicle...
    assert not r.from_client(stranger, Routing(QGC, None), 0)
    assert r.from_client(local, Routing(QGC, None), 0)
    # ...and the vehicle's messages go to the loopback client alone, broadcast or targeted at QGC.
    assert r.to_clients(Routing((1, 1), None), 0) == [local]
    assert r.to_clients(Routing((1, 1), QGC), 0) == [local]
    assert not r.knows(stranger) and r.status(0).not_allowed == 3


def test_a_configured_peer_is_a_client_wherever_it_is() -> None:
    laptop = ("192.168.1.50", 14550)
    r = router(peers=(laptop,))
    assert r.admit(laptop, 0) is Admission.ACCEPTED
    assert r.admit(("192.168.1.50", 14551), 0) is Admission.NOT_ALLOWED  # the peer's address, not its host
    assert r.to_clients(Routing((1, 1), None), 0) == [laptop]


def test_the_allowed_clients_setting_is_checked_and_reaches_the_router() -> None:
    config = load_config(
        environ={
            "OFNAV_MAVLINK_LISTEN": "udp/0.0.0.0:14580",
            "OFNAV_MAVLINK_ALLOW_REMOTE": "true",
            "OFNAV_MAVLINK_ALLOWED_CLIENTS": " 192.168.1.20 ,10.0.0.0/24,",
        },
        use_file=False,
    )
    settings = EndpointSettings.from_config(config.mavlink, config.vehicle.system_id)
    assert settings.router.allowed == (
        ipaddress.ip_network("192.168.1.20/32"),
        ipaddress.ip_network("10.0.0.0/24"),
    )
    with pytest.raises(ConfigError, match=r"mavlink.allowed_clients.*'192.168.1.0/33' is not an IP address"):
        load_config(environ={"OFNAV_MAVLINK_ALLOWED_CLIENTS": "192.168.1.0/33"}, use_file=False)
    with pytest.raises(ConfigError, match=r"mavlink.allowed_clients.*'qgc-laptop' is not an IP address"):
        load_config(environ={"OFNAV_MAVLINK_ALLOWED_CLIENTS": "qgc-laptop"}, use_file=False)


@pytest.fixture
def rig() -> Iterator[Rig]:
    # Loopback only is allowed, as by default: a client on loopback is served as ever.
    rig = Rig(router_config(allowed=parse_networks("192.168.1.0/24")))
    yield rig
    rig.close()


def test_a_loopback_client_is_still_served_on_real_sockets(rig: Rig) -> None:
    client = mavutil.mavlink_connection(f"udpout:{rig.listen}", source_system=QGC[0], source_component=QGC[1])
    try:
        client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        address = f"127.0.0.1:{client.port.getsockname()[1]}"
        rig.client(address)
        assert rig.radio.vehicle_hears(mavlink.MAVLink_heartbeat_message, source=QGC)
        until_heartbeat(client, rig.radio.vehicle_sends(vehicle_heartbeat()))
        status = rig.endpoint.status().router
        assert status.not_allowed == 0 and [
            c.counts.sent for c in status.clients if c.address == address
        ] == [1]
    finally:
        client.close()
