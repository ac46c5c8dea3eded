"""Every decoder and parser of external input, each wrapped as a fuzz target: the hostile input it
takes (:mod:`bench.fuzz_strategies`), and a run that feeds it one input and checks the contract.

The contract, for every target: the decoder accepts the input (a valid result, checked), or refuses
it with its own error type saying why (or counts and drops it, where it counts), and never raises
anything else. A run returns True for an accepted input, False for a refused one; an exception of
another type escapes (an unhandled exception, the bug the fuzzing looks for), and a broken promise
(a drop not counted, a count off, a result that does not hold) raises :class:`BrokenContractError`.
``state_size`` is what the target keeps between inputs (streams, clients, memo entries), which the
contract bounds: hostile input must not make it grow.

``bench/fuzz.py`` gives each target 100,000 inputs; ``tests/test_fuzz_decoders.py`` a few hundred.
"""

from __future__ import annotations

import copy
import json
import math
import random
import struct
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import fields as dataclass_fields
from importlib import resources
from pathlib import Path
from typing import Any, get_args

import numpy as np

from bench.fuzz_strategies import (
    OFNAV_IDS,
    Gen,
    any_float,
    any_text,
    argument_value,
    changed_document,
    env_overrides,
    hostile_bytes,
    json_payload,
    json_value,
    mutate,
    mutated,
    one_of,
    pick,
    random_packet,
    reframe,
    request_object,
    scalar,
    sign,
    some_bytes,
    toml_source,
    toml_value,
)
from ground.mavlink_datagrams import DatagramParser
from ground.mavlink_router import Admission, MavlinkRouter, RouterConfig, Routing
from ofnav.scenarios.spec import ScenarioError, parse_scenario
from onboard.parameters.store import StoreError, parse_parameters
from protocol.faults import FaultKind, parse_fault
from protocol.ground_map import GroundMap, GroundMapError, decode_ground_map, encode_ground_map
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import LinkStats, MavlinkCodec
from protocol.mavlink.messages import VIEWS, DialectMessage
from protocol.mavlink.packet_memo import DEFAULT_CAPACITY, PacketMemo
from protocol.mavlink.tlog import _PLAUSIBLE_US, TlogError, TlogWriter, read_tlog
from protocol.runtime.arguments import RequestError
from protocol.runtime.config import (
    DEFAULT_CONFIG_PATH,
    ConfigError,
    OfnavConfig,
    _env_name,
    _keys,
    load_config,
)
from protocol.runtime.control import decode_request
from protocol.runtime.ground_status import (
    CommandsStatus,
    FlowRateStatus,
    GroundStatus,
    VehicleStatus,
    VideoStatus,
)
from protocol.runtime.json_dataclass import from_json, to_json
from protocol.runtime.link_requests import (
    DirectionStatus,
    LinkCounters,
    LinkOp,
    LinkSettings,
    LinkStatus,
    RelayStatus,
    parse_link_request,
)
from protocol.runtime.operator_requests import (
    COMMAND_WORDS,
    PATH_SHAPES,
    TRAJECTORY_NAMES,
    CommandReply,
    OperatorCommand,
    parse_operator_command,
)
from protocol.video import FrameError, VideoFrame, decode_frame, encode_frame
from protocol.video_log import (
    FrameEncoding,
    VideoLogError,
    VideoLogWriter,
    read_video_log,
)

#: The signing key of the signed targets, and another one (a forger's).
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
#: The signing timestamp of the receiving codecs (10 us units since 2015: some day in 2026).
NOW_STAMP = 35_000_000_000_000
#: The streams (link id, system, component) validly signed input comes from: a receiver keeps one
#: timestamp per stream it accepted, so this bounds what it may keep.
SIGNED_LINKS, SIGNED_SYSTEMS, SIGNED_COMPONENTS = range(4), range(1, 4), range(1, 4)


class BrokenContractError(AssertionError):
    """A decoder broke its promise: a drop not counted, a count off, a result that does not hold."""


def _require(condition: bool, what: str) -> None:
    if not condition:
        raise BrokenContractError(what)


@dataclass
class Target:
    """One decoder under fuzz.

    Attributes:
        name: the table's name for it.
        entry: the function fuzzed, in words.
        generate: its hostile input, from a random source.
        run: one input in, True (accepted) or False (refused, clearly); anything else escapes.
        state_size: what it keeps between inputs, and the bound it must stay within.
    """

    name: str
    entry: str
    generate: Gen[Any]
    run: Callable[[Any], bool]
    state_size: Callable[[], tuple[int, int]] = lambda: (0, 0)


