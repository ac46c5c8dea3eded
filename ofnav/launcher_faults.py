"""The launcher's fault link: ``ofnav up`` kills the ground process and starts it again
(``ground_restart``), asked by ``ofnav fault ground_restart --duration S`` or the panel.

The request is answered at once; the restart runs on its own thread (the kill, the outage of
``duration_s``, the start and the wait for ``ready``), and the status shows it active until the new
ground is ready. One restart at a time: another asked meanwhile is refused.
"""

from __future__ import annotations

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
        self._thread: threading.Thread | None = None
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
            if self._thread is not None and self._thread.is_alive():
                raise RequestError("kind", "a ground restart is already under way")
            down_s = fault.duration_s if fault.duration_s is not None else DEFAULT_DOWN_S
            self._current = (fault, now_us, now_us + round(down_s * 1e6))
            self.injected += 1
            self._thread = threading.Thread(
                target=self._restart, args=(down_s,), name="ground-restart", daemon=True
            )
            self._thread.start()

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

    def active(self, now_us: int) -> list[ActiveFaultStatus]:
        with self._lock:
            if self._current is None:
                return []
            fault, start_us, end_us = self._current
        return [active_status(fault, start_us, end_us, now_us)]

    def wait(self, timeout_s: float) -> bool:
        """Wait for the restart under way, if any, to end; False on a timeout."""
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout_s)
        return not thread.is_alive()
