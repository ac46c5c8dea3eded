"""STATUSTEXT: the vehicle's words to the operator, split into 50-byte chunks when longer.

A text longer than one STATUSTEXT's 50 bytes goes out in chunks that share an ``id`` (1-65535, one per
long text) and count up in ``chunk_seq``, as MAVLink's STATUSTEXT describes; a short text has id 0.
"""

from __future__ import annotations

from protocol.mavlink import ofnav as mavlink

CHUNK_BYTES = 50


class StatusTexts:
    """Makes the STATUSTEXT messages of each text."""

    def __init__(self) -> None:
        self._last_id = 0

    def messages(self, text: str, severity: int) -> list[mavlink.MAVLink_statustext_message]:
        data = text.encode("utf-8", errors="replace")
        chunks = [data[i : i + CHUNK_BYTES] for i in range(0, len(data), CHUNK_BYTES)] or [b""]
        text_id = 0
        if len(chunks) > 1:
            self._last_id = self._last_id % 65535 + 1
            text_id = self._last_id
        return [
            mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq)
            for seq, chunk in enumerate(chunks)
        ]
