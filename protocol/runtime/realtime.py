"""The real-time runner: one node per process, its periodic tasks on the wall clock, its messages
handled on the same thread between tasks.

The node code is the same as under the lockstep runner (:mod:`protocol.runtime.lockstep`); only the
bus (Zenoh, :mod:`protocol.runtime.zenoh_bus`) and the clock differ. Zenoh delivers payloads on its own
threads; the bus puts them in the :class:`Inbox` and the runner's thread hands them to the node's
callbacks, so node code never runs concurrently with itself.

Scheduling. Each task is due every ``period_us`` from the runner's start (plus its phase); the runner
runs every task that is due, in the node's declaration order for tasks due together, then handles
messages until the next task is due. A task's deadline is its next due time: a run that starts after
it is a *missed deadline*. A task that fell behind runs once and skips the occurrences it missed
(each skip is a missed deadline), except the tasks named in ``catch_up`` (the simulator's physics,
whose fixed step must keep simulated time on the wall clock), which run every missed occurrence as long
as they are no more than ``max_catch_up_us`` behind. How late each run starts after it was due is
binned per task (:class:`protocol.runtime.lateness.LatenessHistogram`): the status has its p99 and
p99.9, so that "no IMU sample more than 5 ms late" can be read off a run.

A message is *late* when it is handled more than ``late_message_us`` after its publication (the
publication time comes with the message, see :class:`protocol.runtime.zenoh_bus.ZenohBus`; without it, after
its arrival). Latencies, publication to handling, are kept per topic; a message that names its origin
(a flow field published while its sender handled a video frame) adds ``"<origin> -> <topic>"``, from
the origin's publication, and ``"<origin> -> <topic> (last hop)"``, from its own. Each task and
handler is timed, its exceptions counted and the first ones reported: a bad message must not stop the
flight software.
"""

from __future__ import annotations

import heapq
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass, field
from typing import Any, TypeGuard

import numpy as np

from protocol.runtime.clock import Clock
from protocol.runtime.lateness import LatenessHistogram
from protocol.runtime.node import Node, PeriodicTask

#: A probe older than this is not a latency (another machine's clock, or garbage) [ns].
_MAX_PLAUSIBLE_LATENCY_NS = 60 * 1_000_000_000
_ERRORS_REPORTED_PER_SOURCE = 3


class StrictClock:
    """A clock whose successive readings strictly increase (by at least 1 us).

    Cores reject samples that do not move time forward (the AHRS, the link monitor); two tasks run
    within the same microsecond must still see two times. Thread-safe: the event log reads it from
    Zenoh's threads.
    """

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._last_us = -1
        self._lock = threading.Lock()

    def now_us(self) -> int:
        t = self._clock.now_us()
        with self._lock:
            if t <= self._last_us:
                t = self._last_us + 1
            self._last_us = t
        return t


@dataclass(slots=True)
class Delivery:
    """One payload waiting for the runner's thread.

    Attributes:
        topic: the topic (or control key) it came on.
        callback: the node's handler, called with ``payload``.
        payload: the bytes (or, for control requests, the request object).
        received_ns: when it reached this process (``time.monotonic_ns``).
        publish_ns: when the sender published it (same clock), None when unknown.
        origin_ns, origin_topic: when and on which topic the message that caused this one was
            published, when the sender was handling one (e.g. the video frame a flow came from).
    """

    topic: str
    callback: Callable[[Any], None]
    payload: Any
    received_ns: int
    publish_ns: int | None = None
    origin_ns: int | None = None
    origin_topic: str | None = None


@dataclass(frozen=True, slots=True)
class _Latest:
    key: Hashable


