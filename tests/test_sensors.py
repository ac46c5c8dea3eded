"""Simulated sensors: noise and bias statistics against their parameters, physics, determinism.

Statistical tolerances are 5 standard errors of the estimate for the sample count used (all tests are
seeded, so they pass or fail the same way every run; 5 standard errors keeps a correct model far from
the bound whatever the seed):
- mean of n samples of std sigma: 5 sigma / sqrt(n);
- std estimated from n Gaussian samples: relative 5 / sqrt(2 n);
- variance estimated from n Gaussian samples: relative 5 sqrt(2 / n);
- correlation rho from n pairs: 5 (1 - rho^2) / sqrt(n).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from protocol.conventions import GRAVITY_MPS2, rotation_from_euler_321
from protocol.geometry import atmosphere
from protocol.geometry.geodesy import ned_from_geodetic
from sim.gauss_markov import GaussMarkovProcess
from sim.sensors import (
    Barometer,
    BaroParams,
    Gps,
    GpsParams,
    Imu,
    ImuParams,
    MagneticField,
    MagnetometerParams,
    discrete_white_noise_std,
)
from sim.state import VehicleState

IMU_PERIOD_US = 20_000  # 50 Hz
GPS_PERIOD_US = 250_000  # 4 Hz


def _std_rel_tol(n: int) -> float:
    return 5.0 / math.sqrt(2.0 * n)


def _imu_without_random_walk() -> ImuParams:
    return dataclasses.replace(
        ImuParams(), gyro_bias_random_walk_radps_per_rts=0.0, accel_bias_random_walk_mps2_per_rts=0.0
    )


def _rotated_state_at_rest() -> VehicleState:
    R_WB = rotation_from_euler_321(math.radians(20.0), math.radians(-10.0), math.radians(130.0)).as_matrix()
    return VehicleState(
        position_W=np.array([3.0, -2.0, -1.5]),
        R_WB=R_WB,
        omega_B=np.zeros(3),
        specific_force_B=R_WB.T @ np.array([0.0, 0.0, -GRAVITY_MPS2]),
    )


def _imu_run(params: ImuParams, state: VehicleState, n: int, seed: int) -> tuple[Imu, dict[str, np.ndarray]]:
    imu = Imu(params, np.random.default_rng(seed))
    samples = [imu.sample(state, k * IMU_PERIOD_US) for k in range(n)]
    return imu, {
        "gyro": np.array([s.gyro_B_radps for s in samples]),
        "accel": np.array([s.accel_B_mps2 for s in samples]),
        "mag": np.array([s.mag_B_gauss for s in samples]),
    }


# ------------------------------------------------------------------------------------ noise model


def test_discrete_white_noise_std_is_density_times_root_half_rate() -> None:
    assert discrete_white_noise_std(2.0, 50.0) == pytest.approx(2.0 * 5.0)
    # MPU-6000 at 50 Hz: 0.005 deg/s/sqrt(Hz) -> 0.025 deg/s; 400 ug/sqrt(Hz) -> 2 mg.
    params = ImuParams()
    assert math.degrees(params.gyro_noise_std_radps) == pytest.approx(0.025)
    assert params.accel_noise_std_mps2 / GRAVITY_MPS2 == pytest.approx(2e-3)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        discrete_white_noise_std(1.0, 0.0)


def test_gauss_markov_process_is_stationary_with_exponential_correlation_for_any_steps() -> None:
    n, sigma, tau_s = 20_000, 1.5, 10.0
    one_step = GaussMarkovProcess(sigma, tau_s, np.random.default_rng(1), size=n)
    many_steps = GaussMarkovProcess(sigma, tau_s, np.random.default_rng(2), size=n)
    start_one, start_many = one_step.value, many_steps.value
    one_step.advance(7.0)
    for dt_s in np.random.default_rng(3).dirichlet(np.ones(37)) * 7.0:  # 37 irregular steps summing to 7 s
        many_steps.advance(float(dt_s))
    rho = math.exp(-7.0 / tau_s)
    for start, process in ((start_one, one_step), (start_many, many_steps)):
        assert np.std(start) == pytest.approx(sigma, rel=_std_rel_tol(n))
        assert np.std(process.value) == pytest.approx(sigma, rel=_std_rel_tol(n))
        assert np.corrcoef(start, process.value)[0, 1] == pytest.approx(
            rho, abs=5 * (1 - rho**2) / math.sqrt(n)
        )


def test_gauss_markov_process_given_its_draws_moves_as_when_it_draws_them() -> None:
    own = GaussMarkovProcess(np.array([0.5, 1.0, 2.0]), 3.0, np.random.default_rng(5), size=3)
    given = GaussMarkovProcess(np.array([0.5, 1.0, 2.0]), 3.0, np.random.default_rng(5), size=3)
    draws = np.random.default_rng(5)
    draws.standard_normal(3)  # the start
    for dt_s in (0.1, 0.1, 0.0, 2.5):
        assert tuple(own.advance(dt_s).tolist()) == given.advance_with(
            dt_s, draws.standard_normal(3).tolist()
        )
    with pytest.raises(ValueError, match="dt_s"):
        given.advance_with(-1.0, (0.0, 0.0, 0.0))


# ------------------------------------------------------------------------------------------- IMU


def test_imu_noise_and_bias_of_each_axis_match_the_configuration() -> None:
    n = 20_000
    params = _imu_without_random_walk()
    state = VehicleState(omega_B=np.array([0.1, -0.2, 0.3]))
    imu, data = _imu_run(params, state, n, seed=11)
    expected = {
        "gyro": (state.omega_B + imu.gyro_bias_radps, params.gyro_noise_std_radps),
        "accel": (state.specific_force_B + imu.accel_bias_mps2, params.accel_noise_std_mps2),
        "mag": (imu.field_W_gauss + imu.hard_iron_gauss, params.magnetometer.noise_gauss),
    }
    for name, (mean, std) in expected.items():
        np.testing.assert_allclose(
            data[name].mean(axis=0), mean, rtol=0, atol=5 * std / math.sqrt(n), err_msg=name
        )
        np.testing.assert_allclose(data[name].std(axis=0), std, rtol=_std_rel_tol(n), err_msg=name)


def test_turn_on_biases_have_the_configured_spread() -> None:
    params = ImuParams()
    imus = [Imu(params, np.random.default_rng(seed)) for seed in range(2000)]
    n = 3 * len(imus)  # three axes each
    for values, sigma in (
        ([imu.gyro_bias_radps for imu in imus], params.gyro_turn_on_bias_sigma_radps),
        ([imu.accel_bias_mps2 for imu in imus], params.accel_turn_on_bias_sigma_mps2),
        ([imu.hard_iron_gauss for imu in imus], params.magnetometer.hard_iron_sigma_gauss),
    ):
        biases = np.array(values)
        assert np.sqrt(np.mean(biases**2)) == pytest.approx(sigma, rel=_std_rel_tol(n))
        assert abs(biases.mean()) < 5 * sigma / math.sqrt(n)


def test_bias_random_walk_variance_grows_linearly_with_time() -> None:
    params = ImuParams()
    state = VehicleState()
    checkpoints_s = (25.0, 100.0, 400.0)
    seeds = 2000
    gyro_steps = np.empty((seeds, len(checkpoints_s), 3))
    accel_steps = np.empty_like(gyro_steps)
    for seed in range(seeds):
        imu = Imu(params, np.random.default_rng(seed))
        imu.sample(state, 0)
        gyro_start, accel_start = imu.gyro_bias_radps, imu.accel_bias_mps2
        for i, checkpoint_s in enumerate(checkpoints_s):
            # Irregular schedules: one sample at 13 ms before each checkpoint, then the checkpoint.
            for time_us in (int(checkpoint_s * 1e6) - 13_000, int(checkpoint_s * 1e6)):
                imu.sample(state, time_us)
            gyro_steps[seed, i] = imu.gyro_bias_radps - gyro_start
            accel_steps[seed, i] = imu.accel_bias_mps2 - accel_start
    n = 3 * seeds
    for steps, sigma_rw in (
        (gyro_steps, params.gyro_bias_random_walk_radps_per_rts),
        (accel_steps, params.accel_bias_random_walk_mps2_per_rts),
    ):
        for i, checkpoint_s in enumerate(checkpoints_s):
            variance = np.mean(steps[:, i, :] ** 2)
            assert variance == pytest.approx(sigma_rw**2 * checkpoint_s, rel=5 * math.sqrt(2.0 / n))


def test_rotated_vehicle_at_rest_reads_gravity_and_field_in_body_axes() -> None:
    n = 5000
    params = _imu_without_random_walk()
    state = _rotated_state_at_rest()
    imu, data = _imu_run(params, state, n, seed=5)
    expected_accel = state.R_WB.T @ np.array([0.0, 0.0, -GRAVITY_MPS2]) + imu.accel_bias_mps2
    expected_mag = state.R_WB.T @ imu.field_W_gauss + imu.hard_iron_gauss
    np.testing.assert_allclose(
        data["accel"].mean(axis=0),
        expected_accel,
        rtol=0,
        atol=5 * params.accel_noise_std_mps2 / math.sqrt(n),
    )
    np.testing.assert_allclose(
        data["mag"].mean(axis=0),
        expected_mag,
        rtol=0,
        atol=5 * params.magnetometer.noise_gauss / math.sqrt(n),
    )
    np.testing.assert_allclose(
        data["gyro"].mean(axis=0),
        imu.gyro_bias_radps,
        rtol=0,
        atol=5 * params.gyro_noise_std_radps / math.sqrt(n),
    )


def test_magnetic_field_at_chiba_has_the_configured_intensity_inclination_and_declination() -> None:
    field_W = MagneticField().field_W_gauss()
    horizontal = math.hypot(field_W[0], field_W[1])
    assert np.linalg.norm(field_W) == pytest.approx(0.46)
    assert math.degrees(math.atan2(field_W[2], horizontal)) == pytest.approx(49.0)
    assert math.degrees(math.atan2(field_W[1], field_W[0])) == pytest.approx(-7.5)
    assert horizontal == pytest.approx(0.30, abs=0.005)


# ------------------------------------------------------------------------------------- barometer


def _state_at_height(height_m: float) -> VehicleState:
    return VehicleState(position_W=np.array([0.0, 0.0, -height_m]))


def test_barometer_noise_and_mean_match_the_configuration() -> None:
    n = 20_000
    params = dataclasses.replace(BaroParams(), drift_sigma_m=0.0)
    baro = Barometer(params, np.random.default_rng(7))
    samples = [baro.sample(_state_at_height(12.0), k * IMU_PERIOD_US) for k in range(n)]
    pressure = np.array([s.pressure_hpa for s in samples])
    temperature = np.array([s.temperature_c for s in samples])
    expected_hpa = atmosphere.pressure_hpa(params.ground_altitude_msl_m + 12.0)
    assert pressure.mean() == pytest.approx(expected_hpa, abs=5 * params.pressure_noise_hpa / math.sqrt(n))
    assert pressure.std() == pytest.approx(params.pressure_noise_hpa, rel=_std_rel_tol(n))
    assert temperature.std() == pytest.approx(params.temperature_noise_c, rel=_std_rel_tol(n))
    assert temperature.mean() == pytest.approx(
        atmosphere.temperature_k(params.ground_altitude_msl_m + 12.0) - 273.15, abs=1e-3
    )


def test_barometer_pressure_falls_with_height_at_the_isa_gradient() -> None:
    params = dataclasses.replace(BaroParams(), drift_sigma_m=0.0, pressure_noise_hpa=0.0)
    baro = Barometer(params, np.random.default_rng(0))
    heights_m = np.arange(0.0, 101.0, 10.0)
    pressure = np.array(
        [baro.sample(_state_at_height(h), i * IMU_PERIOD_US).pressure_hpa for i, h in enumerate(heights_m)]
    )
    gradient_hpa_per_m = np.diff(pressure) / np.diff(heights_m)
    assert np.all(gradient_hpa_per_m < 0)
    np.testing.assert_allclose(gradient_hpa_per_m, -0.12, atol=0.003)


def test_barometer_pressure_altitude_recovers_the_height_to_within_the_noise() -> None:
    params = BaroParams()
    baro = Barometer(params, np.random.default_rng(21))
    reference_hpa = float(atmosphere.pressure_hpa(params.ground_altitude_msl_m))
    noise_m = params.pressure_noise_hpa / 0.1196  # ISA gradient at 40-90 m MSL [hPa/m]
    recovered_errors_m = []
    for k, height_m in enumerate(np.linspace(0.0, 50.0, 1000)):
        sample = baro.sample(_state_at_height(height_m), k * IMU_PERIOD_US)
        recovered_m = atmosphere.height_above_reference_m(sample.pressure_hpa, reference_hpa)
        recovered_errors_m.append(recovered_m - (height_m + baro.drift_m))
    errors_m = np.array(recovered_errors_m)
    assert np.max(np.abs(errors_m)) < 5 * noise_m
    assert np.std(errors_m) == pytest.approx(
        noise_m, rel=0.15
    )  # includes the gradient's 1 % change over 50 m
    assert abs(errors_m.mean()) < 5 * noise_m / math.sqrt(len(errors_m))


def test_barometer_drift_is_gauss_markov_with_the_configured_sigma_and_correlation_time() -> None:
    params = BaroParams()
    seeds = 3000
    start_m, later_m = np.empty(seeds), np.empty(seeds)
    lag_us = int(params.drift_correlation_time_s * 1e6)
    for seed in range(seeds):
        baro = Barometer(params, np.random.default_rng(seed))
        baro.sample(_state_at_height(5.0), 0)
        start_m[seed] = baro.drift_m
        baro.sample(_state_at_height(5.0), lag_us)
        later_m[seed] = baro.drift_m
    rho = math.exp(-1.0)
    assert np.sqrt(np.mean(start_m**2)) == pytest.approx(params.drift_sigma_m, rel=_std_rel_tol(seeds))
    assert np.sqrt(np.mean(later_m**2)) == pytest.approx(params.drift_sigma_m, rel=_std_rel_tol(seeds))
    assert np.corrcoef(start_m, later_m)[0, 1] == pytest.approx(rho, abs=5 * (1 - rho**2) / math.sqrt(seeds))


# ------------------------------------------------------------------------------------------- GPS


def _autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_gps_errors_meet_the_paper_accuracy_and_are_time_correlated() -> None:
    params = GpsParams()
    gps = Gps(params, np.random.default_rng(2009))
    velocity_W = np.array([1.5, -0.5, 0.2])
    n = 2 * 3600 * 4  # 2 h at 4 Hz
    times_s = np.arange(n) * (GPS_PERIOD_US * 1e-6)
    positions_W = np.array([20.0, -15.0, -10.0]) + np.outer(times_s % 60.0, velocity_W)  # back and forth
    fixes = np.empty((n, 3))
    velocity_errors = np.empty((n, 3))
    state = VehicleState(velocity_W=velocity_W)
    for k in range(n):
        state.position_W = positions_W[k]
        fix = gps.sample(state, k * GPS_PERIOD_US)
        fixes[k] = fix.lat_deg, fix.lon_deg, fix.alt_msl_m
        velocity_errors[k] = fix.velocity_ned_mps - velocity_W
        if k == 0:
            assert (fix.fix_type, fix.satellites) == (3, params.satellites)
            assert fix.eph_m == pytest.approx(2.0 / 2.4477, rel=1e-4)
            assert fix.epv_m == pytest.approx(5.0 / 1.96, rel=1e-3)
    errors_m = ned_from_geodetic(params.origin, fixes[:, 0], fixes[:, 1], fixes[:, 2]) - positions_W
    np.testing.assert_allclose(errors_m[-1], gps.position_error_ned_m, atol=1e-6)

    horizontal_within_2_m = np.mean(np.hypot(errors_m[:, 0], errors_m[:, 1]) < 2.0)
    vertical_within_5_m = np.mean(np.abs(errors_m[:, 2]) < 5.0)
    assert 0.90 <= horizontal_within_2_m <= 0.99
    assert 0.90 <= vertical_within_5_m <= 0.99
    one_second = int(1e6 / GPS_PERIOD_US)
    for axis in range(3):
        assert _autocorrelation(errors_m[:, axis], one_second) > 0.9
        assert _autocorrelation(velocity_errors[:, axis], 1) == pytest.approx(0.0, abs=5 / math.sqrt(n))
    assert velocity_errors.mean() == pytest.approx(0.0, abs=5 * params.velocity_noise_mps / math.sqrt(3 * n))
    assert velocity_errors.std() == pytest.approx(params.velocity_noise_mps, rel=_std_rel_tol(3 * n))


# ----------------------------------------------------------------------- determinism and validation


def _samples_as_arrays(model: Imu | Barometer | Gps, n: int, period_us: int) -> np.ndarray:
    """``n`` samples every ``period_us`` as rows of their fields' values, in field order."""
    state = _rotated_state_at_rest()
    rows = []
    for k in range(n):
        sample = model.sample(state, k * period_us)
        rows.append(
            np.hstack(
                [
                    np.atleast_1d(np.asarray(value, dtype=float))
                    for value in dataclasses.asdict(sample).values()
                ]
            )
        )
    return np.array(rows)


