"""Telemetry logs (``.tlog``): each MAVLink packet preceded by its time, as QGroundControl and
MAVProxy write them, so pymavlink's ``mavlogdump.py`` reads them.

Record: 8-byte big-endian time in microseconds since the Unix epoch, then the raw packet. Simulated time
starts at :data:`SIM_EPOCH_UNIX_US` so that log tools show plausible dates.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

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
