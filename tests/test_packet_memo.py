"""The packet memo (protocol.mavlink.packet_memo): a codec that takes a message from the memo gives what
pymavlink's decode gives, field for field, for every message of the dialect, and counts, refuses and
moves its signing state exactly as a decode does; bytes that are not in the memo take the full decode;
the receivers of one packet share its typed view; a lockstep flight's log is the same with and
without the memo."""

from __future__ import annotations

import math
import struct
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ofnav.flight import Flight
from ofnav.scenarios.spec import load_scenario
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import ActuatorWrenchMessage, SimTruthMessage
from protocol.mavlink.packet_memo import PacketMemo, PayloadLayout, decode_payload

KEY = bytes(range(32))
OTHER_KEY = bytes(32)


class FakeTime:
    """A signing timestamp source the test moves by hand (10 us units)."""

    def __init__(self) -> None:
        self.now = 1_000_000_000

    def __call__(self) -> int:
        return self.now


def _value(rng: np.random.Generator, kind: str, zero: bool) -> Any:
    if kind in ("float", "double"):
        # float64 values a float32 field rounds; NaN and the infinities too.
        return 0.0 if zero else float(rng.choice([rng.normal() * 1e3, math.nan, math.inf, -0.0, 1e-40]))
    dtype = np.dtype(kind.removesuffix("_t"))  # uint8_t is numpy's uint8, and so on
    limits = np.iinfo(dtype)
    return 0 if zero else int(rng.integers(limits.min, limits.max, dtype=dtype, endpoint=True))


def random_message(wire: type[mavlink.MAVLink_message], rng: np.random.Generator) -> mavlink.MAVLink_message:
    """A message of ``wire`` with random field values; the last fields zero half the time (MAVLink 2
    trims the payload's trailing zeros, which a decode pads back)."""
    zero_tail = rng.random() < 0.5
    arguments: list[Any] = []
    count = len(wire.fieldnames)
    # fieldtypes are in declared (constructor) order, array_lengths in wire order.
    lengths = [wire.array_lengths[order] for order in wire.orders]
    for index, (kind, length) in enumerate(zip(wire.fieldtypes, lengths, strict=True)):
        zero = zero_tail and index >= count // 2
        if kind == "char":
            size = max(length, 1)
            text = bytes(rng.integers(32, 127, size=int(rng.integers(0, size + 1)), dtype=np.uint8))
            arguments.append(b"" if zero else text)
        elif length:
            arguments.append([_value(rng, kind, zero) for _ in range(length)])
        else:
            arguments.append(_value(rng, kind, zero))
    return wire(*arguments)


def same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN, lists element by element, of the same types."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, mavlink.MAVLink_header):
        return vars(a) == vars(b)
    return bool(a == b)


def differences(taken: mavlink.MAVLink_message, decoded: mavlink.MAVLink_message) -> list[str]:
    """The attributes in which a message from the memo is not what pymavlink's decode gave."""
    if type(taken) is not type(decoded):
        return [f"type {type(taken).__name__} != {type(decoded).__name__}"]
    mine = {k: v for k, v in vars(taken).items() if k != "_ofnav_shared_views"}
    theirs = vars(decoded)
    if mine.keys() != theirs.keys():
        return [f"attributes {sorted(mine.keys() ^ theirs.keys())}"]
    return [f"{k}: {mine[k]!r} != {theirs[k]!r}" for k in theirs if not same(mine[k], theirs[k])]


def test_every_dialect_message_decodes_from_the_memo_as_pymavlink_decodes_it() -> None:
    rng = np.random.default_rng(3)
    clock = FakeTime()
    senders = [MavlinkCodec(1, 1), MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=clock)]
    checked = 0
    for wire in mavlink.mavlink_map.values():
        for _ in range(4):
            for sender in senders:
                message = random_message(wire, rng)
                try:
                    packet = sender.encode(message)
                except (struct.error, OverflowError):
                    continue  # a value this field cannot carry: nothing to decode
                decoded = MavlinkCodec(0, 0).decode(packet)
                taken = decode_payload(packet, PayloadLayout.of(wire))
                assert decoded is not None and taken is not None, wire.msgname
                assert differences(taken, decoded) == [], wire.msgname
                checked += 1
    assert checked > 4 * len(mavlink.mavlink_map)


