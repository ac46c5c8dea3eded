"""The MAVLink packets in one UDP datagram from a client of the ground's MAVLink endpoint, decoded with
pymavlink, and what did not decode, counted.

A datagram holds whole packets back to back (stock clients send one packet per datagram), MAVLink 2
or MAVLink 1 (pymavlink and MAVProxy speak 1 until they hear 2). Each datagram is parsed afresh: the
junk of one cannot swallow the start of the next, as a stream parser's leftover buffer would. Bytes
where no packet starts end the datagram and count as one malformed packet; so does a packet cut
short, a bad checksum, or a message id the dialect does not define. Signatures are not checked: the
endpoint is unsigned, and the ground signs what it forwards. Pure: bytes in, messages out.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from protocol.mavlink import ofnav as mavlink

_V1_HEADER = 6
_V2_HEADER = 10
_CHECKSUM = 2


@dataclass
class ParsedDatagram:
    """Attributes:
    messages: the decoded messages, in order.
    malformed: the packets (or junk) that did not decode.
    error: the reason of the first of them ("" when none).
    """

    messages: list[mavlink.MAVLink_message] = field(default_factory=list)
    malformed: int = 0
    error: str = ""

    def add_malformed(self, reason: str) -> None:
        self.malformed += 1
        if not self.error:
            self.error = reason


def packet_length(data: bytes, start: int) -> int | None:
    """The length of the packet that starts at ``data[start]`` from its header, None when no MAVLink
    packet starts there (or its header is cut short)."""
    magic = data[start]
    if magic == mavlink.PROTOCOL_MARKER_V2 and len(data) - start >= _V2_HEADER:
        signed = data[start + 2] & mavlink.MAVLINK_IFLAG_SIGNED
        signature = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0
        return _V2_HEADER + data[start + 1] + _CHECKSUM + signature
    if magic == mavlink.PROTOCOL_MARKER_V1 and len(data) - start >= _V1_HEADER:
        return _V1_HEADER + data[start + 1] + _CHECKSUM
    return None


class DatagramParser:
    """Decodes the datagrams of one client (each client has its own, so that no client's input
    touches another's decoding state)."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = False

    def parse(self, datagram: bytes) -> ParsedDatagram:
        parsed = ParsedDatagram()
        start = 0
        while start < len(datagram):
            length = packet_length(datagram, start)
            if length is None:
                parsed.add_malformed(f"no MAVLink packet at byte {start} of {len(datagram)}")
                break
            if start + length > len(datagram):
                parsed.add_malformed(f"packet of {length} bytes cut short at {len(datagram) - start}")
                break
            message = self._decode(datagram[start : start + length], parsed)
            if message is not None:
                parsed.messages.append(message)
            start += length
        return parsed

    def _decode(self, packet: bytes, parsed: ParsedDatagram) -> mavlink.MAVLink_message | None:
        try:
            message = self._mav.decode(bytearray(packet))
        except mavlink.MAVError as error:
            parsed.add_malformed(str(error))
            return None
        except (struct.error, ValueError, IndexError, TypeError) as error:
            parsed.add_malformed(f"{type(error).__name__}: {error}")
            return None
        if isinstance(message, mavlink.MAVLink_unknown):
            parsed.add_malformed(f"unknown message id {message.get_msgId()}")
            return None
        return message
