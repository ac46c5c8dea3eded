"""Hostile but structured input for ofnav's decoders and parsers, as generators of a seeded random
source, and as Hypothesis strategies of them (:func:`strategy`); :mod:`bench.fuzz_targets` feeds them
to each decoder, ``bench/fuzz.py`` (input ``i`` is the generator's output for seed ``i``: any failure
is reproduced from its number) and ``tests/test_fuzz_decoders.py`` (Hypothesis picks the seeds) run
them. Generators rather than composite strategies: Hypothesis costs about a millisecond a draw on a
busy machine, and a structured input takes dozens of draws; a generator takes one.

What they make, by kind of input:

- bytes: random bytes, and valid encodings mutated (:func:`mutate`: bit flips, bytes set to extreme
  values, truncation, extension, insertion, deletion, a slice repeated, a 2/4/8-byte field set to an
  extreme integer), biased towards the headers where the lengths and kinds live;
- MAVLink 2 packets framed by hand (:func:`frame_v2`): random payloads of every dialect message with
  the CRC fixed up (so pymavlink's payload parser and the typed views are reached), payloads shorter
  or longer than the type's, unknown message ids, and signed packets (:func:`sign`);
- JSON: values of every type (huge integers, NaN and the infinities, strings, deep nesting), as
  objects with a request's own keys and words, then serialised, sometimes mutated as bytes;
- TOML: a valid file (the shipped configuration, the shipped scenarios) with keys removed, renamed,
  added, or set to values of another type, huge, NaN or infinite (:func:`changed_document`), written
  out by :func:`toml_text`, sometimes then mutated as text.
"""

from __future__ import annotations

import hashlib
import json
import math
import random
import re
import struct
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

from hypothesis import strategies as st

from protocol.mavlink import ofnav as mavlink

T = TypeVar("T")
#: A generator: one input from a random source.
Gen = Callable[[random.Random], T]


def strategy(generate: Gen[T]) -> st.SearchStrategy[T]:
    """The Hypothesis strategy of a generator: Hypothesis draws the seed."""
    return st.integers(0, 2**64 - 1).map(lambda seed: generate(random.Random(seed)))


def one_of(*generators: Gen[Any]) -> Gen[Any]:
    """A generator that uses one of ``generators``, each as likely (list one twice to weigh it)."""
    return lambda r: r.choice(generators)(r)


def pick(values: Sequence[T]) -> Gen[T]:
    return lambda r: r.choice(values)


def some_bytes(max_size: int, min_size: int = 0) -> Gen[bytes]:
    return lambda r: r.randbytes(r.randint(min_size, max_size))


# --------------------------------------------------------------------------------------------- bytes

#: Integers at the edges of the fields a header holds (lengths, sizes, counts, times).
EXTREME_INTS = (
    0,
    1,
    0x7F,
    0x80,
    0xFF,
    0x7FFF,
    0x8000,
    0xFFFF,
    0x7FFF_FFFF,
    0xFFFF_FFFF,
    2**63 - 1,
    2**64 - 1,
)


def mutate(r: random.Random, seed: bytes, header_bytes: int = 64) -> bytes:
    """``seed`` with one to four mutations; half of them land within the first ``header_bytes``."""
    data = bytearray(seed)
    for _ in range(r.randint(1, 4)):
        size = len(data)
        limit = max(1, min(size, header_bytes) if r.random() < 0.5 else size)
        at = r.randrange(limit) if size else 0
        kind = r.randrange(8)
        if kind == 0 and size:
            data[at] ^= 1 << r.randrange(8)
        elif kind == 1 and size:
            data[at] = r.choice((0x00, 0x01, 0x7F, 0x80, 0xFE, 0xFF))
        elif kind == 2:
            del data[at:]
        elif kind == 3:
            data += r.randbytes(r.randint(1, 64))
        elif kind == 4:
            data[at:at] = r.randbytes(r.randint(1, 16))
        elif kind == 5:
            del data[at : at + r.randint(1, 16)]
        elif kind == 6:
            data[at:at] = data[at : at + r.randint(1, 32)]
        else:
            width = r.choice((2, 4, 8))
            value = r.choice(EXTREME_INTS) & ((1 << (8 * width)) - 1)
            data[at : at + width] = value.to_bytes(width, r.choice(("little", "big")))
    return bytes(data)


def mutated(source: Gen[bytes], header_bytes: int = 64) -> Gen[bytes]:
    return lambda r: mutate(r, source(r), header_bytes)


def hostile_bytes(seeds: Sequence[bytes], header_bytes: int = 64) -> Gen[bytes]:
    """Random bytes, the valid ``seeds`` themselves, and the seeds mutated (most often)."""
    pool = pick(list(seeds))
    changed = mutated(pool, header_bytes)
    return one_of(some_bytes(300), pool, changed, changed, changed)


