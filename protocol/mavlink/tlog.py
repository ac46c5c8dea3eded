"""Telemetry logs (``.tlog``): each MAVLink packet preceded by its time, as QGroundControl and
MAVProxy write them, so pymavlink's ``mavlogdump.py`` reads them.

Record: 8-byte big-endian time in microseconds since the Unix epoch, then the raw packet (no length: the
packet's own header frames it, which is how :func:`read_tlog` reads it back). Simulated time
starts at :data:`SIM_EPOCH_UNIX_US` so that log tools show plausible dates.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np

from protocol.mavlink import ofnav as mavlink

#: The Unix time [us] that simulated time 0 is written as (2026-01-01T00:00:00Z).
SIM_EPOCH_UNIX_US = 1_767_225_600 * 1_000_000

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends timestamped MAVLink packets to a ``.tlog`` file."""

    def __init__(self, path: Path | str, epoch_us: int = SIM_EPOCH_UNIX_US) -> None:
        self.path = Path(path)
        self._file: BinaryIO = self.path.open("wb")
        self._epoch_us = epoch_us
        self.records = 0

    def write(self, time_us: int, packet: bytes) -> None:
        """Record ``packet`` at time ``time_us`` (the run's own time base)."""
        self._file.write(_STAMP.pack(self._epoch_us + time_us))
        self._file.write(packet)
        self.records += 1

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- reading ------------------------------------------------------------------------------------------

#: The MAVLink 2 and MAVLink 1 start markers (PROTOCOL_MARKER_V2, PROTOCOL_MARKER_V1).
_MARKERS = re.compile(b"[\xfd\xfe]")
#: Stamps a tlog may hold [us since the Unix epoch]: 2000-01-01 to 2100-01-01. Anything else is not a
#: record's stamp (the reader has lost the framing).
_PLAUSIBLE_US = (946_684_800_000_000, 4_102_444_800_000_000)


class PacketHeader(NamedTuple):
    """Who sent a MAVLink packet and what it is: a tlog has no topics, these tell its streams apart."""

    system: int
    component: int
    message_id: int


def packet_header(packet: bytes) -> PacketHeader | None:
    """The header of a MAVLink 2 or 1 packet, read without decoding it; None when it is not one."""
    if len(packet) >= mavlink.HEADER_LEN_V2 and packet[0] == mavlink.PROTOCOL_MARKER_V2:
        return PacketHeader(packet[5], packet[6], int.from_bytes(packet[7:10], "little"))
    if len(packet) >= mavlink.HEADER_LEN_V1 and packet[0] == mavlink.PROTOCOL_MARKER_V1:
        return PacketHeader(packet[3], packet[4], packet[5])
    return None


class TlogError(ValueError):
    """A tlog that cannot be read at all; the message says why."""


@dataclass
class Tlog:
    """A tlog as read (:func:`read_tlog`): each packet with its stamp, and what could not be read.

    A tlog has no lengths: each record is framed by the MAVLink packet's own header. Where a record
    does not frame (a byte that is not a MAVLink start marker after the stamp, a stamp outside the
    years 2000-2100, a length running past the end), the reader skips to the next place where a
    record frames and its checksum holds (for a message outside the dialect: where two records in a
    row frame), and counts what it skipped. The checksums of records read in sequence are not checked
    here: the codec that decodes them does that.

    Attributes:
        data: the file's bytes.
        stamps_us, offsets, lengths: (N,) int64 each: the record's stamp [us since the Unix epoch]
            and where its packet is in ``data``.
        skipped_bytes, skips: bytes that were not part of a framed record, and in how many places.
        truncated: the file ends inside a record.
        problem: the first problem met, in words ("" when none).
    """

    data: bytes
    stamps_us: np.ndarray
    offsets: np.ndarray
    lengths: np.ndarray
    skipped_bytes: int = 0
    skips: int = 0
    truncated: bool = False
    problem: str = ""

    def __len__(self) -> int:
        return len(self.stamps_us)

    def packet(self, index: int) -> bytes:
        start = int(self.offsets[index])
        return self.data[start : start + int(self.lengths[index])]


