"""The radio link's fault model: loss, latency, jitter, bandwidth and outage, per direction.

A pure core used by the lockstep runner as the radio bus's delivery model, and by the link emulator
process on the real UDP path. Each direction (a topic: uplink or downlink) has its own settings and
counters; randomness comes from the generator it is given. Its settings change by the link
emulator's typed requests (:class:`protocol.runtime.link_requests.LinkRequest`), whichever way they
come: the control link of the real-time emulator, or a scenario's faults in lockstep.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from protocol.runtime.link_requests import LinkCounters, LinkDirection, LinkOp, LinkRequest, LinkSettings


@dataclass
class _Direction:
    settings: LinkSettings = field(default_factory=LinkSettings)
    counters: LinkCounters = field(default_factory=LinkCounters)
    line_free_us: int = 0


class LinkEmulator:
    """Decides the fate of each payload on an impaired link (a :class:`protocol.runtime.bus.DeliveryModel`).

    Args:
        rng: the generator for loss and jitter.
        routes: the name each direction goes by on this link (the topic, in lockstep; the direction's
            own name in the link emulator process).
    """

    def __init__(self, rng: np.random.Generator, routes: Mapping[LinkDirection, str]) -> None:
        self._rng = rng
        self._routes = dict(routes)
        self._directions = {name: _Direction() for name in routes.values()}

    def _get(self, direction: str) -> _Direction:
        try:
            return self._directions[direction]
        except KeyError:
            raise ValueError(
                f"unknown link direction {direction!r}; known: {', '.join(self._directions)}"
            ) from None

    @property
    def directions(self) -> list[str]:
        return list(self._directions)

    def route(self, direction: LinkDirection) -> str:
        """The name ``direction`` goes by on this link."""
        return self._routes[direction]

    def settings(self, direction: str) -> LinkSettings:
        return self._get(direction).settings

    def counters(self, direction: str) -> LinkCounters:
        return self._get(direction).counters

    def apply(self, request: LinkRequest) -> None:
        """Carry out a request's changes on its direction (both when it names none); a bad value
        raises RequestError and changes nothing."""
        names = [self.route(request.direction)] if request.direction is not None else list(self._directions)
        self._apply(names, request)

    def configure(self, direction: str | None = None, **changes: object) -> None:
        """Change settings of one direction by its name (all when ``direction`` is None), e.g.
        ``cut=True``; a bad value raises RequestError and changes nothing."""
        names = [direction] if direction is not None else list(self._directions)
        self._apply(names, LinkRequest(LinkOp.SET, changes=tuple(changes.items())))

    def _apply(self, names: list[str], request: LinkRequest) -> None:
        # Every direction's new settings are checked before any is changed.
        changed = {name: request.applied_to(self._get(name).settings) for name in names}
        for name, settings in changed.items():
            self._get(name).settings = settings

    def cut(self, direction: str | None = None) -> None:
        self.configure(direction, cut=True)

    def restore(self, direction: str | None = None) -> None:
        self.configure(direction, cut=False)

    def delivery_time_us(self, topic: str, payload: bytes, now_us: int) -> int | None:
        d = self._directions.get(topic)
        if d is None:
            return now_us
        s = d.settings
        if s.cut:
            d.counters.dropped_cut += 1
            return None
        if s.loss_pct > 0 and self._rng.random() * 100.0 < s.loss_pct:
            d.counters.dropped_loss += 1
            return None
        start = now_us
        if s.bandwidth_bps is not None:
            start = max(now_us, d.line_free_us)
            d.line_free_us = start + int(len(payload) * 8 / s.bandwidth_bps * 1e6)
            start = d.line_free_us
        delay_ms = s.latency_ms + (abs(self._rng.normal(0.0, s.jitter_ms)) if s.jitter_ms > 0 else 0.0)
        d.counters.passed += 1
        d.counters.bytes_passed += len(payload)
        return start + round(delay_ms * 1000)