# ------------------------------------------------------------------------------------------ MAVLink


def _seed_messages() -> list[mavlink.MAVLink_message]:
    """Valid messages of the kinds the links carry, the ofnav dialect's with NaN where they allow it."""
    nan = math.nan
    return [
        mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 0, 3),
        mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, 0, 0, 1.5),
        mavlink.MAVLink_param_set_message(1, 1, b"OFNAV_HOVER_T", 0.5, mavlink.MAV_PARAM_TYPE_REAL32),
        mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"flow lost", 0, 0),
        mavlink.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0),
        mavlink.MAVLink_ofnav_flow_field_message(
            200_000, 100_000, 7, [0.0] * 9, [0.0] * 9, [nan] * 9, [nan] * 9, [0] * 9, [0] * 9, [3] * 9, 0
        ),
        mavlink.MAVLink_ofnav_flow_prediction_message(5, [0.0] * 3, [nan] * 3, [nan] * 9, 0),
        mavlink.MAVLink_ofnav_vision_state_message(
            9, [0.0] * 3, [0.1] * 3, 1.0, 0.1, [1.0] * 9, [0.0, 0.0], nan, 9, 1
        ),
        mavlink.MAVLink_ofnav_sim_truth_message(
            1, [0.0] * 3, [0.0] * 3, [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, [0.0] * 4, 0.1, 1
        ),
        mavlink.MAVLink_ofnav_actuator_wrench_message(3, 4.0, [0.0] * 3, 1),
    ]


def seed_packets() -> list[bytes]:
    """The seed messages as MAVLink 2 packets, unsigned."""
    codec = MavlinkCodec(1, 1)
    return [codec.encode(m) for m in _seed_messages()]


def seed_packets_v1() -> list[bytes]:
    """The seed messages that fit MAVLink 1 (ids below 256), as MAVLink 1 packets."""
    mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
    return [bytes(m.pack(mav, force_mavlink1=True)) for m in _seed_messages() if m.id < 256]


def _check_counts(before: LinkStats, after: LinkStats, accepted: bool) -> None:
    """One decode moves the counts by one: received, or dropped under one reason with its words."""
    reasons = ("malformed", "unknown", "unsigned", "bad_signature", "replayed")
    moved = {r: getattr(after, r) - getattr(before, r) for r in reasons}
    if accepted:
        _require(after.received == before.received + 1, "an accepted packet is counted as received")
        _require(after.dropped == before.dropped and not any(moved.values()), "an accepted packet is no drop")
    else:
        _require(after.dropped == before.dropped + 1, f"a refused packet is counted once as dropped: {after}")
        _require(sorted(moved.values()) == [0, 0, 0, 0, 1], f"a drop is counted under one reason: {moved}")
        _require(after.received == before.received, "a refused packet is not received")
        _require(after.last_error != "", "a drop says why")


def _decode_checked(codec: MavlinkCodec, payload: bytes) -> mavlink.MAVLink_message | None:
    before = copy.copy(codec.stats)
    message = codec.decode(payload)
    _check_counts(before, codec.stats, message is not None)
    if message is not None:
        _require(not isinstance(message, mavlink.MAVLink_unknown), "an unknown message is dropped")
        _require(not codec.signed or bool(message._signed), "a signed link accepts only signed packets")
    return message


def _codec_input() -> Gen[bytes]:
    return one_of(
        hostile_bytes(seed_packets(), header_bytes=12), random_packet(), mutated(random_packet(), 12)
    )


def codec_target() -> Target:
    codec = MavlinkCodec(255, 190)
    return Target(
        "mavlink_codec",
        "MavlinkCodec.decode (unsigned link)",
        _codec_input(),
        lambda payload: _decode_checked(codec, payload) is not None,
    )


#: A signed packet to make: the packet, the key, the stream (link id, system, component), the
#: timestamp (None: the next one of a rising clock, as a live sender's), and the seed of a mutation
#: made after signing (None: none).
SignedSpec = tuple[bytes, bytes, int, int, int, int | None, int | None]