def _packet_length(data: bytes, at: int) -> int | None:
    """The length of the MAVLink packet starting at ``data[at]``, or None when none starts there."""
    if at + 3 > len(data):
        return None
    marker, payload_len = data[at], data[at + 1]
    if marker == mavlink.PROTOCOL_MARKER_V2:
        incompat = data[at + 2]
        if incompat & ~mavlink.MAVLINK_IFLAG_SIGNED:  # the only flag MAVLink 2 defines
            return None
        signature = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if incompat else 0
        return mavlink.HEADER_LEN_V2 + payload_len + 2 + signature
    if marker == mavlink.PROTOCOL_MARKER_V1:
        return mavlink.HEADER_LEN_V1 + payload_len + 2
    return None


def _record_at(data: bytes, at: int) -> int | None:
    """The length of the whole record (stamp and packet) at ``at``, or None when none frames there."""
    if at + _STAMP.size > len(data):
        return None
    (stamp,) = _STAMP.unpack_from(data, at)
    if not _PLAUSIBLE_US[0] <= stamp < _PLAUSIBLE_US[1]:
        return None
    length = _packet_length(data, at + _STAMP.size)
    if length is None:
        return None
    return _STAMP.size + length


def _checksum_ok(packet: bytes) -> bool | None:
    """Whether a framed packet's checksum holds; None when its message is not in the dialect (its
    checksum cannot be checked without the message's CRC_EXTRA)."""
    header = packet_header(packet)
    wire = None if header is None else mavlink.mavlink_map.get(header.message_id)
    if wire is None:
        return None
    signed = packet[0] == mavlink.PROTOCOL_MARKER_V2 and packet[2] & mavlink.MAVLINK_IFLAG_SIGNED
    end = len(packet) - (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
    crc = mavlink.x25crc(packet[1 : end - 2])
    crc.accumulate(bytes([wire.crc_extra]))
    return bool(crc.crc == int.from_bytes(packet[end - 2 : end], "little"))


def _resync(data: bytes, start: int) -> int:
    """The first offset after ``start`` where a record frames and its packet's checksum holds (for a
    message outside the dialect: the record after it frames too, or the file ends right after it);
    ``len(data)`` when there is none."""
    for match in _MARKERS.finditer(data, start + _STAMP.size + 1):
        at = match.start() - _STAMP.size
        size = _record_at(data, at)
        if size is None or at + size > len(data):
            continue
        checksum = _checksum_ok(data[at + _STAMP.size : at + size])
        if checksum:
            return at
        after = at + size
        if checksum is None and (after == len(data) or _record_at(data, after) is not None):
            return at
    return len(data)


def read_tlog(path: Path | str) -> Tlog:
    """Every record of the tlog at ``path`` that frames (see :class:`Tlog`); TlogError when the file
    cannot be read."""
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise TlogError(f"{path}: cannot read: {error.strerror or error}") from None
    stamps: list[int] = []
    offsets: list[int] = []
    lengths: list[int] = []
    skipped = skips = 0
    truncated = False
    problem = ""
    at = 0
    while at < len(data):
        size = _record_at(data, at)
        if size is not None and at + size <= len(data):
            stamps.append(_STAMP.unpack_from(data, at)[0])
            offsets.append(at + _STAMP.size)
            lengths.append(size - _STAMP.size)
            at += size
            continue
        following = _resync(data, at)
        if size is not None and following == len(data):
            truncated = True
            problem = problem or f"the file ends inside the record at byte {at}"
            skipped += len(data) - at
            break
        skipped += following - at
        skips += 1
        problem = problem or f"bytes {at}-{following} are not tlog records"
        at = following
    return Tlog(
        data=data,
        stamps_us=np.array(stamps, dtype=np.int64),
        offsets=np.array(offsets, dtype=np.int64),
        lengths=np.array(lengths, dtype=np.int64),
        skipped_bytes=skipped,
        skips=skips,
        truncated=truncated,
        problem=problem,
    )
