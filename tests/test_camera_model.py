"""The camera model of protocol/camera.py: eq. 13 round trip and eq. 14 against finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from protocol.camera import CENTRE_REGION, N_REGIONS, R_BC_DOWNWARD, CameraModel, region_centres_xy

CAMERA = CameraModel()


@given(
    x=st.floats(-160, 160),
    y=st.floats(-120, 120),
    depth=st.floats(0.05, 500.0),
)
def test_project_back_project_round_trip(x: float, y: float, depth: float) -> None:
    xy = np.array([[x, y]])
    point_C = CAMERA.back_project(xy, np.array([depth]))
    assert point_C[0, 2] == pytest.approx(depth)
    np.testing.assert_allclose(CAMERA.project(point_C), xy, atol=1e-9)


def test_projection_matches_pinhole_with_focal_length_in_pixels() -> None:
    # A point 1 m right of the axis at 3 m depth is f/3 pixels right of the principal point.
    xy = CAMERA.project(np.array([[1.0, -0.5, 3.0]]))
    np.testing.assert_allclose(xy, [[300.0 / 3.0, -150.0 / 3.0]])


def test_points_behind_the_camera_are_refused() -> None:
    with pytest.raises(ValueError, match="behind"):
        CAMERA.project(np.array([[0.0, 0.0, -1.0]]))


def test_mounting_puts_the_front_of_the_vehicle_at_the_top_of_the_image() -> None:
    forward_B = np.array([1.0, 0.0, 0.0])
    right_B = np.array([0.0, 1.0, 0.0])
    # Camera vectors from body vectors: v_C = R_BC^T v_B.
    assert (R_BC_DOWNWARD.T @ forward_B)[1] < 0  # forward is up the image (negative y)
    assert (R_BC_DOWNWARD.T @ right_B)[0] > 0  # right is right
    assert np.linalg.det(R_BC_DOWNWARD) == pytest.approx(1.0)


def test_nine_regions_are_symmetric_about_the_centre() -> None:
    xy = region_centres_xy()
    assert xy.shape == (N_REGIONS, 2)
    np.testing.assert_allclose(xy[CENTRE_REGION], [0.0, 0.0])
    np.testing.assert_allclose(xy + xy[::-1], 0.0, atol=1e-12)  # point symmetry
    assert np.all(np.abs(xy[:, 0]) <= CAMERA.width_px / 2) and np.all(
        np.abs(xy[:, 1]) <= CAMERA.height_px / 2
    )


def _ground_point_image_positions(R_WC: np.ndarray, p_WC: np.ndarray, points_W: np.ndarray) -> np.ndarray:
    points_C = (R_WC.T @ (points_W - p_WC).T).T
    return CAMERA.project(points_C)


@settings(max_examples=50, deadline=None)
@given(
    v=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    w=st.lists(st.floats(-2, 2), min_size=3, max_size=3),
    tilt=st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
)
def test_eq14_matches_the_motion_of_ground_points_at_the_nine_regions(
    v: list[float], w: list[float], tilt: list[float]
) -> None:
    """Eq. 14 with the camera's V and Omega equals the finite-difference motion of the imaged points."""
    height = 1.5
    R_WB = Rotation.from_euler("xyz", tilt).as_matrix()
    R_WC = R_WB @ CAMERA.R_BC
    p_WC = np.array([0.3, -0.2, -height])
    xy = CAMERA.region_centres_xy()
    depth = CAMERA.ground_depths_m(xy, R_WC, height)
    points_W = (R_WC @ CAMERA.back_project(xy, depth).T).T + p_WC
    assert np.allclose(points_W[:, 2], 0.0, atol=1e-9)  # the rays do meet the ground

    V_C, Omega_C = np.array(v), np.array(w)
    predicted = CAMERA.image_motion(xy, depth, V_C, Omega_C)

    # Move the camera a short time back and forth with these camera-frame velocities (central
    # difference) and watch the points.
    def seen_at(t: float) -> np.ndarray:
        p = p_WC + R_WC @ V_C * t
        R = R_WC @ Rotation.from_rotvec(Omega_C * t).as_matrix()
        return _ground_point_image_positions(R, p, points_W)

    dt = 1e-5
    measured = (seen_at(dt / 2) - seen_at(-dt / 2)) / dt
    np.testing.assert_allclose(predicted, measured, rtol=1e-5, atol=1e-4)


def test_ground_depths_straight_down_equal_the_height() -> None:
    R_WC = np.eye(3) @ CAMERA.R_BC  # level vehicle
    depth = CAMERA.ground_depths_m(CAMERA.region_centres_xy(), R_WC, 2.0)
    np.testing.assert_allclose(depth, 2.0)