def signed_packet_specs() -> Gen[SignedSpec]:
    """Signed packets: of the seeds or random payloads, with this link's key mostly (else another),
    from a few streams (or any, for a forger), timestamps rising (a live sender's), near the
    receiver's, far behind or ahead; a third of them mutated once signed."""
    packets = one_of(pick(seed_packets()), random_packet(unknown=False))

    def generate(r: random.Random) -> SignedSpec:
        packet = packets(r)
        if r.randrange(4):
            key, link = KEY, r.choice(SIGNED_LINKS)
            system, component = r.choice(SIGNED_SYSTEMS), r.choice(SIGNED_COMPONENTS)
        else:
            key, link, system, component = OTHER_KEY, r.randrange(256), r.randrange(256), r.randrange(256)
        stamp = r.choice(
            (
                None,
                None,
                r.randint(NOW_STAMP - 10_000_000, NOW_STAMP + 10_000_000),
                0,
                NOW_STAMP - 6_000_001,
                2**48 - 1 if key is OTHER_KEY else NOW_STAMP,  # the key's holder never ends its stream
            )
        )
        return (
            packet,
            key,
            link,
            system,
            component,
            stamp,
            r.randrange(2**32) if r.randrange(3) == 0 else None,
        )

    return generate


def signed_codec_target() -> Target:
    codec = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=lambda: NOW_STAMP)
    bound = len(SIGNED_LINKS) * len(SIGNED_SYSTEMS) * len(SIGNED_COMPONENTS)
    specs = signed_packet_specs()
    unsigned = _codec_input()
    clock = iter(range(NOW_STAMP + 20_000_000, 2**48, 100))

    def run(case: SignedSpec | bytes) -> bool:
        if isinstance(case, tuple):
            packet, key, link, system, component, stamp, mutation = case
            signed = sign(
                reframe(packet, system=system, component=component), key, link, stamp or next(clock)
            )
            case = signed if mutation is None else mutate(random.Random(mutation), signed, 12)
        return _decode_checked(codec, case) is not None

    return Target(
        "mavlink_codec_signed",
        "MavlinkCodec.decode (signed link)",
        one_of(specs, specs, specs, unsigned),
        run,
        lambda: (len(codec._mav.signing.stream_timestamps), bound),
    )


def _message_of(packet: bytes) -> mavlink.MAVLink_message | None:
    try:
        message = mavlink.MAVLink(None).decode(bytearray(packet))
    except Exception:  # what pymavlink makes of a random payload is not under test here
        return None
    return None if isinstance(message, mavlink.MAVLink_unknown) else message


def _fields(message: mavlink.MAVLink_message | None) -> str | None:
    # repr: NaN equal to NaN, lists and bytes by value.
    return None if message is None else f"{message.get_type()} {message.to_dict()!r} {message._signed}"


def _view_of(message: mavlink.MAVLink_message | None) -> str | None:
    if message is None or message.get_type() not in VIEWS:
        return None
    try:
        return repr(vars(VIEWS[message.get_type()].from_message(message)))
    except ValueError as error:
        return f"ValueError: {error}"


class _MemoPair:
    """A sender and two receivers on one link, one taking the sender's memo and one decoding all."""

    def __init__(self, key: bytes | None) -> None:
        stamps = iter(range(NOW_STAMP, 2**48, 1_000))
        self.memo = PacketMemo()
        self.sender = MavlinkCodec(1, 1, signing_key=key, signing_timestamp=lambda: next(stamps))
        self.with_memo = MavlinkCodec(255, 190, signing_key=key, signing_timestamp=lambda: NOW_STAMP)
        self.without = MavlinkCodec(255, 190, signing_key=key, signing_timestamp=lambda: NOW_STAMP)
        self.sender.use_memo(self.memo)
        self.with_memo.use_memo(self.memo)
        self.sent: list[bytes] = []

    def deliver(self, packet: bytes) -> bool:
        got = _decode_checked(self.with_memo, packet)
        expected = _decode_checked(self.without, packet)
        _require(_fields(got) == _fields(expected), f"the memo's message is a decode's: {got} vs {expected}")
        _require(self.with_memo.stats == self.without.stats, "the memo's counts are a decode's")
        _require(_view_of(got) == _view_of(expected), "the memo's typed view is a decode's")
        return got is not None