@pytest.mark.parametrize(
    ("make", "period_us"),
    [
        (lambda rng: Imu(ImuParams(), rng), IMU_PERIOD_US),
        (lambda rng: Barometer(BaroParams(), rng), IMU_PERIOD_US),
        (lambda rng: Gps(GpsParams(), rng), GPS_PERIOD_US),
    ],
)
def test_same_seed_gives_the_same_samples(
    make: Callable[[np.random.Generator], Imu | Barometer | Gps], period_us: int
) -> None:
    first = _samples_as_arrays(make(np.random.default_rng(42)), 50, period_us)
    again = _samples_as_arrays(make(np.random.default_rng(42)), 50, period_us)
    other = _samples_as_arrays(make(np.random.default_rng(43)), 50, period_us)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    assert first[-1, 0] == 49 * period_us  # the sample carries the caller's time


def test_sample_times_must_not_go_backwards() -> None:
    for model in (
        Imu(ImuParams(), np.random.default_rng(0)),
        Barometer(BaroParams(), np.random.default_rng(0)),
        Gps(GpsParams(), np.random.default_rng(0)),
    ):
        model.sample(VehicleState(), 1_000_000)
        model.sample(VehicleState(), 1_000_000)  # repeated time: allowed, nothing advances
        with pytest.raises(ValueError, match="time_us"):
            model.sample(VehicleState(), 999_999)


