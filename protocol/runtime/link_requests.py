"""Requests to the radio link emulator and its status, as typed values (the emulator is
:mod:`sim.linkemu`; its fault model :mod:`sim.link`, which the lockstep runner also uses).

On the control link (``ofnav/<vehicle>/linkemu/control``) a request is a JSON object:

==============  =======================================================================
``op``          arguments
==============  =======================================================================
status          (none): the reply is the status, as for every request
cut, restore    an outage begins or ends
loss            pct: random loss [%]
delay           ms: one-way latency [ms]; jitter_ms (kept): its standard deviation [ms]
bandwidth       bps: serialisation rate [bit/s], 0 for unlimited
set             settings: an object of :class:`LinkSettings` fields
==============  =======================================================================

and ``direction``: ``uplink`` (ground to vehicle), ``downlink``, or absent for both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from enum import StrEnum
from typing import Any

from protocol.runtime import arguments as arg
from protocol.runtime.arguments import RequestError


class LinkDirection(StrEnum):
    """A direction of the radio: ground to vehicle, or vehicle to ground."""

    UPLINK = "uplink"
    DOWNLINK = "downlink"


class LinkOp(StrEnum):
    STATUS = "status"
    CUT = "cut"
    RESTORE = "restore"
    LOSS = "loss"
    DELAY = "delay"
    BANDWIDTH = "bandwidth"
    SET = "set"


#: What a user may write for a direction (None: both).
_DIRECTION_WORDS: dict[str | None, LinkDirection | None] = {
    "up": LinkDirection.UPLINK,
    "uplink": LinkDirection.UPLINK,
    "down": LinkDirection.DOWNLINK,
    "downlink": LinkDirection.DOWNLINK,
    "both": None,
    None: None,
}


@dataclass(frozen=True)
class LinkSettings:
    """Impairments of one direction of the link.

    Attributes:
        cut: drop everything (an outage).
        loss_pct: independent random loss [%].
        latency_ms: fixed one-way delay [ms].
        jitter_ms: standard deviation of an extra, non-negative (half-normal) delay [ms].
        bandwidth_bps: serialisation rate [bit/s]; None for unlimited.
    """

    cut: bool = False
    loss_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    bandwidth_bps: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss_pct <= 100.0:
            raise RequestError("loss_pct", f"must be in [0, 100], got {self.loss_pct}")
        for name in ("latency_ms", "jitter_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise RequestError(name, f"must be a number >= 0, got {value}")
        if self.bandwidth_bps is not None and not (
            math.isfinite(self.bandwidth_bps) and self.bandwidth_bps > 0
        ):
            raise RequestError("bandwidth_bps", f"must be positive or None, got {self.bandwidth_bps}")


@dataclass(frozen=True)
class LinkRequest:
    """One request to the link emulator (module docstring). ``changes`` are the settings it changes
    (none for status, cut and restore say ``cut``)."""

    op: LinkOp
    direction: LinkDirection | None = None
    changes: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def cut(cls, direction: LinkDirection | None = None) -> LinkRequest:
        return cls(LinkOp.CUT, direction, (("cut", True),))

    @classmethod
    def restore(cls, direction: LinkDirection | None = None) -> LinkRequest:
        return cls(LinkOp.RESTORE, direction, (("cut", False),))

    @classmethod
    def status(cls) -> LinkRequest:
        return cls(LinkOp.STATUS)

    @classmethod
    def loss(cls, pct: float, direction: LinkDirection | None = None) -> LinkRequest:
        return cls(LinkOp.LOSS, direction, (("loss_pct", pct),))

    @classmethod
    def delay(
        cls, ms: float, jitter_ms: float | None = None, direction: LinkDirection | None = None
    ) -> LinkRequest:
        changes: tuple[tuple[str, Any], ...] = (("latency_ms", ms),)
        if jitter_ms is not None:
            changes += (("jitter_ms", jitter_ms),)
        return cls(LinkOp.DELAY, direction, changes)

    def applied_to(self, settings: LinkSettings) -> LinkSettings:
        """``settings`` with this request's changes (checked: RequestError for a bad value)."""
        return replace(settings, **dict(self.changes))

    def to_json(self) -> dict[str, Any]:
        body: dict[str, Any] = {"op": self.op.value}
        if self.direction is not None:
            body["direction"] = self.direction.value
        changes = dict(self.changes)
        if self.op is LinkOp.LOSS:
            body["pct"] = changes["loss_pct"]
        elif self.op is LinkOp.DELAY:
            body["ms"] = changes["latency_ms"]
            if "jitter_ms" in changes:
                body["jitter_ms"] = changes["jitter_ms"]
        elif self.op is LinkOp.BANDWIDTH:
            body["bps"] = changes["bandwidth_bps"] or 0.0
        elif self.op is LinkOp.SET:
            body["settings"] = changes
        return body