def memo_target() -> Target:
    """Differential: what a codec takes from the packet memo must be what a full decode gives."""
    pairs = {True: _MemoPair(KEY), False: _MemoPair(None)}
    source = one_of(pick(seed_packets()), random_packet(unknown=False), random_packet(OFNAV_IDS))
    steps = ("as_sent", "again", "older", "flip")

    def generate(r: random.Random) -> tuple[bool, bytes, list[tuple[str, int]]]:
        actions = [(r.choice(steps), r.randrange(301)) for _ in range(r.randint(1, 4))]
        return r.random() < 0.5, source(r), actions

    def run(case: tuple[bool, bytes, list[tuple[str, int]]]) -> bool:
        signed, packet, steps = case
        pair = pairs[signed]
        message = _message_of(packet) or _seed_messages()[0]
        sent = pair.sender.encode(message)
        pair.sent = [*pair.sent[-15:], sent]
        accepted = False
        for step, number in steps:
            if step == "older":
                sent = pair.sent[number % len(pair.sent)]
            elif step == "flip":
                flipped = bytearray(sent)
                flipped[number % len(flipped)] ^= 1 << (number % 8)
                sent = bytes(flipped)
            accepted = pair.deliver(sent)
        return accepted

    def size() -> tuple[int, int]:
        return max(len(p.memo) for p in pairs.values()), DEFAULT_CAPACITY

    return Target(
        "packet_memo", "MavlinkCodec.decode with a PacketMemo, against a full decode", generate, run, size
    )


def hand_made_message(r: random.Random) -> mavlink.MAVLink_message:
    """A dialect message made by hand (not decoded): its fields of any Python type and length."""
    wire = mavlink.mavlink_map[r.choice(OFNAV_IDS)]
    values: list[Any] = []
    for length in wire.array_lengths:
        if length and r.randrange(4):
            count = r.choice((length, length, 0, length - 1, length + 1))
            values.append([any_float(r) if r.random() < 0.8 else scalar(r) for _ in range(count)])
        else:
            values.append(r.choice((r.randint(0, 3), scalar(r), [scalar(r)])))
    message: mavlink.MAVLink_message = wire(*values)
    return message


def views_target() -> Target:
    codec = MavlinkCodec(255, 190)
    views = list(VIEWS.values())
    source = one_of(
        random_packet(OFNAV_IDS), random_packet(OFNAV_IDS), hand_made_message, pick(seed_packets())
    )

    def generate(r: random.Random) -> tuple[bytes | mavlink.MAVLink_message, type[DialectMessage] | None]:
        return source(r), r.choice(views) if r.randrange(4) == 0 else None

    def run(case: tuple[bytes | mavlink.MAVLink_message, type[DialectMessage] | None]) -> bool:
        source, view = case
        message = codec.decode(source) if isinstance(source, bytes) else source
        if message is None:
            return False
        reader = view or VIEWS.get(message.get_type())
        if reader is None:
            return False
        try:
            result = reader.from_message(message)
        except ValueError:
            return False
        _require(isinstance(result, reader), "from_message gives its own view")
        _require(reader.from_message(result.to_message()) == result, "a view survives its own message")
        return True

    return Target("mavlink_views", "the typed views' from_message (protocol.mavlink.messages)", generate, run)


def datagram_target() -> Target:
    """The ground's MAVLink endpoint's intake: a client's datagram parsed, then admitted and routed."""
    parser = DatagramParser()
    router = MavlinkRouter(RouterConfig(vehicle_system_id=1, max_rate_hz=1e9, timeout_us=10**12))
    address = ("127.0.0.1", 14_580)
    packets = seed_packets() + seed_packets_v1()
    piece = one_of(pick(packets), random_packet(), mutated(pick(packets), 12), some_bytes(40))
    clock = iter(range(0, 2**62, 1_000))

    def run(datagram: bytes) -> bool:
        now = next(clock)
        _require(router.admit(address, now) is Admission.ACCEPTED, "a client within its rate is admitted")
        parsed = parser.parse(datagram)
        _require(
            (parsed.malformed == 0) == (parsed.error == ""), "malformed packets are counted with a reason"
        )
        _require(bool(datagram) or parsed.malformed == 0, "an empty datagram holds nothing")
        for message in parsed.messages:
            _require(not isinstance(message, mavlink.MAVLink_unknown), "unknown messages are dropped")
        router.malformed(address, parsed.malformed, parsed.error)
        for message in parsed.messages:
            router.from_client(address, Routing.of(message), now)
        return parsed.malformed == 0

    def size() -> tuple[int, int]:
        identities = sum(len(c.identities) for c in router._clients.values())
        return identities, 256 * 256

    return Target(
        "mavlink_datagrams",
        "DatagramParser.parse and the router's intake (ground MAVLink endpoint)",
        lambda r: b"".join(piece(r) for _ in range(r.randint(1, 3))),
        run,
        size,
    )


