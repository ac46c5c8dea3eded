"""What the mission cores hand the node to send: MAVLink messages and status texts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from protocol.mavlink import ofnav as mavlink


class Partner(NamedTuple):
    """A client on the other end of a transfer or a command: its MAVLink system and component."""

    system: int
    component: int

    @classmethod
    def of(cls, message: mavlink.MAVLink_message) -> Partner:
        """The sender of ``message``."""
        return cls(message.get_srcSystem(), message.get_srcComponent())


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT to send: the words and their MAV_SEVERITY."""

    text: str
    severity: int


@dataclass
class MissionOutput:
    """Messages (in order) and status texts for the node to send."""

    messages: list[mavlink.MAVLink_message] = field(default_factory=list)
    texts: list[StatusText] = field(default_factory=list)

    def send(self, message: mavlink.MAVLink_message) -> None:
        self.messages.append(message)

    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.texts.append(StatusText(text, severity))

    def warn(self, text: str) -> None:
        self.say(text, mavlink.MAV_SEVERITY_WARNING)

    def extend(self, other: MissionOutput) -> None:
        self.messages.extend(other.messages)
        self.texts.extend(other.texts)