class Inbox:
    """Thread-safe hand-off of deliveries from Zenoh's threads to the runner's thread.

    Deliveries put with a ``conflate`` key keep only the newest one per key until it is handled (video:
    an old frame is worth nothing once a newer one is there); the others queue in order, up to
    ``capacity`` (beyond which they are counted and dropped, so a stalled runner cannot eat the memory).

    Attributes:
        current_origin: while the runner handles a delivery, (origin time [ns], origin topic) of it;
            the bus stamps what the handler publishes with it. None outside handlers.
        superseded: conflated deliveries replaced by a newer one before being handled, per topic.
        overflowed: deliveries dropped because the queue was full, per topic.
    """

    def __init__(self, capacity: int = 4096) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = capacity
        self._cond = threading.Condition()
        self._queue: deque[Delivery | _Latest] = deque()
        self._latest: dict[Hashable, Delivery] = {}
        self.current_origin: tuple[int, str] | None = None
        self.superseded: dict[str, int] = {}
        self.overflowed: dict[str, int] = {}

    def put(self, delivery: Delivery, conflate: Hashable | None = None) -> None:
        """Queue ``delivery`` (from any thread); with ``conflate``, replace a waiting one of that key."""
        with self._cond:
            if conflate is not None:
                if conflate in self._latest:
                    self._latest[conflate] = delivery
                    self.superseded[delivery.topic] = self.superseded.get(delivery.topic, 0) + 1
                    return
                self._latest[conflate] = delivery
                self._queue.append(_Latest(conflate))
            elif len(self._queue) >= self.capacity:
                self.overflowed[delivery.topic] = self.overflowed.get(delivery.topic, 0) + 1
                return
            else:
                self._queue.append(delivery)
            self._cond.notify()

    def get(self, timeout_s: float) -> Delivery | None:
        """The oldest waiting delivery, waiting up to ``timeout_s`` for one; None if none came."""
        with self._cond:
            if not self._queue and timeout_s > 0:
                self._cond.wait(timeout_s)
            if not self._queue:
                return None
            item = self._queue.popleft()
            if isinstance(item, _Latest):
                return self._latest.pop(item.key)
            return item

    def wake(self) -> None:
        """Wake a runner waiting in :meth:`get` (from another thread; not from a signal handler)."""
        with self._cond:
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._queue)