# -------------------------------------------------------------------------------- video, map, logs


def _frames() -> list[VideoFrame]:
    rng = np.random.default_rng(1)
    sizes = ((1, 1), (3, 2), (8, 6), (32, 24))
    return [
        VideoFrame(1_000 * i, i, rng.integers(0, 256, (h, w), dtype=np.uint8))
        for i, (w, h) in enumerate(sizes)
    ]


def video_frame_target() -> Target:
    seeds = [encode_frame(f) for f in _frames()]
    header = struct.Struct("<4sBBHHHIQ")

    def fields(r: random.Random) -> bytes:
        """A header of chosen fields (sizes at their edges), then as many pixels as it says, or one
        fewer or more."""
        width, height = r.choice((0, 1, 2, 8, 255, 65535)), r.choice((0, 1, 2, 6, 255, 65535))
        magic = r.choice((b"OFVF", b"OFGM", b"\x00" * 4))
        head = header.pack(
            magic, r.randrange(3), r.randrange(3), width, height, 0, r.randrange(2**32), r.randrange(2**64)
        )
        return head + bytes(max(0, min(width * height + r.randint(-2, 2), 4_096)))

    def run(payload: bytes) -> bool:
        try:
            frame = decode_frame(payload)
        except FrameError:
            return False
        pixels = frame.pixels
        _require(
            pixels.dtype == np.uint8 and pixels.shape == (frame.height, frame.width), "a frame's pixels fit"
        )
        _require(frame.width * frame.height > 0, "a frame is not empty")
        return True

    return Target("video_frame", "protocol.video.decode_frame", one_of(hostile_bytes(seeds, 32), fields), run)


def _ground_maps() -> list[bytes]:
    rng = np.random.default_rng(2)
    maps = [
        GroundMap(rng.integers(0, 256, (h, w), dtype=np.uint8), 0.05, (1.0, -2.0), seq)
        for seq, (w, h) in enumerate(((1, 1), (4, 3), (16, 16)))
    ]
    return [encode_ground_map(m) for m in maps]


def ground_map_target() -> Target:
    header = struct.Struct("<4sBBHHHIdddI")

    def fields(r: random.Random) -> bytes:
        """A header with sides at their edges and any floats, then as many texels as it says, or one
        fewer or more."""
        width, height = r.choice((0, 1, 4, 2048, 2049, 65535)), r.choice((0, 1, 3, 2048, 2049, 65535))
        floats = (0.05 if r.random() < 0.3 else any_float(r) for _ in range(3))
        head = header.pack(b"OFGM", 1, 0, width, height, 0, 3, *floats, 0)
        return head + bytes(max(0, min(width * height + r.randint(-1, 1), 8_192)))

    def run(payload: bytes) -> bool:
        try:
            ground_map = decode_ground_map(payload)
        except GroundMapError:
            return False
        _require(
            math.isfinite(ground_map.metres_per_texel) and ground_map.metres_per_texel > 0,
            "a map has a scale",
        )
        _require(all(map(math.isfinite, ground_map.origin_ne_m)), "a map has an origin")
        return True

    return Target(
        "ground_map",
        "protocol.ground_map.decode_ground_map",
        one_of(hostile_bytes(_ground_maps(), 48), fields),
        run,
    )


def _video_logs(folder: Path) -> list[bytes]:
    files = []
    for name, encodings in (
        ("both", (FrameEncoding.JPEG, FrameEncoding.PNG)),
        ("png", (FrameEncoding.PNG,)),
        ("none", ()),
    ):
        path = folder / f"seed-{name}.frames"
        writer = VideoLogWriter(path, epoch_us=1_767_225_600_000_000)
        for i, encoding in enumerate(encodings):
            writer.write_frame(1_000 * i, _frames()[2], encoding)
        if encodings:
            writer.write_ground_map(5_000, _ground_maps()[1])
        writer.close()
        files.append(path.read_bytes())
    return files


