"""The routing of the ground's MAVLink endpoint, without sockets: who gets which of the vehicle's
messages, which client messages go to the vehicle, floods, room for clients and forgetting them; and
the parsing of a client's datagrams."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from ground.mavlink_datagrams import DatagramParser
from ground.mavlink_router import Admission, MavlinkRouter, RouterConfig, Routing
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec

QGC = ("127.0.0.1", 14550)
API = ("127.0.0.1", 14540)
PROXY = ("127.0.0.1", 40001)
SCRIPT = ("127.0.0.1", 40002)
VEHICLE = 1
SECOND_US = 1_000_000


SETTINGS = RouterConfig(
    vehicle_system_id=VEHICLE, peers=(QGC, API), max_rate_hz=50.0, timeout_us=5 * SECOND_US
)


def router(**changes: Any) -> MavlinkRouter:
    return MavlinkRouter(replace(SETTINGS, **changes))


def heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def arm(target_system: int = VEHICLE) -> mavlink.MAVLink_command_long_message:
    return mavlink.MAVLink_command_long_message(
        target_system, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )


def ack(target: tuple[int, int]) -> mavlink.MAVLink_command_ack_message:
    return mavlink.MAVLink_command_ack_message(
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED, 0, 0, *target
    )


def sent_by(system: int, component: int, message: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """``message`` as it arrives from ``system``/``component`` (decoded, so its header says who)."""
    decoded = MavlinkCodec(1, 1).decode(MavlinkCodec(system, component).encode(message))
    assert decoded is not None
    return decoded


def hello(r: MavlinkRouter, address: tuple[str, int], identity: tuple[int, int], now_us: int = 0) -> bool:
    """A client's heartbeat through the router; whether it goes to the vehicle."""
    assert r.admit(address, now_us) is Admission.ACCEPTED
    return r.from_client(address, Routing.of(sent_by(*identity, heartbeat())), now_us)


def test_routing_reads_the_target_fields_mavgen_names() -> None:
    assert Routing.of(sent_by(245, 190, heartbeat())) == Routing((245, 190), None)
    assert Routing.of(sent_by(245, 190, arm())) == Routing((245, 190), (VEHICLE, 1))
    assert Routing.of(ack((245, 190))).target == (245, 190)
    request = mavlink.MAVLink_param_request_list_message(VEHICLE, 0)
    assert Routing.of(request).target == (VEHICLE, 0)
    # MANUAL_CONTROL's `target` is not a routing target: it goes to the vehicle like a broadcast.
    sticks = mavlink.MAVLink_manual_control_message(VEHICLE, 0, 0, 500, 0, 0)
    assert Routing.of(sticks).target is None and Routing.of(sticks).broadcast


def test_the_vehicle_s_broadcasts_go_to_the_peers_unasked_and_to_every_client_that_wrote() -> None:
    r = router()
    vehicle_heartbeat = Routing((VEHICLE, 1), None)
    assert r.to_clients(vehicle_heartbeat, 0) == [QGC, API]
    hello(r, PROXY, (255, 230))
    # An address that sent junk alone gets nothing (were its address forged, it would be the victim's).
    assert r.admit(SCRIPT, 1) is Admission.ACCEPTED
    r.malformed(SCRIPT, 1, "no MAVLink packet at byte 0 of 5")
    assert sorted(r.to_clients(vehicle_heartbeat, 1)) == sorted([QGC, API, PROXY])
    # Target system 0 is everyone too.
    assert sorted(r.to_clients(Routing((VEHICLE, 1), (0, 0)), 2)) == sorted([QGC, API, PROXY])
    counts = {c.address: c.counts.sent for c in r.status(3).clients}
    assert counts == {"127.0.0.1:14550": 3, "127.0.0.1:14540": 3, "127.0.0.1:40001": 2, "127.0.0.1:40002": 0}


