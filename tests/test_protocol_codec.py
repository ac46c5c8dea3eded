"""MAVLink codec: round trips, signing, and bad input counted and dropped, never raised."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import LinkStats, MavlinkCodec

KEY = bytes(range(32))


class FakeTime:
    """A signing timestamp source the test moves by hand (10 us units)."""

    def __init__(self) -> None:
        self.now = 1_000_000

    def __call__(self) -> int:
        return self.now


def heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def flow_field() -> mavlink.MAVLink_ofnav_flow_field_message:
    nine = [float(i) for i in range(9)]
    return mavlink.MAVLink_ofnav_flow_field_message(
        200_000, 100_000, 7, nine, nine, nine, nine, [255] * 9, [1] * 9, [3] * 9, 2
    )


def test_round_trip_of_a_dialect_message() -> None:
    tx, rx = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
    message = rx.decode(tx.encode(flow_field()))
    assert isinstance(message, mavlink.MAVLink_ofnav_flow_field_message)
    assert message.time_prev_usec == 100_000 and list(message.flow_x_pxps) == [float(i) for i in range(9)]
    assert message.get_srcSystem() == 255
    assert rx.stats.received == 1 and rx.stats.dropped == 0


def test_sequence_numbers_advance() -> None:
    tx = MavlinkCodec(1, 1)
    assert [tx.encode(heartbeat())[4] for _ in range(3)] == [0, 1, 2]


def test_signed_link_accepts_signed_and_rejects_unsigned_and_wrong_key() -> None:
    clock = FakeTime()
    tx = MavlinkCodec(255, 190, signing_key=KEY, signing_timestamp=clock)
    rx = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=clock)
    assert rx.decode(tx.encode(heartbeat())) is not None
    assert rx.decode(MavlinkCodec(255, 190).encode(heartbeat())) is None
    assert rx.stats.unsigned == 1
    forger = MavlinkCodec(255, 190, signing_key=bytes(32), signing_timestamp=clock)
    clock.now += 100
    assert rx.decode(forger.encode(heartbeat())) is None
    assert rx.stats.bad_signature == 1


def test_replayed_packet_is_dropped() -> None:
    clock = FakeTime()
    tx = MavlinkCodec(255, 190, signing_key=KEY, signing_timestamp=clock)
    rx = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=clock)
    packet = tx.encode(heartbeat())
    assert rx.decode(packet) is not None
    assert rx.decode(packet) is None
    assert rx.stats.replayed == 1


def test_forged_future_timestamp_does_not_lock_out_the_genuine_sender() -> None:
    clock = FakeTime()
    tx = MavlinkCodec(255, 190, signing_key=KEY, signing_timestamp=clock)
    rx = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=clock)
    assert rx.decode(tx.encode(heartbeat())) is not None
    # A forger without the key claims a timestamp far in the future on the same stream.
    forger = MavlinkCodec(255, 190, signing_key=bytes(32), signing_timestamp=lambda: clock.now + 10**9)
    assert rx.decode(forger.encode(heartbeat())) is None
    clock.now += 100
    assert rx.decode(tx.encode(heartbeat())) is not None


def test_a_relayed_message_keeps_its_sender_and_sequence_and_is_signed_on_its_own_stream() -> None:
    clock = FakeTime()
    ground = MavlinkCodec(255, 190, signing_key=KEY, link_id=1, signing_timestamp=clock)
    vehicle = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=clock)
    # A client's message, unsigned as a stock station sends it, as the ground received it.
    from_client = MavlinkCodec(245, 190).decode(MavlinkCodec(245, 190).encode(heartbeat()))
    assert from_client is not None
    own = vehicle.decode(ground.encode(heartbeat()))
    relayed = vehicle.decode(ground.encode_as(from_client, 245, 190, 42))
    again = vehicle.decode(ground.encode(heartbeat()))
    assert own is not None and relayed is not None and again is not None
    assert (relayed.get_srcSystem(), relayed.get_srcComponent(), relayed.get_seq()) == (245, 190, 42)
    assert isinstance(relayed, mavlink.MAVLink_heartbeat_message)
    assert relayed.get_signed() and relayed.type == mavlink.MAV_TYPE_GCS
    # The ground's own sequence goes on as if the relayed message had not been there.
    assert (own.get_seq(), again.get_seq()) == (0, 1)
    assert vehicle.stats.received == 3 and vehicle.stats.dropped == 0
    # The message given is not changed: it still reads as the client sent it.
    assert not from_client.get_signed() and from_client.get_seq() == 0
    assert len(from_client.get_msgbuf()) < len(ground.encode_as(from_client, 245, 190, 43))


def test_a_relayed_identity_outside_a_byte_is_refused() -> None:
    with pytest.raises(ValueError, match="seq must be in"):
        MavlinkCodec(1, 1).encode_as(heartbeat(), 1, 1, 256)
    with pytest.raises(ValueError, match="system_id must be in"):
        MavlinkCodec(1, 1).encode_as(heartbeat(), -1, 1, 0)


def test_truncated_corrupted_and_unknown_packets_are_counted() -> None:
    tx, rx = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
    packet = bytearray(tx.encode(flow_field()))
    assert rx.decode(bytes(packet[:-5])) is None  # truncated
    corrupted = bytearray(packet)
    corrupted[20] ^= 0xFF
    assert rx.decode(bytes(corrupted)) is None  # CRC
    assert rx.decode(b"") is None
    assert rx.decode(b"\xfe\x09" + bytes(15)) is None  # MAVLink 1
    assert rx.stats.malformed == 4
    unknown = bytearray(packet)
    unknown[7:10] = (54321).to_bytes(3, "little")  # an id no dialect defines
    assert rx.decode(bytes(unknown)) is None
    assert rx.stats.unknown == 1
    assert rx.stats.received == 0
    assert rx.stats.last_error.startswith("unknown")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise(payload: bytes) -> None:
    rx = MavlinkCodec(1, 1, signing_key=KEY)
    rx.decode(payload)
    assert rx.stats.received + rx.stats.dropped == 1
    assert rx.stats.dropped == dropped_by_reason(rx.stats)


def dropped_by_reason(stats: LinkStats) -> int:
    return stats.malformed + stats.unknown + stats.unsigned + stats.bad_signature + stats.replayed


@settings(max_examples=300, deadline=None)
@given(position=st.integers(0, 203), value=st.integers(0, 255))
def test_single_byte_mutations_never_raise(position: int, value: int) -> None:
    tx, rx = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
    packet = bytearray(tx.encode(flow_field()))
    packet[position % len(packet)] = value
    rx.decode(bytes(packet))
    assert rx.stats.received + rx.stats.dropped == 1


def test_signing_key_length_is_checked() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkCodec(1, 1, signing_key=b"short")


def test_nan_survives_the_wire() -> None:
    tx, rx = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
    msg = flow_field()
    msg.flow_x_pxps = [float("nan")] * 9
    decoded = rx.decode(tx.encode(msg))
    assert isinstance(decoded, mavlink.MAVLink_ofnav_flow_field_message)
    assert np.all(np.isnan(decoded.flow_x_pxps))