def video_log_target(folder: Path) -> Target:
    seeds = _video_logs(folder)
    record = struct.Struct("<BIq")
    # The first record of a seed file is a frame: its header (14 bytes), then its image, cut anywhere.
    frames = [seed[20 + record.size :] for seed in seeds[:2]]

    def frame_body(r: random.Random) -> bytes:
        body = r.choice(frames)
        return body[: r.choice((14, r.randint(14, len(body)), len(body)))]

    bodies = one_of(some_bytes(40), pick(_ground_maps()), frame_body)

    def structured(r: random.Random) -> bytes:
        """A good file header, then records of any kind whose length fields may lie."""
        out = seeds[2]
        for _ in range(r.randint(0, 3)):
            body = bodies(r)
            lie = r.choice((0, 0, 0, -1, 1, 2**31))
            out += record.pack(r.randrange(4), max(0, len(body) + lie), r.randrange(-(2**63), 2**63)) + body
        return out

    path = folder / "fuzz.frames"

    def run(data: bytes) -> bool:
        path.write_bytes(data)
        try:
            log = read_video_log(path)
        except VideoLogError:
            return False
        _require(not (log.truncated or log.unknown_records) or log.problem != "", "what is skipped is said")
        for frame in log.frames:
            try:
                pixels = frame.decode().pixels
            except VideoLogError:
                continue
            _require(pixels.dtype == np.uint8 and pixels.ndim == 2 and pixels.size > 0, "a frame is an image")
        for ground_map in log.ground_maps:
            try:
                decode_ground_map(ground_map.payload)
            except GroundMapError:
                continue
        return True

    return Target(
        "video_log",
        "protocol.video_log.read_video_log, FrameRecord.decode",
        one_of(hostile_bytes(seeds, 60), structured),
        run,
    )


def _tlogs(folder: Path) -> list[bytes]:
    signed = MavlinkCodec(1, 1, signing_key=KEY, signing_timestamp=lambda: NOW_STAMP)
    files = []
    for name, packets in (
        ("v2", seed_packets()),
        ("signed", [signed.encode(m) for m in _seed_messages()]),
        ("v1", seed_packets_v1()),
    ):
        path = folder / f"seed-{name}.tlog"
        with TlogWriter(path) as writer:
            for i, packet in enumerate(packets):
                writer.write(20_000 * i, packet)
        files.append(path.read_bytes())
    return files


def tlog_target(folder: Path) -> Target:
    seeds = _tlogs(folder)
    packets = one_of(pick(seed_packets()), random_packet(), some_bytes(30))

    def records(r: random.Random) -> bytes:
        """Records of plausible stamps (now and then not) and packets good, random or junk."""
        out = b""
        for _ in range(r.randint(0, 4)):
            stamp = r.randrange(*_PLAUSIBLE_US) if r.randrange(4) else r.randrange(2**64)
            out += stamp.to_bytes(8, "big") + packets(r)
        return out

    path = folder / "fuzz.tlog"
    codec = MavlinkCodec(255, 190)

    def run(data: bytes) -> bool:
        path.write_bytes(data)
        try:
            tlog = read_tlog(path)
        except TlogError:
            return False
        n = len(tlog)
        framed = int(tlog.lengths.sum()) + 8 * n
        _require(framed + tlog.skipped_bytes == len(data), f"every byte is a record or skipped: {tlog}")
        _require(bool(tlog.skips or tlog.truncated) == (tlog.problem != ""), "what is skipped is said")
        for i in range(n):
            packet = tlog.packet(i)
            _require(
                len(packet) == int(tlog.lengths[i]) and packet[:1] in (b"\xfd", b"\xfe"), "a record frames"
            )
            _require(_PLAUSIBLE_US[0] <= int(tlog.stamps_us[i]) < _PLAUSIBLE_US[1], "a record has a stamp")
            _decode_checked(codec, packet)
        return True

    return Target(
        "tlog",
        "protocol.mavlink.tlog.read_tlog, then each packet decoded",
        one_of(hostile_bytes(seeds, 30), records, mutated(records, 30)),
        run,
    )


# ------------------------------------------------------------------------------ control requests