def test_an_ack_goes_to_the_clients_seen_with_its_target_and_no_other() -> None:
    r = router()
    hello(r, API, (245, 190))
    hello(r, PROXY, (255, 230))
    hello(r, SCRIPT, (250, 1))
    assert r.to_clients(Routing.of(ack((245, 190))), 1) == [API]
    assert r.to_clients(Routing.of(ack((255, 230))), 1) == [PROXY]
    # Target component 0: any component of the system.
    assert r.to_clients(Routing((VEHICLE, 1), (250, 0)), 1) == [SCRIPT]
    # The ground's own panel (255/190) has no client here: its acks go to nobody.
    assert r.to_clients(Routing.of(ack((255, 190))), 1) == []
    # QGroundControl never wrote: it gets the broadcasts, not the others' acks.
    assert QGC not in r.to_clients(Routing.of(ack((245, 190))), 1)


def test_two_clients_with_one_identity_both_get_its_acks() -> None:
    # As with mavlink-router: routing is by identity; two stations claiming one both hear its answers.
    r = router()
    hello(r, QGC, (255, 190))
    hello(r, PROXY, (255, 190))
    assert sorted(r.to_clients(Routing.of(ack((255, 190))), 1)) == sorted([QGC, PROXY])


def test_what_goes_to_the_vehicle_and_what_does_not() -> None:
    r = router()
    assert r.admit(PROXY, 0) is Admission.ACCEPTED
    forwarded = [
        r.from_client(PROXY, Routing.of(sent_by(255, 230, m)), 0)
        for m in (
            heartbeat(),
            arm(VEHICLE),
            arm(0),
            mavlink.MAVLink_manual_control_message(VEHICLE, 0, 0, 500, 0, 0),
        )
    ]
    assert forwarded == [True, True, True, True]
    # For another system: not the vehicle's business.
    assert not r.from_client(PROXY, Routing.of(sent_by(255, 230, arm(42))), 0)
    # Claiming the vehicle's own system id: not forwarded, and not learnt as the client's identity.
    assert not r.from_client(PROXY, Routing.of(sent_by(VEHICLE, 1, heartbeat())), 0)
    (proxy,) = [c for c in r.status(0).clients if c.address == "127.0.0.1:40001"]
    assert proxy.identities == ((255, 230),)
    assert (proxy.counts.messages, proxy.counts.forwarded, proxy.counts.ignored) == (6, 4, 2)
    assert r.to_clients(Routing((VEHICLE, 1), (VEHICLE, 1)), 0) == []


