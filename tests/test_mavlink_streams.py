"""The telemetry streams' schedule, stepped in time: default intervals, MAV_CMD_SET_MESSAGE_INTERVAL's
-1 / 0 / positive, the tick as the fastest rate, no drift, a late tick sending once."""

from __future__ import annotations

import pytest

from onboard.mavlink.streams import DISABLED, StreamScheduler
from protocol.mavlink import ofnav as mavlink

ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
TICK = 20_000


def run(scheduler: StreamScheduler, start_us: int, end_us: int, tick_us: int = TICK) -> list[tuple[int, int]]:
    """(time, message id) of every message due from ``start_us`` up to ``end_us`` (exclusive)."""
    sent: list[tuple[int, int]] = []
    for t in range(start_us, end_us, tick_us):
        sent += [(t, m) for m in scheduler.due(t)]
    return sent


def times(sent: list[tuple[int, int]], message_id: int) -> list[int]:
    return [t for t, m in sent if m == message_id]


def make() -> StreamScheduler:
    return StreamScheduler({SYS_STATUS: 1_000_000, ATTITUDE: 100_000, VERSION: DISABLED}, TICK)


def test_streams_go_at_their_default_intervals_in_their_order() -> None:
    sent = run(make(), 0, 2_000_000)
    assert times(sent, ATTITUDE) == list(range(0, 2_000_000, 100_000))
    assert times(sent, SYS_STATUS) == [0, 1_000_000]
    assert times(sent, VERSION) == []
    assert sent[:2] == [(0, SYS_STATUS), (0, ATTITUDE)]


def test_an_interval_set_applies_from_now_and_minus_one_and_zero_mean_off_and_default() -> None:
    streams = make()
    run(streams, 0, 1_000_000)
    result = streams.set_interval(ATTITUDE, 40_000, 1_000_000)
    assert result.accepted and result.interval_us == 40_000 and result.reason == ""
    assert times(run(streams, 1_000_000, 1_200_000), ATTITUDE) == [
        1_000_000,
        1_040_000,
        1_080_000,
        1_120_000,
        1_160_000,
    ]
    off = streams.set_interval(ATTITUDE, -1, 1_200_000)
    assert off.accepted and off.interval_us == DISABLED and streams.interval_us(ATTITUDE) == DISABLED
    assert times(run(streams, 1_200_000, 2_000_000), ATTITUDE) == []
    back = streams.set_interval(ATTITUDE, 0, 2_000_000)
    assert back.accepted and back.interval_us == 100_000
    assert times(run(streams, 2_000_000, 2_300_000), ATTITUDE) == [2_000_000, 2_100_000, 2_200_000]
    on = streams.set_interval(VERSION, 500_000, 2_300_000)
    assert on.accepted and times(run(streams, 2_300_000, 3_300_000), VERSION) == [2_300_000, 2_800_000]


def test_faster_than_the_tick_is_the_tick_and_says_so() -> None:
    streams = make()
    result = streams.set_interval(ATTITUDE, 1000, 0)
    assert result.accepted and result.interval_us == TICK
    assert "at most every 20000 us" in result.reason
    assert len(times(run(streams, 0, 1_000_000), ATTITUDE)) == 50


@pytest.mark.parametrize(
    ("message_id", "interval", "words"),
    [
        (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 10_000, "HIGHRES_IMU is not a stream of this vehicle"),
        (ATTITUDE, -2, "neither -1, 0 nor positive"),
        (ATTITUDE, float("nan"), "neither -1, 0 nor positive"),
    ],
)
def test_refused_intervals_leave_the_stream_as_it_was(message_id: int, interval: float, words: str) -> None:
    streams = make()
    result = streams.set_interval(message_id, interval, 0)
    assert not result.accepted and words in result.reason
    assert streams.interval_us(ATTITUDE) == 100_000
    assert streams.interval_us(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU) == 0  # MESSAGE_INTERVAL's "not available"


def test_no_drift_with_jittery_ticks_and_one_message_for_a_late_tick() -> None:
    streams = make()
    # Ticks a few milliseconds late, as a real-time runner's are: still one ATTITUDE per 100 ms.
    jittered = [t + (t // TICK % 3) * 3000 for t in range(0, 10_000_000, TICK)]
    count = sum(ATTITUDE in streams.due(t) for t in jittered)
    assert count == 100
    # A tick 0.35 s late sends the stream once, then it goes on at its interval from there.
    late = streams.due(10_350_000)
    assert late.count(ATTITUDE) == 1
    assert ATTITUDE not in streams.due(10_360_000)
    assert ATTITUDE in streams.due(10_450_000)


def test_bad_defaults_are_refused() -> None:
    with pytest.raises(ValueError, match="not a message"):
        StreamScheduler({999_999: 1000}, TICK)
    with pytest.raises(ValueError, match="positive or -1"):
        StreamScheduler({ATTITUDE: 0}, TICK)