def control_request_target() -> Target:
    def run(payload: bytes) -> bool:
        try:
            body = decode_request(payload)
        except ValueError:
            return False
        _require(isinstance(body, dict), "a request is an object")
        return True

    return Target("control_request", "protocol.runtime.control.decode_request", json_payload(json_value), run)


def _request_target(
    name: str,
    entry: str,
    objects: Gen[Any],
    parse: Callable[[dict[str, Any]], Any],
    check: Callable[[Any], None],
) -> Target:
    def run(payload: bytes) -> bool:
        try:
            request = parse(decode_request(payload))
        except ValueError:  # RequestError among them
            return False
        check(request)
        return True

    return Target(name, entry, json_payload(objects), run)


def operator_command_target() -> Target:
    words = (*COMMAND_WORDS, *TRAJECTORY_NAMES, *PATH_SHAPES)
    names = [
        "force",
        "height_m",
        "velocity_ne_mps",
        "climb_rate_mps",
        "yaw_rate_radps",
        "position_ne_m",
        "yaw_deg",
        "roll",
        "pitch",
        "yaw",
        "thrust",
        "name",
        "shape",
        "centre_ne_m",
        "size_m",
        "speed_mps",
        "laps",
        "rate_hz",
    ]

    arguments_of: dict[str, list[str]] = {}
    for command in get_args(OperatorCommand):
        arguments_of.setdefault(command.DO, []).extend(f.name for f in dataclass_fields(command))

    def check(command: Any) -> None:
        _require(parse_operator_command(command.to_json()) == command, "a command survives its JSON")

    return _request_target(
        "operator_command",
        "decode_request, then operator_requests.parse_operator_command",
        request_object("do", words, names, arguments_of),
        parse_operator_command,
        check,
    )


def link_request_target() -> Target:
    words = (*(op.value for op in LinkOp), "up", "down", "both", "uplink", "downlink")
    setting_names = [f for f in LinkSettings.__dataclass_fields__]
    arguments_of = {
        "loss": ["pct", "direction"],
        "delay": ["ms", "jitter_ms", "direction"],
        "bandwidth": ["bps"],
    }
    requests = request_object("op", words, ("direction", "pct", "ms", "jitter_ms", "bps"), arguments_of)

    def objects(r: random.Random) -> dict[str, Any]:
        body = requests(r)
        kind = r.randrange(3)
        if kind == 1:
            names = r.sample([*setting_names, "latency"], r.randint(0, 4))
            body["settings"] = {name: argument_value(r) for name in names}
        elif kind == 2:
            body["settings"] = json_value(r)
        return body

    def check(request: Any) -> None:
        request.applied_to(LinkSettings())  # checked when parsed: applying it cannot fail
        _require(
            parse_link_request(json.loads(json.dumps(request.to_json()))) == request,
            "a request survives its JSON",
        )

    return _request_target(
        "link_request",
        "decode_request, then link_requests.parse_link_request",
        objects,
        parse_link_request,
        check,
    )


def fault_target() -> Target:
    words = tuple(kind.value for kind in FaultKind)

    def check(fault: Any) -> None:
        _require(parse_fault(fault.to_json()) == fault, "a fault survives its JSON")

    return _request_target(
        "fault",
        "decode_request, then protocol.faults.parse_fault",
        request_object("kind", words, ("duration_s", "magnitude", "sensor")),
        parse_fault,
        check,
    )


# ------------------------------------------------------------------------------------ files of text


def config_target(folder: Path) -> Target:
    text = DEFAULT_CONFIG_PATH.read_text()
    base = tomllib.loads(text)
    schema = _keys(OfnavConfig)
    defaults = {_env_name(k): k for k in schema}

    default = load_config(use_file=False)

    def valid(name: str) -> str:
        key = defaults.get(name)
        if key is None:
            return "1"
        value: Any = default
        for part in key.split("."):
            value = getattr(value, part)
        return value if isinstance(value, str) else toml_value(value)

    texts = toml_source([base], [text])
    files = one_of(texts, texts, lambda r: mutate(r, texts(r).encode(), 4_000))
    environs = env_overrides(sorted(defaults), valid)
    path = folder / "ofnav.toml"

    def run(case: tuple[str | bytes, dict[str, str]]) -> bool:
        content, environ = case
        if isinstance(content, str):
            path.write_text(content)
        else:
            path.write_bytes(content)
        try:
            load_config(path, environ)
        except ConfigError:
            return False
        return True

    return Target(
        "config",
        "protocol.runtime.config.load_config (file and OFNAV_* overrides)",
        lambda r: (files(r), environs(r)),
        run,
    )