def test_a_flood_is_counted_and_dropped_beyond_a_second_s_burst_and_the_rate_comes_back() -> None:
    r = router(max_rate_hz=50.0)
    verdicts = [r.admit(PROXY, 0) for _ in range(80)]
    assert verdicts.count(Admission.ACCEPTED) == 50 and verdicts[50:] == [Admission.FLOODED] * 30
    # Half a second later, half a second's worth again.
    later = [r.admit(PROXY, SECOND_US // 2) for _ in range(40)]
    assert later.count(Admission.ACCEPTED) == 25
    (proxy,) = [c for c in r.status(SECOND_US).clients if c.address == "127.0.0.1:40001"]
    assert (proxy.counts.received, proxy.counts.flooded) == (75, 45)
    # Another client is not held back by the first one's flood.
    assert r.admit(SCRIPT, SECOND_US // 2) is Admission.ACCEPTED


def test_room_for_clients_then_the_silent_are_forgotten_and_the_peers_stay() -> None:
    r = router(max_clients=2)
    hello(r, PROXY, (255, 230), now_us=0)
    hello(r, SCRIPT, (250, 1), now_us=SECOND_US)
    hello(r, API, (245, 190), now_us=SECOND_US)
    newcomer = ("127.0.0.1", 40003)
    assert r.admit(newcomer, 2 * SECOND_US) is Admission.REFUSED
    assert r.status(2 * SECOND_US).refused == 1
    # 5 s after its last datagram the proxy is forgotten; the script (4 s) is not yet.
    assert r.expire(5 * SECOND_US) == [PROXY]
    assert not r.knows(PROXY) and r.knows(SCRIPT)
    assert r.admit(newcomer, 5 * SECOND_US) is Admission.ACCEPTED
    # The API peer stays though silent, but the identity it was seen with goes.
    assert r.expire(7 * SECOND_US) == [SCRIPT]
    assert r.knows(API) and r.knows(QGC)
    assert r.to_clients(Routing.of(ack((245, 190))), 7 * SECOND_US) == []
    assert r.status(7 * SECOND_US).forgotten == 2


def test_malformed_packets_are_counted_with_their_reason() -> None:
    r = router()
    r.admit(PROXY, 0)
    r.malformed(PROXY, 2, "invalid MAVLink CRC")
    (proxy,) = [c for c in r.status(0).clients if c.address == "127.0.0.1:40001"]
    assert proxy.counts.malformed == 2 and proxy.last_error == "invalid MAVLink CRC"


def test_router_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="vehicle_system_id"):
        RouterConfig(vehicle_system_id=0)
    with pytest.raises(ValueError, match="max_clients"):
        RouterConfig(vehicle_system_id=1, max_clients=0)


# --- a client's datagrams ----------------------------------------------------------------------------


def v1_packet(message: mavlink.MAVLink_message, system: int = 255, component: int = 0) -> bytes:
    return bytes(
        message.pack(mavlink.MAVLink(None, srcSystem=system, srcComponent=component), force_mavlink1=True)
    )


def test_a_datagram_of_mavlink_1_and_2_packets_back_to_back() -> None:
    client = MavlinkCodec(245, 190)
    datagram = client.encode(heartbeat()) + v1_packet(arm()) + client.encode(arm())
    parsed = DatagramParser().parse(datagram)
    assert [m.get_type() for m in parsed.messages] == ["HEARTBEAT", "COMMAND_LONG", "COMMAND_LONG"]
    assert [m.get_srcSystem() for m in parsed.messages] == [245, 255, 245]
    assert parsed.malformed == 0 and parsed.error == ""


def test_a_signed_packet_from_a_client_decodes_whatever_its_key() -> None:
    signed = MavlinkCodec(245, 190, signing_key=bytes(range(32))).encode(heartbeat())
    parsed = DatagramParser().parse(signed)
    assert [m.get_type() for m in parsed.messages] == ["HEARTBEAT"] and parsed.malformed == 0
    assert parsed.messages[0].get_srcSystem() == 245


@pytest.mark.parametrize(
    ("junk", "reason"),
    [
        (b"hello", "no MAVLink packet at byte 0"),
        (MavlinkCodec(245, 190).encode(heartbeat())[:-3], "cut short"),
        (b"\xfd\x09", "no MAVLink packet at byte 0"),
    ],
)
def test_junk_is_one_malformed_packet_with_its_reason(junk: bytes, reason: str) -> None:
    parsed = DatagramParser().parse(junk)
    assert parsed.messages == [] and parsed.malformed == 1 and reason in parsed.error


def test_a_bad_checksum_or_an_unknown_id_is_counted_and_the_next_packet_still_decodes() -> None:
    good = MavlinkCodec(245, 190).encode(heartbeat())
    corrupted = bytearray(good)
    corrupted[12] ^= 0xFF
    unknown = bytearray(MavlinkCodec(245, 190).encode(arm()))
    unknown[7:10] = (54321).to_bytes(3, "little")
    parsed = DatagramParser().parse(bytes(corrupted) + bytes(unknown) + good)
    assert [m.get_type() for m in parsed.messages] == ["HEARTBEAT"]
    assert parsed.malformed == 2 and "CRC" in parsed.error


def test_junk_after_a_packet_does_not_spill_into_the_next_datagram() -> None:
    parser = DatagramParser()
    good = MavlinkCodec(245, 190).encode(heartbeat())
    first = parser.parse(good + good[:7])
    second = parser.parse(good)
    assert (len(first.messages), first.malformed) == (1, 1)
    assert (len(second.messages), second.malformed) == (1, 0)
