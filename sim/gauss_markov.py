"""First-order Gauss-Markov processes, the slowly varying errors of the simulated sensors and the
turbulence of the wind."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class GaussMarkovProcess:
    """A vector first-order Gauss-Markov (Ornstein-Uhlenbeck) process with stationary std ``sigma``.

    ``x(t + dt) = phi x(t) + sigma sqrt(1 - phi^2) N(0, 1)`` with ``phi = exp(-dt / tau)``: the exact
    discretisation, so the statistics do not depend on the step sizes. The autocorrelation at lag ``t``
    is ``exp(-t / tau)``. The process starts in its stationary distribution.

    The values are Python floats: the sensors and the wind advance processes of one to three values at
    4-50 Hz, where numpy's per-call cost (about 1 us a call) would be most of the work.
    """

    def __init__(
        self, sigma: float | np.ndarray, correlation_time_s: float, rng: np.random.Generator, size: int
    ) -> None:
        """``sigma``: stationary std, a scalar or (size,) [unit]; ``correlation_time_s``: tau [s]."""
        sigma_array = np.broadcast_to(np.asarray(sigma, dtype=float), (size,))
        if np.any(sigma_array < 0) or not np.all(np.isfinite(sigma_array)):
            raise ValueError(f"sigma must be finite and non-negative, got {sigma}")
        if not (math.isfinite(correlation_time_s) and correlation_time_s > 0):
            raise ValueError(f"correlation_time_s must be positive and finite, got {correlation_time_s}")
        self._sigma: list[float] = sigma_array.tolist()
        self._tau_s = float(correlation_time_s)
        self._rng = rng
        self._size = size
        self._value = tuple(
            [s * n for s, n in zip(self._sigma, rng.standard_normal(size).tolist(), strict=True)]
        )
        self._dt_s = math.nan
        self._phi = 1.0
        self._innovation_std = self._sigma

    @property
    def value(self) -> np.ndarray:
        """The current value, (size,) (a copy)."""
        return np.array(self._value)

    @property
    def value_floats(self) -> tuple[float, ...]:
        """The current value as floats."""
        return self._value

    def advance(self, dt_s: float) -> np.ndarray:
        """Move the process on by ``dt_s`` >= 0 seconds and return the new value (a copy)."""
        return np.array(self.advance_with(dt_s, self._rng.standard_normal(self._size).tolist()))

    def advance_with(self, dt_s: float, normals: Sequence[float]) -> tuple[float, ...]:
        """Move the process on by ``dt_s`` >= 0 seconds with the given (size,) N(0, 1) draws, and return
        the new value: for a model that draws its other noises in the same call to its generator."""
        if dt_s != self._dt_s:
            if not (math.isfinite(dt_s) and dt_s >= 0):
                raise ValueError(f"dt_s must be non-negative and finite, got {dt_s}")
            scale = math.sqrt(-math.expm1(-2.0 * dt_s / self._tau_s))
            self._phi = math.exp(-dt_s / self._tau_s)
            self._innovation_std = [s * scale for s in self._sigma]
            self._dt_s = dt_s
        phi = self._phi
        self._value = tuple(
            [phi * v + s * n for v, s, n in zip(self._value, self._innovation_std, normals, strict=True)]
        )
        return self._value
