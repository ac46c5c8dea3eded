"""The shared Joseph-form update against the naive formula written out with numpy, and the bookkeeping
every filter keeps of its updates (UpdateInfo): its NIS is chi-square distributed on a consistent filter."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from onboard.estimation.ahrs import Ahrs
from onboard.estimation.baro_height import BaroHeightFilter
from onboard.estimation.kalman_update import UpdateInfo, joseph_update

RNG_SEED = 20090501


def random_covariance(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def naive_joseph(P: np.ndarray, K: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(I - KH) P (I - KH)' + K R K', term by term."""
    I_KH = np.eye(P.shape[0]) - K @ H
    return I_KH @ P @ I_KH.T + K @ R @ K.T


@pytest.mark.parametrize("n, m", [(3, 1), (6, 2), (16, 12), (16, 18)])
def test_the_matrix_form_is_the_naive_formula_for_the_optimal_gain_and_any_other(n: int, m: int) -> None:
    rng = np.random.default_rng([RNG_SEED, n, m])
    P = random_covariance(rng, n)
    H = rng.normal(size=(m, n))
    R = random_covariance(rng, m)
    optimal = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    for K in (optimal, optimal * 0.7 + 0.01 * rng.normal(size=optimal.shape)):
        P_new = joseph_update(P, K, H, R)
        np.testing.assert_allclose(P_new, naive_joseph(P, K, H, R), rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(P_new, P_new.T)
    # For the optimal gain it is the short form (I - KH) P.
    np.testing.assert_allclose(
        joseph_update(P, optimal, H, R), (np.eye(n) - optimal @ H) @ P, rtol=1e-9, atol=1e-10
    )


@pytest.mark.parametrize("n", [3, 16])
def test_the_scalar_form_is_the_naive_formula(n: int) -> None:
    rng = np.random.default_rng([RNG_SEED, n])
    P = random_covariance(rng, n)
    h = rng.normal(size=n)
    r = 0.3
    optimal = P @ h / (h @ P @ h + r)
    for k in (optimal, 0.5 * optimal + 0.01 * rng.normal(size=n)):
        P_new = joseph_update(P, k, h, r)
        expected = naive_joseph(P, k[:, None], h[None, :], np.array([[r]]))
        np.testing.assert_allclose(P_new, expected, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(P_new, P_new.T, rtol=1e-14, atol=1e-14)


def test_the_update_does_not_change_the_prior() -> None:
    rng = np.random.default_rng(RNG_SEED)
    P = random_covariance(rng, 4)
    before = P.copy()
    joseph_update(P, rng.normal(size=(4, 2)), rng.normal(size=(2, 4)), np.eye(2))
    joseph_update(P, rng.normal(size=4), rng.normal(size=4), 1.0)
    np.testing.assert_array_equal(P, before)


def test_a_scalar_update_info_has_the_shapes_of_any_other() -> None:
    rejected = UpdateInfo.of_scalar(0, np.zeros(3), np.eye(3), 0.5, 2.0, 0.125)
    assert rejected.gain.size == 0 and not rejected.accepted and not rejected.forced
    assert rejected.dof == 1 and rejected.innovation_cov.shape == (1, 1)
    used = UpdateInfo.of_scalar(0, np.zeros(3), np.eye(3), 0.5, 2.0, 0.125, np.array([0.5, 0.0, 0.0]), True)
    assert used.accepted and used.forced and used.gain.shape == (3, 1)


def test_the_barometric_height_filter_keeps_a_consistent_nis() -> None:
    """At rest with white barometer noise of the filter's own std, the NIS of its updates is chi-square
    with 1 dof: mean 1, and the 99.9 % gate is crossed about once in a thousand."""
    rng = np.random.default_rng(RNG_SEED)
    height_filter = BaroHeightFilter()
    noise_m = height_filter.params.baro_noise_m
    reference_hpa = 1013.25
    draws: list[float] = []
    for k in range(5000):
        t = k * 20_000
        height_filter.predict(t, 0.0)
        # -0.12 hPa per metre near sea level.
        height_filter.update_pressure(t, reference_hpa - 0.12 * rng.normal(0.0, noise_m))
        last = height_filter.last_update
        if k < 250 or last is None:
            continue
        # What it kept is what it did: the prior, the innovation, its variance and the gain.
        assert last.dof == 1
        assert last.nis == pytest.approx(last.innovation[0] ** 2 / last.innovation_cov[0, 0])
        H = np.array([[1.0, 0.0, 0.0]])
        S = H @ last.P_prior @ H.T + noise_m**2
        np.testing.assert_allclose(last.innovation_cov, S, rtol=1e-12)
        if last.accepted:
            np.testing.assert_allclose(last.gain, last.P_prior @ H.T / S, rtol=1e-12)
        else:
            assert last.nis > height_filter.params.baro_nis_gate and last.gain.size == 0
        draws.append(last.nis)
    nis = np.array(draws)
    assert 0.93 < nis.mean() < 1.07
    assert np.mean(nis > chi2.ppf(0.999, 1)) < 0.003


def test_the_ahrs_keeps_what_each_update_did() -> None:
    ahrs = Ahrs()
    g = 9.80665
    mag = np.array([0.3, -0.04, 0.35])
    for k in range(100):
        ahrs.update(k * 20_000, np.zeros(3), np.array([0.0, 0.0, -g]), mag)
    accel, heading = ahrs.last_accel, ahrs.last_mag
    assert accel is not None and heading is not None
    assert accel.accepted and accel.dof == 2 and accel.gain.shape == (6, 2)
    assert heading.accepted and heading.dof == 1 and heading.gain.shape == (6, 1)
    # The error-state prior is zero; the covariance after is the Joseph update of the prior kept.
    np.testing.assert_array_equal(heading.x_prior, np.zeros(6))
    H = np.zeros((1, 6))
    H[0, 2] = -1.0
    R = heading.innovation_cov - H @ heading.P_prior @ H.T
    np.testing.assert_allclose(
        ahrs.covariance, naive_joseph(heading.P_prior, heading.gain, H, R), rtol=1e-9, atol=1e-15
    )
