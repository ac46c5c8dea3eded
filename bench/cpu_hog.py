"""A bounded CPU hog: one busy process per core at nice 0, each in its own session, spinning until it is
stopped or its deadline passes, for measuring how the real-time system behaves on a busy machine.

Each hog is a ``multiprocessing`` process running a pure-Python busy loop that looks at a shared
:class:`multiprocessing.Event` every few thousand iterations and at its own deadline, so that a hog
outlives neither a crashed caller (the deadline) nor a stopped one (the event). Use it as a context
manager; leaving the block always stops and joins the hogs (terminating one that does not stop)::

    with CpuHog(seconds=120.0) as hog:
        ...  # the machine's cores are busy here
    print(hog.cpu_s)  # the CPU time each hog got [s]
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import time
from multiprocessing.synchronize import Event as EventType
from types import TracebackType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from multiprocessing.sharedctypes import Synchronized

#: Busy iterations between two looks at the stop event and the deadline (about a millisecond).
_CHECK_EVERY = 20_000


def _spin(stop: EventType, deadline_mono_s: float, cpu_s: Synchronized[float]) -> None:
    """Spin until ``stop`` is set or the monotonic clock passes ``deadline_mono_s``; leaves the CPU time
    it got in ``cpu_s`` [s]."""
    # Each hog its own session, so its own autogroup (with the kernel's autogrouping the CPU is shared
    # between sessions first): two hogs weigh as two programs, not as one terminal's.
    with contextlib.suppress(OSError):
        os.setsid()
    # Nice 0 whatever the parent's niceness: the load is an ordinary program's (needs the privilege to
    # lower a niceness; without it the hog stays at the parent's).
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    count = 0
    while not stop.is_set() and time.monotonic() < deadline_mono_s:
        for _ in range(_CHECK_EVERY):
            count += 1
    cpu_s.value = time.process_time()


class CpuHog:
    """``processes`` busy processes (default: one per core) for at most ``seconds``.

    Attributes:
        cpu_s: the CPU time each hog got [s], once stopped (empty before).
        started: when the hogs were started (``time.monotonic``), None before.
    """

    def __init__(self, seconds: float, processes: int | None = None) -> None:
        if seconds <= 0:
            raise ValueError(f"seconds must be positive, got {seconds}")
        self.seconds = seconds
        self.processes = processes or os.cpu_count() or 1
        context = multiprocessing.get_context("spawn")
        self._stop = context.Event()
        self._counters = [context.Value("d", 0.0) for _ in range(self.processes)]
        self._context = context
        self._workers: list[multiprocessing.process.BaseProcess] = []
        self.cpu_s: list[float] = []
        self.started: float | None = None

    def start(self) -> CpuHog:
        self.started = time.monotonic()
        deadline = self.started + self.seconds
        self._workers = [
            self._context.Process(
                target=_spin, args=(self._stop, deadline, counter), name=f"cpu-hog-{i}", daemon=True
            )
            for i, counter in enumerate(self._counters)
        ]
        for worker in self._workers:
            worker.start()
        return self

    def stop(self) -> None:
        """Stop and join every hog (terminate one that does not stop within 5 s)."""
        self._stop.set()
        for worker in self._workers:
            if worker.pid is None:
                continue
            worker.join(5.0)
            if worker.is_alive():
                worker.terminate()
                worker.join(5.0)
        self.cpu_s = [float(counter.value) for counter in self._counters]

    def pids(self) -> list[int]:
        return [w.pid for w in self._workers if w.pid is not None]

    def __enter__(self) -> CpuHog:
        return self.start()

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        self.stop()
