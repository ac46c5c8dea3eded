"""Tests of the barometer-inertial height filter on a synthetic climb, hold and descent at 50 Hz."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from scipy.stats import chi2

from onboard.estimation.baro_height import BaroHeightFilter, BaroHeightParams
from protocol.conventions import GRAVITY_MPS2
from protocol.geometry.atmosphere import pressure_hpa

RATE_HZ = 50.0
DT_S = 1.0 / RATE_HZ
DT_US = 20_000
START_US = 3_000_000
GROUND_MSL_M = 40.0
BARO_NOISE_M = 0.1
#: Per-sample accelerometer noise at 50 Hz: 400 ug/sqrt(Hz) * sqrt(25 Hz).
ACCEL_NOISE_MPS2 = 400e-6 * GRAVITY_MPS2 * math.sqrt(25.0)
GROUND_HPA = float(pressure_hpa(GROUND_MSL_M))
#: The filter with its step test out of reach (no innovation is 1 km).
NO_STEP_TEST = BaroHeightParams(step_min_m=1000.0)


@dataclass
class Flight:
    time_us: np.ndarray  # (N,)
    height_m: np.ndarray  # (N,) true height above the take-off point
    climb_rate_mps: np.ndarray  # (N,)
    accel_up_mps2: np.ndarray  # (N,) mean true vertical acceleration over (k-1, k]


def climb_hold_descend(
    speed_mps: float = 0.5,
    top_m: float = 1.5,
    ramp_s: float = 0.5,
    ground_s: float = 2.0,
    hold_s: float = 5.0,
) -> Flight:
    """0 -> top at ``speed_mps``, hold, back to 0, with raised-cosine acceleration ramps of ``ramp_s``."""
    cruise_s = (top_m - speed_mps * ramp_s) / speed_mps  # each pair of ramps covers speed * ramp_s
    segments = [  # (duration, velocity change over it)
        (ground_s, 0.0),
        (ramp_s, speed_mps),
        (cruise_s, 0.0),
        (ramp_s, -speed_mps),
        (hold_s, 0.0),
        (ramp_s, -speed_mps),
        (cruise_s, 0.0),
        (ramp_s, speed_mps),
        (ground_s, 0.0),
    ]
    fine_dt = 1e-3
    accel = []
    for duration, dv in segments:
        tau = np.arange(round(duration / fine_dt)) * fine_dt
        accel.append(dv / duration * (1.0 - np.cos(2.0 * np.pi * tau / duration)))
    a_fine = np.concatenate(accel)
    v_fine = np.concatenate([[0.0], np.cumsum(0.5 * (a_fine[1:] + a_fine[:-1]) * fine_dt)])
    h_fine = np.concatenate([[0.0], np.cumsum(0.5 * (v_fine[1:] + v_fine[:-1]) * fine_dt)])
    step = round(DT_S / fine_dt)
    v = v_fine[::step]
    h = h_fine[::step]
    accel_mean = np.concatenate([[0.0], np.diff(v) / DT_S])
    time_us = START_US + DT_US * np.arange(len(v))
    return Flight(time_us, h, v, accel_mean)


def measurements(
    flight: Flight,
    rng: np.random.Generator,
    accel_bias_mps2: float = 0.0,
    baro_offset_m: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(accel_up (N,) [m/s^2], pressure (N,) [hPa]): accel with bias and white noise, baro with 0.1 m white
    noise; ``baro_offset_m`` (N,) added to the barometer's height [m]."""
    n = len(flight.time_us)
    accel = flight.accel_up_mps2 + accel_bias_mps2 + ACCEL_NOISE_MPS2 * rng.standard_normal(n)
    baro_height = flight.height_m + BARO_NOISE_M * rng.standard_normal(n)
    if baro_offset_m is not None:
        baro_height = baro_height + baro_offset_m
    pressure = np.asarray(pressure_hpa(GROUND_MSL_M + baro_height))
    return accel, pressure