def scenario_target() -> Target:
    folder = resources.files("ofnav.scenarios")
    texts = sorted(p.read_text() for p in folder.iterdir() if p.name.endswith(".toml"))
    bases = [tomllib.loads(t) for t in texts]

    def run(text: str) -> bool:
        try:
            scenario = parse_scenario(text, "fuzz.toml")
        except ScenarioError:
            return False
        _require(
            scenario.duration_s > 0 and len(scenario.commands) > 0, "a scenario has a length and commands"
        )
        return True

    return Target("scenario", "ofnav.scenarios.spec.parse_scenario", toml_source(bases, texts), run)


def parameters_target() -> Target:
    names = ("OFNAV_HOVER_T", "MPC_XY_VEL_MAX", "X", "a,b")
    odd = ("nan", "inf", "-inf", "1e999", "1_000", "0x10", "", "1,5", "9" * 400)

    def line(r: random.Random) -> str:
        kind = r.randrange(4)
        if kind <= 1:
            value = repr(any_float(r)) if kind == 0 else r.choice(odd)
            return f"{r.choice(names)} {value}"
        return any_text(r, surrogates=False) if kind == 2 else "# comment"

    def text(r: random.Random) -> str:
        return "\n".join(line(r) for _ in range(r.randint(0, 5)))

    def run(content: str) -> bool:
        try:
            values = parse_parameters(content, "fuzz.parm")
        except StoreError:
            return False
        _require(all(math.isfinite(v) for v in values.values()), "parameters are finite")
        return True

    return Target("parameters_file", "onboard.parameters.store.parse_parameters", text, run)


def control_reply_target() -> Target:
    """What a control client makes of a reply (``ControlClient.ask``): the JSON of each reply type,
    changed as the TOML documents are, or any JSON value."""
    direction = DirectionStatus(LinkSettings(bandwidth_bps=1e6), LinkCounters())
    samples: list[tuple[type[Any], Any]] = [
        (CommandReply, CommandReply("take-off", 3, 1.5)),
        (
            LinkStatus,
            LinkStatus(
                {"uplink": direction}, RelayStatus(), {"127.0.0.1:1": 2}, ("127.0.0.1", 1), ("127.0.0.1", 2)
            ),
        ),
        (
            GroundStatus,
            GroundStatus(
                VehicleStatus(),
                None,
                LinkStats(),
                LinkStats(),
                VideoStatus(),
                CommandsStatus(),
                None,
                FlowRateStatus(),
                None,
            ),
        ),
    ]
    documents = [(kind, to_json(sample)) for kind, sample in samples]

    def generate(r: random.Random) -> tuple[type[Any], Any]:
        kind, document = r.choice(documents)
        return kind, changed_document(r, document) if r.randrange(4) else json_value(r)

    def run(case: tuple[type[Any], Any]) -> bool:
        kind, body = case
        try:
            reply = from_json(kind, json.loads(json.dumps(body)))
        except RequestError:
            return False
        _require(isinstance(reply, kind), "a reply is of its type")
        return True

    return Target(
        "control_reply", "json_dataclass.from_json of each reply (ControlClient.ask)", generate, run
    )


def make_targets(folder: Path) -> dict[str, Target]:
    """Every target, by name; ``folder`` holds the files the file readers are given."""
    targets = [
        codec_target(),
        signed_codec_target(),
        memo_target(),
        views_target(),
        datagram_target(),
        video_frame_target(),
        ground_map_target(),
        video_log_target(folder),
        tlog_target(folder),
        control_request_target(),
        operator_command_target(),
        link_request_target(),
        fault_target(),
        config_target(folder),
        scenario_target(),
        parameters_target(),
        control_reply_target(),
    ]
    return {t.name: t for t in targets}


TARGET_NAMES = (
    "mavlink_codec",
    "mavlink_codec_signed",
    "packet_memo",
    "mavlink_views",
    "mavlink_datagrams",
    "video_frame",
    "ground_map",
    "video_log",
    "tlog",
    "control_request",
    "operator_command",
    "link_request",
    "fault",
    "config",
    "scenario",
    "parameters_file",
    "control_reply",
)
