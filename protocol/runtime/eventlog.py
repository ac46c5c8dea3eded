"""Each process's event log: one JSON object per line, so that tests and tools read exact times.

Every line carries ``proc`` (the process), ``event`` (what happened), ``t_us`` (the process's own clock,
the time its node code sees) and ``mono_ns`` (``CLOCK_MONOTONIC``, shared by every process of the
machine, network namespaces included, to line events of different processes up). Non-finite numbers are
written as null (JSON has no NaN).

Writes come from the runner's thread and from Zenoh's threads (link events), hence the lock. A closed
output (the launcher went away) silences the log instead of killing the process.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from typing import Any, TextIO

from protocol.runtime.clock import Clock


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if value is None or isinstance(value, bool | int | str):
        return value
    if hasattr(value, "tolist") and callable(value.tolist):  # numpy arrays and scalars
        return _clean(value.tolist())
    return str(value)


class EventLog:
    """Writes JSON-line events.

    Args:
        process: the process name (``sim``, ``onboard``, ``ground``, ``linkemu``).
        clock: the process's clock (``t_us``).
        stream: where lines go (default stdout).
    """

    def __init__(self, process: str, clock: Clock, stream: TextIO | None = None) -> None:
        self.process = process
        self.clock = clock
        self._stream = stream if stream is not None else sys.stdout
        self._lock = threading.Lock()
        self._closed = False
        self.lines = 0

    def event(self, event: str, *, t_us: int | None = None, **fields: Any) -> None:
        """Log ``event`` with ``fields``; ``t_us`` defaults to the clock's time now."""
        record = {
            "proc": self.process,
            "event": event,
            "t_us": self.clock.now_us() if t_us is None else int(t_us),
            "mono_ns": time.monotonic_ns(),
        }
        record.update(_clean(fields))
        line = json.dumps(record, separators=(",", ":"))
        with self._lock:
            if self._closed:
                return
            try:
                self._stream.write(line + "\n")
                self._stream.flush()
                self.lines += 1
            except (BrokenPipeError, ValueError, OSError):
                self._closed = True

    def error(self, message: str, **fields: Any) -> None:
        """An ``error`` event (something went wrong that the process survived)."""
        self.event("error", message=message, **fields)