class LatencyStats:
    """Latencies of one path [ns], the most recent ``capacity`` kept for the percentiles.

    They are kept in a ring of int64 allocated and written once, at construction (0.8 MB for the
    default capacity), so that a process's memory does not grow with its running time (a deque of
    Python ints would take 36 bytes a sample, and grow until full: 17 minutes for a 100 Hz path)."""

    def __init__(self, capacity: int = 100_000) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        # np.full writes every element: the pages are resident from the start, not as the ring fills.
        self._ring = np.full(capacity, 0, dtype=np.int64)
        self.count = 0
        self.max_ns = 0

    def add(self, latency_ns: int) -> None:
        self._ring[self.count % len(self._ring)] = latency_ns
        self.count += 1
        self.max_ns = max(self.max_ns, latency_ns)

    def _kept(self) -> np.ndarray:
        """The samples kept, oldest first."""
        capacity = len(self._ring)
        if self.count <= capacity:
            return self._ring[: self.count]
        start = self.count % capacity
        return np.concatenate((self._ring[start:], self._ring[:start]))

    def summary(self) -> dict[str, float | int | None]:
        """count, p50, p99 and max [ms] (None without samples)."""
        if self.count == 0:
            return {"count": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
        values = self._ring[: min(self.count, len(self._ring))] / 1e6
        p50, p99 = np.percentile(values, [50, 99])
        return {
            "count": self.count,
            "p50_ms": round(float(p50), 3),
            "p99_ms": round(float(p99), 3),
            "max_ms": round(self.max_ns / 1e6, 3),
        }

    def values_ms(self) -> list[float]:
        return [float(v) / 1e6 for v in self._kept()]


@dataclass
class TaskRecord:
    """What the runner knows of one periodic task.

    Attributes:
        runs, missed, errors: runs, missed deadlines (see the module docstring), runs that raised.
        max_late_us: the latest a run started after it was due [us].
        lateness: every run's lateness, binned (its percentiles are in the status).
        busy_s: time spent in the task [s].
    """

    name: str
    period_us: int
    runs: int = 0
    missed: int = 0
    max_late_us: int = 0
    busy_s: float = 0.0
    errors: int = 0
    lateness: LatenessHistogram = field(default_factory=LatenessHistogram)


@dataclass
class TopicRecord:
    """What the runner knows of the messages of one topic."""

    handled: int = 0
    late: int = 0
    errors: int = 0
    busy_s: float = 0.0


@dataclass
class _Scheduled:
    task: PeriodicTask
    record: TaskRecord
    catch_up: bool


ErrorReporter = Callable[[str, str], None]


@dataclass
class RunnerHooks:
    """Process-level observers, called on the runner's thread.

    Attributes:
        after_task: ``(task name, the time it was given [us])`` after each task run.
        after_delivery: ``(topic)`` after each message handled.
        on_error: ``(where, traceback text)`` for the first exceptions of each task or topic.
    """

    after_task: Callable[[str, int], None] | None = None
    after_delivery: Callable[[str], None] | None = None
    on_error: ErrorReporter | None = None


class RealTimeRunner:
    """Runs one node on the wall clock.

    Args:
        node: the node (its periodic tasks are taken once, at construction).
        clock: the node's clock (a :class:`StrictClock` over :class:`protocol.runtime.clock.WallClock`).
        inbox: where the node's buses put what they receive.
        extra_tasks: the process's own periodic tasks (status logging), run after the node's.
        catch_up: names of tasks that must run every occurrence (see the module docstring).
        late_message_us: the lateness threshold of a message [us].
        max_catch_up_us: how far behind a catch-up task may be and still run every occurrence [us].
        max_wait_s: the longest the runner waits without looking at its stop flag [s].
        hooks: process-level observers.
    """

    def __init__(
        self,
        node: Node,
        clock: Clock,
        inbox: Inbox,
        *,
        extra_tasks: Iterable[PeriodicTask] = (),
        catch_up: Iterable[str] = (),
        late_message_us: int = 20_000,
        max_catch_up_us: int = 250_000,
        max_wait_s: float = 0.05,
        hooks: RunnerHooks | None = None,
    ) -> None:
        self.node = node
        self.clock = clock
        self.inbox = inbox
        self.late_message_ns = int(late_message_us) * 1000
        self.max_catch_up_us = int(max_catch_up_us)
        self.max_wait_s = max_wait_s
        self.hooks = hooks or RunnerHooks()
        catch = set(catch_up)
        tasks = [*node.periodic_tasks(), *extra_tasks]
        unknown = catch - {t.name for t in tasks}
        if unknown:
            raise ValueError(f"catch_up names tasks the node does not have: {sorted(unknown)}")
        self._scheduled = [_Scheduled(t, TaskRecord(t.name, t.period_us), t.name in catch) for t in tasks]
        self.topics: dict[str, TopicRecord] = {}
        self.latency: dict[str, LatencyStats] = {}
        self._errors_reported: dict[str, int] = {}
        self._stop_requested = False
        self.started_us: int | None = None
        self.idle_s = 0.0

    @property
    def tasks(self) -> list[TaskRecord]:
        return [s.record for s in self._scheduled]

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler and from other threads)."""
        self._stop_requested = True

    @property
    def stopping(self) -> bool:
        return self._stop_requested

    def run(self, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` (or for ``duration_s``)."""
        start = self.clock.now_us()
        self.started_us = start
        end = None if duration_s is None else start + round(duration_s * 1e6)
        heap: list[tuple[int, int]] = []
        for index, s in enumerate(self._scheduled):
            heapq.heappush(heap, (start + s.task.phase_us, index))
        while not self._stop_requested:
            now = self.clock.now_us()
            if end is not None and now >= end:
                break
            due, index = heap[0]
            if due <= now:
                heapq.heappop(heap)
                heapq.heappush(heap, (self._run_task(self._scheduled[index], due), index))
                continue
            wait_s = min((due - now) / 1e6, self.max_wait_s)
            idle_start = time.perf_counter()
            delivery = self.inbox.get(wait_s)
            self.idle_s += time.perf_counter() - idle_start
            if delivery is not None:
                self._deliver(delivery)

    def _run_task(self, scheduled: _Scheduled, due_us: int) -> int:
        """Run one due task; returns when it is next due."""
        task, record = scheduled.task, scheduled.record
        now = self.clock.now_us()
        late = now - due_us
        record.max_late_us = max(record.max_late_us, late)
        record.lateness.add(late)
        if late >= task.period_us:
            behind = late // task.period_us
            if scheduled.catch_up and late <= self.max_catch_up_us:
                record.missed += 1
                next_due = due_us + task.period_us
            else:
                record.missed += behind
                next_due = due_us + (behind + 1) * task.period_us
        else:
            next_due = due_us + task.period_us
        started = time.perf_counter()
        try:
            task.callback(now)
        except Exception:
            record.errors += 1
            self._report(f"task {task.name}", traceback.format_exc())
        record.busy_s += time.perf_counter() - started
        record.runs += 1
        if self.hooks.after_task is not None:
            self.hooks.after_task(task.name, now)
        return next_due

    def _deliver(self, d: Delivery) -> None:
        record = self.topics.get(d.topic)
        if record is None:
            record = self.topics[d.topic] = TopicRecord()
        handled_ns = time.monotonic_ns()
        sent_ns = d.publish_ns if _plausible(d.publish_ns, handled_ns) else None
        if handled_ns - (sent_ns if sent_ns is not None else d.received_ns) > self.late_message_ns:
            record.late += 1
        if sent_ns is not None:
            self._latency(d.topic).add(handled_ns - sent_ns)
        origin = None
        if d.origin_topic is not None and _plausible(d.origin_ns, handled_ns):
            path = f"{d.origin_topic} -> {d.topic}"
            self._latency(path).add(handled_ns - d.origin_ns)
            if sent_ns is not None:
                self._latency(path + " (last hop)").add(handled_ns - sent_ns)
            origin = (d.origin_ns, d.origin_topic)
        elif sent_ns is not None:
            origin = (sent_ns, d.topic)
        self.inbox.current_origin = origin
        started = time.perf_counter()
        try:
            d.callback(d.payload)
        except Exception:
            record.errors += 1
            self._report(f"handler of {d.topic}", traceback.format_exc())
        finally:
            self.inbox.current_origin = None
        record.busy_s += time.perf_counter() - started
        record.handled += 1
        if self.hooks.after_delivery is not None:
            self.hooks.after_delivery(d.topic)

    def _latency(self, key: str) -> LatencyStats:
        stats = self.latency.get(key)
        if stats is None:
            stats = self.latency[key] = LatencyStats()
        return stats

    def _report(self, where: str, text: str) -> None:
        count = self._errors_reported.get(where, 0)
        self._errors_reported[where] = count + 1
        if count < _ERRORS_REPORTED_PER_SOURCE and self.hooks.on_error is not None:
            self.hooks.on_error(where, text)

    def stats(self, latency: bool = True) -> dict[str, Any]:
        """Counts of the run so far: per task (runs, missed deadlines, how late runs started: the
        largest, the p99 and p99.9 as bin edges and the histogram, :mod:`protocol.runtime.lateness`),
        per topic, the inbox's drops, and the latency summaries (with ``latency`` False, only the
        number of samples of each path: the percentiles cost)."""
        return {
            "tasks": {
                r.name: {
                    "runs": r.runs,
                    "missed": r.missed,
                    "max_late_ms": round(r.max_late_us / 1000, 3),
                    "p99_late_ms": r.lateness.percentile_ms(99.0),
                    "p999_late_ms": r.lateness.percentile_ms(99.9),
                    "late_hist_ms": r.lateness.sparse(),
                    "busy_s": round(r.busy_s, 3),
                    "errors": r.errors,
                }
                for r in self.tasks
            },
            "missed_deadlines": sum(r.missed for r in self.tasks),
            "messages": {
                topic: {
                    "handled": r.handled,
                    "late": r.late,
                    "errors": r.errors,
                    "busy_s": round(r.busy_s, 3),
                }
                for topic, r in self.topics.items()
            },
            "late_messages": sum(r.late for r in self.topics.values()),
            "superseded": dict(self.inbox.superseded),
            "overflowed": dict(self.inbox.overflowed),
            "latency": {key: s.summary() if latency else s.count for key, s in self.latency.items()},
        }


def _plausible(sent_ns: int | None, now_ns: int) -> TypeGuard[int]:
    """Whether ``sent_ns`` is a time stamp (not None) at most a plausible latency before ``now_ns``."""
    return sent_ns is not None and 0 <= now_ns - sent_ns <= _MAX_PLAUSIBLE_LATENCY_NS


def install_stop_signals(stop: Callable[[], None]) -> Callable[[], None]:
    """Make SIGINT and SIGTERM call ``stop`` (once each is enough); returns a function restoring the
    previous handlers."""
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: object) -> None:
        stop()

    for sig in previous:
        signal.signal(sig, handler)

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore
