"""MAVLink 2 encoding and decoding for one node on one link, with signing and error counts.

One bus payload is one MAVLink 2 packet. :meth:`MavlinkCodec.decode` never raises on bad input: a
truncated, corrupted, unknown, unsigned, badly signed or replayed packet is counted in
:class:`LinkStats` under its reason and dropped, and ``None`` is returned.

Signing (MAVLink 2 message signing, done by pymavlink): a codec made with a ``signing_key`` signs what
it sends and accepts only packets signed with the same key whose timestamp is newer than the last one
of the same stream (link id, system, component). pymavlink records a stream's timestamp before it
checks the signature, so a forged packet with a far-future timestamp would lock the genuine sender
out; the codec restores the stream's timestamp when the signature turns out bad.

In lockstep, the codecs of a flight share a :class:`protocol.mavlink.packet_memo.PacketMemo`
(:meth:`MavlinkCodec.use_memo`): what one of them encodes, another decodes without pymavlink's
decode, with the same result and the same counts (see :meth:`MavlinkCodec.decode`).
"""

from __future__ import annotations

import copy
import struct
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.packet_memo import MemoEntry, PacketMemo

#: Seconds from the Unix epoch to the MAVLink signing epoch (2015-01-01T00:00:00Z).
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_KEY_BYTES = 32

_V2_HEADER_LEN = 10
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
#: How far behind the receiver's signing timestamp a new signing stream may start (10 us units: one
#: minute), as pymavlink's ``check_signature`` allows.
_NEW_STREAM_LAG = 6000 * 1000


def _signing_stamp(buf: bytes | bytearray) -> int:
    """The timestamp of a signed packet's signature block (link id 1 byte, timestamp 6, signature 6)."""
    return int.from_bytes(buf[-_SIGNATURE_LEN + 1 : -6], "little")


def wall_signing_timestamp() -> int:
    """The MAVLink signing timestamp for now: 10 us units since 2015-01-01 (wall clock)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


@dataclass
class LinkStats:
    """What one codec sent and received, and what it dropped and why.

    Attributes:
        malformed, unknown, unsigned, bad_signature, replayed: packets dropped, by reason.
        last_error: the reason and words of the latest drop.
        dropped: all the packets dropped (the sum of the reasons).
    """

    sent: int = 0
    received: int = 0
    malformed: int = 0
    unknown: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    last_error: str = ""
    dropped: int = 0

    def as_dict(self) -> dict[str, int | str]:
        return asdict(self)


class MavlinkCodec:
    """Encodes messages from one MAVLink system/component and decodes what it receives.

    Args:
        system_id, component_id: this node's MAVLink identity.
        signing_key: 32-byte secret; when given, outgoing packets are signed and incoming ones must be.
        link_id: the signing link id of this sender.
        signing_timestamp: returns the signing timestamp for now (10 us units since 2015); the
            lockstep runner passes one derived from simulated time so that runs are reproducible.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        signing_key: bytes | None = None,
        link_id: int = 0,
        signing_timestamp: Callable[[], int] = wall_signing_timestamp,
    ) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = False
        self._signing_timestamp = signing_timestamp
        self.signed = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != SIGNING_KEY_BYTES:
                raise ValueError(f"signing key must be {SIGNING_KEY_BYTES} bytes, got {len(signing_key)}")
            self._mav.signing.secret_key = bytes(signing_key)
            self._mav.signing.link_id = link_id
            self._mav.signing.sign_outgoing = True
            self._mav.signing.timestamp = signing_timestamp()
        self.stats = LinkStats()
        self._memo: PacketMemo | None = None

    def use_memo(self, memo: PacketMemo | None) -> None:
        """Keep every packet this codec encodes in ``memo``, and take the messages of the packets it
        decodes from it when they are there (the lockstep wiring gives one memo to every codec of a
        flight; a codec of a real-time process has none and decodes everything). None: no memo."""
        self._memo = memo

    @property
    def system_id(self) -> int:
        return self._mav.srcSystem

    @property
    def component_id(self) -> int:
        return self._mav.srcComponent

    def encode(self, message: mavlink.MAVLink_message) -> bytes:
        """The MAVLink 2 packet of ``message`` from this node (signed when the codec signs)."""
        packet = self._pack(message)
        self._mav.seq = (self._mav.seq + 1) % 256
        return packet

    def encode_as(
        self, message: mavlink.MAVLink_message, system_id: int, component_id: int, seq: int
    ) -> bytes:
        """The MAVLink 2 packet of ``message`` as sent by ``system_id``/``component_id`` with sequence
        number ``seq``: how a router passes on another system's message, keeping who sent it.

        Signed when the codec signs (the signing stream is then this codec's link id with the given
        system and component; its timestamps are this codec's, so they rise across every identity it
        speaks for). ``message`` is left as it was: a copy is packed (packing rewrites a message's
        header and buffer). This node's own sequence number does not advance.

        Raises:
            ValueError: an identity or sequence number outside [0, 255].
        """
        for name, value in (("system_id", system_id), ("component_id", component_id), ("seq", seq)):
            if not 0 <= value <= 255:
                raise ValueError(f"{name} must be in [0, 255], got {value}")
        own = self._mav.srcSystem, self._mav.srcComponent, self._mav.seq
        self._mav.srcSystem, self._mav.srcComponent, self._mav.seq = system_id, component_id, seq
        try:
            return self._pack(copy.copy(message))
        finally:
            self._mav.srcSystem, self._mav.srcComponent, self._mav.seq = own

    def _pack(self, message: mavlink.MAVLink_message) -> bytes:
        if self.signed:
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, self._signing_timestamp())
        packet = bytes(message.pack(self._mav))
        self.stats.sent += 1
        if self._memo is not None:
            self._memo.add(packet, self._mav.signing.secret_key if self.signed else None)
        return packet

    def decode(self, payload: bytes) -> mavlink.MAVLink_message | None:
        """The message in ``payload``, or None (counted under its reason) when it cannot be accepted.

        A packet this process encoded (found in the codec's memo, :meth:`use_memo`) is not decoded
        again: its message is the memo's copy of what a decode gives. The checks that depend on this
        codec are made all the same, in the same order: unsigned on a signed link, replayed, signed
        with another key (then it is decoded in full, and refused), a new stream too old; and the
        signing state (stream timestamps, this codec's own timestamp, pymavlink's counts) moves as
        a decode moves it.
        """
        if len(payload) < _V2_HEADER_LEN + 2 or payload[0] != mavlink.PROTOCOL_MARKER_V2:
            self._drop("malformed", f"not a MAVLink 2 packet ({len(payload)} bytes)")
            return None
        is_signed = bool(payload[2] & mavlink.MAVLINK_IFLAG_SIGNED)
        if self.signed and not is_signed:
            self._drop("unsigned", "unsigned packet on a signed link")
            return None
        if self.signed and is_signed:
            verdict = self._check_replay(payload)
            if verdict is not None:
                self._drop("replayed", verdict)
                return None
        known = self._memo.get(payload) if self._memo is not None and type(payload) is bytes else None
        if (
            known is not None
            and (not self.signed or known.signing_key == self._mav.signing.secret_key)
            and known.decoded(payload) is not None
        ):
            return self._accept_known(payload, known, is_signed)
        # From elsewhere, signed with another key, or fields that make no message: pymavlink says.
        return self._decode_in_full(bytearray(payload))

    def _accept_known(
        self, packet: bytes, known: MemoEntry, is_signed: bool
    ) -> mavlink.MAVLink_message | None:
        """The message of a packet this process encoded, through the steps of pymavlink's decode that
        depend on this codec (its signature is known good under this codec's key)."""
        signing = self._mav.signing
        if is_signed:
            signing.sig_count += 1
        if self.signed:
            # pymavlink's check_signature, but for the hash, which these bytes are known to pass.
            stream, last = self._stream_state(packet)
            assert stream is not None, "a signed packet has its signature block"
            stamp = _signing_stamp(packet)
            stale = stamp <= last if last is not None else stamp + _NEW_STREAM_LAG < signing.timestamp
            if stale:
                signing.badsig_count += 1
                self._drop("bad_signature", "Invalid signature")
                return None
            signing.stream_timestamps[stream] = stamp
            signing.timestamp = max(signing.timestamp, stamp)
            signing.goodsig_count += 1
        message = known.received(packet, signed=self.signed)
        assert message is not None, "decoded above"
        self.stats.received += 1
        return message

    def _decode_in_full(self, buf: bytearray) -> mavlink.MAVLink_message | None:
        """pymavlink's decode of ``buf`` (framed MAVLink 2, past the codec's own checks), its
        failures counted."""
        stream, previous = self._stream_state(buf) if self.signed else (None, None)
        try:
            message = self._mav.decode(buf)
        except mavlink.MAVError as error:
            text = str(error)
            if "signature" in text.lower():
                self._restore_stream(stream, previous)
                self._drop("bad_signature", text)
                return None
            self._drop("malformed", text)
            return None
        except (struct.error, ValueError, IndexError, TypeError) as error:
            self._drop("malformed", f"{type(error).__name__}: {error}")
            return None
        if isinstance(message, mavlink.MAVLink_unknown):
            self._drop("unknown", f"unknown message id {int.from_bytes(buf[7:10], 'little')}")
            return None
        self.stats.received += 1
        return message

    def _drop(self, reason: str, text: str) -> None:
        setattr(self.stats, reason, getattr(self.stats, reason) + 1)
        self.stats.dropped += 1
        self.stats.last_error = f"{reason}: {text}"

    def _stream_state(self, buf: bytes | bytearray) -> tuple[tuple[int, int, int] | None, int | None]:
        if len(buf) < _V2_HEADER_LEN + 2 + _SIGNATURE_LEN:
            return None, None
        # signature block: link id (1 byte), timestamp (6), signature (6)
        stream = (buf[-_SIGNATURE_LEN], buf[5], buf[6])
        return stream, self._mav.signing.stream_timestamps.get(stream)

    def _check_replay(self, buf: bytes | bytearray) -> str | None:
        stream, last = self._stream_state(buf)
        if stream is None or last is None:
            return None
        stamp = _signing_stamp(buf)
        if stamp <= last:
            return f"signing timestamp {stamp} not newer than {last} for stream {stream}"
        return None

    def _restore_stream(self, stream: tuple[int, int, int] | None, previous: int | None) -> None:
        if stream is None:
            return
        if previous is None:
            self._mav.signing.stream_timestamps.pop(stream, None)
        else:
            self._mav.signing.stream_timestamps[stream] = previous
