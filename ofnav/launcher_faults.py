"""The launcher's fault link: ``ofnav up`` kills the ground process and starts it again
(``ground_restart``), asked by ``ofnav fault ground_restart --duration S`` or the panel.

The request is answered at once; the restart runs on a worker thread (the kill, the outage of
``duration_s``, the start and the wait for ``ready``), and the status shows it active until the new
ground is ready. One restart at a time: another asked meanwhile is refused. The worker lives as long
as this object: a child is sent SIGTERM when the *thread* that started it ends
(``PR_SET_PDEATHSIG``, :mod:`ofnav.launch`), so a thread per restart would stop each new ground at once.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

from ofnav.launch import Launcher, LaunchError
from protocol.faults import (
    ActiveFaultStatus,
    Fault,
    FaultKind,
    FaultService,
    FaultTarget,
    active_status,
    kinds_of,
)
from protocol.runtime.arguments import RequestError

#: The ground's outage when a restart gives no duration [s].
DEFAULT_DOWN_S = 0.0


class GroundRestarts:
    """Restarts of the ground process through ``launcher``.

    Args:
        launcher: the running system's launcher.
        report: called with a line for the operator (the restart began, ended, failed).
    """

    def __init__(self, launcher: Launcher, report: Callable[[str], None] = lambda line: None) -> None:
        self.launcher = launcher
        self.report = report
        self._started_mono = time.monotonic()
        self._lock = threading.Lock()
        self._current: tuple[Fault, int, int] | None = None  # the fault, its start and the outage's end [us]
        self._requests: queue.Queue[float | None] = queue.Queue()  # outages [s]; None ends the worker
        self._idle = threading.Event()
        self._idle.set()
        self._worker = threading.Thread(target=self._work, name="ground-restarts", daemon=True)
        self._worker.start()
        self.injected = 0
        self.failures: list[str] = []
        self.service = FaultService(
            FaultTarget.LAUNCHER,
            kinds_of(FaultTarget.LAUNCHER),
            self.inject,
            self.active,
            self._count,
            self.now_us,
        )

    def now_us(self) -> int:
        """Time since the launcher's fault link began [us]."""
        return round((time.monotonic() - self._started_mono) * 1e6)

    def _count(self) -> int:
        return self.injected

    def inject(self, fault: Fault, now_us: int) -> None:
        if fault.kind is not FaultKind.GROUND_RESTART:
            raise RequestError("kind", f"{fault.kind.value} is not the launcher's")
        with self._lock:
            if not self._idle.is_set():
                raise RequestError("kind", "a ground restart is already under way")
            down_s = fault.duration_s if fault.duration_s is not None else DEFAULT_DOWN_S
            self._current = (fault, now_us, now_us + round(down_s * 1e6))
            self.injected += 1
            self._idle.clear()
        self._requests.put(down_s)

    def _work(self) -> None:
        while True:
            down_s = self._requests.get()
            if down_s is None:
                return
            self._restart(down_s)

    def _restart(self, down_s: float) -> None:
        self.report(f"ground restart: killed, back in {down_s:g} s")
        try:
            child = self.launcher.restart("ground", down_s)
        except LaunchError as error:
            self.failures.append(str(error))
            self.report(f"ground restart failed: {error}")
        else:
            self.report(f"ground restart: ready again (pid {child.pid})")
        finally:
            with self._lock:
                self._current = None
                self._idle.set()

    def active(self, now_us: int) -> list[ActiveFaultStatus]:
        with self._lock:
            if self._current is None:
                return []
            fault, start_us, end_us = self._current
        return [active_status(fault, start_us, end_us, now_us)]

    def wait(self, timeout_s: float) -> bool:
        """Wait for the restart under way, if any, to end; False on a timeout."""
        return self._idle.wait(timeout_s)

    def close(self) -> None:
        """End the worker (after the restart under way, if any)."""
        self._requests.put(None)
