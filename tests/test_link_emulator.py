"""The radio link's fault model: cut, loss, latency, jitter, bandwidth, per direction; its typed
requests, as the link emulator's control link and a scenario's faults give them."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from protocol.runtime.arguments import RequestError
from protocol.runtime.link_requests import LinkDirection, LinkOp, LinkRequest, parse_link_request
from sim.link import LinkEmulator


def emulator() -> LinkEmulator:
    return LinkEmulator(
        np.random.default_rng(1), {LinkDirection.UPLINK: "up", LinkDirection.DOWNLINK: "down"}
    )


def test_cut_drops_everything_in_that_direction_only() -> None:
    link = emulator()
    link.cut("up")
    assert link.delivery_time_us("up", b"x", 0) is None
    assert link.delivery_time_us("down", b"x", 0) == 0
    link.restore("up")
    assert link.delivery_time_us("up", b"x", 10) == 10
    assert link.counters("up").dropped_cut == 1 and link.counters("up").passed == 1


def test_loss_rate_matches_its_setting() -> None:
    link = emulator()
    link.configure("up", loss_pct=30.0)
    n = 20_000
    lost = sum(link.delivery_time_us("up", b"x", 0) is None for _ in range(n))
    assert lost / n == pytest.approx(0.30, abs=5 * np.sqrt(0.3 * 0.7 / n))


def test_latency_jitter_and_bandwidth_delay() -> None:
    link = emulator()
    link.configure("down", latency_ms=20.0)
    assert link.delivery_time_us("down", b"x", 1_000) == 21_000
    link.configure("down", jitter_ms=5.0)
    delivered_us = [link.delivery_time_us("down", b"x", 0) for _ in range(2000)]
    delays = [time_us - 20_000 for time_us in delivered_us if time_us is not None]
    assert len(delays) == len(delivered_us), "a link without loss dropped packets"
    assert min(delays) >= 0 and np.mean(delays) == pytest.approx(5000 * np.sqrt(2 / np.pi), rel=0.1)
    link.configure("down", jitter_ms=0.0, latency_ms=0.0, bandwidth_bps=80_000.0)
    # 1000 bytes at 80 kbit/s take 100 ms; a second packet queues behind the first.
    assert link.delivery_time_us("down", bytes(1000), 0) == 100_000
    assert link.delivery_time_us("down", bytes(1000), 0) == 200_000


def test_bad_settings_are_refused() -> None:
    link = emulator()
    with pytest.raises(ValueError, match="loss_pct"):
        link.configure("up", loss_pct=120.0)
    with pytest.raises(ValueError, match="unknown link direction"):
        link.cut("sideways")
    assert link.settings("up").loss_pct == 0.0  # unchanged by the refused change


def test_requests_change_the_direction_they_name_or_both() -> None:
    link = emulator()
    link.apply(LinkRequest.loss(25.0, LinkDirection.UPLINK))
    assert link.settings("up").loss_pct == 25.0 and link.settings("down").loss_pct == 0.0
    link.apply(LinkRequest.cut())
    assert link.settings("up").cut and link.settings("down").cut
    link.apply(parse_link_request({"op": "set", "direction": "down", "settings": {"cut": False}}))
    assert link.settings("up").cut and not link.settings("down").cut
    with pytest.raises(RequestError, match="loss_pct"):
        link.apply(LinkRequest(LinkOp.LOSS, None, (("loss_pct", 101.0),)))
    assert link.settings("up").loss_pct == 25.0  # unchanged by the refused request


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"op": "explode"}, "op: unknown op 'explode'"),
        ({"op": "loss"}, "loss.pct: missing (required)"),
        ({"op": "loss", "pct": 300}, "loss.pct: must be <= 100"),
        ({"op": "delay", "ms": -1}, "delay.ms: must be >= 0"),
        ({"op": "cut", "direction": "sideways"}, "direction: must be uplink, downlink or absent"),
        ({"op": "cut", "direction": ["up"]}, "direction: must be uplink, downlink or absent"),
        ({"op": "set", "settings": {"colour": 1}}, "set.colour: unknown argument"),
        ({"op": "set", "settings": {"jitter_ms": -2.0}}, "set.jitter_ms: must be a number >= 0"),
        ({"op": "cut", "pct": 3}, "cut.pct: unknown argument"),
    ],
)
def test_bad_requests_name_the_argument(body: dict[str, Any], message: str) -> None:
    with pytest.raises(RequestError) as refused:
        parse_link_request(body)
    assert message in str(refused.value)


def test_a_request_travels_as_json_and_comes_back_the_same() -> None:
    for request in (
        LinkRequest.status(),
        LinkRequest.cut(LinkDirection.DOWNLINK),
        LinkRequest.restore(),
        LinkRequest.loss(12.5, LinkDirection.UPLINK),
        LinkRequest.delay(40.0, 5.0),
        LinkRequest(LinkOp.BANDWIDTH, None, (("bandwidth_bps", 9600.0),)),
        LinkRequest(LinkOp.SET, LinkDirection.UPLINK, (("cut", True), ("latency_ms", 3.0))),
    ):
        assert parse_link_request(request.to_json()) == request
