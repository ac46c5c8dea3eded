"""How long since the ground last spoke: the input of the link-loss failsafe (docs/architecture.md section 5).

Only valid uplink messages count (signed, decoded, from the ground station); the node calls
:meth:`LinkMonitor.on_valid_uplink` for each, and the mode machine reads :meth:`LinkMonitor.age_s`.
"""

from __future__ import annotations

import math

from protocol.conventions import seconds_to_us, us_to_seconds


class LinkMonitor:
    """Age of the uplink, loss detection and counts.

    A loss is counted once per silence of at least ``timeout_s`` after a message, whether it is seen
    by :meth:`lost` while it lasts or only when the next message arrives.

    Attributes:
        timeout_s: silence after which the link counts as lost [s] (5.0, paper 6.1).
        message_count: valid uplink messages seen.
        loss_count: losses since the start (the wait for the first message is not one).
        last_uplink_us: time of the last valid message [us], None before any.
        last_loss_us: time the last loss began, i.e. last message + timeout [us], None before any.
    """

    def __init__(self, timeout_s: float = 5.0) -> None:
        self.set_timeout(timeout_s)
        self.message_count = 0
        self.loss_count = 0
        self.last_uplink_us: int | None = None
        self.last_loss_us: int | None = None
        self._latest_us: int | None = None
        self._in_loss = False

    def set_timeout(self, timeout_s: float) -> None:
        """Count a silence of ``timeout_s`` [s] as a loss from now on (a finite, positive time: the
        failsafe cannot be turned off)."""
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be positive and finite, got {timeout_s}")
        self.timeout_s = timeout_s
        self._timeout_us = seconds_to_us(timeout_s)

    def on_valid_uplink(self, now_us: int) -> None:
        """Record a valid uplink message received at ``now_us``."""
        self._advance(now_us)
        self.message_count += 1
        self.last_uplink_us = now_us
        self._in_loss = False

    def age_s(self, now_us: int) -> float:
        """Seconds since the last valid message; inf before the first."""
        self._advance(now_us)
        if self.last_uplink_us is None:
            return math.inf
        return us_to_seconds(now_us - self.last_uplink_us)

    def lost(self, now_us: int) -> bool:
        """True when no valid message came for ``timeout_s`` or more (and before the first one)."""
        self._advance(now_us)
        return self.last_uplink_us is None or self._in_loss

    def _advance(self, now_us: int) -> None:
        """Move the monitor's time on to ``now_us``, counting a loss that began on the way."""
        if self._latest_us is not None and now_us < self._latest_us:
            raise ValueError(f"now_us went back from {self._latest_us} to {now_us}")
        self._latest_us = now_us
        if self.last_uplink_us is None or self._in_loss:
            return
        if now_us - self.last_uplink_us >= self._timeout_us:
            self._in_loss = True
            self.loss_count += 1
            self.last_loss_us = self.last_uplink_us + self._timeout_us