def signed_pair(clock: FakeTime, memo: PacketMemo | None) -> tuple[MavlinkCodec, MavlinkCodec]:
    tx = MavlinkCodec(255, 190, signing_key=KEY, link_id=1, signing_timestamp=clock)
    rx = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=lambda: clock.now - 50)
    if memo is not None:
        tx.use_memo(memo)
        rx.use_memo(memo)
    return tx, rx


def receiver_state(codec: MavlinkCodec) -> dict[str, Any]:
    signing = codec._mav.signing
    return asdict(codec.stats) | {
        "timestamp": signing.timestamp,
        "streams": dict(signing.stream_timestamps),
        "counts": (signing.sig_count, signing.goodsig_count, signing.badsig_count, signing.reject_count),
    }


def a_session(tx: MavlinkCodec, clock: FakeTime) -> list[bytes]:
    """What a signed receiver meets: good packets, replays, unsigned ones, another key, forged bits,
    a new stream too old, a stream from the far future, truncation."""
    flow = mavlink.MAVLink_ofnav_flow_field_message(
        200_000, 100_000, 7, [0.1] * 9, [0.2] * 9, [math.nan] * 9, [1e-3] * 9, [255] * 9, [1] * 9, [3] * 9, 2
    )
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    packets = []
    for step in range(6):
        clock.now += 1_000
        good = tx.encode(flow if step % 2 else heartbeat)
        packets += [good, good]  # the second is a replay
        packets.append(MavlinkCodec(255, 190).encode(heartbeat))  # unsigned
        forger = MavlinkCodec(
            255, 190, signing_key=OTHER_KEY, link_id=1, signing_timestamp=lambda: clock.now + 500
        )
        packets.append(forger.encode(heartbeat))  # a bad signature
        flipped = bytearray(tx.encode(flow))
        flipped[15] ^= 1
        packets.append(bytes(flipped))  # a bad CRC
        packets.append(good[:-4])  # truncated
        fresh = tx.encode(heartbeat)
        packets.append(fresh[:-1] + bytes([fresh[-1] ^ 1]))  # a bad signature on a fresh stamp
        packets.append(fresh)  # and then the genuine one
    # A new stream (another link id) whose timestamp lags the receiver's by more than a minute, from
    # a codec of this process (in the memo): pymavlink refuses it as a bad signature.
    late = MavlinkCodec(255, 190, signing_key=KEY, link_id=7, signing_timestamp=lambda: clock.now - 10**8)
    if tx._memo is not None:
        late.use_memo(tx._memo)
    packets.append(late.encode(heartbeat))
    return packets


def test_a_signed_receiver_counts_refuses_and_moves_its_signing_state_as_a_decode_does() -> None:
    results = []
    for memo in (None, PacketMemo()):
        clock = FakeTime()
        tx, rx = signed_pair(clock, memo)
        packets = a_session(tx, clock)
        messages = [rx.decode(p) for p in packets]
        results.append((packets, messages, receiver_state(rx)))
        if memo is not None:
            assert memo.hits >= 12  # the good ones, and their replays, came from the memo
    (packets, full, state), (memo_packets, taken, memo_state) = results
    assert packets == memo_packets  # the same bytes were sent
    assert memo_state == state
    assert (state["received"], state["replayed"], state["unsigned"], state["malformed"]) == (12, 6, 6, 12)
    assert state["bad_signature"] == 6 + 6 + 1
    for a, b in zip(taken, full, strict=True):
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert differences(a, b) == []


def test_an_unsigned_receiver_of_signed_packets_decodes_them_unmarked_as_pymavlink_does() -> None:
    memo, clock = PacketMemo(), FakeTime()
    tx = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=clock)
    tx.use_memo(memo)
    recorder = MavlinkCodec(0, 0)
    recorder.use_memo(memo)
    packet = tx.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    taken, decoded = recorder.decode(packet), MavlinkCodec(0, 0).decode(packet)
    assert taken is not None and decoded is not None and not taken.get_signed()
    assert differences(taken, decoded) == [] and memo.hits == 1
    assert recorder._mav.signing.sig_count == 1


