"""Bounds on shutting down: a close that may block is given a deadline, and a process's whole shutdown
has one after which the process ends itself.

Zenoh's ``Session.close`` waits for its transports to close; once, with a peer gone, it never returned
and the process had to be killed after it had logged ``stopped``. So:

- :func:`close_within` runs closes (one per session) each on its own daemon thread and waits for them
  together up to a deadline; what has not finished by then is named, and left behind (a daemon thread
  does not hold the process). The caller logs ``close_timeout`` and goes on to exit.
- :class:`ShutdownWatchdog`, armed when the process is asked to stop, ends the process with
  :data:`EXIT_SHUTDOWN_TIMEOUT` (after a ``shutdown_timeout`` event naming what the main thread was
  doing) if it is still there :data:`SHUTDOWN_BOUND_S` later, whatever holds it: a close, a thread
  that does not end, a library's exit handler.

The bounds, and the launcher's. Measured on 2 cores at a load average of 8-10: a process's sessions
close in 1-4 ms together (:data:`CLOSE_TIMEOUT_S`, 2 s, is a wide margin); a whole stop, from SIGTERM to
the end of the process, takes 0.2-1.9 s, most of it the interpreter's exit after the closes (the ground
and the onboard, with numpy, OpenCV and the panel, the longest): :data:`SHUTDOWN_BOUND_S`, 6 s, is three
times that. The launcher waits 8 s after SIGTERM before it kills (``STOP_TIMEOUT_S`` of ofnav's
launcher), so a process ends by itself, even through its watchdog, before its launcher would kill it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping

#: How long the closes of a process's sessions may take together [s] (module docstring).
CLOSE_TIMEOUT_S = 2.0
#: How long a process may take from the request to stop to its end [s] (module docstring).
SHUTDOWN_BOUND_S = 6.0
#: The exit status of a process whose shutdown did not finish cleanly: a close that timed out, or the
#: watchdog's end. 0 is a clean stop; 2 a process that could not start
#: (:func:`protocol.runtime.process.fail`).
EXIT_SHUTDOWN_TIMEOUT = 3


def close_within(closes: Mapping[str, Callable[[], object]], timeout_s: float) -> list[str]:
    """Run every close of ``closes`` (name -> close) at once, each on a daemon thread, and wait for them
    up to ``timeout_s`` [s] in all; returns the names of those that did not finish (an exception in a
    close counts as finished: the thing is as closed as it will get)."""
    threads = {
        name: threading.Thread(target=_quietly, args=(close,), name=f"close-{name}", daemon=True)
        for name, close in closes.items()
    }
    for thread in threads.values():
        thread.start()
    deadline = time.monotonic() + timeout_s
    for thread in threads.values():
        thread.join(max(0.0, deadline - time.monotonic()))
    return [name for name, thread in threads.items() if thread.is_alive()]


def _quietly(close: Callable[[], object]) -> None:
    # A close that fails leaves nothing more to do: the thing is as closed as it will get.
    with contextlib.suppress(Exception):
        close()


def main_thread_at() -> str:
    """Where the main thread is now, as its innermost frames (``file:line function``, innermost last)."""
    main = threading.main_thread()
    frame = sys._current_frames().get(main.ident) if main.ident is not None else None
    if frame is None:
        return "unknown"
    stack = traceback.extract_stack(frame)[-3:]
    return " <- ".join(f"{os.path.basename(f.filename)}:{f.lineno} {f.name}" for f in reversed(stack))


class ShutdownWatchdog:
    """Ends the process if its shutdown takes longer than ``bound_s`` (module docstring).

    Args:
        bound_s: from :meth:`arm` to the end [s].
        report: called once the bound has passed with (seconds since armed, where the main thread is),
            before the process ends (the process logs ``shutdown_timeout``).
        end: ends the process with a status (``os._exit``: no exit handlers, no waiting on threads,
            which may be what hangs).
    """

    def __init__(
        self,
        bound_s: float,
        report: Callable[[float, str], None],
        end: Callable[[int], object] = os._exit,
    ) -> None:
        if not bound_s > 0:
            raise ValueError(f"bound_s must be positive, got {bound_s}")
        self.bound_s = bound_s
        self._report = report
        self._end = end
        self._disarmed = threading.Event()
        self._thread: threading.Thread | None = None
        self.armed_mono: float | None = None

    @property
    def armed(self) -> bool:
        return self._thread is not None

    def arm(self) -> None:
        """Start counting (a second call changes nothing: the bound runs from the first)."""
        if self._thread is not None:
            return
        self.armed_mono = time.monotonic()
        self._thread = threading.Thread(target=self._watch, name="shutdown-watchdog", daemon=True)
        self._thread.start()

    def disarm(self) -> None:
        """The shutdown is over without the watchdog (for a process that goes on, e.g. in a test)."""
        self._disarmed.set()

    def _watch(self) -> None:
        if self._disarmed.wait(self.bound_s):
            return
        assert self.armed_mono is not None
        try:
            self._report(time.monotonic() - self.armed_mono, main_thread_at())
        finally:
            self._end(EXIT_SHUTDOWN_TIMEOUT)
