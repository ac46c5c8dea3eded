"""A barometer that drifts: found through the vision estimator's estimate of its error.

The vision estimator's EKF carries the barometer's error since it was referenced as a state, b_baro
(:mod:`onboard.estimation.sfm_ekf`), and with the optic flow it observes it well: in the lockstep
hover its std is 0.03 m, and under a drift of 0.1 m/s it follows the drift while the height flown stays
within a few centimetres of truth. The accelerometers cannot tell a drift from a climb (a steady climb
needs no acceleration), so the barometer-inertial height follows the drift; this monitor is what
says the barometer is no longer to be believed.

The EKF models b_baro as weather and thermal drift: a Gauss-Markov process of 0.3 m std and 300 s
correlation time, which changes by 0.3 * sqrt(1 - exp(-2 * 10 / 300)) = 0.08 m std over 10 s. A
drift is declared (latched) when b_baro has changed by more than ``max_change_m`` (0.5 m, five times
that and the estimate's own noise together) over ``window_s`` (10 s), or stands beyond
``max_offset_m`` (1 m, 3.3 stationary stds). So a drift of ``max_change_m / window_s`` = 0.05 m/s
or more is found within ``window_s``, 0.1 m/s in about 5 s; a slower one only once it has added up to
``max_offset_m`` (0.01 m/s: after 100 s), and one slower than the weather's own (about 1 mm/s) not at
all, which the EKF then follows as weather. Only judged while the estimate comes from the flow: blind,
b_baro is not observed.
"""

from __future__ import annotations

import math
from collections import deque

from protocol.conventions import seconds_to_us


class BaroDriftMonitor:
    """The drift test of the module docstring, stepped with b_baro at times of the caller's choosing.

    Attributes:
        drifting: a drift was declared (latched).
        detected_us: when [us], None before.
        rate_mps: the drift rate seen at the detection [m/s] (b_baro's slope over the window's later half).
    """

    def __init__(self, window_s: float = 10.0, max_change_m: float = 0.5, max_offset_m: float = 1.0) -> None:
        if not (window_s > 0 and max_change_m > 0 and max_offset_m > 0):
            raise ValueError("window_s, max_change_m and max_offset_m must be positive")
        self._window_us = seconds_to_us(window_s)
        self.max_change_m = max_change_m
        self.max_offset_m = max_offset_m
        self.drifting = False
        self.detected_us: int | None = None
        self.rate_mps = math.nan
        self._history: deque[tuple[int, float]] = deque()

    def update(self, time_us: int, baro_error_m: float, observed: bool) -> bool:
        """Take the estimated barometer error ``baro_error_m`` [m] at ``time_us``; ``observed``: the
        estimate is the flow's (else the history restarts). True when a drift is declared now."""
        if self.drifting:
            return False
        if not (observed and math.isfinite(baro_error_m)):
            self._history.clear()
            return False
        history = self._history
        history.append((time_us, baro_error_m))
        while time_us - history[0][0] > self._window_us:
            history.popleft()
        first_m = history[0][1]
        change_m = baro_error_m - first_m
        if abs(change_m) <= self.max_change_m and abs(baro_error_m) <= self.max_offset_m:
            return False
        self.drifting = True
        self.detected_us = time_us
        self.rate_mps = _recent_slope(history, time_us - self._window_us // 2)
        return True


def _recent_slope(history: deque[tuple[int, float]], since_us: int) -> float:
    """The least-squares slope [m/s] of the history's points from ``since_us`` on (NaN with fewer than
    two): the rate of the drift as it is now, not averaged with the time before it began."""
    points = [(t_us / 1e6, value) for t_us, value in history if t_us >= since_us]
    if len(points) < 2:
        return math.nan
    mean_t = sum(t for t, _ in points) / len(points)
    mean_v = sum(v for _, v in points) / len(points)
    num = sum((t - mean_t) * (v - mean_v) for t, v in points)
    den = sum((t - mean_t) ** 2 for t, _ in points)
    return num / den if den > 0 else math.nan
