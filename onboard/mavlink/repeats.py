"""Re-sent commands: a COMMAND_LONG or COMMAND_INT that a client sent again because it did not get the
COMMAND_ACK is answered with the first copy's result, not carried out a second time.

The MAVLink command protocol has the sender re-send a command whose COMMAND_ACK does not come, with
COMMAND_LONG's ``confirmation`` counting the copies (0 the first transmission). The vehicle may well
have carried out the first copy and only the acknowledgement been lost: a second take-off or arm would
then be refused ("already flying") or, worse, done again. So a copy is recognised:

- COMMAND_LONG: ``confirmation`` > 0, the same command and parameters from the same sender (system,
  component) as one answered at most :data:`REPEAT_WINDOW_US` before. A ``confirmation`` of 0 is always
  a new command (the protocol's first transmission), whatever came before it.
- COMMAND_INT (it has no ``confirmation``): the same command, frame and parameters from the same sender
  within the window. An identical COMMAND_INT sent on purpose within the window is therefore taken as
  a copy; it gets the first one's answer.

The window runs from the last copy seen, so that every copy of one command's retries falls in it.
Retry intervals of the senders: ofnav's ground 0.7 s (``OperatorConfig.retry_s``, 2 retries), MAVSDK
0.5 s (3 retries), QGroundControl 3 s (3 retries; 1.2 s in older versions). The window, 3.5 s, is the
longest of them plus the radio's latency and jitter (tens of ms); shorter, a QGroundControl copy would
be carried out again; much longer, and an identical COMMAND_INT sent on purpose would be taken as a copy
for no gain.

Pure bookkeeping on the vehicle's clock.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

from onboard.mavlink.commands import CommandRequest

#: A copy of a command arrives at most this long after the previous copy [us] (module docstring).
REPEAT_WINDOW_US = 3_500_000
#: Commands remembered at most (the oldest is forgotten first): the window holds a few per sender in
#: normal use; the cap bounds the memory against a sender flooding distinct commands.
MEMORY_CAPACITY = 256


@dataclass(frozen=True)
class Answer:
    """What the vehicle answered to a command: its MAV_RESULT and, for a refusal, the reason."""

    result: int
    reason: str = ""


# (source system, source component, command, COMMAND_INT's frame or None for COMMAND_LONG)
_Key = tuple[int, int, int, int | None]


def _key(request: CommandRequest) -> _Key:
    return (request.source_system, request.source_component, request.command, request.frame)


@dataclass
class _Remembered:
    params: tuple[float, ...]
    answer: Answer
    last_seen_us: int


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Parameters equal, NaN equal to NaN (a NaN parameter means "default" and is sent again as NaN)."""
    if len(a) != len(b):
        return False
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


class RepeatFilter:
    """The commands answered lately, per sender, to know a copy (module docstring).

    Args:
        window_us: a copy comes at most this long after the previous one [us].
        capacity: commands remembered at most.
    """

    def __init__(self, window_us: int = REPEAT_WINDOW_US, capacity: int = MEMORY_CAPACITY) -> None:
        if window_us <= 0:
            raise ValueError(f"window_us must be positive, got {window_us}")
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.window_us = window_us
        self.capacity = capacity
        self._memory: OrderedDict[_Key, _Remembered] = OrderedDict()

    def __len__(self) -> int:
        return len(self._memory)

    def _forget_old(self, now_us: int) -> None:
        # Oldest first: entries are moved to the end when seen, so the stale ones are at the front.
        while self._memory:
            key, entry = next(iter(self._memory.items()))
            if now_us - entry.last_seen_us <= self.window_us:
                break
            del self._memory[key]

    def repeat_of(self, request: CommandRequest, now_us: int) -> Answer | None:
        """The first copy's answer when ``request`` (arrived at ``now_us`` [us]) is a copy of a command
        answered within the window (its window then runs from now), else None."""
        self._forget_old(now_us)
        if request.frame is None and not request.confirmation:
            return None
        key = _key(request)
        entry = self._memory.get(key)
        if entry is None or not _same(entry.params, request.params):
            return None
        entry.last_seen_us = now_us
        self._memory.move_to_end(key)
        return entry.answer

    def remember(self, request: CommandRequest, answer: Answer, now_us: int) -> None:
        """``answer`` was given to ``request``, carried out at ``now_us`` (it replaces what was
        remembered of the same command from the same sender)."""
        key = _key(request)
        self._memory.pop(key, None)
        self._memory[key] = _Remembered(request.params, answer, now_us)
        while len(self._memory) > self.capacity:
            self._memory.popitem(last=False)