# ------------------------------------------------------------------------------------------ MAVLink

#: The dialect's message classes by id (common, minimal and ofnav's own).
MESSAGE_TYPES = dict(sorted(mavlink.mavlink_map.items()))
MESSAGE_IDS = tuple(MESSAGE_TYPES)
#: The ofnav dialect's own messages (the typed views read them).
OFNAV_IDS = tuple(i for i, wire in MESSAGE_TYPES.items() if wire.msgname.startswith("OFNAV_"))


def frame_v2(
    message_id: int,
    payload: bytes,
    *,
    seq: int = 0,
    system: int = 1,
    component: int = 1,
    incompat: int = 0,
    crc_extra: int | None = None,
) -> bytes:
    """A MAVLink 2 packet of ``payload`` with a good CRC (``crc_extra`` of the message id when it is a
    dialect message, else the given one or 0). A payload over 255 bytes is cut there."""
    payload = payload[:255]
    header = bytes([mavlink.PROTOCOL_MARKER_V2, len(payload), incompat, 0, seq, system, component])
    header += message_id.to_bytes(3, "little")
    if crc_extra is None:
        wire = MESSAGE_TYPES.get(message_id)
        crc_extra = wire.crc_extra if wire is not None else 0
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + crc.crc.to_bytes(2, "little")


def reframe(packet: bytes, **changes: int) -> bytes:
    """An unsigned MAVLink 2 ``packet`` framed again, its header fields changed (``seq``, ``system``,
    ``component``, ``incompat``), its CRC good."""
    fields = {"seq": packet[4], "system": packet[5], "component": packet[6], "incompat": packet[2], **changes}
    return frame_v2(int.from_bytes(packet[7:10], "little"), packet[10:-2], **fields)


