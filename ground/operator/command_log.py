"""What became of each operator command: sent, acknowledged (accepted or refused, and why), or never
answered.

A COMMAND_LONG is answered by a COMMAND_ACK; when the vehicle refuses, it says why in a STATUSTEXT
right after the acknowledgement, and that text becomes the refusal's reason. A setpoint
(SET_POSITION_TARGET_LOCAL_NED) has no acknowledgement in MAVLink: the vehicle echoes the target it
flies in POSITION_TARGET_LOCAL_NED, and refuses in a STATUSTEXT; a refusal text that arrives within
:data:`REASON_WINDOW_US` of a setpoint is taken as its answer. Pure bookkeeping on the ground's clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from protocol.runtime.ground_status import CommandFate

#: A STATUSTEXT this soon after a refusal (or a setpoint) is its reason [us]: the vehicle sends the
#: text right after the acknowledgement, so only the radio's jitter separates them.
REASON_WINDOW_US = 1_000_000

WAITING = "waiting for COMMAND_ACK"
SETPOINT = "sent (setpoint: no acknowledgement in MAVLink)"
UNANSWERED = "no answer"


@dataclass
class CommandRecord:
    """One operator command.

    Attributes:
        number: counts the commands of this session, from 1.
        label: what was sent (``take-off``, ``mode MANUAL``, ``SET_POSITION_TARGET_LOCAL_NED``).
        sent_us: when it was first sent.
        state: :data:`WAITING`, the MAV_RESULT name of its COMMAND_ACK (``MAV_RESULT_ACCEPTED``, ...),
            :data:`SETPOINT`, ``refused`` (a setpoint's STATUSTEXT) or :data:`UNANSWERED`.
        answered_us: when the answer came (None while waiting).
        attempts: times sent (the ground sends again when no acknowledgement comes).
        reason: the vehicle's words about a refusal ("" when none).
        command: the MAV_CMD id (None for setpoints).
        repeats: setpoints of the same kind sent one after the other (a held jog button sends its
            velocity 5 times a second) are one record, counted here.
        last_sent_us: when the last of them was sent.
    """

    number: int
    label: str
    sent_us: int
    state: str
    answered_us: int | None = None
    attempts: int = 1
    reason: str = ""
    command: int | None = None
    repeats: int = 1
    last_sent_us: int = 0

    def __post_init__(self) -> None:
        self.last_sent_us = max(self.last_sent_us, self.sent_us)

    @property
    def refused(self) -> bool:
        return self.state not in (WAITING, SETPOINT, UNANSWERED, "MAV_RESULT_ACCEPTED")

    @property
    def round_trip_ms(self) -> float | None:
        if self.answered_us is None or self.command is None or self.state == UNANSWERED:
            return None
        return (self.answered_us - self.sent_us) / 1000.0

    @property
    def outcome(self) -> str:
        """``waiting``, ``accepted``, ``refused``, ``no answer`` or ``sent`` (a setpoint)."""
        if self.state == WAITING:
            return "waiting"
        if self.state == UNANSWERED:
            return "no answer"
        if self.state == SETPOINT:
            return "sent"
        return "refused" if self.refused else "accepted"

    def fate(self) -> CommandFate:
        """The record as the ground's status reports it."""
        result = self.state if self.command is not None and self.state.startswith("MAV_RESULT_") else None
        return CommandFate(self.number, self.label, self.outcome, self.attempts, result, self.reason)

    def describe(self) -> str:
        """The record in words, as the panel shows it."""
        if self.state == WAITING:
            tries = f" (sent {self.attempts} times)" if self.attempts > 1 else ""
            return f"{self.label}: waiting for the acknowledgement{tries}"
        if self.state == UNANSWERED:
            return f"{self.label}: no answer after {self.attempts} tries"
        if self.state == SETPOINT:
            return f"{self.label}: sent" + (f" ({self.repeats} times)" if self.repeats > 1 else "")
        tries = f", sent {self.attempts} times" if self.attempts > 1 else ""
        if self.state == "MAV_RESULT_ACCEPTED":
            return f"{self.label}: accepted ({self.round_trip_ms:.0f} ms{tries})"
        result = self.state.removeprefix("MAV_RESULT_")
        return (
            f"{self.label}: {result}"
            + (f": {self.reason}" if self.reason else "")
            + (f" ({tries.removeprefix(', ')})" if tries else "")
        )


class CommandLog:
    """The most recent commands and their fate.

    Args:
        capacity: how many records are kept.
    """

    def __init__(self, capacity: int = 20) -> None:
        self.records: deque[CommandRecord] = deque(maxlen=capacity)
        self._count = 0

    def sent(self, label: str, now_us: int, command: int | None) -> CommandRecord:
        """A command just sent (``command`` None for a setpoint). A setpoint like the last record,
        still unanswered, is counted in it (so a held jog does not push the history out)."""
        last = self.records[-1] if self.records else None
        if command is None and last is not None and last.state == SETPOINT and last.label == label:
            last.repeats += 1
            last.last_sent_us = now_us
            return last
        self._count += 1
        state = WAITING if command is not None else SETPOINT
        record = CommandRecord(self._count, label, now_us, state, command=command)
        self.records.append(record)
        return record

    def _waiting(self, command: int) -> CommandRecord | None:
        for record in reversed(self.records):
            if record.command == command and record.state == WAITING:
                return record
        return None

    def resent(self, command: int) -> None:
        record = self._waiting(command)
        if record is not None:
            record.attempts += 1

    def acknowledged(self, command: int, result_name: str, now_us: int) -> None:
        record = self._waiting(command)
        if record is not None:
            record.state, record.answered_us = result_name, now_us

    def unanswered(self, command: int, now_us: int) -> None:
        record = self._waiting(command)
        if record is not None:
            record.state, record.answered_us = UNANSWERED, now_us

    def status_text(self, text: str, now_us: int) -> None:
        """A STATUSTEXT from the vehicle: the reason of a refusal just answered, if there is one."""
        for record in reversed(self.records):
            if record.reason:
                continue
            if record.refused and record.answered_us is not None:
                if now_us - record.answered_us <= REASON_WINDOW_US:
                    record.reason = text
                    return
            elif (
                record.state == SETPOINT
                and "refused" in text
                and now_us - record.last_sent_us <= REASON_WINDOW_US
            ):
                record.state, record.reason, record.answered_us = "refused", text, now_us
                return
            if now_us - record.last_sent_us > REASON_WINDOW_US + 5_000_000:
                return
