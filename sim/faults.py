"""The simulator's broken parts: which sensor and camera faults are active, and since when.

A pure bookkeeping core: :class:`SensorFaults` holds the faults injected into the simulator (kinds
targeted at :attr:`protocol.faults.FaultTarget.SIM`) with their time windows; the sensor and camera
models ask it what is active at the time of each sample and change their output accordingly.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.faults import Fault, FaultKind, FaultTarget


@dataclass(frozen=True)
class ActiveFault:
    """A fault and its window: from ``start_us`` to ``end_us`` (None: until cleared) [us, sim clock]."""

    fault: Fault
    start_us: int
    end_us: int | None

    def covers(self, now_us: int) -> bool:
        return now_us >= self.start_us and (self.end_us is None or now_us < self.end_us)


class SensorFaults:
    """The active sensor and camera faults, one per kind (a new one of a kind replaces the old)."""

    def __init__(self) -> None:
        self._active: dict[FaultKind, ActiveFault] = {}
        #: Every fault injected, in order, with its start [us]: for the record and the status.
        self.history: list[tuple[int, Fault]] = []

    def inject(self, fault: Fault, now_us: int) -> None:
        """Start ``fault`` at ``now_us``; ``camera_uncover`` ends ``camera_cover``; ``clear`` ends them
        all."""
        if fault.target is not FaultTarget.SIM:
            raise ValueError(f"{fault.kind.value} is not a simulator fault")
        self.history.append((now_us, fault))
        if fault.kind is FaultKind.CLEAR:
            self._active.clear()
            return
        if fault.kind is FaultKind.CAMERA_UNCOVER:
            self._active.pop(FaultKind.CAMERA_COVER, None)
            return
        end_us = None if fault.duration_s is None else now_us + round(fault.duration_s * 1e6)
        self._active[fault.kind] = ActiveFault(fault, now_us, end_us)

    def active(self, kind: FaultKind, now_us: int) -> ActiveFault | None:
        """The fault of ``kind`` active at ``now_us``, or None (an ended one is forgotten)."""
        entry = self._active.get(kind)
        if entry is None:
            return None
        if entry.end_us is not None and now_us >= entry.end_us:
            del self._active[kind]
            return None
        return entry if entry.covers(now_us) else None

    def all_active(self, now_us: int) -> list[ActiveFault]:
        """The faults active at ``now_us``, oldest kind first."""
        return [entry for kind in list(self._active) if (entry := self.active(kind, now_us)) is not None]
