"""Touchdown detection from what the vehicle does and what the controller asks of it.

A vehicle asked to descend that no longer moves down, whose controller has pulled the thrust well
under the hover thrust (the climb-rate loop pushes down and nothing gives), and that does not rotate,
is on the ground. The verdict is confirmed over a short time so that a brief stop in the air (the
bottom of a bounce, a gust) does not disarm it, and it is cleared at once when the thrust rises above
hover (a take-off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.conventions import seconds_to_us


@dataclass(frozen=True)
class LandDetectorParams:
    """Thresholds of :class:`LandDetector`.

    Attributes:
        max_climb_rate_mps: |climb rate| under which the vehicle counts as still vertically [m/s]
            (0.1: well under the 0.25 m/s of the final landing descent, above the estimate's noise).
        low_thrust_fraction: the commanded thrust must be under this fraction of the hover thrust
            (0.93: at touchdown during the 0.25 m/s final descent of LAND the controller's climb-rate
            loop, pushing down against the ground, takes the thrust to 0.92 of hover at once and lower
            as its integrator winds down (0.88 in EMERGENCY_LAND's 0.4 m/s); steady flight and steady
            descents stay within a few percent of hover). It goes with the controller's climb-rate
            gain: a softer loop needs a fraction nearer 1.
        max_rate_radps: largest body rate magnitude of a vehicle at rest [rad/s].
        confirm_time_s: how long all three must hold before the vehicle counts as landed [s].
    """

    max_climb_rate_mps: float = 0.1
    low_thrust_fraction: float = 0.93
    max_rate_radps: float = 0.3
    confirm_time_s: float = 0.5

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if self.low_thrust_fraction >= 1.0:
            raise ValueError(f"low_thrust_fraction must be below 1, got {self.low_thrust_fraction}")


class LandDetector:
    """Landed / airborne verdict, updated once per control period. Starts landed (on the ground).

    Attributes:
        params: the thresholds.
        landed: the current verdict.
    """

    def __init__(self, params: LandDetectorParams | None = None) -> None:
        self.params = params or LandDetectorParams()
        self._confirm_us = seconds_to_us(self.params.confirm_time_s)
        self.landed = True
        self._latest_us: int | None = None
        self._ground_contact_since_us: int | None = None

    def update(
        self,
        now_us: int,
        climb_rate_mps: float,
        thrust_cmd_n: float,
        hover_thrust_n: float,
        rates_frd_radps: np.ndarray,
        descending_commanded: bool,
    ) -> bool:
        """One update; returns the verdict.

        Args:
            now_us: time [us]; never goes back.
            climb_rate_mps: climb rate, up positive [m/s], from the estimate the controller flies on
                (the barometer-inertial one in EMERGENCY_LAND); NaN never confirms a landing.
            thrust_cmd_n: the collective thrust the controller commanded [N].
            hover_thrust_n: the thrust that holds the vehicle in the air [N] (m g).
            rates_frd_radps: (3,) body angular rates [rad/s].
            descending_commanded: True when the active mode asks to go down (LAND, EMERGENCY_LAND, a
                descent in VELOCITY, a thrust stick under the centre in MANUAL); a landing is only
                confirmed while it is.
        """
        if self._latest_us is not None and now_us < self._latest_us:
            raise ValueError(f"now_us went back from {self._latest_us} to {now_us}")
        self._latest_us = now_us
        p = self.params

        if thrust_cmd_n > hover_thrust_n:
            # Pushing up harder than gravity: taking off, or flying.
            self.landed = False
            self._ground_contact_since_us = None
            return self.landed
        if self.landed:
            return self.landed

        still = abs(climb_rate_mps) < p.max_climb_rate_mps  # False for NaN
        low_thrust = thrust_cmd_n < p.low_thrust_fraction * hover_thrust_n
        w0, w1, w2 = (float(w) for w in rates_frd_radps)
        not_rotating = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) < p.max_rate_radps
        if descending_commanded and still and low_thrust and not_rotating:
            if self._ground_contact_since_us is None:
                self._ground_contact_since_us = now_us
            self.landed = now_us - self._ground_contact_since_us >= self._confirm_us
        else:
            self._ground_contact_since_us = None
        return self.landed
