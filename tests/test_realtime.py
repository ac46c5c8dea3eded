"""The real-time runner's scheduling, message hand-off and bookkeeping, on a scripted clock (no waiting
on the wall clock, no timing assertions)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import pytest

from protocol.runtime.clock import SimClock
from protocol.runtime.node import PeriodicTask
from protocol.runtime.realtime import Delivery, Inbox, LatencyStats, RealTimeRunner, RunnerHooks, StrictClock


class ScriptedInbox(Inbox):
    """An inbox whose waiting advances a simulated clock instead of the wall clock; deliveries are
    scripted at simulated times."""

    def __init__(self, clock: SimClock) -> None:
        super().__init__()
        self.clock = clock
        self.script: list[tuple[int, Delivery]] = []

    def get(self, timeout_s: float) -> Delivery | None:
        now = self.clock.now_us()
        if self.script and self.script[0][0] <= now:
            return self.script.pop(0)[1]
        item = super().get(0.0)
        if item is not None:
            return item
        until = now + max(1, round(timeout_s * 1e6))
        if self.script and self.script[0][0] < until:
            until = self.script[0][0]
        self.clock.advance_to(until)
        return None


@dataclass
class RecordingNode:
    name: str = "test"
    tasks: list[PeriodicTask] = field(default_factory=list)

    def periodic_tasks(self) -> list[PeriodicTask]:
        return self.tasks


def make(tasks: list[PeriodicTask], **runner_options: Any) -> tuple[RealTimeRunner, SimClock, ScriptedInbox]:
    """A runner of ``tasks`` on a simulated clock and a scripted inbox (``runner_options``: the runner's)."""
    clock = SimClock()
    inbox = ScriptedInbox(clock)
    return RealTimeRunner(RecordingNode(tasks=tasks), clock, inbox, **runner_options), clock, inbox


def test_tasks_run_at_their_rates_in_declaration_order() -> None:
    calls: list[tuple[str, int]] = []
    tasks = [
        PeriodicTask("fast", 10_000, lambda t: calls.append(("fast", t))),
        PeriodicTask("slow", 20_000, lambda t: calls.append(("slow", t))),
    ]
    runner, _, _ = make(tasks)
    runner.run(duration_s=0.1)
    assert [t for name, t in calls if name == "fast"] == list(range(0, 100_000, 10_000))
    assert [t for name, t in calls if name == "slow"] == list(range(0, 100_000, 20_000))
    # Due together: the node's order.
    assert calls[:2] == [("fast", 0), ("slow", 0)]
    assert runner.stats()["missed_deadlines"] == 0


def test_a_late_task_skips_what_it_missed_and_counts_it() -> None:
    clock_box: list[SimClock] = []
    runs: list[int] = []

    def slow(now_us: int) -> None:
        runs.append(now_us)
        if len(runs) == 3:
            clock_box[0].advance_to(now_us + 35_000)  # this run took 35 ms

    runner, clock, _ = make([PeriodicTask("control", 10_000, slow)])
    clock_box.append(clock)
    runner.run(duration_s=0.1)
    record = runner.tasks[0]
    # The run due at 20 ms lasted until 55 ms: the ones due at 30 and 40 ms are past their deadlines
    # (40 and 50 ms) and skipped; the one due at 50 ms runs at once, late but within its deadline, and
    # the task is back on its 10 ms grid.
    assert record.missed == 2
    assert runs[:4] == [0, 10_000, 20_000, 55_000]
    assert runs[4] == 60_000


def test_a_catch_up_task_runs_every_occurrence_it_missed() -> None:
    clock_box: list[SimClock] = []
    physics: list[int] = []

    def render(now_us: int) -> None:
        clock_box[0].advance_to(now_us + 5_000)  # a 5 ms frame render

    tasks = [
        PeriodicTask("camera", 40_000, render),
        PeriodicTask("physics", 2_000, physics.append),
    ]
    runner, clock, _ = make(tasks, catch_up=["physics"])
    clock_box.append(clock)
    runner.run(duration_s=0.08)
    assert len(physics) >= 38  # every 2 ms step of the 80 ms ran, some of them late
    assert runner.tasks[1].missed > 0
    with pytest.raises(ValueError, match="catch_up names tasks the node does not have"):
        make(tasks, catch_up=["phisics"])


def test_messages_are_handled_between_tasks_and_late_ones_counted() -> None:
    seen: list[tuple[str, bytes, int]] = []
    runner, clock, inbox = make(
        [PeriodicTask("control", 10_000, lambda t: seen.append(("task", b"", t)))], late_message_us=1_000_000
    )

    def handler(payload: bytes) -> None:
        seen.append(("message", payload, clock.now_us()))

    now_ns = time.monotonic_ns()
    inbox.script = [
        (15_000, Delivery("a", handler, b"fresh", now_ns, publish_ns=now_ns)),
        (15_000, Delivery("a", handler, b"stale", now_ns, publish_ns=now_ns - 5_000_000_000)),
        (15_000, Delivery("b", handler, b"unprobed", now_ns)),
    ]
    runner.run(duration_s=0.03)
    kinds = [(kind, payload) for kind, payload, _ in seen]
    assert kinds == [
        ("task", b""),
        ("task", b""),
        ("message", b"fresh"),
        ("message", b"stale"),
        ("message", b"unprobed"),
        ("task", b""),
    ]
    stats = runner.stats()
    assert stats["messages"]["a"]["handled"] == 2 and stats["messages"]["a"]["late"] == 1
    assert stats["late_messages"] == 1
    assert stats["latency"]["a"]["count"] == 2 and "b" not in stats["latency"]


def test_a_handler_exception_is_counted_and_reported_not_fatal() -> None:
    reports: list[str] = []
    handled: list[bytes] = []

    def handler(payload: bytes) -> None:
        if payload == b"bad":
            raise ValueError("bad input")
        handled.append(payload)

    def failing_task(now_us: int) -> None:
        raise RuntimeError("task failure")

    runner, _, inbox = make(
        [PeriodicTask("t", 10_000, failing_task)],
        hooks=RunnerHooks(on_error=lambda where, text: reports.append(where)),
    )
    now_ns = time.monotonic_ns()
    inbox.script = [
        (5_000 + i, Delivery("x", handler, p, now_ns)) for i, p in enumerate([b"bad"] * 5 + [b"ok"])
    ]
    runner.run(duration_s=0.05)
    assert handled == [b"ok"]
    stats = runner.stats()
    assert stats["messages"]["x"]["errors"] == 5 and stats["tasks"]["t"]["errors"] == 5
    # The first three of each source are reported, the rest only counted.
    assert reports.count("handler of x") == 3 and reports.count("task t") == 3


def test_the_origin_of_a_delivery_is_visible_to_its_handler() -> None:
    origins: list[object] = []
    runner, _, inbox = make([PeriodicTask("t", 10_000, lambda t: origins.append(inbox.current_origin))])
    now_ns = time.monotonic_ns()

    def handler(payload: bytes) -> None:
        origins.append(inbox.current_origin)

    inbox.script = [
        (1_000, Delivery("frames", handler, b"", now_ns, publish_ns=now_ns - 10)),
        (
            2_000,
            Delivery("flow", handler, b"", now_ns, now_ns - 5, origin_ns=now_ns - 20, origin_topic="frames"),
        ),
    ]
    runner.run(duration_s=0.015)
    assert origins == [None, (now_ns - 10, "frames"), (now_ns - 20, "frames"), None]
    assert inbox.current_origin is None
    assert runner.stats()["latency"]["frames -> flow"]["count"] == 1


def test_stop_ends_the_run() -> None:
    box: list[RealTimeRunner] = []
    runs: list[int] = []

    def task(now_us: int) -> None:
        runs.append(now_us)
        if len(runs) == 3:
            box[0].stop()

    runner, _, _ = make([PeriodicTask("t", 10_000, task)])
    box.append(runner)
    runner.run()
    assert runs == [0, 10_000, 20_000]


def test_inbox_conflates_keeps_order_and_bounds_its_queue() -> None:
    inbox = Inbox(capacity=3)
    for i in range(3):
        inbox.put(Delivery("video", print, f"frame{i}".encode(), 0), conflate="video")
    for i in range(4):
        inbox.put(Delivery("radio", print, f"m{i}".encode(), 0))
    got = []
    while (d := inbox.get(0.0)) is not None:
        got.append(d.payload)
    assert got == [b"frame2", b"m0", b"m1"]
    assert inbox.superseded == {"video": 2}
    assert inbox.overflowed == {"radio": 2}
    with pytest.raises(ValueError):
        Inbox(capacity=0)


def test_strict_clock_never_repeats_a_time() -> None:
    base = SimClock(5)
    clock = StrictClock(base)
    assert [clock.now_us() for _ in range(3)] == [5, 6, 7]
    base.advance_to(100)
    assert clock.now_us() == 100


def test_latency_summary() -> None:
    stats = LatencyStats()
    assert stats.summary()["p50_ms"] is None
    for ns in range(1, 101):
        stats.add(ns * 1_000_000)
    summary = stats.summary()
    assert summary["count"] == 100 and summary["max_ms"] == 100.0
    assert summary["p50_ms"] == pytest.approx(50.5) and summary["p99_ms"] == pytest.approx(99.01)


def test_the_status_has_each_tasks_lateness_percentiles_and_histogram() -> None:
    clock_box: list[SimClock] = []

    def render(now_us: int) -> None:
        clock_box[0].advance_to(now_us + 5_000)  # a 5 ms frame render delays the physics behind it

    tasks = [PeriodicTask("camera", 40_000, render), PeriodicTask("physics", 2_000, lambda t: None)]
    runner, clock, _ = make(tasks, catch_up=["physics"])
    clock_box.append(clock)
    runner.run(duration_s=0.4)
    physics = runner.stats()["tasks"]["physics"]
    # Every 40 ms, the step due with the render starts 5 ms late and the two after it 3 and 1 ms late.
    assert physics["max_late_ms"] == 5.0
    assert physics["p999_late_ms"] == 5.0
    assert physics["p99_late_ms"] == 5.0  # 3 of every 20 steps are late: more than 1 %
    assert physics["late_hist_ms"]["5"] == physics["late_hist_ms"]["3"] == physics["late_hist_ms"]["1"]
    assert sum(physics["late_hist_ms"].values()) == physics["runs"]


def test_latency_percentiles_are_of_the_last_capacity_samples_and_the_count_and_max_of_all() -> None:
    stats = LatencyStats(capacity=10)
    for ms in range(1, 26):
        stats.add(ms * 1_000_000)
    summary = stats.summary()
    assert summary["count"] == 25 and summary["max_ms"] == 25.0
    assert summary["p50_ms"] == pytest.approx(20.5)  # of 16..25
    assert stats.values_ms() == [float(ms) for ms in range(16, 26)]
