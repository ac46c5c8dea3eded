"""Packet loss of a MAVLink stream from its sequence numbers.

Every MAVLink packet carries its sender's 8-bit sequence number, one more than the last (mod 256). A
gap of g means g packets lost on the way; a packet whose number is at or just before the last one
(a duplicate, or one overtaken by a newer one) is counted as out of order, not as loss. A silence
longer than 256 packets wraps around and cannot be told from a short gap: the ground's heartbeat age
says that the link was down, this says how lossy it is while it is up.
"""

from __future__ import annotations

from collections import deque

_SEQ_MODULO = 256
#: Gaps this large are taken as packets that arrived out of order, not as 200+ packets lost.
_MAX_GAP = 128


class SequenceLoss:
    """Loss rate over the most recent packets of one stream.

    Args:
        window: how many received packets the recent loss rate covers.

    Attributes:
        received, lost, out_of_order: totals since the start.
    """

    def __init__(self, window: int = 200) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1 packet, got {window}")
        self._recent: deque[int] = deque(maxlen=window)
        self._last: int | None = None
        self.received = 0
        self.lost = 0
        self.out_of_order = 0

    def on_packet(self, seq: int) -> None:
        """Take the sequence number (0-255) of one packet received."""
        seq = int(seq) % _SEQ_MODULO
        self.received += 1
        if self._last is None:
            self._last = seq
            self._recent.append(0)
            return
        gap = (seq - self._last - 1) % _SEQ_MODULO
        if gap >= _MAX_GAP:
            self.out_of_order += 1
            self._recent.append(0)
            return
        self.lost += gap
        self._recent.append(gap)
        self._last = seq

    def recent_loss_pct(self) -> float | None:
        """Packets lost among those sent over the window [%]; None before two packets."""
        if len(self._recent) < 2:
            return None
        lost = sum(self._recent)
        return 100.0 * lost / (lost + len(self._recent))
