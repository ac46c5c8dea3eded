"""Wind model: Gauss-Markov turbulence and 1-cosine gusts (sim/wind.py)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from sim.wind import Gust, WindModel, WindParams


def record(model: WindModel, dt_s: float, steps: int) -> np.ndarray:
    return np.array([model.step(dt_s) for _ in range(steps)])


def autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


@pytest.mark.parametrize("dt_s", [0.25, 1.0])
def test_turbulence_statistics_match_parameters_at_any_step(dt_s: float) -> None:
    tau_s = 2.0
    params = WindParams(
        steady_W_mps=(2.0, -1.0, 0.0), turbulence_sigma_mps=(1.0, 0.6, 0.3), turbulence_time_constant_s=tau_s
    )
    # Over 8000 correlation times the sampling error (one standard deviation) is about 0.8 % on sigma
    # and 2.5 % on the lag-tau autocorrelation (Bartlett), so 10 % is a wide margin.
    duration_s = 8000 * tau_s
    wind = record(WindModel(params, np.random.default_rng(3)), dt_s, round(duration_s / dt_s))
    gusty = wind - np.array(params.steady_W_mps)
    np.testing.assert_allclose(gusty.std(axis=0), params.turbulence_sigma_mps, rtol=0.1)
    np.testing.assert_allclose(gusty.mean(axis=0), 0.0, atol=0.1)
    lag = round(tau_s / dt_s)
    for axis in range(3):
        assert autocorrelation(gusty[:, axis], lag) == pytest.approx(math.exp(-1.0), rel=0.1)


def test_gust_peaks_at_mid_duration() -> None:
    gust = Gust(start_s=1.0, duration_s=2.0, peak_W_mps=(0.0, 4.0, -1.0))
    params = WindParams(steady_W_mps=(1.0, 0.0, 0.0), turbulence_sigma_mps=(0.0, 0.0, 0.0), gusts=(gust,))
    dt_s = 0.01
    wind = record(WindModel(params, np.random.default_rng(0)), dt_s, 400)
    times = dt_s * np.arange(1, 401)
    added = wind - np.array(params.steady_W_mps)
    peak_index = int(np.argmax(added[:, 1]))
    assert times[peak_index] == pytest.approx(2.0, abs=1e-9)
    np.testing.assert_allclose(added[peak_index], gust.peak_W_mps, atol=1e-12)
    outside = (times <= 1.0) | (times >= 3.0)
    np.testing.assert_array_equal(added[outside], 0.0)
    assert np.all(np.diff(added[(times > 1.0) & (times <= 2.0), 1]) > 0)  # smooth rise...
    assert np.all(np.diff(added[(times >= 2.0) & (times < 3.0), 1]) < 0)  # ...and fall


def test_same_seed_same_wind_and_different_seed_different_wind() -> None:
    params = WindParams(steady_W_mps=(1.0, 0.0, 0.0), turbulence_sigma_mps=(0.5, 0.5, 0.25))
    first = record(WindModel(params, np.random.default_rng(42)), 0.002, 1000)
    second = record(WindModel(params, np.random.default_rng(42)), 0.002, 1000)
    other = record(WindModel(params, np.random.default_rng(43)), 0.002, 1000)
    np.testing.assert_array_equal(first, second)
    assert not np.allclose(first, other)


def test_wind_property_is_the_latest_step() -> None:
    model = WindModel(WindParams(), np.random.default_rng(1))
    returned = model.step(0.1)
    np.testing.assert_array_equal(model.wind_W, returned)
    assert model.time_s == pytest.approx(0.1)
    returned[0] += 100.0  # callers get copies
    assert model.wind_W[0] != returned[0]


def test_calm_is_zero() -> None:
    model = WindModel(WindParams.calm(), np.random.default_rng(1))
    np.testing.assert_array_equal(record(model, 0.01, 100), 0.0)


@pytest.mark.parametrize(
    "make",
    [
        lambda: WindParams(turbulence_sigma_mps=(-0.1, 0.0, 0.0)),
        lambda: WindParams(turbulence_time_constant_s=0.0),
        lambda: WindParams(turbulence_time_constant_s=-1.0),
        lambda: WindParams(steady_W_mps=(1.0, 2.0)),  # type: ignore[arg-type]  # two components: the error under test
        lambda: WindParams(steady_W_mps=(math.nan, 0.0, 0.0)),
        lambda: Gust(start_s=1.0, duration_s=0.0, peak_W_mps=(1.0, 0.0, 0.0)),
        lambda: Gust(start_s=-1.0, duration_s=1.0, peak_W_mps=(1.0, 0.0, 0.0)),
    ],
)
def test_bad_parameters_raise(make: Callable[[], object]) -> None:
    with pytest.raises(ValueError):
        make()


def test_negative_step_raises() -> None:
    with pytest.raises(ValueError, match="dt_s"):
        WindModel(WindParams(), np.random.default_rng(0)).step(-0.01)


def test_floats_are_the_same_wind_as_the_arrays() -> None:
    params = WindParams(steady_W_mps=(1.0, -2.0, 0.0), gusts=(Gust(0.5, 1.0, (2.0, 1.0, -1.0)),))
    arrays = WindModel(params, np.random.default_rng(4))
    floats = WindModel(params, np.random.default_rng(4))
    for k in range(200):
        dt_s = 0.02 if k % 7 else 0.05
        assert tuple(arrays.step(dt_s).tolist()) == floats.step_floats(dt_s)
