"""Tests of the fusion KF (paper eq. 15) on flows generated from eq. 14 for known V, Omega and Z."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.estimation.fusion_kf import N_STATE, FusionKF, FusionResult
from protocol.camera import CameraModel, rotational_flow_matrices

CAMERA = CameraModel()
XY = CAMERA.region_centres_xy()
FLOW_SIGMA = 2.0  # px/s
RATE_SIGMA = 0.003  # rad/s
DT_US = 100_000


def scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A camera velocity (3,) [m/s], angular velocity (3,) [rad/s] and depths (9,) [m]: a tilted
    camera moving over a sloping ground."""
    V_C = np.array([0.6, -0.3, 0.2]) + 0.1 * rng.standard_normal(3)
    Omega_C = np.array([0.4, -0.5, 0.3]) + 0.1 * rng.standard_normal(3)
    Z = 1.5 + 0.2 * XY[:, 0] / 100.0 + 0.1 * XY[:, 1] / 100.0
    return V_C, Omega_C, Z


def measurement(
    rng: np.random.Generator, V_C: np.ndarray, Omega_C: np.ndarray, Z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noisy flow (9, 2), noisy gyro (3,) and the true translational flow (9, 2) of eq. 14."""
    A_trans, A_rot = CAMERA.image_motion_matrices(XY, Z)
    trans = A_trans @ V_C
    flow = trans + A_rot @ Omega_C + FLOW_SIGMA * rng.standard_normal((9, 2))
    gyro = Omega_C + RATE_SIGMA * rng.standard_normal(3)
    return flow, gyro, trans


def update(
    kf: FusionKF, k: int, flow: np.ndarray, gyro: np.ndarray, measured: np.ndarray | None = None
) -> FusionResult:
    """The ``k``-th update with the flow (9, 2) [px/s] and gyro (3,) [rad/s]; all regions measured unless
    ``measured`` (9,) says which."""
    measured = np.ones(9, dtype=bool) if measured is None else measured
    return kf.update(k * DT_US, XY, flow, np.full(9, FLOW_SIGMA), measured, gyro, RATE_SIGMA)


def test_the_translational_flow_is_recovered_within_its_covariance() -> None:
    rng = np.random.default_rng(1)
    kf = FusionKF(CAMERA.beta)
    errors, normalised = [], []
    for k in range(200):
        V_C, Omega_C, Z = scene(rng)
        flow, gyro, trans = measurement(rng, V_C, Omega_C, Z)
        result = update(kf, k, flow, gyro)
        error = (result.trans_flow_pxps - trans).ravel()
        errors.append(error)
        normalised.append(float(error @ np.linalg.solve(result.trans_cov_pxps2, error)))
    errors_pxps = np.array(errors)
    # The rotational flow (up to 300 px/s here) is removed to the flow noise and the gyro noise
    # times 1/beta (0.9 px/s): about 2.2 px/s per component.
    assert np.sqrt(np.mean(errors_pxps**2)) < 2.6
    # Consistent: the mean NEES of the 18 components is 18 within the 99 % interval of 200 draws.
    assert 16.0 < np.mean(normalised) < 20.2
    assert np.all(result.measured)


def test_pure_rotation_leaves_no_translational_flow() -> None:
    rng = np.random.default_rng(2)
    kf = FusionKF(CAMERA.beta)
    for k in range(50):
        _, Omega_C, Z = scene(rng)
        flow, gyro, _ = measurement(rng, np.zeros(3), 3.0 * Omega_C, Z)  # up to 900 px/s of rotation
        result = update(kf, k, flow, gyro)
    assert np.max(np.abs(result.trans_flow_pxps)) < 4.0 * 2.3
    np.testing.assert_allclose(result.rates_C_radps, gyro, atol=4.0 * RATE_SIGMA)


def test_one_update_equals_the_information_form_of_an_independent_reference() -> None:
    rng = np.random.default_rng(3)
    kf = FusionKF(CAMERA.beta)
    for k in range(3):
        V_C, Omega_C, Z = scene(rng)
        flow, gyro, _ = measurement(rng, V_C, Omega_C, Z)
        measured = np.ones(9, dtype=bool)
        measured[[2, 6]] = k != 2  # the last update leaves two vectors out
        flow_in = np.where(measured[:, None], flow, np.nan)
        update(kf, k, flow_in, gyro, measured)
    # The reference: H built from protocol.camera's eq. 14 for the vectors used, and the update in
    # information form, x+ = P+ (P^-1 x + H^T R^-1 y), P+ = (P^-1 + H^T R^-1 H)^-1.
    used = np.flatnonzero(measured)
    H = np.zeros((2 * used.size + 3, N_STATE))
    H[: 2 * used.size, 0:3] = rotational_flow_matrices(XY[used], CAMERA.beta).reshape(-1, 3)
    for j, i in enumerate(used):
        H[2 * j, 3 + 2 * i] = H[2 * j + 1, 4 + 2 * i] = 1.0
    H[-3:, 0:3] = np.eye(3)
    y = np.concatenate([flow[used].ravel(), gyro])
    R_inv = np.diag(np.concatenate([np.full(2 * used.size, FLOW_SIGMA**-2), np.full(3, RATE_SIGMA**-2)]))
    P_prior_inv = np.linalg.inv(kf.P_prior)
    P_post = np.linalg.inv(P_prior_inv + H.T @ R_inv @ H)
    x_post = P_post @ (P_prior_inv @ kf.x_prior + H.T @ R_inv @ y)
    np.testing.assert_allclose(kf.state, x_post, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(kf.covariance, P_post, rtol=1e-6, atol=1e-9)
    assert kf.innovation.shape == (2 * 7 + 3,)


def test_a_missing_vector_is_left_out_not_fed_as_zero() -> None:
    rng = np.random.default_rng(4)
    V_C, Omega_C, Z = scene(rng)
    left_out, as_zero = FusionKF(CAMERA.beta), FusionKF(CAMERA.beta)
    for k in range(20):
        flow, gyro, trans = measurement(rng, V_C, Omega_C, Z)
        measured = np.ones(9, dtype=bool)
        if k == 19:
            measured[3] = False
            missing = left_out.update(
                k * DT_US,
                XY,
                np.where(measured[:, None], flow, np.nan),
                np.full(9, FLOW_SIGMA),
                measured,
                gyro,
                RATE_SIGMA,
            )
            zeros = flow.copy()
            zeros[3] = 0.0
            fed_zero = update(as_zero, k, zeros, gyro)
        else:
            update(left_out, k, flow, gyro)
            update(as_zero, k, flow, gyro)
    assert not missing.measured[3] and missing.vectors_measured == 8
    # Left out: vector 3 keeps its previous estimate (the scene is unchanged), with a larger variance;
    # fed as zero it would claim a translational flow of minus the rotational flow.
    assert np.max(np.abs(missing.trans_flow_pxps[3] - trans[3])) < 4.0
    assert np.max(np.abs(fed_zero.trans_flow_pxps[3] - trans[3])) > 50.0
    variance = np.diag(missing.trans_cov_pxps2)
    assert variance[6] > 100.0 * variance[0]
    # The other vectors are as good as ever.
    assert np.max(np.abs(np.delete(missing.trans_flow_pxps - trans, 3, axis=0))) < 4.0 * 2.3


def test_bad_input_raises() -> None:
    kf = FusionKF(CAMERA.beta)
    flow, sigma, measured, gyro = np.zeros((9, 2)), np.full(9, 2.0), np.ones(9, bool), np.zeros(3)
    kf.update(DT_US, XY, flow, sigma, measured, gyro, RATE_SIGMA)
    with pytest.raises(ValueError, match="earlier"):
        kf.update(0, XY, flow, sigma, measured, gyro, RATE_SIGMA)
    with pytest.raises(ValueError, match=r"\(9, 2\)"):
        kf.update(2 * DT_US, XY[:8], flow, sigma, measured, gyro, RATE_SIGMA)
    bad = flow.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        kf.update(2 * DT_US, XY, bad, sigma, measured, gyro, RATE_SIGMA)
    with pytest.raises(ValueError, match="rate_sigma"):
        kf.update(2 * DT_US, XY, flow, sigma, measured, gyro, 0.0)
    with pytest.raises(ValueError, match="beta"):
        FusionKF(0.0)
