"""The packets a process's own codecs encoded, by their exact bytes, with what a decode of them gives.

In lockstep every node runs in one process, and each packet one codec encodes is decoded by one or
more others (the receivers and the recorder): a pymavlink decode each time, which checks the CRC and
the signature, unpacks the fields and builds the message. A :class:`PacketMemo`, made by the lockstep
wiring (:mod:`ofnav.flight`) and given to every codec of the flight, keeps each packet they encode with
the key it was signed with; a receiving codec that finds a packet in it takes the message from the
memo (:meth:`MemoEntry.received`) instead of decoding it.

What the memo vouches for is only what the bytes themselves settle: these exact bytes came out of
pymavlink's pack, so their framing and CRC hold and their signature is good under the recorded key.
What depends on the receiver is still the receiver's to check (:meth:`MavlinkCodec.decode
<protocol.mavlink.codec.MavlinkCodec.decode>`): a signed link takes the memo's word only for a
packet signed with its own key, and still refuses unsigned, replayed and stale packets, and advances
its signing state as a decode would. Bytes that are not in the memo (anything from outside the
process, or one bit changed) take the full, checked decode.

The message a receiver gets is what pymavlink's decode gives for the same bytes, field for field
(float32 rounding and all): :func:`decode_payload` does the payload part of ``MAVLink.decode``
without its checks, once per packet, and each receiver gets its own copy (its own lists, header and
buffer, as from a decode). The copies of one packet share one cache of typed views
(:func:`protocol.mavlink.messages.share_views`), so a view is built and checked once per packet.

The memo is bounded (``capacity`` packets, the oldest forgotten first): a packet delivered after it is
forgotten is decoded in full, which gives the same message, slower.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.messages import share_views

_V2_HEADER_LEN = 10
_CRC_LEN = 2
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
#: Packets kept: about 0.4 s of a lockstep flight's traffic (~290 packets per simulated second), longer
#: than a packet waits on a bus (the radio's latency and jitter are tens of milliseconds). Not more:
#: every message kept is objects the garbage collector walks through (measured: 4096 cost more CPU
#: than the decodes saved, 512 saved 1.5 %, 128 saved 4 % of a flight's CPU time).
DEFAULT_CAPACITY = 128

# What a constructor argument is made of in the unpacked tuple.
_SCALAR, _TEXT, _ARRAY = 0, 1, 2


@dataclass(frozen=True)
class PayloadLayout:
    """How pymavlink's decode lays one message type's unpacked payload out into constructor arguments,
    worked out once per type (pymavlink works it out again for every packet).

    Attributes:
        wire: the pymavlink class.
        fields: per constructor argument (declared order): where it starts in the unpacked tuple
            (pymavlink's ``sum(lengths[:order])``), how many values it spans (``lengths[order]``) and
            what it is: a scalar, a string (``char``, unpacked as bytes: its trailing NULs are
            stripped) or an array (a list).
        list_fields: the attributes that hold a list (the arrays).
        pick: for a type of scalars only, the constructor arguments out of the unpacked tuple in one
            call; None otherwise.
        prototype: the attributes of a message of the type as its constructor leaves them, for a type
            whose constructor only stores its arguments (no string to decode); None otherwise.
    """

    wire: type[mavlink.MAVLink_message]
    fields: tuple[tuple[int, int, int], ...]
    list_fields: tuple[str, ...]
    pick: Callable[[Sequence[Any]], tuple[Any, ...]] | None
    prototype: dict[str, Any] | None

    @classmethod
    def of(cls, wire: type[mavlink.MAVLink_message]) -> PayloadLayout:
        lengths, orders = wire.lengths, wire.orders
        fields = []
        for kind, order in zip(wire.fieldtypes, orders, strict=True):
            length = lengths[order]
            shape = _TEXT if kind == "char" else _ARRAY if length > 1 else _SCALAR
            fields.append((sum(lengths[:order]), length, shape))
        names = wire.fieldnames
        lists = tuple(name for name, (_, _, shape) in zip(names, fields, strict=True) if shape == _ARRAY)
        pick = None
        if all(shape == _SCALAR for _, _, shape in fields):
            tips = [tip for tip, _, _ in fields]
            pick = itemgetter(*tips) if len(tips) > 1 else (lambda values: (values[tips[0]],))
        prototype = None
        if not any(shape == _TEXT for _, _, shape in fields):
            zeros = [[0] * length if shape == _ARRAY else 0 for _, length, shape in fields]
            construct: Callable[..., mavlink.MAVLink_message] = wire  # the subclass's own arguments
            prototype = dict(vars(construct(*zeros)))
        return cls(wire, tuple(fields), lists, pick, prototype)


def message_id_of(packet: bytes) -> int:
    """The message id in a MAVLink 2 header (bytes 7 to 9, little-endian)."""
    return packet[7] | packet[8] << 8 | packet[9] << 16


def decode_payload(packet: bytes, layout: PayloadLayout) -> mavlink.MAVLink_message | None:
    """The message pymavlink's ``MAVLink.decode`` makes of the well-formed MAVLink 2 ``packet`` of
    ``layout.wire``, as an unsigned link decodes it (not marked signed), without checking its length,
    CRC or signature: for packets a codec of this process packed. None when its fields do not make a
    message (a decode would raise: the full decode says why).

    The steps are ``MAVLink.decode``'s (protocol/mavlink/ofnav.py): zero-pad the payload to the type's
    size (MAVLink 2 trims trailing zeros), unpack, put the fields in declared order with the arrays
    as lists, strip the strings' trailing NULs, construct, then set the buffer, the payload slice, the
    CRC and the header as it does. Written out here, with the layout worked out once per type, because
    it runs for every packet of a lockstep flight: pymavlink's loop over the fields, its ``sum`` per
    field and its constructor cost more than the unpacking.
    """
    wire = layout.wire
    end = _payload_end(packet)
    size = wire.unpacker.size
    body = packet[_V2_HEADER_LEN:end]
    if len(body) < size:
        body += bytes(size - len(body))
    values = wire.unpacker.unpack(body[:size])
    arguments: Sequence[Any]
    if layout.pick is not None:
        arguments = layout.pick(values)
    else:
        arguments = []
        for tip, length, shape in layout.fields:
            if shape == _SCALAR:
                arguments.append(values[tip])
            elif shape == _TEXT:
                arguments.append(values[tip].rstrip(b"\x00"))
            else:
                arguments.append(list(values[tip : tip + length]))
    if layout.prototype is not None:
        # The constructor only stores its arguments: store them over what it sets besides.
        message = wire.__new__(wire)
        attributes = message.__dict__
        attributes.update(layout.prototype)
        attributes.update(zip(wire.fieldnames, arguments, strict=True))
    else:
        try:
            message = wire(*arguments)
        except Exception:  # as pymavlink's decode: any failure of the constructor
            return None
    buffer = bytearray(packet)
    message._msgbuf = buffer
    # pymavlink slices the payload from byte 6 for MAVLink 2 as well: kept as it does.
    message._payload = buffer[6:end]
    message._crc = packet[end] | packet[end + 1] << 8
    message._header = mavlink.MAVLink_header(
        message_id_of(packet), packet[2], packet[3], packet[1], packet[4], packet[5], packet[6]
    )
    return message


def _payload_end(packet: bytes) -> int:
    """Where the payload of a MAVLink 2 packet ends (the CRC and any signature follow)."""
    return len(packet) - _CRC_LEN - (_SIGNATURE_LEN if packet[2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)


class MemoEntry:
    """One packet a codec of this process encoded.

    Attributes:
        signing_key: the key it was signed with, None when unsigned.
        layout: its message type's layout.
    """

    __slots__ = ("_decode_failed", "_decoded", "_views", "layout", "signing_key")

    def __init__(self, signing_key: bytes | None, layout: PayloadLayout) -> None:
        self.signing_key = signing_key
        self.layout = layout
        self._decoded: mavlink.MAVLink_message | None = None
        self._decode_failed = False
        # The typed views of the packet's message, by view class, shared by every receiver's copy.
        self._views: dict[type, Any] | None = None

    def decoded(self, packet: bytes) -> mavlink.MAVLink_message | None:
        """What a decode of ``packet`` (the bytes this entry is kept under) gives an unsigned link;
        None when a decode would fail. Made on first use: a packet nobody decodes costs nothing."""
        if self._decoded is None and not self._decode_failed:
            self._decoded = decode_payload(packet, self.layout)
            self._decode_failed = self._decoded is None
        return self._decoded

    def received(self, packet: bytes, signed: bool) -> mavlink.MAVLink_message | None:
        """A receiver's own copy of the decoded message of ``packet``, marked signed when the receiver
        checked a signature (``signed``), as pymavlink marks it; None when a decode would fail.

        Its own lists, header and buffer, as each decode makes new ones: what one receiver does with
        its message does not reach another's.
        """
        template = self.decoded(packet)
        if template is None:
            return None
        wire = type(template)
        message = wire.__new__(wire)
        attributes = message.__dict__
        attributes.update(template.__dict__)
        for name in self.layout.list_fields:
            attributes[name] = attributes[name][:]
        buffer = bytearray(packet)
        attributes["_msgbuf"] = buffer
        attributes["_payload"] = buffer[6 : _payload_end(packet)]
        header = object.__new__(mavlink.MAVLink_header)
        header.__dict__.update(template._header.__dict__)
        attributes["_header"] = header
        attributes["_signed"] = signed
        if signed:
            attributes["_link_id"] = packet[-_SIGNATURE_LEN]
        if self._views is None:
            self._views = {}
        share_views(message, self._views)
        return message


class PacketMemo:
    """The packets this process's codecs encoded, by their bytes (see the module's docstring).

    Args:
        capacity: how many packets are kept (the oldest are forgotten first).
    """

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self._entries: dict[bytes, MemoEntry] = {}
        # The packets in the order they were kept, the oldest first. A deque, not the dict's own
        # order: next(iter(dict)) walks over the slots of the keys deleted before it, thousands here.
        self._order: deque[bytes] = deque()
        # Each message type's layout, made when a packet of the type is first kept.
        self._layouts: dict[int, PayloadLayout] = {}
        #: Lookups that found their packet, and that did not.
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def add(self, packet: bytes, signing_key: bytes | None) -> None:
        """Keep ``packet``, just packed by a codec of this process (signed with ``signing_key``)."""
        entries = self._entries
        if packet in entries:
            # The same bytes again (an unsigned message repeated with the same sequence number): the
            # same decode, kept already.
            return
        message_id = message_id_of(packet)
        layout = self._layouts.get(message_id)
        if layout is None:
            wire = mavlink.mavlink_map.get(message_id)
            if wire is None:
                return  # not a dialect message: left to the full decode
            layout = self._layouts[message_id] = PayloadLayout.of(wire)
        entries[packet] = MemoEntry(signing_key, layout)
        self._order.append(packet)
        if len(self._order) > self.capacity:
            del entries[self._order.popleft()]

    def get(self, packet: bytes) -> MemoEntry | None:
        """The entry of exactly these bytes, or None."""
        entry = self._entries.get(packet)
        if entry is None:
            self.misses += 1
        else:
            self.hits += 1
        return entry
