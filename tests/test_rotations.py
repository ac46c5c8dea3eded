"""The fast rotation helpers agree with scipy's Rotation and numpy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from protocol.geometry.rotations import (
    cross3,
    euler_321_from_matrix,
    exp_so3,
    matrix_from_euler_321,
    orthonormalised,
    quat_wxyz_from_matrix,
    wrap_pi,
)

vectors = st.lists(st.floats(-10, 10), min_size=3, max_size=3).map(np.array)
small_or_large_rotvecs = st.one_of(
    st.lists(st.floats(-1e-5, 1e-5), min_size=3, max_size=3),
    st.lists(st.floats(-3, 3), min_size=3, max_size=3),
).map(np.array)
quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)


@given(vectors, vectors)
def test_cross3_is_numpy_cross(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(cross3(a, b), np.cross(a, b), atol=1e-9)


@given(small_or_large_rotvecs)
def test_exp_so3_is_scipy_from_rotvec(rotvec: np.ndarray) -> None:
    np.testing.assert_allclose(exp_so3(rotvec), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-12)


@settings(max_examples=200)
@given(quaternions)
def test_quaternion_and_euler_round_trips(q: list[float]) -> None:
    rotation = Rotation.from_quat(q)
    R = rotation.as_matrix()
    x, y, z, w = rotation.as_quat()
    expected = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
    got = quat_wxyz_from_matrix(R)
    # q and -q are the same rotation; at w = 0 either sign is right.
    assert np.allclose(got, expected, atol=1e-9) or (abs(w) < 1e-9 and np.allclose(got, -expected, atol=1e-9))
    roll, pitch, yaw = euler_321_from_matrix(R)
    yaw_s, pitch_s, roll_s = rotation.as_euler("ZYX")
    if abs(pitch_s) < 1.5:  # Euler angles are defined away from gimbal lock (pitch +-90 deg)
        np.testing.assert_allclose(matrix_from_euler_321(roll, pitch, yaw), R, atol=1e-9)
        difference = np.array([roll, pitch, yaw]) - np.array([roll_s, pitch_s, yaw_s])
        np.testing.assert_allclose(np.angle(np.exp(1j * difference)), 0.0, atol=1e-9)  # modulo 2 pi


@given(st.floats(-100, 100))
def test_wrap_pi(angle: float) -> None:
    wrapped = wrap_pi(angle)
    assert -np.pi <= wrapped < np.pi
    assert np.isclose(np.cos(wrapped), np.cos(angle)) and np.isclose(np.sin(wrapped), np.sin(angle))


@settings(max_examples=100)
@given(quaternions, st.lists(st.floats(-1e-3, 1e-3), min_size=9, max_size=9))
def test_orthonormalised_takes_a_drifted_matrix_back_to_its_rotation(
    q: list[float], drift: list[float]
) -> None:
    R = Rotation.from_quat(q).as_matrix()
    drifted = R + np.reshape(drift, (3, 3))
    fixed = orthonormalised(drifted)
    np.testing.assert_allclose(fixed @ fixed.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(fixed) == pytest.approx(1.0, abs=1e-12)
    # The nearest rotation (Frobenius): no farther from the drifted matrix than the original rotation,
    # and within the drift of it.
    assert np.linalg.norm(drifted - fixed) <= np.linalg.norm(drifted - R) + 1e-12
    np.testing.assert_allclose(fixed, R, atol=3 * float(np.linalg.norm(drift)) + 1e-12)
    # A rotation is its own nearest.
    np.testing.assert_allclose(orthonormalised(R), R, atol=1e-12)
