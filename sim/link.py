"""The radio link's fault model: loss, latency, jitter, bandwidth and outage, per direction.

A pure core used by the lockstep runner as the radio bus's delivery model, and by the link emulator
process on the real UDP path. Each direction (a topic: uplink or downlink) has its own settings and
counters; randomness comes from the generator it is given.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class DirectionSettings:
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

    def validate(self) -> None:
        if not 0.0 <= self.loss_pct <= 100.0:
            raise ValueError(f"loss_pct must be in [0, 100], got {self.loss_pct}")
        if self.latency_ms < 0 or self.jitter_ms < 0:
            raise ValueError(
                f"latency_ms and jitter_ms must be >= 0, got {self.latency_ms}, {self.jitter_ms}"
            )
        if self.bandwidth_bps is not None and self.bandwidth_bps <= 0:
            raise ValueError(f"bandwidth_bps must be positive or None, got {self.bandwidth_bps}")


@dataclass
class DirectionCounters:
    passed: int = 0
    dropped_cut: int = 0
    dropped_loss: int = 0
    bytes_passed: int = 0


@dataclass
class _Direction:
    settings: DirectionSettings = field(default_factory=DirectionSettings)
    counters: DirectionCounters = field(default_factory=DirectionCounters)
    line_free_us: int = 0


class LinkEmulator:
    """Decides the fate of each payload on an impaired link (a :class:`protocol.runtime.bus.DeliveryModel`).

    Args:
        rng: the generator for loss and jitter.
        directions: the names of the directions (topics) this link carries.
    """

    def __init__(self, rng: np.random.Generator, directions: list[str]) -> None:
        self._rng = rng
        self._directions = {name: _Direction() for name in directions}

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

    def settings(self, direction: str) -> DirectionSettings:
        return self._get(direction).settings

    def counters(self, direction: str) -> DirectionCounters:
        return self._get(direction).counters

    def configure(self, direction: str | None = None, **changes: object) -> None:
        """Change settings of one direction (or of all when ``direction`` is None), e.g. ``cut=True``."""
        targets = [self._get(direction)] if direction is not None else list(self._directions.values())
        for target in targets:
            candidate = DirectionSettings(**{**target.settings.__dict__, **changes})
            candidate.validate()
            target.settings = candidate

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
