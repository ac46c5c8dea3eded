"""Which telemetry message is due when: each stream at its default interval, changed by
MAV_CMD_SET_MESSAGE_INTERVAL, read by MAV_CMD_GET_MESSAGE_INTERVAL.

Pure: the node ticks :meth:`StreamScheduler.due` on its own schedule (the control rate, 50 Hz, which is
therefore the fastest a stream can go) and sends what it returns. A stream falls due every interval
after it last went out; a tick that comes late sends it once, not once per interval missed.

MAV_CMD_SET_MESSAGE_INTERVAL's param2, the interval [us]: -1 stops the stream, 0 restores its default,
a positive value sets it (faster than the tick rate is the tick rate). A message that is not one of
the vehicle's streams is refused with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from protocol.mavlink import ofnav as mavlink

#: An interval that means "not sent" (MESSAGE_INTERVAL's -1).
DISABLED = -1


def message_name(message_id: int) -> str:
    """The MAVLink name of a message id (its number when the dialect has no such message)."""
    cls = mavlink.mavlink_map.get(message_id)
    return cls.msgname if cls is not None else f"message {message_id}"


@dataclass(frozen=True)
class IntervalResult:
    """The answer to an interval request.

    Attributes:
        accepted: the interval was set.
        interval_us: the stream's interval now [us] (-1: off), as MESSAGE_INTERVAL reports it.
        reason: why it was refused, or what was adjusted ("" when set as asked).
    """

    accepted: bool
    interval_us: int
    reason: str = ""


class StreamScheduler:
    """The vehicle's telemetry streams and when each is due.

    Args:
        defaults: each stream's default interval [us], by message id (-1: off unless asked for), in
            the order the due messages are sent within a tick.
        tick_us: how often :meth:`due` is called [us]: the shortest interval.
        fixed: streams whose interval cannot be changed.
    """

    def __init__(
        self, defaults: Mapping[int, int], tick_us: int, fixed: frozenset[int] = frozenset()
    ) -> None:
        if tick_us <= 0:
            raise ValueError(f"tick_us must be positive, got {tick_us}")
        for message_id, interval in defaults.items():
            if message_id not in mavlink.mavlink_map:
                raise ValueError(f"stream {message_id} is not a message of the dialect")
            if interval != DISABLED and interval <= 0:
                raise ValueError(
                    f"{message_name(message_id)}: a default interval is positive or -1, got {interval}"
                )
        self.tick_us = tick_us
        self._defaults = dict(defaults)
        self._interval = dict(defaults)
        self._next_us: dict[int, int | None] = {message_id: None for message_id in defaults}

    @property
    def streams(self) -> tuple[int, ...]:
        return tuple(self._defaults)

    def interval_us(self, message_id: int) -> int:
        """The stream's interval [us]: -1 when it is off; 0 for a message that is no stream (the value
        MESSAGE_INTERVAL gives for "not available")."""
        return self._interval.get(message_id, 0)

    def set_interval(self, message_id: int, requested_us: float, now_us: int) -> IntervalResult:
        """Set a stream's interval (MAV_CMD_SET_MESSAGE_INTERVAL's param2 [us]: -1 off, 0 default)."""
        name = message_name(message_id)
        if message_id not in self._defaults:
            return IntervalResult(False, 0, f"{name} is not a stream of this vehicle")
        current = self._interval[message_id]
        if not math.isfinite(requested_us) or (requested_us < 0 and requested_us != DISABLED):
            return IntervalResult(
                False, current, f"{name}: interval {requested_us} us is neither -1, 0 nor positive"
            )
        reason = ""
        if requested_us == DISABLED:
            interval = DISABLED
        elif requested_us == 0:
            interval = self._defaults[message_id]
        else:
            interval = round(requested_us)
            if interval < self.tick_us:
                reason = f"{name}: at most every {self.tick_us} us (asked {interval} us)"
                interval = self.tick_us
        self._interval[message_id] = interval
        self._next_us[message_id] = None if interval == DISABLED else now_us
        return IntervalResult(True, interval, reason)

    def due(self, now_us: int) -> list[int]:
        """The streams due at ``now_us``, in the order of ``defaults``; each is then scheduled one
        interval after its last due time (or after now, when the tick came an interval late)."""
        out: list[int] = []
        for message_id, interval in self._interval.items():
            if interval == DISABLED:
                continue
            next_us = self._next_us[message_id]
            if next_us is None:
                next_us = now_us
            if now_us >= next_us:
                out.append(message_id)
                next_us = next_us + interval if now_us - next_us < interval else now_us + interval
            self._next_us[message_id] = next_us
        return out