def test_each_receiver_gets_its_own_copy_and_the_packet_s_one_view() -> None:
    memo = PacketMemo()
    sim, onboard, recorder = MavlinkCodec(1, 200), MavlinkCodec(1, 1), MavlinkCodec(0, 0)
    for codec in (sim, onboard, recorder):
        codec.use_memo(memo)
    wrench = ActuatorWrenchMessage(1_000, 9.81, np.array([0.1, -0.2, 1e-3]), armed=True).to_message()
    packet = onboard.encode(wrench)
    first, second = sim.decode(packet), recorder.decode(packet)
    assert isinstance(first, mavlink.MAVLink_ofnav_actuator_wrench_message)
    assert isinstance(second, mavlink.MAVLink_ofnav_actuator_wrench_message) and first is not second
    assert first.torque_frd_nm == second.torque_frd_nm and first.torque_frd_nm is not second.torque_frd_nm
    assert first.get_header() is not second.get_header()
    view = ActuatorWrenchMessage.from_message(first)
    assert ActuatorWrenchMessage.from_message(second) is view
    # A message from outside the memo is read and checked each time.
    outside = MavlinkCodec(0, 0).decode(packet)
    assert outside is not None
    assert ActuatorWrenchMessage.from_message(outside) is not ActuatorWrenchMessage.from_message(outside)
    assert ActuatorWrenchMessage.from_message(outside) == view
    # The view of another kind is refused, from the memo too.
    with pytest.raises(ValueError, match="reads OFNAV_SIM_TRUTH"):
        SimTruthMessage.from_message(first)


def test_a_message_that_fails_its_checks_fails_for_every_receiver() -> None:
    memo = PacketMemo()
    tx, a, b = MavlinkCodec(1, 200), MavlinkCodec(1, 1), MavlinkCodec(0, 0)
    for codec in (tx, a, b):
        codec.use_memo(memo)
    packet = tx.encode(mavlink.MAVLink_ofnav_actuator_wrench_message(0, math.nan, [0.0] * 3, 1))
    for receiver in (a, b):
        message = receiver.decode(packet)
        assert message is not None
        with pytest.raises(ValueError, match="thrust_n"):
            ActuatorWrenchMessage.from_message(message)


def test_a_forgotten_packet_is_decoded_in_full_to_the_same_message() -> None:
    memo = PacketMemo(capacity=2)
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(0, 0)
    tx.use_memo(memo)
    rx.use_memo(memo)
    packets = [tx.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, k, 4, 3)) for k in range(5)]
    assert len(memo) == 2
    messages = [rx.decode(p) for p in packets]
    assert (memo.hits, memo.misses) == (2, 3)
    for packet, message in zip(packets, messages, strict=True):
        decoded = MavlinkCodec(0, 0).decode(packet)
        assert message is not None and decoded is not None and differences(message, decoded) == []


def test_the_capacity_is_checked() -> None:
    with pytest.raises(ValueError, match="capacity"):
        PacketMemo(capacity=0)


def test_a_lockstep_flight_logs_the_same_bytes_with_and_without_the_memo(tmp_path: Path) -> None:
    scenario = replace(load_scenario("velocity_square"), estimator="truth").with_duration(6.0)
    with_memo = Flight(scenario, tmp_path / "memo")
    with_memo.radio_link.configure(loss_pct=10.0, jitter_ms=5.0)
    with_memo.run()
    assert with_memo.packets.hits > 1000
    without = Flight(scenario, tmp_path / "full")
    without.radio_link.configure(loss_pct=10.0, jitter_ms=5.0)
    for codec in without._codecs():
        codec.use_memo(None)
    without.run()
    assert without.packets.hits == 0
    tlog = (tmp_path / "memo" / "flight.tlog").read_bytes()
    assert tlog == (tmp_path / "full" / "flight.tlog").read_bytes()
    for a, b in zip(with_memo._codecs(), without._codecs(), strict=True):
        assert a.stats == b.stats