def _setting_values(settings: dict[str, Any]) -> dict[str, Any]:
    """The values of a ``set`` request's settings, each read as its type (RequestError naming the one
    that is not; the ranges are :class:`LinkSettings`' to check)."""
    values: dict[str, Any] = {}
    for name, value in settings.items():
        if name == "cut":
            values[name] = arg.boolean(settings, name)
        elif name == "bandwidth_bps" and value is None:
            values[name] = None  # unlimited
        else:
            values[name] = arg.number(settings, name)
    return values


def parse_link_request(body: dict[str, Any]) -> LinkRequest:
    """The request in a JSON object; RequestError naming the argument and the reason."""
    op_word = body.get("op")
    op = next((o for o in LinkOp if o.value == op_word), None)
    if op is None:
        known_ops = ", ".join(o.value for o in LinkOp)
        raise RequestError("op", f"unknown op {op_word!r}; known: {known_ops}")
    raw_direction = body.get("direction")
    if not isinstance(raw_direction, str | None) or raw_direction not in _DIRECTION_WORDS:
        raise RequestError("direction", f"must be uplink, downlink or absent (both), got {raw_direction!r}")
    direction = _DIRECTION_WORDS[raw_direction]
    known = {"op", "direction"}
    changes: dict[str, Any] = {}
    try:
        if op is LinkOp.CUT or op is LinkOp.RESTORE:
            changes["cut"] = op is LinkOp.CUT
        elif op is LinkOp.LOSS:
            known.add("pct")
            changes["loss_pct"] = arg.number(body, "pct", minimum=0.0, maximum=100.0)
        elif op is LinkOp.DELAY:
            known |= {"ms", "jitter_ms"}
            changes["latency_ms"] = arg.number(body, "ms", minimum=0.0)
            if "jitter_ms" in body:
                changes["jitter_ms"] = arg.number(body, "jitter_ms", minimum=0.0)
        elif op is LinkOp.BANDWIDTH:
            known.add("bps")
            bps = arg.number(body, "bps", minimum=0.0)
            changes["bandwidth_bps"] = bps if bps > 0 else None
        elif op is LinkOp.SET:
            known.add("settings")
            settings = body.get("settings")
            if not isinstance(settings, dict):
                raise RequestError("settings", "must be an object of LinkSettings fields")
            names = [f.name for f in fields(LinkSettings)]
            arg.refuse_unknown(settings, names)
            changes.update(_setting_values(settings))
            LinkSettings(**changes)  # checks the values now, not when they are applied
        arg.refuse_unknown(body, known)
    except RequestError as error:
        raise error.within(op.value) from None
    return LinkRequest(op, direction, tuple(changes.items()))


@dataclass
class LinkCounters:
    """What one direction passed and dropped since the emulator started (counted by the fault model)."""

    passed: int = 0
    dropped_cut: int = 0
    dropped_loss: int = 0
    bytes_passed: int = 0


@dataclass(frozen=True)
class DirectionStatus:
    settings: LinkSettings
    counters: LinkCounters


@dataclass(frozen=True)
class RelayStatus:
    """The UDP relay's counts.

    Attributes:
        unreachable_uplink, unreachable_downlink: datagrams the network refused to send, each way
            (e.g. an interface down).
        refused_clients: datagrams from ground-side peers beyond ``linkemu.max_clients``.
        clients_seen: ground-side peers relayed since the start.
        clients: ground-side peers relayed now.
    """

    unreachable_uplink: int = 0
    unreachable_downlink: int = 0
    refused_clients: int = 0
    clients_seen: int = 0
    clients: int = 0


@dataclass(frozen=True)
class LinkStatus:
    """The emulator's reply to every request, and what it publishes every second.

    Attributes:
        directions: each direction's settings and counters.
        relay: the relay's counts.
        clients: datagrams relayed per ground-side peer (``host:port``).
        listen, upstream: where the relay listens, and the onboard endpoint it relays to.
    """

    directions: dict[str, DirectionStatus]
    relay: RelayStatus
    clients: dict[str, int]
    listen: tuple[str, int]
    upstream: tuple[str, int]

    def direction(self, direction: LinkDirection) -> DirectionStatus:
        return self.directions[direction.value]
