"""What a fault did to a flight, judged against the simulator's truth.

A fault test flies a scenario with a fault injected at a known time and asks three things: when the
vehicle said so (its first STATUSTEXT after the fault that names it), what it did then (the modes it
went through), and whether it came through safely: no crash, the height kept while it flew on, or a
landing at a safe vertical speed.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ofnav.recorder import FlightRecord
from ofnav.report.metrics import FlightMetrics

#: A touchdown faster than this [m/s] is a crash: the landing gear's limit, twice the soft landing's.
CRASH_TOUCHDOWN_MPS = 1.0
#: A tilt beyond this [deg] is a loss of control.
CRASH_TILT_DEG = 60.0
#: What a safe landing touches down at, at most [m/s].
SAFE_TOUCHDOWN_MPS = 0.5


@dataclass(frozen=True)
class FaultOutcome:
    """One fault's effect on one flight. Times on the flight's clock [s].

    Attributes:
        kind: the fault's kind.
        injected_s: when it was injected.
        detected_s: the first STATUSTEXT at or after ``injected_s`` matching the test's pattern; None if
            the vehicle never said so.
        detection_delay_s: ``detected_s - injected_s`` (None if not detected).
        text: that STATUSTEXT.
        modes_after: the modes entered after the fault, in order.
        max_height_error_m: the largest |truth height - height at injection| while airborne from the
            injection to ``until_s`` or the start of a landing, whichever comes first [m].
        max_tilt_deg: the largest truth tilt after the injection [deg].
        touchdown_mps: the hardest touchdown after the injection [m/s]; NaN if it did not land.
        landed: it touched down after the injection.
        crashed: a touchdown above :data:`CRASH_TOUCHDOWN_MPS` or a tilt above :data:`CRASH_TILT_DEG`.
    """

    kind: str
    injected_s: float
    detected_s: float | None
    detection_delay_s: float | None
    text: str | None
    modes_after: tuple[str, ...]
    max_height_error_m: float
    max_tilt_deg: float
    touchdown_mps: float
    landed: bool
    crashed: bool

    @property
    def safe(self) -> bool:
        """No crash, and any landing at most :data:`SAFE_TOUCHDOWN_MPS`."""
        return not self.crashed and (not self.landed or self.touchdown_mps <= SAFE_TOUCHDOWN_MPS)


def fault_outcome(
    record: FlightRecord,
    metrics: FlightMetrics,
    kind: str,
    injected_s: float,
    says: str,
    until_s: float | None = None,
) -> FaultOutcome:
    """The outcome of the fault ``kind`` injected at ``injected_s``.

    Args:
        says: a regular expression (case-insensitive) the vehicle's STATUSTEXT about this fault matches.
        until_s: the end of the window the height is judged over (None: the end of the flight); it
            ends sooner at the first change to a landing mode after the injection.
    """
    pattern = re.compile(says, re.IGNORECASE)
    said = [(t, text) for t, text in record.status_texts if t >= injected_s and pattern.search(text)]
    detected_s, text = said[0] if said else (None, None)
    modes_after = tuple(change.mode for change in metrics.modes if change.t_s >= injected_s)
    # A landing, commanded or the failsafe's, leaves the height on purpose: the window ends there.
    landing_starts = [c.t_s for c in metrics.modes if c.t_s >= injected_s and "LAND" in c.mode]
    until_s = min(math.inf if until_s is None else until_s, landing_starts[0] if landing_starts else math.inf)

    position = record.truth_position
    on_ground = record.truth_on_ground.at(position.t_s).ravel() > 0.5
    at_injection = float(position.at(np.array([injected_s]))[0, 2])
    window = (position.t_s >= injected_s) & (position.t_s <= until_s) & ~on_ground
    height_error = np.abs(position.values[window, 2] - at_injection)
    max_height_error = float(height_error.max()) if height_error.size else 0.0

    rpy = record.truth_attitude_rpy.window(injected_s, math.inf).values
    tilt = np.degrees(np.arccos(np.clip(np.cos(rpy[:, 0]) * np.cos(rpy[:, 1]), -1.0, 1.0)))
    max_tilt = float(tilt.max()) if tilt.size else 0.0

    landing = metrics.landing
    landed = landing.touchdowns > 0 and landing.touchdown_time_s >= injected_s
    touchdown = landing.max_touchdown_vertical_speed_mps if landed else math.nan
    crashed = (landed and touchdown > CRASH_TOUCHDOWN_MPS) or max_tilt > CRASH_TILT_DEG
    return FaultOutcome(
        kind=kind,
        injected_s=injected_s,
        detected_s=detected_s,
        detection_delay_s=None if detected_s is None else detected_s - injected_s,
        text=text,
        modes_after=modes_after,
        max_height_error_m=max_height_error,
        max_tilt_deg=max_tilt,
        touchdown_mps=touchdown,
        landed=landed,
        crashed=crashed,
    )