@pytest.mark.parametrize(
    ("factory", "kwargs", "name"),
    [
        (ImuParams, {"rate_hz": 0.0}, "rate_hz"),
        (ImuParams, {"gyro_noise_density_radps_per_rthz": -1.0}, "gyro_noise_density"),
        (ImuParams, {"accel_bias_random_walk_mps2_per_rts": float("nan")}, "accel_bias_random_walk"),
        (MagnetometerParams, {"noise_gauss": -0.1}, "noise_gauss"),
        (MagneticField, {"inclination_deg": 95.0}, "inclination_deg"),
        (MagneticField, {"total_intensity_gauss": 0.0}, "total_intensity_gauss"),
        (BaroParams, {"drift_correlation_time_s": 0.0}, "drift_correlation_time_s"),
        (BaroParams, {"ground_altitude_msl_m": 20_000.0}, "ground_altitude_msl_m"),
        (BaroParams, {"pressure_noise_hpa": -0.01}, "pressure_noise_hpa"),
        (GpsParams, {"horizontal_white_noise_m": 1.0}, "horizontal_white_noise_m"),
        (GpsParams, {"vertical_accuracy_95_m": 0.0}, "vertical_accuracy_95_m"),
        (GpsParams, {"correlation_time_s": -5.0}, "correlation_time_s"),
        (GpsParams, {"satellites": -1}, "satellites"),
    ],
)
def test_bad_parameters_are_rejected_by_name(
    factory: Callable[..., object], kwargs: dict[str, float], name: str
) -> None:
    with pytest.raises(ValueError, match=name):
        factory(**kwargs)
