"""The true optic flow and depths over the simulator's flat ground (z = 0), for tests, benchmarks and metrics.

:func:`frame_flow` is what a perfect optic-flow algorithm measures between two video frames: the
ground point seen at a pixel of the older frame, found again in the newer one, the displacement over the
frame interval. :func:`instantaneous_flow` is eq. 14 with the true camera motion and depths.
"""

from __future__ import annotations

import numpy as np

from protocol.camera import CameraModel


def camera_pose(camera: CameraModel, R_WB: np.ndarray, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_WC (3, 3), c_W (3,)): the camera's attitude and centre of projection for the body pose."""
    R_WB = np.asarray(R_WB, dtype=float)
    return R_WB @ camera.R_BC, np.asarray(p_W, dtype=float) + R_WB @ camera.t_B_m


def ground_points_W(camera: CameraModel, R_WB: np.ndarray, p_W: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, 3) world points of the ground plane z = 0 seen at image points (N, 2) [px]; NaN rows where
    the ray does not meet the ground."""
    R_WC, c_W = camera_pose(camera, R_WB, p_W)
    rays_W = camera.ray_C(xy) @ R_WC.T
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(rays_W[:, 2] > 1e-9, -c_W[2] / rays_W[:, 2], np.nan)
    # Annotated: numpy's stubs type this product as Any.
    points_W: np.ndarray = c_W + rays_W * scale[:, None]
    return points_W


def depths_m(
    camera: CameraModel, R_WB: np.ndarray, p_W: np.ndarray, xy: np.ndarray | None = None
) -> np.ndarray:
    """(N,) true depths along the optical axis of the ground at image points (default: the 9 region
    centres) [m]."""
    xy = camera.region_centres_xy() if xy is None else np.asarray(xy, dtype=float)
    R_WC, c_W = camera_pose(camera, R_WB, p_W)
    return camera.ground_depths_m(xy, R_WC, float(-c_W[2]))


def project_W(camera: CameraModel, R_WB: np.ndarray, p_W: np.ndarray, points_W: np.ndarray) -> np.ndarray:
    """(N, 2) image points [px] of world points (N, 3) (eq. 13); NaN rows behind the camera."""
    R_WC, c_W = camera_pose(camera, R_WB, p_W)
    P_C = (np.asarray(points_W, dtype=float) - c_W) @ R_WC
    with np.errstate(divide="ignore", invalid="ignore"):
        xy: np.ndarray = P_C[:, :2] / (camera.beta * P_C[:, 2:3])  # annotated: numpy's stubs say Any
    xy[~(P_C[:, 2] > 0.0)] = np.nan
    return xy


def frame_flow(
    camera: CameraModel,
    pose_prev: tuple[np.ndarray, np.ndarray],
    pose_new: tuple[np.ndarray, np.ndarray],
    xy_prev: np.ndarray,
    interval_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The exact flow of the ground between two frames.

    Args:
        pose_prev, pose_new: (R_WB, p_W) of the body at the older and the newer frame.
        xy_prev: (N, 2) image points in the older frame [px].
        interval_s: time between the frames [s].

    Returns:
        (xy_new (N, 2) [px], flow (N, 2) [px/s]): where the points are in the newer frame, and their
        displacement over the interval.
    """
    points = ground_points_W(camera, *pose_prev, xy_prev)
    xy_new = project_W(camera, *pose_new, points)
    return xy_new, (xy_new - np.asarray(xy_prev, dtype=float)) / interval_s


def instantaneous_flow(
    camera: CameraModel,
    R_WB: np.ndarray,
    p_W: np.ndarray,
    v_W: np.ndarray,
    omega_B: np.ndarray,
    xy: np.ndarray,
) -> np.ndarray:
    """Eq. 14 at image points (N, 2) with the true camera motion and ground depths: (N, 2) [px/s]."""
    R_WB = np.asarray(R_WB, dtype=float)
    omega_B = np.asarray(omega_B, dtype=float)
    v_cam_B = R_WB.T @ np.asarray(v_W, dtype=float) + np.cross(omega_B, camera.t_B_m)
    R_CB = camera.R_BC.T
    return camera.image_motion(xy, depths_m(camera, R_WB, p_W, xy), R_CB @ v_cam_B, R_CB @ omega_B)


def true_displacement_px(
    camera: CameraModel,
    R_WB_prev: np.ndarray,
    p_W_prev: np.ndarray,
    R_WB_curr: np.ndarray,
    p_W_curr: np.ndarray,
    points_xy: np.ndarray,
) -> np.ndarray:
    """(N, 2) displacement [px] from the older frame to the newer of the ground seen at ``points_xy``.

    The ground's flow reported at a fixed position of the *newer* frame (as the ground's optic flow
    reports it, :mod:`ground.flow`): the ground point seen at x now was at x - d in the older frame.

    Args:
        R_WB_prev, p_W_prev: the vehicle's attitude (3, 3) and position (3,) [m] at the older frame.
        R_WB_curr, p_W_curr: the same at the newer frame.
        points_xy: (N, 2) positions in the newer frame, centred image coordinates [px].

    Returns:
        d; NaN where the ray misses the ground or the point is behind the older camera.
    """
    xy = np.atleast_2d(np.asarray(points_xy, dtype=float))
    points = ground_points_W(camera, R_WB_curr, p_W_curr, xy)
    # Annotated: numpy's stubs type this difference as Any.
    displacement: np.ndarray = xy - project_W(camera, R_WB_prev, p_W_prev, points)
    return displacement
