"""The vehicle's uplink comes from any station the ground relays: whatever its system id, a message
signed with the radio's key is the ground's word (its own, or a ground station's it passes on). A
command is answered to its sender; a station's heartbeat keeps the link monitor alive as the ground's
does; the same message unsigned, or signed with another key, is dropped. In memory."""

from __future__ import annotations

from onboard.node import OnboardConfig, OnboardNode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.topics import Link, Topics

KEY = bytes(range(32))
STATION = (245, 190)  # a ground station's identity (MAVSDK's), not the ground's own 255


class Vehicle:
    """An onboard node on a signed in-memory radio and the ground's codec in front of it."""

    def __init__(self) -> None:
        self.clock = SimClock(1_000_000)
        self.topics = Topics("1")
        self.buses = {link: InMemoryBus(self.clock) for link in Link}
        self.node = OnboardNode(OnboardConfig(signing_key=KEY), self.buses, self.clock, self.topics)
        self.ground = MavlinkCodec(255, 190, signing_key=KEY, link_id=1)
        self.downlink: list[mavlink.MAVLink_message] = []
        listener = MavlinkCodec(255, 190, signing_key=KEY)
        self.buses[Link.RADIO].subscribe(self.topics.downlink, lambda p: self._heard(listener.decode(p)))

    def _heard(self, message: mavlink.MAVLink_message | None) -> None:
        assert message is not None
        self.downlink.append(message)

    def uplink(self, packet: bytes) -> None:
        self.buses[Link.RADIO].publish(self.topics.uplink, packet)
        self.buses[Link.RADIO].deliver_due(self.clock.now_us())

    def relayed(self, message: mavlink.MAVLink_message, seq: int = 0) -> bytes:
        """``message`` from the station as the ground relays it: signed, the station's identity kept."""
        return self.ground.encode_as(message, *STATION, seq)


def heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def test_a_relayed_station_s_command_is_carried_out_and_answered_to_it() -> None:
    vehicle = Vehicle()
    arm = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    vehicle.uplink(vehicle.relayed(arm))
    assert vehicle.node.commands_handled == 1
    acks = [m for m in vehicle.downlink if isinstance(m, mavlink.MAVLink_command_ack_message)]
    assert [(a.command, a.target_system, a.target_component) for a in acks] == [
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, *STATION)
    ]


def test_a_station_s_heartbeat_keeps_the_link_and_an_unsigned_or_forged_one_does_not() -> None:
    vehicle = Vehicle()
    vehicle.uplink(vehicle.relayed(heartbeat()))
    assert vehicle.node.link.last_uplink_us == 1_000_000
    vehicle.clock.advance_to(2_000_000)
    vehicle.uplink(MavlinkCodec(*STATION).encode(heartbeat()))
    forger = MavlinkCodec(*STATION, signing_key=bytes(32), link_id=1)
    vehicle.uplink(forger.encode(heartbeat()))
    assert vehicle.node.link.last_uplink_us == 1_000_000
    stats = vehicle.node.radio.stats
    assert (stats.unsigned, stats.bad_signature, stats.received) == (1, 1, 1)
