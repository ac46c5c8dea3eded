"""The chi-square gate every onboard filter puts in front of its measurements, which gives way.

A measurement whose normalised innovation squared (NIS) is above the gate's threshold (a chi-square
quantile for the measurement's degrees of freedom) is an outlier: a gust on the barometer's port, a
magnetic disturbance, a manoeuvre the accelerometer takes for tilt, a bad flow vector. But a filter
whose own estimate has gone wrong sees every measurement as an outlier, and a plain gate would then
lock its correction out for ever. So once every measurement has been rejected for ``timeout_s``, the
gate gives way (:attr:`GateVerdict.FORCE`): the filter inflates its covariance by what the innovation
implies and takes the measurement. The AHRS (accelerometer and magnetometer), the barometric height
filter and the SFM EKF (flow and barometer) share it.

The gate is pure: time comes in as an argument, in microseconds.
"""

from __future__ import annotations

import enum
import math

from protocol.conventions import US_PER_S


class GateVerdict(enum.Enum):
    """What the gate says of one measurement."""

    #: Within the threshold: use it.
    ACCEPT = "accept"
    #: Beyond the threshold: leave it out (the filter counts it).
    REJECT = "reject"
    #: Beyond the threshold, but everything has been rejected for the timeout: the filter inflates its
    #: covariance and uses it.
    FORCE = "force"


class GiveWayGate:
    """A chi-square gate on the NIS that gives way after rejecting everything for ``timeout_s``.

    Args:
        threshold: the largest NIS accepted (e.g. 13.82, the 99.9 % quantile for 2 dof).
        timeout_s: how long [s] every measurement must have been rejected before the gate gives way.
    """

    def __init__(self, threshold: float, timeout_s: float) -> None:
        if not (threshold > 0.0 and math.isfinite(threshold)):
            raise ValueError(f"threshold must be positive and finite, got {threshold}")
        if not (timeout_s > 0.0 and math.isfinite(timeout_s)):
            raise ValueError(f"timeout_s must be positive and finite, got {timeout_s}")
        self._threshold = float(threshold)
        self._timeout_us = timeout_s * US_PER_S
        self._rejecting_since_us: int | None = None

    @property
    def threshold(self) -> float:
        """The largest NIS accepted."""
        return self._threshold

    @property
    def rejecting_since_us(self) -> int | None:
        """Time [us] of the first of the measurements rejected in a row, None when the latest passed."""
        return self._rejecting_since_us

    def reset(self) -> None:
        """Forget the rejections (after a reinitialisation)."""
        self._rejecting_since_us = None

    def check(self, nis: float, time_us: int) -> GateVerdict:
        """The verdict on a measurement of normalised innovation squared ``nis`` at ``time_us``
        [us]. A NaN NIS does not pass."""
        return self.judge(nis <= self._threshold, time_us)

    def judge(self, passed: bool, time_us: int) -> GateVerdict:
        """The verdict on a measurement that did or did not pass the threshold at ``time_us`` [us]
        (for a filter that gates several vectors alone and rejects the measurement when none passed).
        After a FORCE the gate starts afresh."""
        if passed:
            self._rejecting_since_us = None
            return GateVerdict.ACCEPT
        if self._rejecting_since_us is None:
            self._rejecting_since_us = time_us
        if time_us - self._rejecting_since_us < self._timeout_us:
            return GateVerdict.REJECT
        self._rejecting_since_us = None
        return GateVerdict.FORCE
