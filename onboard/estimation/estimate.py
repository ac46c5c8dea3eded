"""The state the flight controller reads, and the interface every state estimator implements.

Attitude and angular rate always come from the onboard AHRS; the translational state (velocity,
height, horizontal position) comes from the selected estimator: the vision estimator in flight, or,
in test scenarios only, :class:`onboard.testing.truth_estimator.TruthEstimator`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

# The defaults are copies of these: numpy.full and numpy.eye cost several times numpy.ndarray.copy,
# and an estimate is made at every control step (50 Hz) and for each telemetry moment.
_NAN3 = np.full(3, np.nan)
_NAN2 = np.full(2, np.nan)
_ZERO3 = np.zeros(3)
_IDENTITY3 = np.eye(3)


def _nan3() -> np.ndarray:
    return _NAN3.copy()


def _nan2() -> np.ndarray:
    return _NAN2.copy()


def _zero3() -> np.ndarray:
    return _ZERO3.copy()


def _identity3() -> np.ndarray:
    return _IDENTITY3.copy()


@dataclass
class StateEstimate:
    """The vehicle's estimated state at ``time_us``.

    Attributes:
        time_us: time the estimate holds for [us].
        R_WB: (3, 3) body (FRD) to world (NED) rotation matrix, from the AHRS.
        rates_frd_radps: (3,) bias-corrected angular rate, body FRD [rad/s].
        velocity_ned_mps: (3,) velocity, world NED [m/s]; NaN where unknown.
        height_m: height of the body origin above the ground [m]; NaN when unknown.
        climb_rate_mps: rate of climb, up positive [m/s]; NaN when unknown.
        position_ne_m: (2,) horizontal position north/east of the take-off point [m]; NaN when the
            estimator provides none (velocity-only flight).
        source: the estimator that produced the translational part (recorded in every run's metrics).
        healthy: False when the translational part must not be flown on.
    """

    time_us: int = 0
    R_WB: np.ndarray = field(default_factory=_identity3)
    rates_frd_radps: np.ndarray = field(default_factory=_zero3)
    velocity_ned_mps: np.ndarray = field(default_factory=_nan3)
    height_m: float = float("nan")
    climb_rate_mps: float = float("nan")
    position_ne_m: np.ndarray = field(default_factory=_nan2)
    source: str = "none"
    healthy: bool = False

    # math.isfinite per element: numpy's reductions cost microseconds on 2- and 3-vectors, and these
    # are asked several times per control step.
    @property
    def has_position(self) -> bool:
        return all(math.isfinite(v) for v in self.position_ne_m)

    @property
    def has_velocity(self) -> bool:
        return all(math.isfinite(v) for v in self.velocity_ned_mps)

    @property
    def has_height(self) -> bool:
        return math.isfinite(self.height_m)


class TranslationEstimator(Protocol):
    """A source of velocity, height and (optionally) horizontal position."""

    name: str

    def fill(self, estimate: StateEstimate, now_us: int) -> None:
        """Write the translational fields (velocity, height, climb rate, position, healthy, source)
        of ``estimate`` for time ``now_us``; the attitude fields are already set by the AHRS."""
        ...