def sign(packet: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """An unsigned MAVLink 2 ``packet`` signed as MAVLink 2 signing does: the SIGNED flag set (the CRC
    made again over it), then link id, timestamp (10 us units, 48 bits) and the first 6 bytes of
    SHA-256(key + packet + link id + timestamp)."""
    body = reframe(packet, incompat=packet[2] | mavlink.MAVLINK_IFLAG_SIGNED)
    block = bytes([link_id]) + (timestamp % 2**48).to_bytes(6, "little")
    return body + block + hashlib.sha256(key + body + block).digest()[:6]


def random_packet(ids: Sequence[int] = MESSAGE_IDS, unknown: bool = True) -> Gen[bytes]:
    """A packet of a dialect message (of ``ids``) with random payload bytes and a good CRC: the
    payload as long as the type's, or cut (MAVLink 2 trims trailing zeros), or longer; with
    ``unknown``, now and then a message id the dialect does not have."""

    def generate(r: random.Random) -> bytes:
        if unknown and r.randrange(16) == 0:
            return frame_v2(r.randrange(2**24), r.randbytes(r.randint(0, 64)), crc_extra=r.randrange(256))
        message_id = r.choice(ids)
        size = MESSAGE_TYPES[message_id].unpacker.size
        length = r.choice((size, size, r.randint(0, size), r.randint(size, min(255, size + 16))))
        payload = r.randbytes(length)
        if r.random() < 0.5:
            payload = payload.rstrip(b"\x00")  # as a sender trims it
        return frame_v2(
            message_id, payload, seq=r.randrange(256), system=r.randrange(256), component=r.randrange(256)
        )

    return generate


# ------------------------------------------------------------------------------------------ numbers

#: Integers JSON carries that a float does not (10^309), or that a float rounds.
HUGE_INTS = (2**53 + 1, 2**63, 2**64, 10**308, 10**309, -(10**400))
SPECIAL_FLOATS = (0.0, -0.0, 5e-324, 2.2e-308, 1e308, -1e308, math.nan, math.inf, -math.inf, 0.5, -1.0, 1.0)


def any_float(r: random.Random) -> float:
    """A float: special values, ordinary magnitudes, or any 64-bit pattern (NaNs with payloads too)."""
    kind = r.randrange(4)
    if kind == 0:
        return r.choice(SPECIAL_FLOATS)
    if kind == 1:
        return r.uniform(-50.0, 50.0)
    if kind == 2:
        return r.choice((-1, 1)) * 10.0 ** r.uniform(-320, 308)
    value: float = struct.unpack("<d", r.randbytes(8))[0]
    return value


def any_int(r: random.Random) -> int:
    kind = r.randrange(4)
    if kind == 0:
        return r.randint(-5, 5)
    if kind == 1:
        return r.choice(HUGE_INTS)
    if kind == 2:
        return r.choice(EXTREME_INTS) * r.choice((1, -1))
    return r.randint(-(2**70), 2**70)


_ALPHABET = "aZ0_-. /:\\\"'#=[]{},\n\t\x00\x7f\u00e9\u2028\U0001f600\ud800"


def any_text(r: random.Random, max_size: int = 20, surrogates: bool = True) -> str:
    """Text: letters and the characters that matter to JSON, TOML and paths; a lone surrogate too
    (JSON escapes one) unless the text is to be written as UTF-8 (``surrogates`` False)."""
    text = "".join(r.choice(_ALPHABET) for _ in range(r.randint(0, max_size)))
    return text if surrogates else text.replace("\ud800", "\ufffd")


# --------------------------------------------------------------------------------------------- JSON


def scalar(r: random.Random, words: Sequence[str] = ()) -> Any:
    """A JSON scalar of any type, the extremes included; ``words`` (a request's own words) often."""
    kind = r.randrange(7 if words else 6)
    if kind == 0:
        return None
    if kind == 1:
        return r.random() < 0.5
    if kind == 2:
        return any_int(r)
    if kind == 3:
        return any_float(r)
    if kind == 4:
        return r.uniform(-10.0, 10.0)
    if kind == 5:
        return any_text(r)
    return r.choice(words)


def json_value(r: random.Random, words: Sequence[str] = (), depth: int = 3) -> Any:
    """Any JSON value: scalars, and lists and objects of them nested up to ``depth`` levels."""
    kind = r.randrange(4) if depth > 0 else 0
    if kind <= 1:
        return scalar(r, words)
    if kind == 2:
        return [json_value(r, words, depth - 1) for _ in range(r.randint(0, 4))]
    return {any_text(r, 8): json_value(r, words, depth - 1) for _ in range(r.randint(0, 4))}


def argument_value(r: random.Random, words: Sequence[str] = ()) -> Any:
    """What an argument may hold: mostly a scalar or a short list of numbers (what requests take),
    now and then any JSON value."""
    kind = r.randrange(4)
    if kind <= 1:
        return scalar(r, words)
    if kind == 2:
        return [r.uniform(-10.0, 10.0) if r.random() < 0.7 else scalar(r) for _ in range(r.randint(0, 4))]
    return json_value(r, words)


def request_object(
    word_key: str,
    words: Sequence[str],
    argument_names: Sequence[str],
    arguments_of: Mapping[str, Sequence[str]] | None = None,
) -> Gen[dict[str, Any]]:
    """A JSON object as a request: ``word_key`` (``do``, ``op``, ``kind``) most often one of
    ``words``, some arguments with values of any type (mostly those ``arguments_of`` the word gives,
    else any of ``argument_names``), now and then a key of its own."""

    def generate(r: random.Random) -> dict[str, Any]:
        body: dict[str, Any] = {}
        if r.randrange(10):
            body[word_key] = r.choice(words) if r.randrange(4) else scalar(r)
        names = list(argument_names)
        word = body.get(word_key)
        own = arguments_of.get(word) if arguments_of and isinstance(word, str) else None
        if own is not None and r.randrange(5):
            names = list(own)
        for name in r.sample(names, r.randint(0, min(6, len(names)))):
            body[name] = argument_value(r, words)
        if r.randrange(8) == 0:
            body[any_text(r, 10)] = json_value(r)
        return body

    return generate


def deep_nesting(r: random.Random) -> bytes:
    """JSON nested deeper than a recursive parser goes (arrays and objects, closed or not)."""
    depth = r.choice((50, 1_000, 100_000))
    opener, closer = r.choice((("[", "]"), ('{"a":', "}")))
    return (opener * depth + ("1" + closer * depth if r.random() < 0.5 else "")).encode()


#: Payloads no generator is likely to hit: empty, a BOM, a surrogate, numbers past Python's digits.
ODD_PAYLOADS = (
    b"",
    b"\xff\xfe{}",
    b'{"do": "\xed\xa0\x80"}',
    b"1" * 5_000,
    b"[" + b"9" * 5_000 + b"]",
    b"NaN",
)


def json_payload(objects: Gen[Any]) -> Gen[bytes]:
    """``objects`` serialised (NaN and Infinity as Python writes them), or then mutated as bytes; any
    JSON value; deep nesting; bytes that are not UTF-8."""

    def serialised(r: random.Random) -> bytes:
        return json.dumps(objects(r)).encode("utf-8", "surrogatepass")

    return one_of(
        serialised,
        serialised,
        mutated(serialised, header_bytes=1_000),
        lambda r: json.dumps(json_value(r)).encode("utf-8", "surrogatepass"),
        deep_nesting,
        some_bytes(40),
        pick(ODD_PAYLOADS),
    )


# --------------------------------------------------------------------------------------------- TOML

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


class TomlLiteral(str):
    """TOML text written as it is (no quotes): a date-time, an integer of more digits than Python reads."""


def toml_value(value: Any) -> str:
    """``value`` as a TOML value on one line (tables inline)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, TomlLiteral):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def toml_text(document: dict[str, Any]) -> str:
    """``document`` as TOML text: one ``key = value`` line per top-level key."""
    return "".join(f"{toml_key(k)} = {toml_value(v)}\n" for k, v in document.items())


_TOML_ODD: tuple[Any, ...] = (
    10**30,
    -(10**30),
    10**400,
    TomlLiteral("9" * 5_000),
    TomlLiteral("1979-05-27T07:32:00Z"),
    TomlLiteral("1979-05-27"),
    "",
    " ",
    "udp/127.0.0.1:99999",
    "udp/[::1]:7447",
    "x" * 10_000,
    [],
    {},
    [{}],
    [[1], ["a"]],
)


def toml_scalar(r: random.Random) -> Any:
    """What a TOML value may be: of every type, extremes, NaN and the infinities, huge integers."""
    kind = r.randrange(6)
    if kind == 0:
        return r.random() < 0.5
    if kind == 1:
        return r.choice((r.randint(-3, 3), r.randint(-(2**63), 2**63 - 1)))
    if kind == 2:
        return any_float(r)
    if kind == 3:
        return any_text(r, 30, surrogates=False)
    if kind == 4:
        return [r.randint(-3, 3) for _ in range(r.randint(0, 4))]
    return r.choice(_TOML_ODD)


TomlPath = tuple[str | int, ...]


def paths_of(value: Any, prefix: TomlPath = ()) -> list[TomlPath]:
    """The paths (keys and list indices) of every table, array and leaf within ``value``."""
    paths: list[TomlPath] = [prefix] if prefix else []
    if isinstance(value, dict):
        for key, item in value.items():
            paths += paths_of(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            paths += paths_of(item, (*prefix, index))
    return paths


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def changed_document(r: random.Random, base: dict[str, Any]) -> dict[str, Any]:
    """``base`` (a parsed TOML file) with one to four changes: a key or item removed, a value
    replaced by one of any type or an extreme one, a key renamed (a typo) or a key added."""
    document = _copy(base)
    for _ in range(r.randint(1, 4)):
        paths = paths_of(document)
        if not paths:
            break
        path = r.choice(paths)
        parent: Any = document
        for step in path[:-1]:
            parent = parent[step]
        last = path[-1]
        kind = r.randrange(5)
        if kind == 0:
            del parent[last]
        elif kind in (1, 2):
            parent[last] = toml_scalar(r)
        elif kind == 3 and isinstance(last, str):
            parent[last + r.choice(("_", "s", "x"))] = parent.pop(last)
        elif isinstance(parent, dict):
            parent[any_text(r, 12, surrogates=False) or "k"] = toml_scalar(r)
    return document


#: TOML no recursive reader survives, and integers past Python's digits.
ODD_TOML = ("a = " + "[" * 5_000, "a = " + "{b = " * 2_000, "a = " + "9" * 5_000, "a = [1, 2", "\ufeffa = 1")


def toml_source(bases: Sequence[dict[str, Any]], texts: Sequence[str]) -> Gen[str]:
    """TOML text: the valid ``texts``; a base document changed (:func:`changed_document`) and written
    out, then now and then mutated as text; and text of any kind."""

    def changed(r: random.Random) -> str:
        return toml_text(changed_document(r, r.choice(bases)))

    def garbled(r: random.Random) -> str:
        return mutate(r, changed(r).encode(), 4_000).decode("utf-8", "replace")

    return one_of(
        pick(list(texts)),
        changed,
        changed,
        changed,
        garbled,
        lambda r: any_text(r, 60, surrogates=False),
        pick(ODD_TOML),
    )


_ENV_ODD = (
    "nan",
    "inf",
    "-inf",
    "1e999",
    "true",
    "[1, 2]",
    '"quoted',
    "'",
    "{a = 1}",
    "9" * 400,
    "9" * 5_000,
)


def env_overrides(names: Sequence[str], valid: Callable[[str], str]) -> Gen[dict[str, str]]:
    """``OFNAV_*`` variables: configuration keys' names (``names``), mistyped ones and others, each
    with the text of a valid value (``valid(name)``), or any text, an extreme or a TOML value."""

    def value(r: random.Random, name: str) -> str:
        kind = r.randrange(4)
        if kind == 0:
            return valid(name)
        if kind == 1:
            return any_text(r, surrogates=False).replace("\x00", "")
        if kind == 2:
            return r.choice(_ENV_ODD)
        return toml_value(toml_scalar(r))

    def generate(r: random.Random) -> dict[str, str]:
        environ = {}
        for _ in range(r.randint(0, 4)):
            name = r.choice(names)
            if r.randrange(6) == 0:
                name = r.choice(
                    (name + "X", name[:-1], "OFNAV_" + "".join(r.choices("ABCZ_", k=r.randint(0, 12))))
                )
            environ[name] = value(r, name)
        return environ

    return generate
