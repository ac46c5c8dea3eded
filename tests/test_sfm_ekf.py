"""Tests of the SFM EKF (paper eqs. 16-20): its model against the exact kinematics, its measurement
model against eq. 14, and the filter on translational flows generated from eq. 14 for known V and Z."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from onboard.estimation.sfm_ekf import (
    BARO_BIAS,
    DEPTHS,
    N_STATE,
    TILT,
    VELOCITY,
    FlowUpdateInfo,
    SfmEkf,
    SfmEkfParams,
)
from protocol.camera import CameraModel
from protocol.conventions import GRAVITY_MPS2
from protocol.geometry.rotations import exp_so3, matrix_from_euler_321
from sim import truth_flow
from sim.analytic_trajectory import AnalyticTrajectory, Sinusoid
from sim.state import VehicleState

CAMERA = CameraModel()
XY = CAMERA.region_centres_xy()
#: Level, heading 40 deg: the flights below keep their height, so n_B . V_B = 0.
R_LEVEL = matrix_from_euler_321(0.0, 0.0, 0.7)
HEIGHT_M = 1.5
FLOW_SIGMA = 2.0  # px/s, per component of the translational flow
BARO_SIGMA = 0.1  # m


def start(ekf: SfmEkf, velocity: np.ndarray, depth_scale: float, baro_bias_sigma: float = 0.02) -> None:
    """Start at the wrong velocity and depths ``depth_scale`` times the true ones, uncertain enough
    to cover them; the barometer referenced well (its bias known to ``baro_bias_sigma``)."""
    x = np.zeros(N_STATE)
    x[VELOCITY] = velocity
    x[DEPTHS] = depth_scale * HEIGHT_M / ekf.ray_down(R_LEVEL)
    sigma = np.array([1.0] * 3 + [2.0 * HEIGHT_M] * 9 + [baro_bias_sigma] + [0.01] * 2 + [0.05])
    ekf.initialise(0, x, np.diag(sigma**2))


def fly_level(
    ekf: SfmEkf,
    V_B: npt.ArrayLike,
    seconds: float,
    rng: np.random.Generator,
    t_us: int = 0,
    baro: bool = True,
    flow: bool = True,
    outliers: dict[int, tuple[list[int], float]] | None = None,
) -> tuple[int, list[FlowUpdateInfo]]:
    """Constant-velocity level flight over flat ground: exact IMU at 50 Hz (the specific force that
    holds the velocity), barometer at 50 Hz, translational flow of eq. 14 with noise at 10 Hz.
    ``V_B``: (3,) body velocity [m/s]. ``outliers``: {update index: (regions, error px/s)}. Returns the
    time [us] and the info of each flow update."""
    V_B = np.asarray(V_B, dtype=float)
    model = ekf.propagation_model(R_LEVEL, np.zeros(3), -GRAVITY_MPS2 * R_LEVEL[2])
    Z = HEIGHT_M / ekf.ray_down(R_LEVEL)
    A_trans, _ = CAMERA.image_motion_matrices(XY, Z)
    trans = A_trans @ (ekf.R_CB @ V_B)
    infos: list[FlowUpdateInfo] = []
    for k in range(round(seconds * 50)):
        t_us += 20_000
        ekf.predict(t_us, model)
        if baro:
            ekf.update_baro(HEIGHT_M + BARO_SIGMA * rng.standard_normal(), R_LEVEL)
        if flow and k % 5 == 4:
            measured = trans + FLOW_SIGMA * rng.standard_normal((9, 2))
            if outliers and len(infos) in outliers:
                regions, error = outliers[len(infos)]
                measured[regions] += error
            infos.append(ekf.update_flow(XY, measured, np.eye(18) * FLOW_SIGMA**2, np.ones(9, dtype=bool)))
    return t_us, infos


def true_depths() -> np.ndarray:
    return HEIGHT_M / SfmEkf(CAMERA).ray_down(R_LEVEL)


# ------------------------------------------------------------------------------------ the model


def trajectory_truth(
    trajectory: AnalyticTrajectory, camera: CameraModel, t_s: float
) -> tuple[np.ndarray, VehicleState]:
    """The true filter state (body velocity [m/s], then the depths [m]) at ``t_s``, and the vehicle state."""
    s = trajectory.state(t_s)
    return np.concatenate([s.R_WB.T @ s.velocity_W, truth_flow.depths_m(camera, s.R_WB, s.position_W)]), s


@pytest.mark.parametrize("t_B_m", [(0.0, 0.0, 0.0), (0.04, -0.03, 0.06)])
def test_the_prediction_model_is_the_derivative_of_the_true_velocity_and_depths(
    t_B_m: tuple[float, float, float],
) -> None:
    """Eqs. 16-17 for a tilted, rotating camera over flat ground, with an AHRS attitude off by a tilt
    error the state knows: the derivative of the exact V_B and Z_i, to second order in the tilt."""
    camera = CameraModel(t_B_m=np.array(t_B_m))
    ekf = SfmEkf(camera)
    trajectory = AnalyticTrajectory(
        components=(
            Sinusoid(0, 1.0, 6.0),
            Sinusoid(1, 0.7, 4.0, 1.0),
            Sinusoid(2, 0.3, 5.0),
            Sinusoid(3, 0.8, 7.0),
        )
    )
    theta = np.array([0.01, -0.015, 0.0])  # the AHRS's tilt error [rad]
    for t_s in (0.3, 1.7, 2.9):
        x, s = trajectory_truth(trajectory, camera, t_s)
        h = 1e-4
        rate = (
            trajectory_truth(trajectory, camera, t_s + h)[0]
            - trajectory_truth(trajectory, camera, t_s - h)[0]
        ) / (2 * h)
        R_ahrs = exp_so3(-theta) @ s.R_WB
        state = np.concatenate([x, [0.0], theta[:2], [0.0]])
        model = ekf.propagation_model(R_ahrs, s.omega_B, s.specific_force_B)
        derivative = SfmEkf.derivative(state, model)
        # Without the tilt state the gravity leak is 0.17 m/s^2 here; with it, second order.
        assert np.max(np.abs(derivative[VELOCITY] - rate[:3])) < 3e-3
        assert np.max(np.abs(derivative[DEPTHS] - rate[3:])) < 5e-3
        np.testing.assert_allclose(SfmEkf.velocity_W_mps(state, R_ahrs), s.velocity_W, atol=3e-4)
        # And with a true attitude the model is exact.
        model = ekf.propagation_model(s.R_WB, s.omega_B, s.specific_force_B)
        exact = SfmEkf.derivative(np.concatenate([x, [0.0, 0.0, 0.0, 0.0]]), model)
        np.testing.assert_allclose(exact[:12], rate, atol=1e-6)


def test_the_prediction_jacobian_matches_finite_differences() -> None:
    ekf = SfmEkf(CAMERA)
    rng = np.random.default_rng(5)
    R = matrix_from_euler_321(0.1, -0.15, 0.4)
    model = ekf.propagation_model(R, np.array([0.3, -0.4, 0.2]), np.array([0.5, -0.3, -9.6]))
    state = np.concatenate(
        [[0.4, -0.3, 0.2], 1.5 + 0.1 * rng.standard_normal(9), [0.1], [0.02, -0.03], [0.05]]
    )
    _, J = SfmEkf.derivative_and_jacobian(state, model)
    numeric = np.zeros((N_STATE, N_STATE))
    for j in range(N_STATE):
        step = np.zeros(N_STATE)
        step[j] = 1e-6
        numeric[:, j] = (
            SfmEkf.derivative(state + step, model) - SfmEkf.derivative(state - step, model)
        ) / 2e-6
    np.testing.assert_allclose(J, numeric, atol=1e-6)


def test_the_flow_model_is_the_translational_part_of_eq_14_and_its_jacobian_is_right() -> None:
    camera = CameraModel(t_B_m=np.array([0.03, 0.0, 0.05]))
    ekf = SfmEkf(camera)
    rng = np.random.default_rng(6)
    state = np.zeros(N_STATE)
    state[VELOCITY] = [0.4, -0.3, 0.25]
    state[DEPTHS] = 1.2 + 0.3 * rng.random(9)
    rates = np.array([0.3, -0.2, 0.5])
    xy = XY + rng.normal(0.0, 5.0, XY.shape)
    regions = np.array([0, 2, 4, 5, 8])
    H, g = ekf.flow_measurement_model(xy, regions, rates, state)
    V_C = camera.R_BC.T @ (state[VELOCITY] + np.cross(rates, camera.t_B_m))
    A_trans, _ = camera.image_motion_matrices(xy[regions], state[DEPTHS][regions])
    np.testing.assert_allclose(g.reshape(-1, 2), A_trans @ V_C, rtol=1e-12)
    for j in range(N_STATE):
        step = np.zeros(N_STATE)
        step[j] = 1e-6
        numeric = (
            ekf.flow_measurement_model(xy, regions, rates, state + step)[1]
            - ekf.flow_measurement_model(xy, regions, rates, state - step)[1]
        ) / 2e-6
        np.testing.assert_allclose(H[:, j], numeric, atol=1e-4)


# ------------------------------------------------------------------------------------ the filter


#: The depths' tolerance after 20 s of flight at 0.5 m/s. The EKF's flow update pushes the depths up
#: by a second-order amount (its depth Jacobian -g/Z carries the velocity estimate's error, which the
#: innovation carries too); the barometer's drift state lets the scale follow it by about 2 % in 10 s
#: at this flow noise (2 px/s, 2 % of the flow). bench/vision.py measures it over long flights.
DEPTH_RTOL = 0.06


def test_the_filter_converges_to_velocity_and_depths_from_a_wrong_start() -> None:
    """From rest and twice the depths: the first update, linearised at V = 0 where the flow says
    nothing of the depth, is iterated (relinearised), so the scale is not frozen where it started."""
    rng = np.random.default_rng(7)
    ekf = SfmEkf(CAMERA)
    V_true = np.array([0.5, 0.2, 0.0])
    start(ekf, velocity=np.zeros(3), depth_scale=2.0)
    fly_level(ekf, V_true, 2.0, rng)
    assert ekf.flow_updates_iterated >= 1
    np.testing.assert_allclose(ekf.depths_m, true_depths(), rtol=0.03)
    fly_level(ekf, V_true, 18.0, rng, t_us=2_000_000)
    np.testing.assert_allclose(ekf.velocity_B_mps, V_true, atol=0.03)
    np.testing.assert_allclose(ekf.depths_m, true_depths(), rtol=DEPTH_RTOL)
    P = ekf.covariance
    np.testing.assert_allclose(P, P.T, atol=1e-15)
    assert np.min(np.linalg.eigvalsh(P)) > 0.0


def test_without_the_barometer_only_the_ratio_is_recovered_with_it_the_scale() -> None:
    """At constant velocity scaling V and every Z_i together leaves the flow unchanged: from a start
    at twice the depths the flow alone finds V / Z but keeps the wrong scale; the barometer fixes it."""
    V_true = np.array([0.5, 0.2, 0.0])
    results = {}
    for baro in (False, True):
        rng = np.random.default_rng(8)
        ekf = SfmEkf(CAMERA)
        start(ekf, velocity=np.zeros(3), depth_scale=2.0)
        fly_level(ekf, V_true, 20.0, rng, baro=baro)
        results[baro] = (ekf.velocity_B_mps, ekf.depths_m)
    Z_true = true_depths()
    for baro, (V, Z) in results.items():
        ratio = V[:2] / np.mean(Z)
        np.testing.assert_allclose(ratio, V_true[:2] / np.mean(Z_true), rtol=0.03, err_msg=f"baro={baro}")
    V, Z = results[False]
    assert np.mean(Z / Z_true) > 1.5 and np.linalg.norm(V) > 1.5 * np.linalg.norm(V_true)
    V, Z = results[True]
    np.testing.assert_allclose(Z, Z_true, rtol=DEPTH_RTOL)
    np.testing.assert_allclose(V, V_true, atol=0.03)


def test_outlier_vectors_are_gated_and_do_not_move_the_estimate() -> None:
    V_true = np.array([0.5, 0.2, 0.0])
    runs = []
    for outliers in (None, {40: ([1, 6], 60.0), 41: ([3], -80.0)}):
        rng = np.random.default_rng(9)
        ekf = SfmEkf(CAMERA)
        start(ekf, velocity=V_true, depth_scale=1.0)
        _, infos = fly_level(ekf, V_true, 8.5, rng, outliers=outliers)
        runs.append((ekf, infos))
    (clean, clean_infos), (dirty, dirty_infos) = runs
    np.testing.assert_array_equal(np.flatnonzero(dirty_infos[40].gated), [1, 6])
    np.testing.assert_array_equal(np.flatnonzero(dirty_infos[41].gated), [3])
    assert dirty_infos[40].vectors_used == 7 and dirty_infos[40].vector_nis[1] > 100.0
    assert not any(info.gated.any() for info in clean_infos)
    assert dirty.flow_vectors_gated == 3
    np.testing.assert_allclose(dirty.velocity_B_mps, clean.velocity_B_mps, atol=0.01)
    np.testing.assert_allclose(dirty.depths_m, clean.depths_m, rtol=0.01)


def test_when_every_vector_disagrees_for_long_the_filter_gives_way() -> None:
    """The velocity changes without the IMU seeing it (a touchdown the IMU's point samples missed):
    all vectors are gated, and after ``flow_reject_timeout_s`` the filter takes them."""
    rng = np.random.default_rng(10)
    ekf = SfmEkf(CAMERA)
    V_before, V_after = np.array([0.3, 0.0, 0.0]), np.array([0.0, 0.0, 0.0])
    start(ekf, velocity=V_before, depth_scale=1.0)
    t_us, _ = fly_level(ekf, V_before, 5.0, rng)
    t_us, infos = fly_level(ekf, V_after, 2.0, rng, t_us=t_us)
    timeout_fields = math.ceil(ekf.params.flow_reject_timeout_s / 0.1)
    assert all(info.gated.all() for info in infos[:timeout_fields])
    assert infos[timeout_fields].forced and infos[timeout_fields].vectors_used == 9
    assert ekf.flow_updates_forced == 1
    np.testing.assert_allclose(ekf.velocity_B_mps, V_after, atol=0.02)


def test_coasting_on_the_imu_grows_the_covariance_and_ends_in_ill_health() -> None:
    rng = np.random.default_rng(11)
    ekf = SfmEkf(CAMERA)
    V_true = np.array([0.5, 0.2, 0.0])
    start(ekf, velocity=V_true, depth_scale=1.0)
    t_us, _ = fly_level(ekf, V_true, 5.0, rng)
    assert ekf.last_flow is not None, "five seconds of flight updated on the flow"
    last_flow_us = ekf.last_flow.time_us
    variances = []
    for _ in range(10):  # 1 s without flow, the barometer still there
        t_us, _ = fly_level(ekf, V_true, 0.1, rng, t_us=t_us, flow=False)
        variances.append(np.diag(ekf.covariance)[VELOCITY].sum())
    assert np.all(np.diff(variances) > 0.0)
    max_coast_us = round(ekf.params.max_coast_s * 1e6)
    assert ekf.healthy(last_flow_us + max_coast_us - 20_000)
    assert not ekf.healthy(last_flow_us + max_coast_us + 20_000)
    assert not ekf.healthy()  # at the filter's own time, 1 s after the last flow
    fly_level(ekf, V_true, 0.5, rng, t_us=t_us)
    assert ekf.healthy()


def test_standing_on_the_ground_the_barometer_offset_is_learnt() -> None:
    rng = np.random.default_rng(12)
    ekf = SfmEkf(CAMERA)
    gear_m, offset_m = 0.08, 0.15
    ekf.initialise_on_ground(0, R_LEVEL, gear_m)
    model = ekf.propagation_model(R_LEVEL, np.zeros(3), -GRAVITY_MPS2 * R_LEVEL[2])
    for k in range(1, 151):  # 3 s at 50 Hz
        ekf.predict(k * 20_000, model)
        ekf.update_baro(gear_m + offset_m + BARO_SIGMA * rng.standard_normal(), R_LEVEL)
        ekf.update_at_rest(R_LEVEL, gear_m)
    state = ekf.state
    assert abs(state[BARO_BIAS] - offset_m) < 0.03
    np.testing.assert_allclose(state[DEPTHS], gear_m / ekf.ray_down(R_LEVEL), atol=0.005)
    assert np.max(np.abs(state[VELOCITY])) < 0.01 and ekf.healthy()


def test_a_standing_vehicle_sees_the_ahrs_tilt_error() -> None:
    """An AHRS attitude tilted by 0.5 deg leaks gravity into eq. 16; at rest the zero-velocity
    updates attribute it to the tilt-error state."""
    ekf = SfmEkf(CAMERA)
    theta = np.radians([0.5, -0.3, 0.0])
    R_ahrs = exp_so3(-theta) @ R_LEVEL
    f_B = -GRAVITY_MPS2 * R_LEVEL[2]  # the true specific force at rest
    ekf.initialise_on_ground(0, R_ahrs, 0.08)
    model = ekf.propagation_model(R_ahrs, np.zeros(3), f_B)
    for k in range(1, 501):
        ekf.predict(k * 20_000, model)
        ekf.update_at_rest(R_ahrs, 0.08)
    np.testing.assert_allclose(ekf.state[TILT], theta[:2], atol=np.radians(0.05))


def test_a_touchdown_spike_in_the_specific_force_is_held_not_integrated() -> None:
    ekf = SfmEkf(CAMERA)
    ekf.initialise_on_ground(0, R_LEVEL, 1.0)
    at_rest = -GRAVITY_MPS2 * R_LEVEL[2]
    ekf.predict(20_000, ekf.propagation_model(R_LEVEL, np.zeros(3), at_rest))
    spike = ekf.propagation_model(R_LEVEL, np.zeros(3), at_rest + np.array([0.0, 0.0, -120.0]))
    variance_before = ekf.covariance[2, 2]
    ekf.predict(40_000, spike)
    assert ekf.specific_force_spikes == 1
    assert abs(ekf.velocity_B_mps[2]) < 1e-9
    assert ekf.covariance[2, 2] - variance_before > 0.5**2


@pytest.mark.parametrize("imu_rate_hz", [50.0, 100.0])
def test_a_held_spike_stands_for_one_imu_period_of_the_configured_rate(imu_rate_hz: float) -> None:
    ekf = SfmEkf(CAMERA, SfmEkfParams(imu_rate_hz=imu_rate_hz))
    at_rest = -GRAVITY_MPS2 * R_LEVEL[2]
    ekf.propagation_model(R_LEVEL, np.zeros(3), at_rest)
    spike = ekf.propagation_model(R_LEVEL, np.zeros(3), at_rest + np.array([0.0, 0.0, -120.0]))
    # The held sample is wrong by up to the spike over its period: the velocity variance of half of it.
    period_s = 1.0 / imu_rate_hz
    assert spike.velocity_noise * period_s == pytest.approx((0.5 * 120.0 * period_s) ** 2)


def test_bad_input_raises() -> None:
    ekf = SfmEkf(CAMERA)
    model = ekf.propagation_model(R_LEVEL, np.zeros(3), -GRAVITY_MPS2 * R_LEVEL[2])
    with pytest.raises(RuntimeError):
        ekf.predict(0, model)
    with pytest.raises(RuntimeError):
        ekf.update_baro(1.0, R_LEVEL)
    ekf.initialise_on_ground(1_000_000, R_LEVEL, 0.08)
    with pytest.raises(ValueError, match="earlier"):
        ekf.predict(0, model)
    with pytest.raises(ValueError, match="finite"):
        ekf.update_baro(float("nan"), R_LEVEL)
    with pytest.raises(ValueError, match="camera_height_m"):
        ekf.initialise_on_ground(0, R_LEVEL, -1.0)
    with pytest.raises(ValueError, match="state must be"):
        ekf.initialise(0, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        ekf.initialise(0, np.full(N_STATE, np.nan), np.eye(N_STATE))
    with pytest.raises(ValueError, match="accel_noise"):
        SfmEkfParams(accel_noise_mps2_per_rthz=0.0)
    # No vector measured: nothing happens.
    info = ekf.update_flow(XY, np.full((9, 2), np.nan), np.eye(18), np.ones(9, dtype=bool))
    assert info.vectors_used == 0 and math.isnan(info.nis)