def run(
    height_filter: BaroHeightFilter, flight: Flight, accel: np.ndarray, pressure: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predict and update at every sample; (heights (N,), climb rates (N,), NIS (N,))."""
    n = len(flight.time_us)
    heights, rates, nis = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        t = int(flight.time_us[k])
        height_filter.predict(t, float(accel[k]))
        height_filter.update_pressure(t, float(pressure[k]))
        heights[k] = height_filter.height_m
        rates[k] = height_filter.climb_rate_mps
        last = height_filter.last_update
        nis[k] = np.nan if last is None else last.nis
    return heights, rates, nis


def rmse(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def _on_the_ground_filter(params: BaroHeightParams | None = None) -> BaroHeightFilter:
    height_filter = BaroHeightFilter(params)
    height_filter.set_reference(GROUND_HPA)
    return height_filter


# ------------------------------------------------------------------------------------------- tests


def test_tracks_climb_hold_and_descent() -> None:
    flight = climb_hold_descend()
    assert flight.height_m.max() == pytest.approx(1.5, abs=0.01)
    assert flight.climb_rate_mps.max() == pytest.approx(0.5, abs=0.01)
    accel, pressure = measurements(flight, np.random.default_rng(1))
    heights, rates, _ = run(_on_the_ground_filter(), flight, accel, pressure)
    assert rmse(heights, flight.height_m) < 0.1
    assert rmse(rates, flight.climb_rate_mps) < 0.1
    # Much better than the barometer alone.
    assert rmse(heights, flight.height_m) < 0.5 * BARO_NOISE_M


def test_estimates_an_accelerometer_bias() -> None:
    flight = climb_hold_descend()
    accel, pressure = measurements(flight, np.random.default_rng(2), accel_bias_mps2=0.2)
    height_filter = _on_the_ground_filter()
    heights, rates, _ = run(height_filter, flight, accel, pressure)
    assert height_filter.accel_bias_mps2 == pytest.approx(0.2, abs=0.05)
    assert rmse(heights, flight.height_m) < 0.1
    assert rmse(rates, flight.climb_rate_mps) < 0.1


def test_baro_spikes_are_gated_and_counted() -> None:
    flight = climb_hold_descend()
    spikes = np.zeros(len(flight.time_us))
    spike_samples = [150, 400, 600]  # climbing, holding, descending
    spikes[spike_samples] = 5.0
    clean_filter, spiky_filter = _on_the_ground_filter(), _on_the_ground_filter()
    clean, _, _ = run(clean_filter, flight, *measurements(flight, np.random.default_rng(3)))
    spiky, _, _ = run(
        spiky_filter, flight, *measurements(flight, np.random.default_rng(3), baro_offset_m=spikes)
    )
    # (The 99.9 % gate may also reject about one clean sample in a thousand.)
    assert spiky_filter.outliers_rejected - clean_filter.outliers_rejected == len(spike_samples)
    assert np.abs(spiky - clean).max() < 0.02


def test_sudden_baro_step_is_found_and_re_referenced() -> None:
    flight = climb_hold_descend()
    offset = np.where(np.arange(len(flight.time_us)) >= 300, 2.0, 0.0)  # +2 m from 6 s on
    height_filter = _on_the_ground_filter()
    heights, _, _ = run(
        height_filter, flight, *measurements(flight, np.random.default_rng(4), baro_offset_m=offset)
    )
    assert height_filter.steps_detected == 1
    assert height_filter.last_step_m == pytest.approx(2.0, abs=0.2)
    assert height_filter.outliers_rejected == height_filter.params.step_samples
    assert height_filter.outliers_forced == 0
    assert np.abs(heights[300:] - flight.height_m[300:]).max() < 0.3


def test_lasting_baro_offset_is_taken_after_the_timeout_when_no_step_is_seen() -> None:
    """Without the step test (its threshold out of reach), the gate gives way after its timeout: the
    filter, more likely wrong than a barometer that disagrees for so long, follows it."""
    flight = climb_hold_descend()
    offset = np.where(np.arange(len(flight.time_us)) >= 300, 2.0, 0.0)  # +2 m from 6 s on
    height_filter = _on_the_ground_filter(NO_STEP_TEST)
    heights, _, _ = run(
        height_filter, flight, *measurements(flight, np.random.default_rng(4), baro_offset_m=offset)
    )
    timeout_samples = int(height_filter.params.baro_reject_timeout_s * RATE_HZ)
    assert height_filter.outliers_forced == 1
    assert height_filter.outliers_rejected == timeout_samples
    after = slice(300 + timeout_samples + 50, None)
    assert np.abs(heights[after] - (flight.height_m[after] + 2.0)).max() < 0.3


def test_baro_nis_is_consistent_when_the_model_matches() -> None:
    flight = climb_hold_descend()
    # The test's accelerometer noise held over each 20 ms step, as a density: sigma * sqrt(dt).
    params = BaroHeightParams(accel_noise_density_mps2_per_rthz=ACCEL_NOISE_MPS2 * math.sqrt(DT_S))
    _, _, nis = run(_on_the_ground_filter(params), flight, *measurements(flight, np.random.default_rng(5)))
    settled = nis[int(2 * RATE_HZ) :]
    n = len(settled)
    low, high = chi2.ppf([0.005, 0.995], n) / n
    assert low < settled.mean() < high, (low, settled.mean(), high)


def test_set_reference_takes_the_pressure_as_the_given_height() -> None:
    rng = np.random.default_rng(6)
    height_filter = BaroHeightFilter(NO_STEP_TEST)  # the height jumps to 1 m: no step
    height_filter.set_reference(GROUND_HPA, height_m=0.0)
    assert height_filter.reference_hpa == GROUND_HPA
    for k in range(250):  # held 1 m above the take-off point for 5 s
        t = START_US + k * DT_US
        height_filter.predict(t, ACCEL_NOISE_MPS2 * rng.standard_normal())
        height_filter.update_pressure(
            t, float(pressure_hpa(GROUND_MSL_M + 1.0 + BARO_NOISE_M * rng.standard_normal()))
        )
    assert height_filter.height_m == pytest.approx(1.0, abs=0.05)
    # Re-referencing resets the height at once.
    height_filter.set_reference(float(pressure_hpa(GROUND_MSL_M + 1.0)), height_m=0.3)
    assert height_filter.height_m == 0.3
    assert height_filter.height_std_m == pytest.approx(height_filter.params.initial_height_sigma_m)


def test_first_pressure_becomes_the_reference_until_one_is_set() -> None:
    height_filter = BaroHeightFilter(NO_STEP_TEST)  # the height jumps by 0.5 m: no step
    first_hpa = float(pressure_hpa(GROUND_MSL_M + 12.0))  # switched on on a 12 m hill
    assert height_filter.update_pressure(START_US, first_hpa)
    assert height_filter.reference_hpa == first_hpa
    for k in range(1, 100):
        t = START_US + k * DT_US
        height_filter.predict(t, 0.0)
        height_filter.update_pressure(t, float(pressure_hpa(GROUND_MSL_M + 12.5)))
    assert height_filter.height_m == pytest.approx(0.5, abs=0.05)


def test_late_pressure_is_compared_with_the_height_at_its_time() -> None:
    flight = climb_hold_descend()
    height_filter = _on_the_ground_filter()
    cruise = int(4.0 * RATE_HZ)  # climbing at 0.5 m/s
    exact_pressure = np.asarray(pressure_hpa(GROUND_MSL_M + flight.height_m))
    run(
        height_filter,
        Flight(*(x[:cruise] for x in vars(flight).values())),
        flight.accel_up_mps2,
        exact_pressure,
    )
    now_us = int(flight.time_us[cruise])
    height_filter.predict(now_us, 0.0)
    # A pressure two samples (40 ms) old: 2 cm below the current height.
    assert height_filter.update_pressure(now_us - 2 * DT_US, float(exact_pressure[cruise - 2]))
    last = height_filter.last_update
    assert last is not None and abs(last.innovation[0]) < 0.003
    assert not height_filter.update_pressure(now_us - 10 * DT_US, float(exact_pressure[cruise - 10]))
    assert height_filter.stale_samples == 1


def test_earlier_time_raises_naming_the_times() -> None:
    height_filter = BaroHeightFilter()
    height_filter.predict(2_000_000, 0.0)
    height_filter.predict(2_000_000, 0.0)  # a zero-length step is allowed
    with pytest.raises(ValueError, match=r"1990000.*2000000"):
        height_filter.predict(1_990_000, 0.0)


@pytest.mark.parametrize("pressure", [0.0, -5.0, float("nan")])
def test_bad_pressure_raises(pressure: float) -> None:
    with pytest.raises(ValueError, match="pressure_hpa"):
        BaroHeightFilter().update_pressure(START_US, pressure)


@pytest.mark.parametrize(
    ("name", "value"), [("baro_noise_m", 0.0), ("accel_bias_random_walk_mps2_per_rts", -1.0)]
)
def test_bad_parameters_raise_naming_them(name: str, value: float) -> None:
    changes: dict[str, Any] = {name: value}
    with pytest.raises(ValueError, match=name):
        replace(BaroHeightParams(), **changes)
