"""The link monitor: uplink age, the 5.0 s loss boundary, loss counting, and time that must not go back."""

from __future__ import annotations

import math

import pytest

from onboard.modes.link_monitor import LinkMonitor

S = 1_000_000  # microseconds per second


def test_age_is_infinite_and_link_lost_before_the_first_message() -> None:
    monitor = LinkMonitor()
    assert monitor.age_s(0) == math.inf
    assert monitor.lost(3 * S)
    assert monitor.message_count == 0
    assert monitor.loss_count == 0  # waiting for the ground station is not a loss
    assert monitor.last_uplink_us is None and monitor.last_loss_us is None


def test_age_counts_from_the_last_valid_message() -> None:
    monitor = LinkMonitor()
    monitor.on_valid_uplink(1 * S)
    monitor.on_valid_uplink(2 * S)
    assert monitor.age_s(2 * S) == 0.0
    assert monitor.age_s(2 * S + 250_000) == pytest.approx(0.25)
    assert monitor.message_count == 2
    assert monitor.last_uplink_us == 2 * S


def test_link_is_lost_at_exactly_the_timeout_and_not_a_microsecond_before() -> None:
    monitor = LinkMonitor(timeout_s=5.0)
    monitor.on_valid_uplink(10 * S)
    assert not monitor.lost(15 * S - 1)
    assert monitor.age_s(15 * S - 1) < 5.0
    assert monitor.lost(15 * S)
    assert monitor.age_s(15 * S) == 5.0
    assert monitor.loss_count == 1
    assert monitor.last_loss_us == 15 * S


def test_a_loss_is_counted_once_and_the_link_recovers_with_the_next_message() -> None:
    monitor = LinkMonitor(timeout_s=5.0)
    monitor.on_valid_uplink(0)
    # Silent for 8 s, polled every second: one loss, which began at 5 s.
    for t in range(1, 9):
        monitor.lost(t * S)
    assert monitor.loss_count == 1
    assert monitor.last_loss_us == 5 * S
    # The ground station is back.
    monitor.on_valid_uplink(9 * S)
    assert not monitor.lost(9 * S)
    assert monitor.age_s(10 * S) == pytest.approx(1.0)
    # A second silence is a second loss.
    assert monitor.lost(14 * S)
    assert monitor.loss_count == 2
    assert monitor.last_loss_us == 14 * S


def test_a_loss_nobody_polled_during_is_counted_when_the_next_message_arrives() -> None:
    monitor = LinkMonitor(timeout_s=5.0)
    monitor.on_valid_uplink(0)
    monitor.on_valid_uplink(7 * S)
    assert monitor.loss_count == 1
    assert monitor.last_loss_us == 5 * S
    assert not monitor.lost(7 * S)


def test_time_going_back_raises() -> None:
    monitor = LinkMonitor()
    monitor.on_valid_uplink(2 * S)
    with pytest.raises(ValueError, match="back"):
        monitor.on_valid_uplink(1 * S)
    monitor.age_s(3 * S)
    with pytest.raises(ValueError, match="back"):
        monitor.lost(2 * S)
    with pytest.raises(ValueError, match="back"):
        monitor.age_s(2 * S + 1)


@pytest.mark.parametrize("timeout_s", [0.0, -1.0, math.nan, math.inf])
def test_bad_timeout_raises(timeout_s: float) -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        LinkMonitor(timeout_s=timeout_s)
