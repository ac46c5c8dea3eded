"""Wind at the vehicle: a steady part, Gauss-Markov turbulence and discrete 1-cosine gusts.

All vectors are world NED [m/s]: a wind of (3, 0, 0) blows towards the north.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.gauss_markov import GaussMarkovProcess


def _vector3(name: str, value: Sequence[float]) -> tuple[float, float, float]:
    vector = tuple(float(v) for v in value)
    if len(vector) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(vector)}")
    if not all(math.isfinite(v) for v in vector):
        raise ValueError(f"{name} must be finite, got {vector}")
    return vector


@dataclass(frozen=True)
class Gust:
    """A discrete gust with the standard 1-cosine shape.

    w(t) = peak_W_mps * (1 - cos(2 pi (t - start_s) / duration_s)) / 2 for start_s <= t <= start_s +
    duration_s, zero otherwise: it rises smoothly from zero, reaches ``peak_W_mps`` at mid-duration and
    falls back to zero.

    Attributes:
        start_s: time the gust begins [s], >= 0.
        duration_s: length of the gust [s], > 0.
        peak_W_mps: (3,) wind added at mid-duration, world NED [m/s].
    """

    start_s: float
    duration_s: float
    peak_W_mps: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"start_s must be non-negative and finite, got {self.start_s}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be positive and finite, got {self.duration_s}")
        object.__setattr__(self, "peak_W_mps", _vector3("peak_W_mps", self.peak_W_mps))

    def shape(self, time_s: float) -> float:
        """Fraction of the peak at ``time_s`` [s], in [0, 1]."""
        phase = (time_s - self.start_s) / self.duration_s
        if phase <= 0.0 or phase >= 1.0:
            return 0.0
        return 0.5 * (1.0 - math.cos(2.0 * math.pi * phase))


@dataclass(frozen=True)
class WindParams:
    """Parameters of the wind model.

    Attributes:
        steady_W_mps: (3,) mean wind, world NED [m/s]. Default calm.
        turbulence_sigma_mps: (3,) standard deviation of the turbulent part along north, east and down
            [m/s]. Default (0.5, 0.5, 0.25): light turbulence near the ground, where vertical gusts are
            damped by the surface and are about half the horizontal ones. Zero disables an axis.
        turbulence_time_constant_s: correlation time tau of the turbulence [s] (its autocorrelation at
            lag tau is e^-1). Default 2 s: eddies of a few metres carried past at a few m/s.
        gusts: discrete :class:`Gust` events added on top.
    """

    steady_W_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_sigma_mps: tuple[float, float, float] = (0.5, 0.5, 0.25)
    turbulence_time_constant_s: float = 2.0
    gusts: tuple[Gust, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "steady_W_mps", _vector3("steady_W_mps", self.steady_W_mps))
        sigma = _vector3("turbulence_sigma_mps", self.turbulence_sigma_mps)
        if any(s < 0 for s in sigma):
            raise ValueError(f"turbulence_sigma_mps must be non-negative, got {sigma}")
        object.__setattr__(self, "turbulence_sigma_mps", sigma)
        tau = self.turbulence_time_constant_s
        if not (math.isfinite(tau) and tau > 0):
            raise ValueError(f"turbulence_time_constant_s must be positive and finite, got {tau}")
        gusts = tuple(self.gusts)
        if not all(isinstance(g, Gust) for g in gusts):
            raise ValueError("gusts must all be Gust instances")
        object.__setattr__(self, "gusts", gusts)

    @staticmethod
    def calm() -> WindParams:
        """No wind at all."""
        return WindParams(turbulence_sigma_mps=(0.0, 0.0, 0.0))


class WindModel:
    """Wind at the vehicle over time: steady + turbulence + gusts, world NED [m/s].

    The turbulence is a first-order Gauss-Markov process per axis
    (:class:`sim.gauss_markov.GaussMarkovProcess`), dx = -x / tau dt + noise, with stationary standard
    deviation sigma. It is discretised exactly, x' = phi x + sigma sqrt(1 - phi^2) n with
    phi = exp(-dt / tau) and n ~ N(0, 1), so its statistics do not depend on the step length. It starts
    from a draw of its stationary distribution, so it is stationary from t = 0. All randomness comes
    from ``rng``: the same seed gives the same wind.
    """

    def __init__(self, params: WindParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._process = GaussMarkovProcess(
            np.array(params.turbulence_sigma_mps), params.turbulence_time_constant_s, rng, size=3
        )
        self._turbulence = self._process.value_floats
        self._time_s = 0.0
        self._wind = self._compose()

    @property
    def time_s(self) -> float:
        """Time since the model started [s]."""
        return self._time_s

    @property
    def wind_W(self) -> np.ndarray:
        """(3,) wind at the current time, world NED [m/s] (a copy)."""
        return np.array(self._wind)

    @property
    def turbulence_W(self) -> np.ndarray:
        """(3,) turbulent part of the wind at the current time, world NED [m/s] (a copy)."""
        return np.array(self._turbulence)

    def step(self, dt_s: float) -> np.ndarray:
        """Advance by ``dt_s`` [s] (>= 0) and return the (3,) wind at the new time, world NED [m/s]."""
        return np.array(self.step_floats(dt_s))

    def step_floats(self, dt_s: float) -> tuple[float, float, float]:
        """:meth:`step` with the wind as three floats (north, east, down) [m/s], for the simulator's
        physics, which works on floats (the model does too: three components at 50 Hz, where numpy's
        per-call cost would be most of the work)."""
        self._turbulence = self._process.advance_with(dt_s, self._rng.standard_normal(3).tolist())
        self._time_s += dt_s
        self._wind = self._compose()
        return self._wind

    def _compose(self) -> tuple[float, float, float]:
        (w0, w1, w2), (t0, t1, t2) = self.params.steady_W_mps, self._turbulence
        w0, w1, w2 = w0 + t0, w1 + t1, w2 + t2
        for gust in self.params.gusts:
            fraction = gust.shape(self._time_s)
            if fraction > 0.0:
                g0, g1, g2 = gust.peak_W_mps
                w0, w1, w2 = w0 + fraction * g0, w1 + fraction * g1, w2 + fraction * g2
        return w0, w1, w2
