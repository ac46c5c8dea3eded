"""The backup IMUs calibrated against the primary in flight, so that a switch is seamless.

Two IMUs on one rigid body read the same specific force, rate and field but for their own biases
(about 0.05 m/s^2, 0.5 deg/s and 5 milli-gauss per axis each, after a factory calibration): the
filters flying on the primary have learnt its biases, not the backup's. Switched to as it is, the
backup's 0.1 m/s^2 of a different accelerometer bias is a velocity error growing by 0.1 m/s every
second until the vision filter has learnt it again, and its gyro bias a tilt drift of a degree a
second. So while both are healthy, the mean difference of their simultaneous samples (same time
stamp) is learnt, an exponential average over ``time_constant_s``, and after a switch the backup's
samples are corrected by it: the filters see the primary's biases go on.

The average is taken from a checkpoint at least ``holdoff_s`` old at the switch: the failure began
before it was detected (a clipped axis is declared after 0.2 s), and what the failing sensor read
meanwhile must not be learnt. Until ``time_constant_s`` of pairs have been seen the average is not
trusted (:attr:`ImuAlignment.ready`).

Noise of the average: the difference of two samples has 0.028 m/s^2 (accelerometers) and 6e-4 rad/s
(gyros) std; averaged over 10 s at 50 Hz, 1e-3 m/s^2 and 3e-5 rad/s, well below the biases' own
in-run wander over that time.
"""

from __future__ import annotations

import math

#: One sample's nine readings: accelerometers [m/s^2], gyros [rad/s], magnetometers [gauss].
Reading = tuple[float, ...]


class ImuAlignment:
    """The learnt offsets of a backup IMU from the primary (module docstring).

    Args:
        time_constant_s: the averaging time [s] (10 s).
        holdoff_s: the youngest a checkpoint used at a switch may be [s] (0.5 s).
        sample_period_s: the IMUs' sample period [s] (0.02 s at 50 Hz).
    """

    def __init__(self, time_constant_s: float = 10.0, holdoff_s: float = 0.5, sample_period_s: float = 0.02):
        if not (time_constant_s > 0 and holdoff_s > 0 and sample_period_s > 0):
            raise ValueError("time_constant_s, holdoff_s and sample_period_s must be positive")
        self._alpha = 1.0 - math.exp(-sample_period_s / time_constant_s)
        self._pairs_needed = math.ceil(time_constant_s / sample_period_s)
        self._holdoff_us = round(holdoff_s * 1e6)
        self.pairs = 0
        self._offset: list[float] | None = None
        # (time [us], offset) checkpoints: the latest, and the one before it.
        self._checkpoints: list[tuple[int, tuple[float, ...]]] = []

    @property
    def ready(self) -> bool:
        """Enough pairs have been averaged for the offset to be used."""
        return self.pairs >= self._pairs_needed

    def learn(self, time_us: int, backup: Reading, primary: Reading) -> None:
        """Average in one pair of simultaneous samples, both judged fit."""
        difference = [b - p for b, p in zip(backup, primary, strict=True)]
        if self._offset is None:
            self._offset = difference
        else:
            a = self._alpha
            self._offset = [o + a * (d - o) for o, d in zip(self._offset, difference, strict=True)]
        self.pairs += 1
        if not self._checkpoints or time_us - self._checkpoints[-1][0] >= self._holdoff_us:
            self._checkpoints = [*self._checkpoints[-1:], (time_us, tuple(self._offset))]

    def offset_at_switch(self, time_us: int) -> tuple[float, ...] | None:
        """The offset to correct the backup by after a switch at ``time_us``: the newest checkpoint at
        least ``holdoff_s`` old; None when not ready or no checkpoint is old enough."""
        if not self.ready:
            return None
        old_enough = [offset for t_us, offset in self._checkpoints if time_us - t_us >= self._holdoff_us]
        return old_enough[-1] if old_enough else None
