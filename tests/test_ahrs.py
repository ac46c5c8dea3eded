"""Tests of the AHRS on synthetic IMU data with the noise of MPU-6000 / HMC5883L-class sensors at 50 Hz."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from onboard.estimation.ahrs import Ahrs, AhrsParams, specific_force_to_world
from protocol.conventions import GRAVITY_MPS2, GRAVITY_W, rotation_from_euler_321

RATE_HZ = 50.0
DT_S = 1.0 / RATE_HZ
DT_US = 20_000
START_US = 1_000_000
#: Per-sample noise at 50 Hz: density * sqrt(25 Hz).
GYRO_NOISE_RADPS = math.radians(0.005) * math.sqrt(25.0)
ACCEL_NOISE_MPS2 = 400e-6 * GRAVITY_MPS2 * math.sqrt(25.0)
MAG_NOISE_GAUSS = 0.002
#: Earth's field at Chiba, Japan: 0.46 gauss, inclination 49 deg down, declination -7.5 deg.
_INCLINATION = math.radians(49.0)
_DECLINATION = math.radians(-7.5)
FIELD_W_GAUSS = 0.46 * np.array(
    [
        math.cos(_INCLINATION) * math.cos(_DECLINATION),
        math.cos(_INCLINATION) * math.sin(_DECLINATION),
        math.sin(_INCLINATION),
    ]
)


@dataclass
class ImuData:
    """Synthetic IMU samples k = 0..N-1 at 50 Hz; gyro[k] is the mean rate over (k-1, k]."""

    time_us: np.ndarray  # (N,)
    R_WB: Rotation  # (N,) true attitudes
    gyro: np.ndarray  # (N, 3)
    accel: np.ndarray  # (N, 3)
    mag: np.ndarray  # (N, 3)


def synthesise(
    R_WB: Rotation,
    gyro_bias_radps: npt.ArrayLike,
    rng: np.random.Generator,
    accel_W_mps2: np.ndarray | None = None,
    mag_disturbance_W_gauss: np.ndarray | None = None,
) -> ImuData:
    """IMU samples along the true attitudes R_WB (N,): gyro = true rate + bias + noise, accel =
    R_WB^T (a_W - g_W) + noise, mag = R_WB^T (B_W + disturbance) + noise."""
    n = len(R_WB)
    increments = (R_WB[:-1].inv() * R_WB[1:]).as_rotvec() / DT_S
    rates = np.vstack([increments[:1], increments])
    gyro = rates + np.asarray(gyro_bias_radps) + GYRO_NOISE_RADPS * rng.standard_normal((n, 3))
    a_W = np.zeros((n, 3)) if accel_W_mps2 is None else accel_W_mps2
    accel = R_WB.inv().apply(a_W - GRAVITY_W) + ACCEL_NOISE_MPS2 * rng.standard_normal((n, 3))
    field_W = FIELD_W_GAUSS + (0.0 if mag_disturbance_W_gauss is None else mag_disturbance_W_gauss)
    mag = R_WB.inv().apply(field_W) + MAG_NOISE_GAUSS * rng.standard_normal((n, 3))
    time_us = START_US + DT_US * np.arange(n)
    return ImuData(time_us, R_WB, gyro, accel, mag)


def stationary(
    duration_s: float, roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0
) -> Rotation:
    """A vehicle held still at one attitude [deg] for ``duration_s`` [s], one rotation a sample."""
    n = round(duration_s * RATE_HZ)
    R = rotation_from_euler_321(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
    return Rotation.concatenate([R] * n)


@dataclass
class Run:
    R_WB: Rotation  # (N,) estimates after each update
    bias: np.ndarray  # (N, 3)
    accel_nis: np.ndarray  # (N,), NaN where the update did not run
    accel_accepted: np.ndarray  # (N,) bool


def run(ahrs: Ahrs, data: ImuData, with_mag: bool = True) -> Run:
    n = len(data.time_us)
    quats = np.empty((n, 4))
    bias = np.empty((n, 3))
    nis = np.empty(n)
    accepted = np.zeros(n, dtype=bool)
    for k in range(n):
        ahrs.update(int(data.time_us[k]), data.gyro[k], data.accel[k], data.mag[k] if with_mag else None)
        quats[k] = ahrs.R_WB.as_quat()
        bias[k] = ahrs.gyro_bias_radps
        last = ahrs.last_accel
        nis[k] = np.nan if last is None else last.nis
        accepted[k] = last is not None and last.accepted
    return Run(Rotation.from_quat(quats), bias, nis, accepted)


def euler_errors_deg(estimate: Rotation, truth: Rotation) -> np.ndarray:
    """(N, 3) roll, pitch, yaw errors [deg], wrapped to +-180."""
    yaw_pitch_roll_est = np.atleast_2d(estimate.as_euler("ZYX"))
    yaw_pitch_roll_true = np.atleast_2d(truth.as_euler("ZYX"))
    error = (yaw_pitch_roll_est - yaw_pitch_roll_true + np.pi) % (2 * np.pi) - np.pi
    return np.degrees(error[:, ::-1])


def angle_errors_deg(estimate: Rotation, truth: Rotation) -> np.ndarray:
    """(N,) total attitude error angle [deg]."""
    return np.degrees((estimate.inv() * truth).magnitude())


def tilt_errors_deg(estimate: Rotation, truth: Rotation) -> np.ndarray:
    """(N,) angle between the estimated and the true body down axis in the world [deg]."""
    down_est = estimate.apply([0.0, 0.0, 1.0])
    down_true = truth.apply([0.0, 0.0, 1.0])
    return np.degrees(np.arccos(np.clip(np.sum(down_est * down_true, axis=1), -1.0, 1.0)))


# ------------------------------------------------------------------------------------------- tests


def test_converges_from_a_wrong_initial_attitude() -> None:
    rng = np.random.default_rng(1)
    truth = stationary(30.0, roll_deg=3.0, pitch_deg=-4.0, yaw_deg=40.0)
    bias = rng.uniform(-1.0, 1.0, 3) * math.radians(1.0)
    data = synthesise(truth, bias, rng)
    wrong = truth[0] * rotation_from_euler_321(math.radians(30.0), 0.0, 0.0)
    wrong = rotation_from_euler_321(0.0, 0.0, math.radians(90.0)) * wrong
    ahrs = Ahrs()
    ahrs.initialise_to(wrong, np.zeros(3))
    initial = np.abs(euler_errors_deg(wrong, truth[0]))[0]
    assert initial[0] > 25.0 and initial[2] > 80.0
    result = run(ahrs, data)
    final = np.abs(euler_errors_deg(result.R_WB[-50:], truth[-50:])).max(axis=0)
    assert final[0] < 1.0 and final[1] < 1.0, final
    assert final[2] < 2.0, final


def test_recovers_from_an_overconfident_wrong_initialisation() -> None:
    rng = np.random.default_rng(8)
    truth = stationary(30.0, roll_deg=-2.0, pitch_deg=3.0, yaw_deg=-70.0)
    data = synthesise(truth, rng.uniform(-1.0, 1.0, 3) * math.radians(1.0), rng)
    wrong = truth[0] * rotation_from_euler_321(math.radians(30.0), 0.0, 0.0)
    ahrs = Ahrs()
    ahrs.initialise_to(wrong, np.zeros(3), attitude_sigma_rad=math.radians(0.5))
    result = run(ahrs, data)
    # The gate rejects the accelerometer until its timeout, then the tilt variance is raised once.
    timeout_samples = int(ahrs.params.accel_reject_timeout_s * RATE_HZ)
    assert ahrs.accel_rejected_nis == timeout_samples and ahrs.accel_forced == 1
    final = np.abs(euler_errors_deg(result.R_WB[-50:], truth[-50:])).max(axis=0)
    assert final[0] < 1.0 and final[1] < 1.0, final


def test_gyro_bias_is_estimated_and_yaw_bias_needs_the_magnetometer() -> None:
    rng = np.random.default_rng(2)
    truth = stationary(60.0, roll_deg=2.0, pitch_deg=1.0, yaw_deg=-120.0)
    bias = np.radians([1.0, -1.0, 1.0])
    data = synthesise(truth, bias, rng)
    with_mag = run(Ahrs(), data)
    error_deg = np.degrees(np.abs(with_mag.bias[-1] - bias))
    assert np.all(error_deg < 0.05), error_deg

    without_mag_ahrs = Ahrs()
    without_mag = run(without_mag_ahrs, data, with_mag=False)
    error_deg = np.degrees(np.abs(without_mag.bias[-1] - bias))
    # Near level the body z axis is the world vertical: its bias is invisible to the accelerometer.
    assert error_deg[2] > 0.5, error_deg
    assert math.degrees(math.sqrt(without_mag_ahrs.covariance[5, 5])) > 0.5


def _oscillating_attitude(duration_s: float) -> Rotation:
    t = np.arange(round(duration_s * RATE_HZ)) * DT_S
    roll = np.radians(20.0) * np.sin(2 * np.pi * 0.5 * t)
    pitch = np.radians(8.0) * np.sin(2 * np.pi * 0.2 * t + 1.0)
    yaw = np.radians(30.0) + np.radians(10.0) * t
    return Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))


def test_tracks_a_sinusoidal_attitude_motion() -> None:
    rng = np.random.default_rng(3)
    truth = _oscillating_attitude(40.0)
    data = synthesise(truth, np.radians([0.5, -0.7, 0.8]), rng)
    result = run(Ahrs(), data)
    converged = slice(int(10 * RATE_HZ), None)
    error_deg = angle_errors_deg(result.R_WB[converged], truth[converged])
    assert error_deg.max() < 2.0, error_deg.max()


def _converged_stationary_ahrs(truth: Rotation, bias: npt.ArrayLike, rng: np.random.Generator) -> Ahrs:
    ahrs = Ahrs()
    run(ahrs, synthesise(truth, bias, rng))
    return ahrs


def test_sustained_horizontal_acceleration_does_not_tilt_the_estimate() -> None:
    rng = np.random.default_rng(4)
    bias = np.radians([0.3, -0.4, 0.2])
    truth = stationary(20.0, roll_deg=1.0, yaw_deg=10.0)
    ahrs = _converged_stationary_ahrs(truth, bias, rng)
    # 2 m/s^2 north for 3 s with 0.2 s ramps, then 5 s at rest.
    n = int(8.4 * RATE_HZ)
    t = np.arange(n) * DT_S
    ramp = np.clip(np.minimum(t / 0.2, (3.4 - t) / 0.2), 0.0, 1.0)
    accel_W = np.zeros((n, 3))
    accel_W[:, 0] = 2.0 * ramp
    later = synthesise(stationary(8.4, roll_deg=1.0, yaw_deg=10.0), bias, rng, accel_W_mps2=accel_W)
    later.time_us += len(truth) * DT_US
    result = run(ahrs, later)
    tilt_deg = tilt_errors_deg(result.R_WB, later.R_WB)
    assert tilt_deg.max() < 3.0, tilt_deg.max()
    assert ahrs.accel_rejected_nis > 100 and ahrs.accel_forced == 0  # the gate did it, and let go after


def test_large_specific_force_error_skips_the_accelerometer() -> None:
    rng = np.random.default_rng(10)
    truth = stationary(10.0, pitch_deg=5.0)
    ahrs = _converged_stationary_ahrs(truth, np.zeros(3), rng)
    # A 1-s burst of 4 m/s^2 north and 3 m/s^2 up: | |a| - g | = 3.8 m/s^2.
    n = int(1.0 * RATE_HZ)
    accel_W = np.tile([4.0, 0.0, -3.0], (n, 1))
    later = synthesise(stationary(1.0, pitch_deg=5.0), np.zeros(3), rng, accel_W_mps2=accel_W)
    later.time_us += len(truth) * DT_US
    result = run(ahrs, later)
    assert ahrs.accel_skipped_norm == n
    assert tilt_errors_deg(result.R_WB, later.R_WB).max() < 0.5


#: A steel structure nearby: 0.1 gauss east and 0.05 gauss up (world), which turns the measured
#: horizontal field by 19 deg and keeps its strength within the filter's tolerance.
DISTURBANCE_W_GAUSS = np.array([0.0, 0.1, -0.05])


def test_lasting_magnetic_disturbance_turns_the_heading_but_never_the_tilt() -> None:
    rng = np.random.default_rng(5)
    bias = np.radians([0.4, 0.5, -0.6])
    attitude = {"roll_deg": 10.0, "pitch_deg": -5.0, "yaw_deg": 60.0}
    truth = stationary(20.0, **attitude)
    ahrs = _converged_stationary_ahrs(truth, bias, rng)
    roll_pitch_before = ahrs.euler_321[:2]
    n = int(10 * RATE_HZ)
    disturbance = np.tile(DISTURBANCE_W_GAUSS, (n, 1))
    later = synthesise(stationary(10.0, **attitude), bias, rng, mag_disturbance_W_gauss=disturbance)
    later.time_us += len(truth) * DT_US
    result = run(ahrs, later)
    # Gated for the timeout, then taken in one step as a lasting change.
    assert ahrs.mag_rejected_nis == int(ahrs.params.mag_reject_timeout_s * RATE_HZ)
    assert ahrs.mag_forced == 1
    heading_change_deg = np.abs(euler_errors_deg(result.R_WB[-1:], truth[-1:])[0, 2])
    assert heading_change_deg > 15.0
    roll_pitch = np.atleast_2d(result.R_WB.as_euler("ZYX"))[:, [2, 1]]
    change_deg = np.degrees(np.abs(roll_pitch - roll_pitch_before))
    assert change_deg.max() < 0.5, change_deg.max()


def test_passing_magnetic_disturbance_is_gated_while_manoeuvring() -> None:
    rng = np.random.default_rng(9)
    truth = _oscillating_attitude(30.0)
    disturbance = np.zeros((len(truth), 3))
    disturbed = slice(int(20 * RATE_HZ), int(24 * RATE_HZ))
    disturbance[disturbed] = DISTURBANCE_W_GAUSS
    data = synthesise(truth, np.radians([0.5, -0.7, 0.8]), rng, mag_disturbance_W_gauss=disturbance)
    ahrs = Ahrs()
    result = run(ahrs, data)
    assert ahrs.mag_rejected_nis >= 0.9 * (disturbed.stop - disturbed.start)
    after = slice(disturbed.start, None)
    assert tilt_errors_deg(result.R_WB[after], truth[after]).max() < 0.5
    assert np.abs(euler_errors_deg(result.R_WB[after], truth[after])[:, 2]).max() < 1.0


def test_accelerometer_nis_is_consistent_when_at_rest() -> None:
    rng = np.random.default_rng(6)
    params = AhrsParams(accel_unmodelled_sigma_mps2=0.0)  # the data has no vibration
    truth = stationary(40.0, roll_deg=-6.0, pitch_deg=4.0, yaw_deg=200.0)
    data = synthesise(truth, np.radians([0.8, -0.2, 0.5]), rng)
    ahrs = Ahrs(params)
    result = run(ahrs, data)
    settled = slice(int(10 * RATE_HZ), None)
    nis = result.accel_nis[settled]
    # The 99.9 % gate rejects about one sample in a thousand of a consistent filter.
    assert np.count_nonzero(~result.accel_accepted[settled]) <= 5
    n = len(nis)
    dof = 2
    low, high = chi2.ppf([0.005, 0.995], dof * n) / n
    assert low < nis.mean() < high, (low, nis.mean(), high)


def test_non_increasing_time_raises_naming_the_times() -> None:
    ahrs = Ahrs()
    level = np.array([0.0, 0.0, -GRAVITY_MPS2])
    ahrs.update(2_000_000, np.zeros(3), level, FIELD_W_GAUSS)
    with pytest.raises(ValueError, match=r"2000000.*2000000"):
        ahrs.update(2_000_000, np.zeros(3), level, FIELD_W_GAUSS)
    with pytest.raises(ValueError, match=r"1999000.*2000000"):
        ahrs.update(1_999_000, np.zeros(3), level, FIELD_W_GAUSS)


def test_first_update_initialises_from_accel_and_mag() -> None:
    truth = rotation_from_euler_321(math.radians(12.0), math.radians(-8.0), math.radians(135.0))
    ahrs = Ahrs()
    ahrs.update(START_US, np.zeros(3), truth.inv().apply(-GRAVITY_W), truth.inv().apply(FIELD_W_GAUSS))
    assert angle_errors_deg(ahrs.R_WB, truth) < 1e-6


def test_a_gap_inflates_the_attitude_covariance() -> None:
    rng = np.random.default_rng(7)
    truth = stationary(10.0)
    data = synthesise(truth, np.zeros(3), rng)
    ahrs = Ahrs()
    run(ahrs, data)
    sigma_before = math.sqrt(ahrs.covariance[0, 0])
    gap_s = 2.0
    ahrs.update(int(data.time_us[-1]) + int(gap_s * 1e6), data.gyro[-1], data.accel[-1])
    # The update after the gap is corrected by the accelerometer; the heading (no mag) keeps the growth.
    sigma_heading = math.sqrt(ahrs.covariance[2, 2])
    assert sigma_heading > 0.9 * ahrs.params.gap_rate_sigma_radps * gap_s > 10 * sigma_before


def test_specific_force_to_world_removes_gravity() -> None:
    R_WB = rotation_from_euler_321(0.3, -0.2, 1.0)
    a_W = np.array([0.5, -1.0, 2.0])
    accel_B = R_WB.inv().apply(a_W - GRAVITY_W)
    assert np.allclose(specific_force_to_world(R_WB, accel_B), a_W)
    ahrs = Ahrs()
    ahrs.initialise_to(R_WB)
    assert np.allclose(ahrs.world_acceleration_mps2(accel_B), a_W)


def test_rates_are_bias_corrected() -> None:
    ahrs = Ahrs()
    bias = np.array([0.01, -0.02, 0.03])
    ahrs.initialise_to(Rotation.identity(), bias)
    ahrs.update(START_US, np.array([0.1, 0.2, 0.3]), [0.0, 0.0, -GRAVITY_MPS2])
    assert np.allclose(ahrs.rates_frd_radps, np.array([0.1, 0.2, 0.3]) - ahrs.gyro_bias_radps)


@pytest.mark.parametrize(
    ("name", "value"),
    [("accel_nis_gate", 0.0), ("gyro_noise_density_radps_per_rthz", -1.0), ("mag_field_tolerance", 1.5)],
)
def test_bad_parameters_raise_naming_them(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=name):
        replace(AhrsParams(), **{name: value})
